"""The lockstep clock (sim.lockstep): within its lead of the consumed DAQ, at real time beyond;
and the lazily written 1 ms measurements (EcuMemory.pending_write) read as before."""

from __future__ import annotations

import math
import threading
import time

import pytest

from sim.bench import SimulatedBench
from sim.config import SimConfig, SimConfigError
from sim.ecu import COUNTER_FAST, SimulatedEcu
from sim.lockstep import LockstepGate, LockstepPacer

TICK_S = 0.001


def run_paced(pacer: LockstepPacer, gate: LockstepGate, *, wall_s: float, step_s: float,
              consume) -> list[tuple[float, int, float | None]]:
    """Drive ``pacer`` like the runner on a fake wall clock; ``consume(wall, ticks)`` is the sweep.

    Returns (wall time, ticks run, consumed ECU time) after each step.
    """
    ticks, history = 0, []
    pacer.restart(0.0, 0)
    for k in range(1, round(wall_s / step_s) + 1):
        wall = k * step_s
        consumed = consume(wall, ticks)
        if consumed is not None:
            gate.consumed(consumed)
        ticks += max(0, pacer.due(wall, ticks, ticks * 1000))
        history.append((wall, ticks, gate.consumed_s))
    return history


def test_a_slow_consumer_holds_the_clock_within_the_lead():
    gate = LockstepGate(lead_s=0.3)
    pacer = LockstepPacer(gate, math.inf, TICK_S)
    # the sweep takes 50 ms of ECU time every 10 ms of wall time (5x), of what exists
    history = run_paced(pacer, gate, wall_s=2.0, step_s=0.001,
                        consume=lambda wall, ticks: min(ticks * TICK_S, 5.0 * wall) if wall > 0.1 else None)
    for _, ticks, consumed in history:
        if consumed is not None:
            assert ticks * TICK_S <= consumed + 0.3 + 1e-9 + 0.001  # the lead (+ the tick of this step)
    wall, ticks, consumed = history[-1]
    assert ticks * TICK_S == pytest.approx(consumed + 0.3, abs=0.002)  # as far as the lead allows
    assert ticks * TICK_S > 9.0  # and as fast as the consumer: ~5x, not 1x


def test_the_speed_stays_an_upper_bound_within_the_lead():
    gate = LockstepGate(lead_s=0.3)
    pacer = LockstepPacer(gate, 3.0, TICK_S)
    history = run_paced(pacer, gate, wall_s=1.0, step_s=0.001, consume=lambda wall, ticks: ticks * TICK_S)
    assert history[-1][1] * TICK_S == pytest.approx(3.0, abs=0.002)


def test_without_consumption_the_clock_runs_at_real_time():
    gate = LockstepGate(lead_s=0.3)
    pacer = LockstepPacer(gate, math.inf, TICK_S)
    # nothing consumed yet (DAQ not started), then a consumer that stops (DAQ stopped, a stall)
    history = run_paced(pacer, gate, wall_s=1.0, step_s=0.001,
                        consume=lambda wall, ticks: ticks * TICK_S if 0.3 <= wall < 0.31 else None)
    by_wall = {round(w, 3): t for w, t, _ in history}
    assert by_wall[0.299] == pytest.approx(299, abs=1)  # 1x before anything is consumed
    assert by_wall[0.31] >= 299 + 300  # the lead, at once
    assert by_wall[1.0] - by_wall[0.31] == pytest.approx(690, abs=300 + 2)  # then 1x: never stops
    assert by_wall[1.0] - by_wall[0.7] == pytest.approx(300, abs=2)


def test_while_the_master_holds_the_clock_runs_at_real_time():
    """A calibration write or a checkpoint: the master takes no DAQ for a while. Held, the
    clock does not run ahead at the simulator's speed into the lead (a 20 ms write cost
    0.3 s of ECU time at 20x), it runs at real time, as a real ECU's does."""
    gate = LockstepGate(lead_s=0.3)
    pacer = LockstepPacer(gate, math.inf, TICK_S)
    marks: dict[str, int] = {}

    def consume(wall: float, ticks: int) -> float | None:
        if abs(wall - 0.5) < 1e-9:
            marks["hold"] = ticks
            gate.hold(True)  # the master starts a 100 ms write, having consumed all there is
        if abs(wall - 0.6) < 1e-9:
            marks["release"] = ticks
            gate.hold(False)
        return None if gate.held else ticks * TICK_S

    history = run_paced(pacer, gate, wall_s=0.8, step_s=0.001, consume=consume)
    by_wall = {round(w, 3): t for w, t, _ in history}
    assert marks["release"] - marks["hold"] == pytest.approx(100, abs=2)  # 100 ms wall: 100 ms ECU
    assert by_wall[0.499] * TICK_S > 50.0  # before and after: as fast as the consumer
    assert (by_wall[0.8] - by_wall[0.6]) * TICK_S > 50.0


