"""The ECU link survives faults: lost and late answers, stale answers, ERR_CMD_BUSY, silence, reset.

pyxcp runs against the in-process simulator through a :class:`FaultBus`, with a short
command timeout (0.2 s) so that every fault costs little test time.
"""

from __future__ import annotations

import time

import pytest
from ecu_sim_support import AMPLITUDE, ENABLE, KP, PERIOD_CAL, sim_config
from link_fault_support import CMD_DOWNLOAD, CMD_SHORT_UPLOAD, PID_RES, FaultBus, response

from benchctl.ecu.retry import LinkStats
from benchctl.ecu.session import EcuSession
from benchctl.errors import EcuBusyError, EcuLinkTimeoutError, EcuReconnectError, EcuTimeoutError
from sim.bench import SimulatedBench

TIMEOUT_S = 0.2
OBJECTS = (AMPLITUDE, ENABLE, KP, PERIOD_CAL)  # F32, U8, F32, F32: answers of different lengths


@pytest.fixture
def bench(can_channel):
    with SimulatedBench(channel=can_channel, speed=20.0) as running:
        yield running


def open_session(bench, channel, bus, events=None, **options):
    options.setdefault("timeout_s", TIMEOUT_S)
    return EcuSession(sim_config(bench, channel, **options), bus=bus,
                      on_link_event=None if events is None else events.append)


def stats(**counts) -> dict:
    return LinkStats(**counts).to_dict()


def assert_reads_right(ecu, bench, rounds=5):
    for _ in range(rounds):
        for name in OBJECTS:
            assert ecu.read(name) == pytest.approx(bench.ecu.memory.get(name), rel=1e-7), name


class Arm:
    """Act on the next answer to a given command, ``count`` times."""

    def __init__(self, command: int) -> None:
        self.command = command
        self.count = 0

    def hit(self, message, last_command) -> bool:
        if self.count and last_command == self.command and message.data and message.data[0] == PID_RES:
            self.count -= 1
            return True
        return False


def test_a_lost_answer_is_survived_by_synch_and_one_repeat(bench, can_channel):
    arm = Arm(CMD_SHORT_UPLOAD)
    events: list[str] = []
    bus = FaultBus(can_channel, on_recv=lambda m, last: None if arm.hit(m, last) else m)
    try:
        with open_session(bench, can_channel, bus, events) as ecu:
            ecu.write(AMPLITUDE, 2.0)
            arm.count = 1
            assert ecu.read(AMPLITUDE) == 2.0
            assert ecu.link_stats.to_dict() == stats(timeouts=1, repeats=1, resyncs=1)
            assert events == ["link: SHORT_UPLOAD timed out after 0.2 s", "link: resynchronised by SYNCH",
                              "link: SHORT_UPLOAD repeated (attempt 2, after timeout)"]
            assert_reads_right(ecu, bench)
            ecu.restore()
    finally:
        bus.shutdown()


def test_a_lost_download_answer_repeats_set_mta_and_download_as_a_unit(bench, can_channel):
    arm = Arm(CMD_DOWNLOAD)
    bus = FaultBus(can_channel, on_recv=lambda m, last: None if arm.hit(m, last) else m)
    try:
        with open_session(bench, can_channel, bus) as ecu:
            arm.count = 1
            record = ecu.write(KP, 1.75)
            assert record.verified and bench.ecu.memory.get(KP) == 1.75
            assert ecu.link_stats.to_dict() == stats(timeouts=1, repeats=1, resyncs=1)
            ecu.restore()
            assert bench.ecu.memory.get(KP) == 1.0
    finally:
        bus.shutdown()


def test_an_answer_late_by_more_than_the_timeout_is_dropped_by_the_resync(bench, can_channel):
    """The slave is busy for 0.3 s: the clock's answer and SYNCH's come late, in order."""
    bus = FaultBus(can_channel)
    try:
        with open_session(bench, can_channel, bus) as ecu:
            ecu.write(AMPLITUDE, 3.0)
            bus.hold(0.3)
            assert ecu.ecu_time_s() is not None  # GET_DAQ_CLOCK timed out, SYNCH answered late, repeated
            assert ecu.link_stats.to_dict() == stats(timeouts=1, repeats=1, resyncs=1)
            assert_reads_right(ecu, bench)
            ecu.restore()
    finally:
        bus.shutdown()


