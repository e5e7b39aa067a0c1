"""DAQ streams from the simulated bench: completeness, ECU time axis, wrap, lost samples."""

from __future__ import annotations

import threading
import time

import can
import numpy as np
import pytest
from ecu_sim_support import AMPLITUDE, CH, ENABLE, HW, LOOP_SIGNALS, OSC, PERIOD, PERIOD_CAL, FilterBus, sim_config

from benchctl.ecu.a2l import load_a2l
from benchctl.ecu.daq import DaqBlock
from benchctl.ecu.session import EcuSession
from benchctl.ecu.symbols import build_symbol_table
from benchctl.errors import DaqError, SymbolError
from sim.bench import SimulatedBench

WALL_LIMIT_S = 120.0  # only guards against a hang; a healthy run needs a fraction


class Collector:
    """A DAQ sink that keeps every block (called on the stream's consumer thread)."""

    def __init__(self) -> None:
        self.blocks: list[DaqBlock] = []
        self.lock = threading.Lock()

    def __call__(self, block: DaqBlock) -> None:
        with self.lock:
            self.blocks.append(block)

    def span_s(self) -> float:
        with self.lock:
            if not self.blocks:
                return 0.0
            return float(self.blocks[-1].ecu_time_s[-1] - self.blocks[0].ecu_time_s[0])

    def wait_for_span(self, span_s: float) -> None:
        deadline = time.monotonic() + WALL_LIMIT_S
        while self.span_s() < span_s and time.monotonic() < deadline:
            time.sleep(0.05)

    def times_s(self) -> np.ndarray:
        return np.concatenate([b.ecu_time_s for b in self.blocks])

    def values(self, name: str) -> np.ndarray:
        return np.concatenate([b.values[name] for b in self.blocks])


def steps_us(times_s: np.ndarray) -> np.ndarray:
    return np.unique(np.round(np.diff(times_s) * 1e6).astype(np.int64))


@pytest.fixture(scope="module")
def sim_a2l(tmp_path_factory):
    return load_a2l(SimulatedBench(channel="unused").write_a2l(tmp_path_factory.mktemp("a2l") / "sim.a2l"))


def test_minutes_of_10ms_daq_lose_nothing_and_share_the_write_time_axis(can_channel, sim_a2l):
    with SimulatedBench(channel=can_channel, speed=20.0) as bench:
        config = sim_config(bench, can_channel, symbols=())
        with EcuSession(config, symbols=build_symbol_table(config, a2l=sim_a2l)) as ecu:
            for name, value in ((AMPLITUDE, 2.0), (PERIOD_CAL, 1.0), (ENABLE, 1.0)):
                ecu.write(name, value)
            sink = Collector()
            before_start = ecu.ecu_time_s()
            stream = ecu.start_daq(LOOP_SIGNALS, "10ms", sink)
            sink.wait_for_span(60.0)
            before_write = ecu.ecu_time_s()
            record = ecu.write(PERIOD_CAL, 0.5)
            sink.wait_for_span(125.0)
            assert stream.last_sample_age_s() is not None
            stream.stop()
            after_stop = ecu.ecu_time_s()
            ecu.restore()
    times = sink.times_s()
    assert times[-1] - times[0] >= 120.0
    assert steps_us(times).tolist() == [10_000]  # every 10 ms sample, none lost
    assert (stream.lost_samples, stream.gaps, stream.host_overruns) == (0, [], 0)
    assert stream.samples == times.size == sum(len(b) for b in sink.blocks)
    assert before_start < times[0] and times[-1] <= after_stop
    period = sink.values(PERIOD)
    first_new = times[np.argmax(period == 0.5)]
    assert np.all(period[times < first_new] == 1.0) and np.all(period[times >= first_new] == 0.5)
    assert before_write <= first_new <= record.ecu_time_s + 0.010
    assert np.max(np.abs(sink.values(OSC))) == pytest.approx(2.0, rel=0.01)
    assert np.corrcoef(sink.values(HW) - sink.values(CH), sink.values(OSC))[0, 1] > 0.95  # Hw = Ch + osc + noise


def test_1ms_daq_is_complete(can_channel):
    with SimulatedBench(channel=can_channel, speed=5.0) as bench:
        with EcuSession(sim_config(bench, can_channel)) as ecu:
            sink = Collector()
            stream = ecu.start_daq(["Scm_EfThrAngl", "Scm_ThrAnglSnsrRaw"], 1, sink)
            sink.wait_for_span(5.0)
            stream.stop()
    assert steps_us(sink.times_s()).tolist() == [1_000]
    assert stream.lost_samples == 0 and stream.cycle_s == pytest.approx(0.001)
    raw = np.concatenate([b.raw["Scm_ThrAnglSnsrRaw"] for b in sink.blocks])
    assert raw.dtype == np.uint16


