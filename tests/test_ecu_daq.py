"""DAQ stream logic without an ECU: unwrapping, gap detection, buffering, blocks."""

from __future__ import annotations

import numpy as np
import pytest

from benchctl.ecu.conversion import make_conversion
from benchctl.ecu.daq import (
    DaqStream,
    SampleBuffer,
    TimestampUnwrapper,
    estimate_cycle_ns,
    unwrap_forward,
)
from benchctl.ecu.symbols import EcuSymbol, EventInfo
from benchctl.errors import DaqError

WRAP_NS = 2**32 * 1000  # 4-byte timestamp at 1 us: 71.6 min
MS = 1_000_000


@pytest.mark.parametrize(
    ("raw_ns", "reference_ns", "wrap_ns", "expected"),
    [
        (5_000, 1_000, WRAP_NS, 5_000),
        (5_000, WRAP_NS + 1_000, WRAP_NS, WRAP_NS + 5_000),
        (10, WRAP_NS - 100, WRAP_NS, WRAP_NS + 10),  # just wrapped
        (WRAP_NS - 50, WRAP_NS - 10, WRAP_NS, WRAP_NS - 50),  # slightly before the reference: slack
        (123, 10**15, None, 123),  # a counter that does not wrap
        (3, 2 * 65536 + 65530, 65536, 3 * 65536 + 3),
    ],
)
def test_unwrap_forward(raw_ns, reference_ns, wrap_ns, expected):
    assert unwrap_forward(raw_ns, reference_ns, wrap_ns) == expected


def _steps(start_ns: int, count: int, step_ns: int) -> np.ndarray:
    return start_ns + step_ns * np.arange(count, dtype=np.int64)


@pytest.mark.parametrize("chunks", [1, 3, 7])
def test_unwrapper_undoes_counter_wraps_across_calls(chunks):
    truth = _steps(WRAP_NS - 25 * 10 * MS, 100, 10 * MS)  # wraps after 25 samples
    wrapped = truth % WRAP_NS
    unwrapper = TimestampUnwrapper(WRAP_NS)
    out = np.concatenate([unwrapper.feed(part) for part in np.array_split(wrapped, chunks)])
    np.testing.assert_array_equal(out, truth)
    assert unwrapper.wraps == 1


def test_unwrapper_is_a_no_op_on_already_unwrapped_input():
    truth = _steps(WRAP_NS - 5 * MS, 50, MS)  # crosses the wrap point, but monotonic
    unwrapper = TimestampUnwrapper(WRAP_NS)
    np.testing.assert_array_equal(unwrapper.feed(truth[:20]), truth[:20])
    np.testing.assert_array_equal(unwrapper.feed(truth[20:]), truth[20:])
    assert unwrapper.wraps == 0


def test_unwrapper_handles_two_wraps_with_a_short_counter():
    wrap = 65536 * 1000  # 2-byte timestamp at 1 us
    truth = _steps(0, 400, MS)  # 400 ms: six wraps of 65.5 ms
    out = TimestampUnwrapper(wrap).feed(truth % wrap)
    np.testing.assert_array_equal(out, truth)


@pytest.mark.parametrize(
    ("times_ms", "expected_ms"),
    [([0, 10, 20, 30, 50], 10), ([0, 1, 2, 3], 1), ([0, 10], None), ([5], None)],
)
def test_estimate_cycle(times_ms, expected_ms):
    result = estimate_cycle_ns(np.array(times_ms, dtype=np.int64) * MS)
    assert result == (None if expected_ms is None else expected_ms * MS)


def test_sample_buffer_double_buffers_and_counts_overruns():
    buffer = SampleBuffer(signal_count=2, capacity=3, block_samples=2)
    buffer.append(1, [1.0, 2.0])
    assert not buffer.ready.is_set()
    buffer.append(2, [3.0, 4.0])
    assert buffer.ready.is_set()
    buffer.append(3, [5.0, 6.0])
    buffer.append(4, [7.0, 8.0])  # full: dropped
    ts, values = buffer.take()
    np.testing.assert_array_equal(ts, [1, 2, 3])
    np.testing.assert_array_equal(values, [[1, 2], [3, 4], [5, 6]])
    assert (buffer.overruns, buffer.received) == (1, 4)
    buffer.append(5, [9.0, 10.0])
    ts, values = buffer.take()
    np.testing.assert_array_equal(ts, [5])
    assert buffer.take()[0].size == 0


def _symbols():
    return [
        EcuSymbol("Hw", 0x100, "F32", "measurement", make_conversion("IDENTICAL")),
        EcuSymbol("Duty", 0x104, "U16", "measurement", make_conversion("LINEAR", factor=0.01)),
    ]