def test_a_3_s_late_answer_fails_one_command_by_name_and_the_next_ones_get_the_right_answers(bench, can_channel):
    bus = FaultBus(can_channel)
    try:
        with open_session(bench, can_channel, bus) as ecu:
            ecu.write(AMPLITUDE, 4.0)
            bus.hold(3.0)
            started = time.monotonic()
            with pytest.raises(EcuLinkTimeoutError, match=r"^SHORT_UPLOAD: no answer from the ECU within 0.2 s "
                                                          r"\(1 attempt\(s\), SYNCH between them\)$") as info:
                ecu.read(AMPLITUDE)
            assert time.monotonic() - started < 3.0  # gave up (timeout + two SYNCH) before the answer came
            assert isinstance(info.value, EcuTimeoutError) and info.value.command == "SHORT_UPLOAD"
            assert ecu.link_stats.to_dict() == stats(timeouts=3)
            time.sleep(max(0.0, 3.2 - (time.monotonic() - started)))
            # the late answers (the upload's, two SYNCH's) arrive now, in front of the next command
            assert ecu.read(KP) == 1.0
            assert ecu.link_stats.to_dict() == stats(timeouts=3, resyncs=1)
            assert_reads_right(ecu, bench)
            ecu.restore()
    finally:
        bus.shutdown()


def test_a_stale_answer_of_another_length_is_never_taken_for_an_upload(bench, can_channel):
    """The issue's "upload of 1 bytes returned 0": a late DOWNLOAD answer (FF) in front of an upload's."""
    stale = {"left": 0}

    def on_send(message):
        if stale["left"] and message.data[0] == CMD_SHORT_UPLOAD:
            stale["left"] -= 1
            bus.inject(response(b"\xff"))  # in the master's queue before the real answer
        return message

    bus = FaultBus(can_channel, on_send=on_send)
    try:
        with open_session(bench, can_channel, bus) as ecu:
            ecu.write(ENABLE, 1.0)
            stale["left"] = 1
            assert ecu.read(ENABLE) == 1.0
            assert ecu.link_stats.to_dict() == stats(repeats=1, resyncs=1)
            assert_reads_right(ecu, bench)
            ecu.restore()
    finally:
        bus.shutdown()


def test_err_cmd_busy_is_a_wait_and_a_repeat(bench, can_channel):
    arm = Arm(CMD_SHORT_UPLOAD)

    def busy(message, last):
        return response(b"\xfe\x10") if arm.hit(message, last) else message  # ERR_CMD_BUSY

    bus = FaultBus(can_channel, on_recv=busy)
    try:
        with open_session(bench, can_channel, bus) as ecu:
            arm.count = 2
            assert ecu.read(AMPLITUDE) == bench.ecu.memory.get(AMPLITUDE)
            assert ecu.link_stats.to_dict() == stats(repeats=2)
            arm.count = 10**6  # busy for ever
            started = time.monotonic()
            with pytest.raises(EcuBusyError, match=r"^SHORT_UPLOAD: the ECU stayed busy \(ERR_CMD_BUSY\) for 0.6 s$"):
                ecu.read(AMPLITUDE)
            assert time.monotonic() - started < 5.0  # only guards against repeating for ever
            arm.count = 0
            assert_reads_right(ecu, bench, rounds=1)
    finally:
        bus.shutdown()


def test_3_s_of_silence_both_ways_then_reconnect(bench, can_channel):
    events: list[str] = []
    bus = FaultBus(can_channel)
    try:
        with open_session(bench, can_channel, bus, events) as ecu:
            ecu.write(AMPLITUDE, 2.5)
            bus.silence(3.0)
            with pytest.raises(EcuLinkTimeoutError):
                ecu.read(AMPLITUDE)
            result = ecu.reconnect(timeout_s=10.0)
            assert not result.reset_detected and result.reverted == () and not result.clock_jumped_back
            assert result.attempts >= 2 and 2.0 < result.elapsed_s < 10.0
            assert result.values == {AMPLITUDE: 2.5}
            assert ecu.link_stats.reconnects == 1 and events[-1].startswith("link: reconnected after")
            assert ecu.verify_written() == {AMPLITUDE: 2.5}
            assert_reads_right(ecu, bench)
            ecu.restore()
            assert bench.ecu.memory.get(AMPLITUDE) == 0.0
    finally:
        bus.shutdown()