def test_daq_timestamps_are_unwrapped_across_the_counter_wrap(can_channel):
    wrap_s = 2**32 / 1e6
    # The 4-byte, 1 us timestamp wraps 30 s (3 s of wall time) after the bench starts.
    with SimulatedBench(channel=can_channel, speed=10.0, clock_offset_us=2**32 - 30_000_000) as bench:
        with EcuSession(sim_config(bench, can_channel)) as ecu:
            sink = Collector()
            stream = ecu.start_daq([HW, CH], 0, sink)
            deadline = time.monotonic() + WALL_LIMIT_S
            while not (sink.blocks and sink.blocks[-1].ecu_time_s[-1] > wrap_s + 2.0) and time.monotonic() < deadline:
                time.sleep(0.05)
            stream.stop()
            after = ecu.ecu_time_s()
    times = sink.times_s()
    assert times[0] < wrap_s < times[-1] <= after  # wrapped mid-stream, unwrapped on the host
    assert steps_us(times).tolist() == [10_000] and stream.lost_samples == 0


def test_lost_samples_are_detected_and_reported(can_channel):
    drop = {100, 101, 102, 300}
    state = {"sample": -1, "dropping": False}

    def drop_samples(message: can.Message) -> can.Message | None:
        pid = message.data[0] if message.data else 0xFF
        if pid >= 0xFC:  # responses, errors, events: keep
            return message
        if pid == 0:  # first ODT of the list: a new sample
            state["sample"] += 1
            state["dropping"] = state["sample"] in drop
        return None if state["dropping"] else message

    with SimulatedBench(channel=can_channel, speed=20.0) as bench:
        bus = FilterBus(can_channel, on_recv=drop_samples)
        try:
            with EcuSession(sim_config(bench, can_channel), bus=bus) as ecu:
                sink = Collector()
                stream = ecu.start_daq(LOOP_SIGNALS, 0, sink)
                sink.wait_for_span(5.0)
                stream.stop()
        finally:
            bus.shutdown()
    times = sink.times_s()
    assert stream.lost_samples == 4 == sum(b.lost_samples for b in sink.blocks)
    assert [g.lost_samples for g in stream.gaps] == [3, 1]
    first = times[0]
    assert [round((g.after_ecu_time_s - first) * 100) for g in stream.gaps] == [99, 299]
    assert [round((g.before_ecu_time_s - first) * 100) for g in stream.gaps] == [103, 301]


def test_stream_lifecycle_and_refusals(can_channel):
    with SimulatedBench(channel=can_channel, speed=20.0) as bench:
        with EcuSession(sim_config(bench, can_channel)) as ecu:
            with pytest.raises(SymbolError, match="NoSuchSignal"):
                ecu.start_daq(["NoSuchSignal"], 0, Collector())
            with pytest.raises(DaqError, match="signals listed twice"):
                ecu.start_daq([HW, HW], 0, Collector())
            with pytest.raises(SymbolError, match="event '5ms' is not in the A2L"):
                ecu.start_daq([HW], "5ms", Collector())
            with pytest.raises(DaqError, match="DAQ setup: .*ERR_OUT_OF_RANGE"):
                ecu.start_daq([HW], 9, Collector())
            first = Collector()
            stream = ecu.start_daq([HW], 0, first)
            with pytest.raises(DaqError, match="already running"):
                ecu.start_daq([CH], 0, Collector())
            first.wait_for_span(1.0)
            stream.stop()
            stream.stop()
            assert not stream.running and not bench.status().daq_running
            second = Collector()
            again = ecu.start_daq([CH], 0, second)  # DAQ can be set up again after a stop
            second.wait_for_span(1.0)
            assert ecu.read(AMPLITUDE) == bench.ecu.memory.get(AMPLITUDE)  # commands work while DAQ runs
        assert not again.running  # close() stopped it
    assert second.blocks and all(CH in b.values for b in second.blocks)


def test_a_lost_response_during_daq_times_out_instead_of_hanging(can_channel):
    """pyxcp restarts a command's timeout on every DAQ frame; the session must not."""
    state = {"drop": False}

    def drop_one_response(message: can.Message) -> can.Message | None:
        if state["drop"] and message.data and message.data[0] == 0xFF:
            state["drop"] = False
            return None
        return message

    outcome: dict[str, object] = {}

    def read_amplitude(ecu: EcuSession) -> None:
        try:
            outcome["value"] = ecu.read(AMPLITUDE)
        except Exception as exc:  # recorded for the assertion below
            outcome["error"] = exc

    with SimulatedBench(channel=can_channel, speed=5.0) as bench:
        bus = FilterBus(can_channel, on_recv=drop_one_response)
        try:
            with EcuSession(sim_config(bench, can_channel, timeout_s=0.3), bus=bus) as ecu:
                sink = Collector()
                stream = ecu.start_daq([HW, CH], 0, sink)
                sink.wait_for_span(0.5)
                state["drop"] = True
                worker = threading.Thread(target=read_amplitude, args=(ecu,))
                worker.start()
                worker.join(10.0)
                hung = worker.is_alive()
                if hung:
                    bench.stop()  # no more DAQ frames: the stuck command finally times out
                    worker.join()
                assert not hung, "a command hung while DAQ was running"
                # the lost answer is survived: a timeout, SYNCH, and the repeat gets the value
                assert "error" not in outcome and outcome["value"] == bench.ecu.memory.get(AMPLITUDE)
                assert ecu.link_stats.to_dict() == {"timeouts": 1, "repeats": 1, "resyncs": 1, "reconnects": 0}
                assert ecu.read(AMPLITUDE) == bench.ecu.memory.get(AMPLITUDE)
                stream.stop()
        finally:
            bus.shutdown()
    assert stream.lost_samples == 0
