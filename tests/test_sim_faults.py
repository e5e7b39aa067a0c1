"""Fault injection (``faults:``): each kind as a master sees it on the wire.

The wire tests run ``python -m sim --eth udp:127.0.0.1:0`` (and ``tcp:`` for the reset)
in a subprocess with a bare XCP-on-Ethernet master that keeps every packet with its CTR
and arrival time; one test drives a fault over CAN, in process, to show the faults sit
between the slave and any transport.
"""

from __future__ import annotations

import re
import struct
import time

import can
import numpy as np
import pytest

from sim.bench import SimulatedBench
from sim.config import SimConfig, SimConfigError
from sim.ecu import SimulatedEcu
from sim.seedkey import compute_key
from tests.sim_eth_support import (
    CONNECT,
    ERR_CMD_BUSY,
    ERR_OUT_OF_RANGE,
    GET_DAQ_CLOCK,
    GET_STATUS,
    PID_ERR,
    PID_RES,
    RawXcpEth,
    counter_samples,
    download,
    set_mta,
    short_upload,
    sim_process,
)

MEMORY = SimulatedEcu().memory
P_GAIN = MEMORY.symbol("tVcAesCt_fac_ThrCtrlPCmp").address
P_BOOT = MEMORY.read(P_GAIN, 4)
LOOP_COUNTER = MEMORY.symbol("OsTsk_ctr_LoopTask").address
LOOP_PERIOD_US = 10_000
STOP_DAQ = bytes((0xDD, 0x00))  # START_STOP_SYNCH stop all


def faults(*entries: dict, speed: float = 20.0) -> dict:
    return {"speed": speed, "faults": list(entries)}


def ctr_gaps(packets) -> int:
    """Packets missing from the slave's CTR sequence (no wrap within a test)."""
    ctrs = [p.ctr for p in packets]
    assert ctrs == sorted(ctrs), "packets arrive in CTR order"
    return int(sum(b - a - 1 for a, b in zip(ctrs, ctrs[1:])))


# -- the configuration ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("entry", "key", "message"),
    [
        ({"kind": "delay_answr", "nth": 1}, "faults[0].kind", "did you mean 'delay_answer'"),
        ({"kind": "delay_answer", "nth": 1}, "faults[0].delay_s", "delay_answer needs delay_s"),
        ({"kind": "delay_answer", "nth": 0, "delay_s": 1}, "faults[0].nth", "must be >= 1"),
        ({"kind": "drop_answer", "nth": 2, "command": "SHORT_UPLAOD"}, "faults[0].command", "did you mean 'SHORT_UPLOAD'"),
        ({"kind": "busy", "nth": 1.5}, "faults[0].nth", "expected an integer"),
        ({"kind": "silence", "at_s": 1, "duration_s": 0}, "faults[0].duration_s", "must be > 0"),
        ({"kind": "silence", "at_s": 1, "duraton_s": 2}, "faults[0].duraton_s", "did you mean 'duration_s'"),
        ({"kind": "reset", "at_s": -1}, "faults[0].at_s", "must be >= 0"),
        ({"kind": "reset", "at_s": 1, "restart_clock": "yes"}, "faults[0].restart_clock", "true or false"),
        ({"kind": "daq_loss", "rate": 1.5}, "faults[0].rate", "must be in [0, 1]"),
        ({"kind": "jitter", "max_cycles": 0}, "faults[0].max_cycles", "must be >= 1"),
        ({"kind": "jitter", "max_cycles": 2, "catch_up_us": 0}, "faults[0].catch_up_us", "must be in 1..900"),
        ("reset", "faults[0]", "expected a mapping"),
    ],
)
def test_bad_fault_entries_name_the_key(entry, key: str, message: str) -> None:
    with pytest.raises(SimConfigError) as raised:
        SimConfig.from_mapping({"faults": [{"kind": "busy", "nth": 3}, entry][1:]})
    assert raised.value.key == key and message in raised.value.message


def test_fault_entries_parse_with_defaults() -> None:
    config = SimConfig.from_mapping({"faults": [
        {"kind": "delay_answer", "command": "SHORT_UPLOAD", "nth": 40, "delay_s": 3.0},
        {"kind": "reset", "at_s": 40}, {"kind": "jitter", "max_cycles": 5, "seed": 1}]})  # fmt: skip
    delay, reset, jitter = config.faults
    assert (delay.kind, delay.command, delay.nth, delay.delay_s) == ("delay_answer", "SHORT_UPLOAD", 40, 3.0)
    assert (reset.at_s, reset.boot_s, reset.restart_clock) == (40.0, 0.0, True)
    assert (jitter.max_cycles, jitter.rate, jitter.event, jitter.catch_up_us) == (5, 0.05, None, 30)