def test_reconnect_gives_up_after_its_time_with_a_named_error(bench, can_channel):
    bus = FaultBus(can_channel)
    try:
        with open_session(bench, can_channel, bus, connect_retries=0) as ecu:
            bus.silence(60.0)
            started = time.monotonic()
            with pytest.raises(EcuReconnectError, match=r"^reconnect: the ECU did not answer within 1 s") as info:
                ecu.reconnect(timeout_s=1.0)
            elapsed_s = time.monotonic() - started
            assert info.value.attempts >= 2 and "\n" not in str(info.value)
            assert 0.9 <= elapsed_s < 5.0  # kept trying for its time (the upper bound only guards a hang)
            bus.silence(0.0)
            assert not ecu.reconnect(timeout_s=5.0).reset_detected  # and it may be tried again
    finally:
        bus.shutdown()


def test_an_ecu_reset_is_detected_from_calibrations_back_at_their_originals(bench, can_channel):
    bus = FaultBus(can_channel)
    try:
        with open_session(bench, can_channel, bus) as ecu:
            ecu.write(AMPLITUDE, 2.0)
            ecu.write(KP, 1.0)  # written with its original value: tells nothing
            bus.silence(0.5)
            bench.ecu.memory.set(AMPLITUDE, 0.0)  # what a reboot does to the calibration RAM
            time.sleep(0.6)
            result = ecu.reconnect(timeout_s=5.0)
            assert result.reset_detected and result.reverted == (AMPLITUDE,)
            assert result.values == {AMPLITUDE: 0.0, KP: 1.0}
            assert ecu.verify_written() == {AMPLITUDE: 0.0, KP: 1.0}
            assert [r.verified for r in ecu.restore()] == [True, True]
    finally:
        bus.shutdown()


def test_a_running_daq_stream_is_ended_by_a_reconnect_and_can_be_started_again(bench, can_channel):
    from test_ecu_daq_stream import Collector

    bus = FaultBus(can_channel)
    try:
        with open_session(bench, can_channel, bus) as ecu:
            first = Collector()
            stream = ecu.start_daq([AMPLITUDE], 0, first)
            first.wait_for_span(0.5)
            bus.silence(0.5)
            time.sleep(0.6)
            result = ecu.reconnect(timeout_s=5.0)
            assert result.daq_stopped and not stream.running and not result.reset_detected
            second = Collector()
            again = ecu.start_daq([AMPLITUDE], 0, second)
            second.wait_for_span(0.5)
            again.stop()
            assert again.lost_samples == 0 and second.span_s() >= 0.5
    finally:
        bus.shutdown()


def test_an_ev_daq_overload_event_is_a_lost_sample(bench, can_channel):
    from test_ecu_daq_stream import Collector

    bus = FaultBus(can_channel)
    try:
        with open_session(bench, can_channel, bus) as ecu:
            sink = Collector()
            stream = ecu.start_daq([AMPLITUDE], 0, sink)
            sink.wait_for_span(0.3)
            bus.inject(response(b"\xfd\x06"))  # EV_DAQ_OVERLOAD
            time.sleep(0.2)
            stream.stop()
    finally:
        bus.shutdown()
    assert (stream.overloads, stream.lost_samples) == (1, 1)
    assert sum(b.overloads for b in sink.blocks) == 1 == sum(b.lost_samples for b in sink.blocks)


@pytest.mark.parametrize(
    ("before_ns", "after_ns", "wrap_ns", "elapsed_s", "expected"),
    [
        (5_000_000_000, 1_000_000, 2**32 * 1000, 3.0, True),  # rebooted: the clock restarted
        (5_000_000_000, 8_000_000_000, 2**32 * 1000, 3.0, False),  # 3 s later
        (2**32 * 1000 + 5_000_000, 6_000_000, 2**32 * 1000, 0.1, False),  # unwrapped before, raw after
        (2**32 * 1000 - 1_000_000, 2_000_000, 2**32 * 1000, 0.1, False),  # across a wrap
        (3_000_000_000, 1_000_000_000, 2**32, 3.0, False),  # 32-bit 1 ns: wraps every 4.3 s, tells nothing
        (None, 1_000_000, None, 0.0, False),
    ],
)
def test_clock_jump_back(before_ns, after_ns, wrap_ns, elapsed_s, expected):
    from benchctl.ecu.recovery import clock_jumped_back

    assert clock_jumped_back(before_ns, after_ns, wrap_ns, elapsed_s) is expected