def _stream(blocks, *, cycle_s=0.01, wrap_ns=WRAP_NS, block_samples=64, sink=None, watch=None):
    buffer = SampleBuffer(2, 4096, block_samples)
    stops = []
    stream = DaqStream(_symbols(), EventInfo(0, "10ms", cycle_s), sink or blocks.append, buffer,
                       wrap_ns=wrap_ns, flush_interval_s=0.01, stop_daq=lambda: stops.append(True), watch=watch)
    return stream, buffer, stops


def _feed(buffer, times_ns, start=0):
    for i, t in enumerate(times_ns, start):
        buffer.append(int(t), [float(i), float(i)])


def test_stream_delivers_physical_blocks_on_the_ecu_time_axis():
    blocks = []
    stream, buffer, stops = _stream(blocks)
    stream.clock.reference_ns = 5 * 10**9
    stream.anchor(5 * 10**9 + 3 * MS)  # first sample's raw timestamp
    stream.start_consumer()
    _feed(buffer, _steps(0, 300, 10 * MS))  # ts1: relative to the first sample
    stream.stop()
    stream.stop()  # idempotent
    assert stops == [True]
    times = np.concatenate([b.ecu_time_s for b in blocks])
    np.testing.assert_allclose(times, 5.003 + 0.01 * np.arange(300), atol=1e-12)
    duty = np.concatenate([b.values["Duty"] for b in blocks])
    np.testing.assert_allclose(duty, 0.01 * np.arange(300))
    assert blocks[0].raw["Duty"].dtype == np.uint16 and blocks[0].raw["Hw"].dtype == np.float32
    assert (stream.samples, stream.lost_samples, stream.gaps) == (300, 0, [])
    assert stream.last_sample_age_s() >= 0


def test_stream_reports_gaps_never_fills_them():
    blocks = []
    stream, buffer, _ = _stream(blocks, block_samples=10)
    stream.start_consumer()
    times = np.delete(_steps(0, 100, 10 * MS), [20, 21, 22, 70])
    _feed(buffer, times)
    stream.stop()
    assert sum(len(b) for b in blocks) == 96
    assert stream.lost_samples == 4 == sum(b.lost_samples for b in blocks)
    assert [(round(g.after_ecu_time_s, 3), g.lost_samples) for g in stream.gaps] == [(0.19, 3), (0.69, 1)]


def test_stream_estimates_an_unknown_cycle_from_the_median_step():
    blocks = []
    stream, buffer, _ = _stream(blocks, cycle_s=None)
    stream.start_consumer()
    _feed(buffer, np.delete(_steps(0, 50, 2 * MS), [30]))
    stream.stop()
    assert stream.cycle_s == pytest.approx(0.002)
    assert stream.lost_samples == 1


def test_stream_unwraps_ts1_that_was_not_unwrapped():
    blocks = []
    stream, buffer, _ = _stream(blocks)
    stream.start_consumer()
    truth = _steps(WRAP_NS - 50 * 10 * MS, 100, 10 * MS)
    _feed(buffer, truth % WRAP_NS)
    stream.stop()
    times = np.concatenate([b.ecu_time_s for b in blocks])
    assert np.all(np.diff(times) > 0) and stream.lost_samples == 0


def test_a_failing_sink_surfaces_as_daq_error_on_stop():
    def sink(block):
        raise ValueError("recorder disk full")

    stream, buffer, _ = _stream([], sink=sink)
    stream.start_consumer()
    _feed(buffer, _steps(0, 10, 10 * MS))
    with pytest.raises(DaqError, match="DAQ sink failed: recorder disk full"):
        stream.stop()


@pytest.mark.parametrize(("dropped", "overloads", "lost"), [([], 2, 2), ([40], 1, 1), ([40, 80], 1, 2)])
def test_an_overload_is_a_loss_counted_once_with_its_missing_timestamp(dropped, overloads, lost):
    from benchctl.ecu.daq_policy import FrameWatch

    watch = FrameWatch()
    for _ in range(overloads):
        watch.overload()
    watch.counter(1)
    watch.counter(4)  # two packets lost in the transport's counter
    blocks = []
    stream, buffer, _ = _stream(blocks, block_samples=16, watch=watch)
    stream.start_consumer()
    _feed(buffer, np.delete(_steps(0, 200, 10 * MS), dropped))
    stream.stop()
    assert stream.lost_samples == lost == sum(b.lost_samples for b in blocks)
    assert (stream.overloads, stream.lost_packets) == (overloads, 2)
    assert sum(b.overloads for b in blocks) == overloads and sum(b.lost_packets for b in blocks) == 2


def test_a_stream_ended_on_the_host_sends_no_stop():
    blocks = []
    stream, buffer, stops = _stream(blocks)
    stream.start_consumer()
    _feed(buffer, _steps(0, 10, 10 * MS))
    stream.stop(send_stop=False)
    assert stops == [] and sum(len(b) for b in blocks) == 10 and not stream.running