def test_a_bad_fault_in_a_file_names_its_line(tmp_path) -> None:
    path = tmp_path / "sim.yaml"
    path.write_text("sim:\n  faults:\n    - {kind: busy, nth: 1}\n    - kind: silence\n      at_s: x\n")
    from sim.config import load_sim_config

    with pytest.raises(SimConfigError, match=r"sim.yaml:5: faults\[1\].at_s: expected a finite number"):
        load_sim_config(path)


# -- answers ---------------------------------------------------------------------------


def test_delay_answer_sends_that_answer_late_and_answers_the_next_meanwhile(tmp_path) -> None:
    config = faults({"kind": "delay_answer", "command": "GET_STATUS", "nth": 2, "delay_s": 1.0})
    with sim_process(tmp_path, config=config) as sim:
        client = RawXcpEth("udp", sim.port)
        try:
            client.command(CONNECT)
            client.command(GET_STATUS)
            client.send(GET_STATUS)
            sent_s = time.monotonic()
            assert client.next_answer(0.3) is None
            upload = client.command(short_upload(P_GAIN, 4))
            late = client.next_answer(5.0)
        finally:
            client.close()
        line = sim.wait_for(r"^sim: fault: delay_answer")
    assert upload.data == bytes((PID_RES,)) + P_BOOT  # answered while the other was held
    assert late is not None and late.data[0] == PID_RES and len(late.data) == 6  # GET_STATUS's answer
    assert late.arrival_s - sent_s >= 0.95
    assert [p.ctr for p in client.packets] == [0, 1, 2, 3]  # the late answer takes the next CTR
    assert "answer to GET_STATUS #2 held back 1 s" in line


def test_drop_answer_never_sends_it_and_its_ctr_is_missing(tmp_path) -> None:
    with sim_process(tmp_path, config=faults({"kind": "drop_answer", "command": "GET_STATUS", "nth": 2})) as sim:
        client = RawXcpEth("udp", sim.port)
        try:
            client.command(CONNECT)
            client.command(GET_STATUS)
            client.send(GET_STATUS)
            assert client.next_answer(1.0) is None
            after = client.command(GET_STATUS)
        finally:
            client.close()
        assert "answer to GET_STATUS #2 dropped" in sim.wait_for(r"^sim: fault: drop_answer")
    assert after.data[0] == PID_RES
    assert [p.ctr for p in client.packets] == [0, 1, 3]


def test_busy_answers_err_cmd_busy_without_executing(tmp_path) -> None:
    value = struct.pack("<f", 1.5)
    with sim_process(tmp_path, config=faults({"kind": "busy", "command": "DOWNLOAD", "nth": 1})) as sim:
        client = RawXcpEth("udp", sim.port)
        try:
            client.command(CONNECT)
            client.command(set_mta(P_GAIN))
            busy = client.command(download(value))
            unchanged = client.command(short_upload(P_GAIN, 4))
            client.command(set_mta(P_GAIN))
            repeated = client.command(download(value))
            written = client.command(short_upload(P_GAIN, 4))
        finally:
            client.close()
        assert "DOWNLOAD #1 answered ERR_CMD_BUSY" in sim.wait_for(r"^sim: fault: busy")
    assert busy.data == bytes((PID_ERR, ERR_CMD_BUSY))
    assert unchanged.data[1:] == P_BOOT
    assert repeated.data == bytes((PID_RES,))
    assert written.data[1:] == value


# -- the link --------------------------------------------------------------------------