def test_the_gate_compares_on_the_wrapping_xcp_clock():
    gate = LockstepGate(lead_s=0.3)
    gate.consumed((2**32 - 100_000) * 1e-6)  # 0.1 s before the 4-byte timestamp wraps
    assert gate.headroom_s(daq_clock_us=2**32 + 100_000) == pytest.approx(0.1)
    assert gate.headroom_s(daq_clock_us=100_000) == pytest.approx(0.1)
    assert LockstepGate().headroom_s(0) == -math.inf
    with pytest.raises(ValueError, match="lead_s"):
        LockstepGate(0.0)


def test_a_bench_in_lockstep_follows_a_threaded_consumer(can_channel: str):
    gate = LockstepGate(lead_s=0.05)
    with SimulatedBench(channel=can_channel, speed=math.inf, lockstep=gate) as bench:
        time.sleep(0.1)
        idle = bench.status().sim_time_s  # nothing consumed: ~1x
        stop = threading.Event()
        worst = []

        def consumer() -> None:  # takes whatever exists, 10 ms of wall time apart
            while not stop.is_set():
                now = bench.status().sim_time_s
                gate.consumed(now)
                time.sleep(0.01)
                worst.append(bench.status().sim_time_s - now)

        thread = threading.Thread(target=consumer)
        t0 = bench.status().sim_time_s
        thread.start()
        time.sleep(0.3)
        stop.set()
        thread.join()
        ran = bench.status().sim_time_s - t0
    assert idle < 0.2
    assert ran > 1.0  # 0.05 s every ~10 ms: ~5x, far above real time
    # within the lead, plus real time for a consumer that slept (or was descheduled) longer
    assert sorted(worst)[len(worst) // 2] <= 0.05 + 0.02


def test_a_bench_in_lockstep_without_a_consumer_keeps_real_time(can_channel: str):
    with SimulatedBench(channel=can_channel, speed=math.inf, lockstep=LockstepGate()) as bench:
        t0, w0 = bench.status().sim_time_s, time.perf_counter()
        time.sleep(0.3)
        ran, wall = bench.status().sim_time_s - t0, time.perf_counter() - w0
    assert 0.6 * wall <= ran <= wall + 0.01


# -- lazily written memory --------------------------------------------------------------------

def test_lazily_written_fast_measurements_read_as_eager_ones():
    config = SimConfig.default()
    lazy, reference = SimulatedEcu(config), SimulatedEcu(config)
    memory = lazy.memory
    every = [memory.symbol(n) for n in memory.names("measurement")]
    samples_lazy, samples_every_tick = [], []
    for _ in range(3000):
        fired = lazy.step()
        reference.step()
        # the reference reads its memory every tick: each tick's writes land at once, as before
        eager = [reference.memory.read(s.address, s.size) for s in every]
        outputs = reference.model.fast_outputs()  # what an eager write of this tick stored
        for name, value in zip(reference.model.fast_measurements, outputs):
            assert reference.memory.get(name) == pytest.approx(value, rel=1e-6, abs=memory.symbol(name).factor)
        assert reference.memory.get(COUNTER_FAST) == reference.tick
        if 0 in fired:  # what the 10 ms DAQ list samples: read only then
            samples_lazy.append([memory.read(s.address, s.size) for s in every])
            samples_every_tick.append(eager)
    assert samples_lazy == samples_every_tick
    assert memory.get(COUNTER_FAST) == 3000
    assert len(samples_lazy) == 300


def test_daq_samples_of_lazily_written_measurements_are_the_eager_bytes():
    from test_sim_xcp import configure_daq, make_slave

    config = SimConfig.default()
    lazy, reference = SimulatedEcu(config), SimulatedEcu(config)
    names = (*lazy.model.fast_measurements, COUNTER_FAST)
    symbols = [lazy.memory.symbol(n) for n in names]
    slave = make_slave(lazy)
    configure_daq(slave, [(s.address, s.size) for s in symbols], event=1)  # the 1 ms task's event
    for _ in range(500):
        fired = lazy.step()
        reference.step()
        frames = slave.sample(fired)
        expected = [reference.memory.read(s.address, s.size) for s in symbols]  # written every tick
        assert [f[1:] for f in frames[1:]] == expected


def test_pacing_is_a_checked_sim_key():
    assert SimConfig.default().pacing == "lockstep"
    assert SimConfig.from_mapping({"pacing": "free_running"}).pacing == "free_running"
    with pytest.raises(SimConfigError, match="must be one of lockstep, free_running"):
        SimConfig.from_mapping({"pacing": "fast"})


def test_a_lockstep_dry_run_holds_the_clock_around_every_write_and_checkpoint(tmp_path, monkeypatch):
    from test_sweep_dry_run import write_plan

    from benchctl.plan import load_plan
    from benchctl.sweep import engine
    from benchctl.sweep.wiring import dry_run

    calls: list[tuple[str, bool]] = []
    monkeypatch.setattr(LockstepGate, "hold", lambda self, held: calls.append(("hold", held)))
    write, checkpoint = engine.Sweep._write, engine.Sweep._checkpoint

    def spy_write(self, name, value):
        calls.append(("write", True))
        return write(self, name, value)

    def spy_checkpoint(self, text):
        calls.append(("checkpoint", True))
        return checkpoint(self, text)

    monkeypatch.setattr(engine.Sweep, "_write", spy_write)
    monkeypatch.setattr(engine.Sweep, "_checkpoint", spy_checkpoint)
    plan_path = write_plan(tmp_path, tunings=[{"name": "K=2", "calibration": {"loop_gain": 2.0}}])
    assert dry_run(load_plan(plan_path), tmp_path / "out").status == "completed"
    holds = [held for kind, held in calls if kind == "hold"]
    writes = [kind for kind, _ in calls if kind == "write"]
    assert writes and len(holds) == 2 * (len(writes) + calls.count(("checkpoint", True)))
    assert holds[0::2] == [True] * (len(holds) // 2) and holds[1::2] == [False] * (len(holds) // 2)


def test_a_free_running_dry_run_still_runs_and_loses_nothing(tmp_path):
    import numpy as np
    from asammdf import MDF
    from test_sweep_dry_run import write_plan

    from benchctl.plan import load_plan
    from benchctl.sweep.wiring import dry_run

    plan_path = write_plan(tmp_path, sim={"pacing": "free_running", "speed": 1000},
                           tunings=[{"name": "K=2", "calibration": {"loop_gain": 2.0}}])
    outcome = dry_run(load_plan(plan_path), tmp_path / "out")
    assert outcome.status == "completed"
    stamps = MDF(tmp_path / "out" / "recording.mf4").get("sVcAesHw_X_ThrTar").timestamps
    assert np.allclose(np.diff(stamps), 0.01, atol=1e-6)  # nothing lost


@pytest.mark.parametrize(("task_period_s", "block_s", "lead_s"),
                         [(0.01, 0.03, 0.09), (0.001, 0.03, 0.09), (0.02, 0.04, 0.12), (0.1, 0.1, 0.3)])
def test_the_lockstep_lead_is_three_blocks_of_whole_samples(task_period_s, block_s, lead_s):
    """A decision lands at most the lead late in ECU time: 0.09 s for a 10 ms task, about
    a real bench's 50 ms flush; a slow task's block is one sample, and the lead stays three
    blocks above it (else the clock would wait for each sample at real time)."""
    from benchctl.sweep.wiring import lockstep_timing

    block, lead = lockstep_timing(task_period_s)
    assert block == pytest.approx(block_s) and lead == pytest.approx(lead_s)
    assert lead > block


def test_lockstep_lead_set_by_hand_wins(monkeypatch):
    from benchctl.sweep import wiring

    monkeypatch.setattr(wiring, "LOCKSTEP_LEAD_S", 0.3)
    assert wiring.lockstep_timing(0.01) == (pytest.approx(0.03), 0.3)


def test_a_lockstep_dry_run_uses_the_task_s_blocks_and_lead(tmp_path, monkeypatch):
    from test_sweep_dry_run import write_plan

    import sim.lockstep
    from benchctl.ecu.session import EcuSession
    from benchctl.plan import load_plan
    from benchctl.sweep.wiring import dry_run

    seen: dict[str, float] = {}
    gate_init = sim.lockstep.LockstepGate.__init__
    session_init = EcuSession.__init__

    def spy_gate(self, lead_s=sim.lockstep.DEFAULT_LEAD_S):
        seen["lead_s"] = lead_s
        gate_init(self, lead_s)

    def spy_session(self, *args, **kwargs):
        seen["block_s"] = kwargs.get("daq_block_s")
        session_init(self, *args, **kwargs)

    monkeypatch.setattr(sim.lockstep.LockstepGate, "__init__", spy_gate)
    monkeypatch.setattr(EcuSession, "__init__", spy_session)
    plan_path = write_plan(tmp_path, sim={"task_period_s": 0.02}, signals={"event": "20ms"},
                           tunings=[{"name": "K=2", "calibration": {"loop_gain": 2.0}}])
    assert dry_run(load_plan(plan_path), tmp_path / "out").status == "completed"
    assert seen["block_s"] == pytest.approx(0.04) and seen["lead_s"] == pytest.approx(0.12)
