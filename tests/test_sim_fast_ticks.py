"""The batched 1 ms ticks (``PlantModel.fast_ticks``, ``SimulatedEcu.step_fast``, the bench's
burst) give bit for bit what tick-by-tick stepping gives: model state, memory, DAQ bytes."""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Iterable

import pytest

from sim.bench import SimulatedBench
from sim.config import SimConfig
from sim.ecu import FAST_CHANNEL, LOOP_CHANNEL, SimulatedEcu
from sim.xcp.slave import XcpSlave
from sim.xcp.transport import TransportCounters

OK = b"\xff"
P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"


def _configs() -> dict[str, SimConfig]:
    base = SimConfig.default()
    return {
        "throttle": base,
        "throttle near limp-home": SimConfig.from_mapping({"throttle": {"throttle_op_pct": 10.0}}),
        "throttle held at limp-home": SimConfig.from_mapping({"throttle": {"throttle_op_pct": 9.5}}),
        "throttle linear": base.replace(nonlinear=dataclasses.replace(base.nonlinear, enabled=False)),
        "loop": SimConfig.from_mapping({"model": "loop", "loop": {"delay_s": 0.013}}),
    }


CONFIGS = _configs()


def _excite(ecu: SimulatedEcu, amplitude: float, period_s: float) -> None:
    ecu.memory.set("cVcAesCo_B_OscrEna", 1)
    ecu.memory.set("cVcAesCo_X_OscrAmp", amplitude)
    ecu.memory.set("cVcAesCo_t_OscrPerd", period_s)


def _memory_image(ecu: SimulatedEcu) -> dict[str, bytes]:
    return {s.name: ecu.memory.read(s.address, s.size) for s in ecu.memory.symbols}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_step_fast_equals_step(name: str) -> None:
    """Oscillator sweeps through the dead band, saturation and friction; a tuning change midway."""
    config = CONFIGS[name]
    one, batched = SimulatedEcu(config), SimulatedEcu(config)
    for ecu in (one, batched):
        ecu.step()  # off the task boundary: the first batch is a short one
    for amplitude, period_s in ((10.0, 0.2), (10.0, 2.0), (1.0, 0.3)):
        for ecu in (one, batched):
            _excite(ecu, amplitude, period_s)
            if P_GAIN in ecu.memory:
                ecu.memory.set(P_GAIN, 2.0 if period_s == 2.0 else 0.5)
        for _ in range(300):  # 3 s of loop tasks
            n = batched.fast_ticks_to_loop()
            for _ in range(n):
                assert one.step() == (FAST_CHANNEL,)
            batched.step_fast(n)
            assert batched.tick == one.tick
            assert batched.model.get_state() == one.model.get_state()
            assert one.step() == batched.step() == (LOOP_CHANNEL, FAST_CHANNEL)
            assert _memory_image(batched) == _memory_image(one)
        assert batched.model.get_state() == one.model.get_state()


def test_step_fast_refuses_to_reach_the_loop_task() -> None:
    ecu = SimulatedEcu(CONFIGS["throttle"])
    assert ecu.fast_ticks_to_loop() == ecu.config.ticks_per_task - 1
    with pytest.raises(ValueError, match="loop task"):
        ecu.step_fast(ecu.config.ticks_per_task)
    with pytest.raises(ValueError):
        ecu.step_fast(-1)
    ecu.step_fast(0)
    assert ecu.tick == 0


# -- the bench's burst ----------------------------------------------------------------------


class _RecordingTransport:
    """No commands; records every DAQ packet sent."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.counters = TransportCounters()

    def receive(self, timeout_s: float = 0.0) -> bytes | None:
        return None

    def send(self, payload: bytes) -> None:
        self.sent.append(payload)

    def send_all(self, payloads: Iterable[bytes]) -> None:
        self.sent.extend(payloads)


def _configure_daq(slave: XcpSlave, lists: list[tuple[int, list[tuple[int, int]]]]) -> None:
    """FREE..START_STOP_SYNCH: one timestamped list per (event, entries), one entry per ODT after ODT 0."""
    u16, u32 = (lambda v: tuple(struct.pack("<H", v))), (lambda v: tuple(struct.pack("<I", v)))
    assert slave.handle(bytes((0xFF, 0x00)))[0][0] == 0xFF  # CONNECT
    frames = [bytes((0xD6,)), bytes((0xD5, 0, *u16(len(lists))))]
    frames += [bytes((0xD4, 0, *u16(n), 1 + len(entries))) for n, (_, entries) in enumerate(lists)]
    for n, (_, entries) in enumerate(lists):
        frames += [bytes((0xD3, 0, *u16(n), odt, int(odt > 0))) for odt in range(1 + len(entries))]
    for n, (event, entries) in enumerate(lists):
        for odt, (address, size) in enumerate(entries, start=1):  # ODT 0: the timestamp alone
            frames.append(bytes((0xE2, 0, *u16(n), odt, 0)))
            frames.append(bytes((0xE1, 0xFF, size, 0, *u32(address))))
        frames.append(bytes((0xE0, 0x10, *u16(n), *u16(event), 1, 0)))
    for frame in frames:
        assert slave.handle(frame) == [OK], frame.hex(" ")
    for n in range(len(lists)):
        assert slave.handle(bytes((0xDE, 2, *u16(n)))) == [bytes((0xFF, 5 * n))]  # FIRST_PID
    assert slave.handle(bytes((0xDD, 1))) == [OK]


def _bench(events: list[int], *, per_tick: bool) -> tuple[SimulatedBench, _RecordingTransport]:
    bench = SimulatedBench(CONFIGS["throttle"], speed=float("inf"))
    bench._serve_every_tick = per_tick  # the per-tick path (_tick) is the reference
    memory = bench.ecu.memory
    _excite(bench.ecu, 2.0, 0.25)
    entries = [(memory.symbol(n).address, memory.symbol(n).size)
               for n in ("sVcAesHw_X_ThrTar", "sVcAesCh_X_ThrPosnTar", "Scm_EfThrAngl", "Etc_U_MotCmd")]
    _configure_daq(bench.slave, [(event, entries) for event in events])
    return bench, _RecordingTransport()


@pytest.mark.parametrize("events", [[LOOP_CHANNEL], [LOOP_CHANNEL, FAST_CHANNEL]])
def test_burst_sends_the_same_daq_bytes_as_tick_by_tick(events: list[int]) -> None:
    reference, sent_one = _bench(events, per_tick=True)
    batched, sent_batched = _bench(events, per_tick=False)
    counts = [7, 1, 13, 9, 10, 1000, 3, 2500]  # bursts ending anywhere between two loop tasks
    for count in counts:
        reference._burst(sent_one, count)
        batched._burst(sent_batched, count)
        assert batched.ecu.tick == reference.ecu.tick == batched._ticks
        assert batched.ecu.model.get_state() == reference.ecu.model.get_state()
    assert batched.ecu.tick == sum(counts)
    ticks = sum(counts)
    samples = ticks // 10 + (ticks if FAST_CHANNEL in events else 0)
    assert len(sent_batched.sent) == 5 * samples  # the timestamp, then one packet per entry
    assert sent_batched.sent == sent_one.sent


def test_burst_runs_no_tick_while_paused() -> None:
    bench, transport = _bench([LOOP_CHANNEL], per_tick=False)
    bench._burst(transport, 5)
    bench.pause()
    bench._burst(transport, 100)
    assert bench.ecu.tick == bench._ticks == 5
    bench.resume()
    bench._burst(transport, 100)
    assert bench.ecu.tick == 105