def test_silence_no_packet_either_way_while_the_ecu_runs_on(tmp_path) -> None:
    config = faults({"kind": "silence", "at_s": 2.0, "duration_s": 2.0}, speed=2.0)
    with sim_process(tmp_path, config=config) as sim:
        client = RawXcpEth("udp", sim.port)
        try:
            client.command(CONNECT)
            client.start_counter_daq(LOOP_COUNTER)
            sim.wait_for(r"silence begins")
            client.send(GET_STATUS)  # ignored: never answered
            assert client.next_answer(0.3) is None
            sim.wait_for(r"silence ends")
            client.collect(0.3)
            status = client.command(GET_STATUS)
        finally:
            client.close()
    assert status.data[0] == PID_RES
    samples = counter_samples(client.daq())
    stamps = np.array([ts for ts, _ in samples])
    counts = np.array([c for _, c in samples])
    steps = np.diff(stamps)
    gaps = np.flatnonzero(steps != LOOP_PERIOD_US)
    assert len(gaps) == 1, "one hole in the DAQ stream"
    hole = gaps[0]
    assert 1_980_000 <= stamps[hole] < 2_000_000 and 4_000_000 <= stamps[hole + 1] <= 4_010_000  # [2 s, 4 s)
    assert np.array_equal(np.diff(counts), steps // LOOP_PERIOD_US)  # the ECU ran on: counter and clock agree
    assert ctr_gaps(client.packets) == steps[hole] // LOOP_PERIOD_US - 1  # every lost DAQ packet took its CTR


def _unlock(client: RawXcpEth, resource: int) -> int:
    seed_answer = client.command(bytes((0xF8, 0, resource)))
    assert seed_answer.data[0] == PID_RES
    seed = seed_answer.data[2 : 2 + seed_answer.data[1]]
    key = compute_key(resource, seed)
    answer = client.command(bytes((0xF7, len(key))) + key)
    assert answer.data[0] == PID_RES
    return answer.data[1]


def test_reset_reboots_the_ecu(tmp_path) -> None:
    config = faults({"kind": "reset", "at_s": 2.0}, speed=4.0)
    with sim_process(tmp_path, config=config, args=("--seed-key",)) as sim:
        client = RawXcpEth("udp", sim.port)
        try:
            client.command(CONNECT)
            _unlock(client, 0x01)
            assert _unlock(client, 0x04) == 0  # nothing locked
            client.command(set_mta(P_GAIN))
            assert client.command(download(struct.pack("<f", 1.5))).data == bytes((PID_RES,))
            client.start_counter_daq(LOOP_COUNTER)
            line = sim.wait_for(r"^sim: fault: reset")
            line_s = time.monotonic()
            client.collect(0.3)
            daq_before = len(client.daq())
            client.send(GET_STATUS)
            assert client.next_answer(0.5) is None  # disconnected: silent until CONNECT
            assert len(client.daq()) == daq_before  # DAQ stopped
            ctr_at_reset = client.packets[-1].ctr
            connect = client.command(CONNECT)
            status = client.command(GET_STATUS)
            p_gain = client.command(short_upload(P_GAIN, 4))
            clock = client.command(GET_DAQ_CLOCK)
            restart = client.command(struct.pack("<BBH", 0xDE, 1, 0))
            since_reset_us = (time.monotonic() - line_s + 0.1) * 4.0 * 1e6  # at most, at speed 4
        finally:
            client.close()
    assert "ECU reset" in line and "clock restarts from 0" in line
    assert ctr_at_reset > 100 and connect.ctr == 0  # the XCP stack restarted
    assert status.data[2] == 0x05  # CAL/PAG and DAQ locked again
    assert p_gain.data[1:] == P_BOOT  # calibrations at their boot values
    (clock_us,) = struct.unpack_from("<I", clock.data, 4)
    assert clock_us <= since_reset_us  # the clock restarted with the reboot (it would be 2 s more otherwise)
    assert restart.data[0] == PID_ERR  # no DAQ list left (DAQ locked, too)


def test_reset_closes_the_tcp_connection(tmp_path) -> None:
    config = faults({"kind": "reset", "at_s": 1.0, "restart_clock": False}, speed=4.0)
    with sim_process(tmp_path, "tcp", config=config) as sim:
        client = RawXcpEth("tcp", sim.port)
        try:
            client.command(CONNECT)
            client.start_counter_daq(LOOP_COUNTER)
            sim.wait_for(r"^sim: fault: reset")
            client.collect(0.5)
            assert client.closed_by_peer
        finally:
            client.close()
        again = RawXcpEth("tcp", sim.port)
        try:
            connect = again.command(CONNECT)
            clock = again.command(GET_DAQ_CLOCK)
            restart = again.command(struct.pack("<BBH", 0xDE, 1, 0))
        finally:
            again.close()
    assert connect.ctr == 0 and connect.data[0] == PID_RES
    assert struct.unpack_from("<I", clock.data, 4)[0] >= 1_000_000  # restart_clock: false
    assert restart.data == bytes((PID_ERR, ERR_OUT_OF_RANGE))  # the DAQ lists are gone


# -- DAQ -------------------------------------------------------------------------------


def test_daq_loss_drops_packets_the_ctr_shows(tmp_path) -> None:
    with sim_process(tmp_path, config=faults({"kind": "daq_loss", "rate": 0.05, "seed": 1})) as sim:
        client = RawXcpEth("udp", sim.port)
        try:
            client.command(CONNECT)
            client.start_counter_daq(LOOP_COUNTER)
            client.collect(1.0)
            client.command(STOP_DAQ)
            client.command(GET_STATUS)
        finally:
            client.close()
        lines = sim.stop()
    lost = int(re.search(r"(\d+) DAQ packets lost by faults", lines[-1]).group(1))
    samples = counter_samples(client.daq())
    counter_gaps = int(np.sum(np.diff([c for _, c in samples]) - 1))
    received = len(samples)
    assert ctr_gaps(client.packets) == lost  # each lost packet took its CTR
    assert 0 < counter_gaps <= lost  # and the loop counter shows the holes (but for any lost last)
    assert 0.02 < lost / (lost + received) < 0.1
    stamps = np.array([ts for ts, _ in samples])
    assert np.array_equal(np.diff(stamps), LOOP_PERIOD_US * np.diff([c for _, c in samples]))


def test_jitter_bunches_samples_and_loses_none(tmp_path) -> None:
    config = faults({"kind": "jitter", "max_cycles": 5, "seed": 3, "rate": 0.1, "event": 0})
    with sim_process(tmp_path, config=config) as sim:
        client = RawXcpEth("udp", sim.port)
        try:
            client.command(CONNECT)
            client.start_counter_daq(LOOP_COUNTER)
            client.collect(1.0)
            client.command(STOP_DAQ)
        finally:
            client.close()
        sim.wait_for(r"^sim: fault: jitter .* us late, then catch-up")
    samples = counter_samples(client.daq())
    stamps = np.array([ts for ts, _ in samples], dtype=np.int64)
    counts = np.array([c for _, c in samples], dtype=np.int64)
    assert len(samples) > 500 and np.all(np.diff(counts) == 1), "nothing lost, in order"
    assert ctr_gaps(client.packets) == 0
    steps = np.diff(stamps)
    assert steps.min() == 30 and steps.max() > LOOP_PERIOD_US  # bunched: 30 us apart after a late one
    lateness = stamps - counts * LOOP_PERIOD_US
    lateness -= lateness.min()  # 0 for a sample on time
    assert np.count_nonzero(lateness == 0) > len(samples) // 2
    assert lateness.max() <= 5 * LOOP_PERIOD_US
    assert np.count_nonzero(lateness) >= 10


# -- CAN -------------------------------------------------------------------------------


def test_faults_apply_on_can_too(can_channel: str) -> None:
    config = SimConfig.from_mapping({"faults": [{"kind": "busy", "nth": 2}, {"kind": "drop_answer", "nth": 2}]})
    with SimulatedBench(config, channel=can_channel, speed=20.0) as bench:
        bus = can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False)
        try:
            answers = []
            for command in (CONNECT, GET_STATUS, GET_STATUS, GET_STATUS):
                bus.send(can.Message(arbitration_id=0x7E0, is_extended_id=False, data=command))
                message = bus.recv(timeout=1.0)
                answers.append(None if message is None else bytes(message.data))
        finally:
            bus.shutdown()
        records = bench.status().faults
    assert answers[0][0] == PID_RES
    assert answers[1] == bytes((PID_ERR, ERR_CMD_BUSY))  # the 2nd command
    assert answers[2] is None  # the 2nd answer
    assert answers[3][0] == PID_RES
    assert [r.kind for r in records] == ["busy", "drop_answer"]


def test_late_samples_held_when_the_daq_stops_are_discarded_not_sent() -> None:
    """A jittered sample released after STOP would reach a master that stopped listening:
    an ECU clears its DAQ transmit queue on STOP."""
    from sim.fault_injector import FaultInjector
    from sim.faults import Jitter

    def sampler(channel: int, stamp_us: int) -> list[bytes]:
        return [stamp_us.to_bytes(4, "little")]

    def sent_after_one_sample(daq_running_later: bool) -> int:
        injector = FaultInjector([Jitter(max_cycles=5, rate=1.0, seed=1)], event_period_ticks={0: 10})
        assert injector.sample([0], sampler, tick=0, timestamp_us=0, now_s=0.0).send == []  # held: late
        return sum(len(injector.sample([], sampler, tick=tick, timestamp_us=tick * 1000, now_s=tick / 1000,
                                       daq_running=daq_running_later).send) for tick in range(1, 100))

    assert sent_after_one_sample(True) == 1   # released late, nothing lost
    assert sent_after_one_sample(False) == 0  # the DAQ stopped first: discarded
