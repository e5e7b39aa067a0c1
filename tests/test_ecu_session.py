"""EcuSession against the simulated bench on a virtual bus: reads, verified writes, restore,
refused writes, seed & key, timeouts and the ECU clock."""

from __future__ import annotations

import time

import can
import pytest
from ecu_sim_support import AMPLITUDE, ENABLE, HW, KP, PERIOD, PERIOD_CAL, FilterBus, sim_config

from benchctl.ecu.a2l import load_a2l
from benchctl.ecu.config import CanTransport, EcuConfig, SymbolDef
from benchctl.ecu.session import CalibrationRejectedError, EcuLockedError, EcuSession, WriteRecord
from benchctl.ecu.symbols import build_symbol_table
from benchctl.errors import CalibrationError, EcuError, EcuTimeoutError, LimitError, SafeStateError, SymbolError
from sim.bench import SimulatedBench

CALIBRATIONS = (PERIOD_CAL, AMPLITUDE, ENABLE, KP)


@pytest.fixture
def bench(can_channel):
    with SimulatedBench(channel=can_channel, speed=20.0) as running:
        yield running


@pytest.fixture(scope="module")
def sim_a2l(tmp_path_factory):
    path = SimulatedBench(channel="unused").write_a2l(tmp_path_factory.mktemp("a2l") / "sim.a2l")
    return load_a2l(path)


def wrong_key(resource: int, seed: bytes) -> bytes:
    return bytes(len(seed))


@pytest.mark.parametrize("name", CALIBRATIONS)
def test_read_calibration_equals_ecu_memory(bench, can_channel, name):
    with EcuSession(sim_config(bench, can_channel)) as ecu:
        assert ecu.read(name) == pytest.approx(bench.ecu.memory.get(name), rel=1e-7)


def test_read_a_measurement(bench, can_channel):
    with EcuSession(sim_config(bench, can_channel)) as ecu:
        first, second = ecu.read_value("OsTsk_ctr_1ms"), ecu.read_value("OsTsk_ctr_1ms")
    assert isinstance(first.raw_value, int) and second.raw_value >= first.raw_value > 0


def test_write_verify_and_restore(bench, can_channel):
    memory = bench.ecu.memory
    before = {name: memory.get(name) for name in CALIBRATIONS}
    records: list[WriteRecord] = []
    new = {PERIOD_CAL: 0.5, AMPLITUDE: 2.0, ENABLE: 1.0, KP: 1.25}
    with EcuSession(sim_config(bench, can_channel), on_write=records.append) as ecu:
        for name, value in new.items():
            record = ecu.write(name, value)
            assert record.verified and record.physical == value and not record.restore
            assert memory.get(name) == pytest.approx(value)
        ecu.write(AMPLITUDE, 3.0)  # a second write keeps the first original
        assert ecu.originals() == pytest.approx(before)
        restored = ecu.restore()
        assert [r.name for r in restored] == list(reversed(list(new)))
        assert all(r.verified and r.restore for r in restored)
        assert {name: memory.get(name) for name in CALIBRATIONS} == before
        assert {name: ecu.read(name) for name in CALIBRATIONS} == pytest.approx(before)
    assert len(records) == len(new) + 1 + len(new)
    times = [r.ecu_time_s for r in records]
    assert all(t is not None for t in times) and times == sorted(times)


def test_physical_to_raw_through_a_linear_table_symbol(bench, can_channel):
    scaled = SymbolDef("AmpMilli", bench.ecu.memory.symbol(AMPLITUDE).address, "F32", "calibration",
                       factor=1000.0, lower=0.0, upper=5000.0)  # physical in milli-units
    config = sim_config(bench, can_channel)
    config = EcuConfig(transport=config.transport, symbols=config.symbols + (scaled,))
    with EcuSession(config) as ecu:
        ecu.write("AmpMilli", 1500.0)
        assert bench.ecu.memory.get(AMPLITUDE) == pytest.approx(1.5)
        assert ecu.read("AmpMilli") == pytest.approx(1500.0)
        ecu.restore()


@pytest.mark.parametrize(
    ("name", "value", "error", "message"),
    [
        (AMPLITUDE, 11.0, LimitError, r"cVcAesCo_X_OscrAmp: 11 .*is outside \[0, 10\] \(A2L\)"),
        (AMPLITUDE, -0.5, LimitError, r"outside \[0, 10\] \(A2L\)"),
        (AMPLITUDE, 6.0, LimitError, r"6 .*is outside \[0, 5\] \(plan\)"),
        (ENABLE, 1.4, LimitError, r"cVcAesCo_B_OscrEna: 1.4 is outside \[0, 1\]"),
        (ENABLE, 300.0, LimitError, "outside U8"),
        (HW, 1.0, CalibrationError, "is a measurement, not a calibration object"),
        ("cVcAesCo_X_OscrAmpl", 1.0, SymbolError, "did you mean cVcAesCo_X_OscrAmp"),
    ],
)
def test_refused_writes_send_nothing(bench, can_channel, sim_a2l, name, value, error, message):
    config = sim_config(bench, can_channel, symbols=(), limits={AMPLITUDE: (0.0, 5.0)})
    before = {s.name: bench.ecu.memory.get(s.name) for s in bench.ecu.memory.symbols if s.kind == "calibration"}
    sent: list[can.Message] = []
    bus = FilterBus(can_channel, on_send=lambda m: sent.append(m) or m)
    try:
        with EcuSession(config, bus=bus, symbols=build_symbol_table(config, a2l=sim_a2l)) as ecu:
            frames_before = len(sent)
            with pytest.raises(error, match=message):
                ecu.write(name, value)
            assert len(sent) == frames_before  # refused before anything was sent
            assert ecu.originals() == {}
    finally:
        bus.shutdown()
    after = {s.name: bench.ecu.memory.get(s.name) for s in bench.ecu.memory.symbols if s.kind == "calibration"}
    assert after == before


def test_a_write_the_ecu_rejects_names_the_xcp_error(bench, can_channel):
    period = bench.ecu.memory.symbol(PERIOD)  # a measurement that stays 0 while the oscillator is off
    fake = SymbolDef("NotReallyACal", period.address, "F32", "calibration")  # in measurement RAM
    base = sim_config(bench, can_channel)
    with EcuSession(EcuConfig(transport=base.transport, symbols=base.symbols + (fake,))) as ecu:
        with pytest.raises(CalibrationRejectedError, match="DOWNLOAD: ECU answered ERR_ACCESS_DENIED") as info:
            ecu.write("NotReallyACal", 1.0)
        assert [r.verified for r in ecu.restore()] == [True]  # refused again, but nothing had changed
    assert (info.value.command, info.value.error_name) == ("SET_MTA+DOWNLOAD", "ERR_ACCESS_DENIED")


def test_restore_that_cannot_reach_the_original_is_a_safe_state_error(bench, can_channel):
    blocked = {"on": False}

    def block_downloads(message: can.Message) -> can.Message | None:
        return None if blocked["on"] and message.data[0] == 0xF0 else message  # DOWNLOAD never arrives

    bus = FilterBus(can_channel, on_send=block_downloads)
    try:
        with EcuSession(sim_config(bench, can_channel, timeout_s=0.2), bus=bus) as ecu:
            ecu.write(AMPLITUDE, 2.0)
            ecu.write(KP, 1.5)
            blocked["on"] = True
            with pytest.raises(SafeStateError, match=r"could not restore: tVcAesCt_fac_ThrCtrlPCmp \(original 1\): "
                                                     r"SET_MTA\+DOWNLOAD: no answer.*; cVcAesCo_X_OscrAmp \(original 0\)"):
                ecu.restore()  # both were tried
            blocked["on"] = False
            assert len(ecu.restore()) == 2
    finally:
        bus.shutdown()
    assert (bench.ecu.memory.get(AMPLITUDE), bench.ecu.memory.get(KP)) == (0.0, 1.0)


def test_read_back_mismatch_is_a_calibration_error_and_restore_repairs_it(bench, can_channel):
    corrupt = {"left": 1}

    def flip_download_data(message: can.Message) -> can.Message:
        if message.data[0] == 0xF0 and corrupt["left"]:  # DOWNLOAD
            corrupt["left"] -= 1
            data = bytearray(message.data)
            data[-1] ^= 0x01
            return can.Message(arbitration_id=message.arbitration_id, data=bytes(data), is_extended_id=False)
        return message

    original = bench.ecu.memory.get(AMPLITUDE)
    records: list[WriteRecord] = []
    bus = FilterBus(can_channel, on_send=flip_download_data)
    try:
        with EcuSession(sim_config(bench, can_channel), bus=bus, on_write=records.append) as ecu:
            with pytest.raises(CalibrationError, match="cVcAesCo_X_OscrAmp: read-back .* differs from the written"):
                ecu.write(AMPLITUDE, 2.0)
            assert records[-1].verified is False
            assert ecu.restore()[0].verified
    finally:
        bus.shutdown()
    assert bench.ecu.memory.get(AMPLITUDE) == original


def test_locked_ecu_without_a_seed_key_is_refused(can_channel):
    with SimulatedBench(channel=can_channel, speed=20.0, seed_key_required=True) as bench:
        session = EcuSession(sim_config(bench, can_channel))
        with pytest.raises(EcuLockedError,
                           match="protects CAL/PAG, DAQ by seed & key and the plan has no ecu.seed_key"):
            session.open()
        assert not session.is_open
        session.close()


@pytest.mark.parametrize(
    ("seed_key", "error"),
    [("sim.seedkey:compute_key", None),
     (f"{__name__}:wrong_key", "unlocking CAL/PAG, DAQ failed: .*ERR_ACCESS_LOCKED")],
)
def test_seed_and_key_unlock(can_channel, seed_key, error):
    with SimulatedBench(channel=can_channel, speed=20.0, seed_key_required=True) as bench:
        session = EcuSession(sim_config(bench, can_channel, seed_key=seed_key))
        if error:
            with pytest.raises(EcuLockedError, match=error):
                session.open()
            return
        with session as ecu:
            assert ecu.info.protected == ()
            assert ecu.write(AMPLITUDE, 1.0).verified
            ecu.restore()


def test_no_ecu_is_a_timeout_within_the_configured_time(can_channel):
    config = EcuConfig(transport=CanTransport(interface="virtual", channel=can_channel), timeout_s=0.2,
                       connect_retries=1)
    with pytest.raises(EcuTimeoutError, match=r"CONNECT: no answer from the ECU after 2 attempt\(s\) of 0.2 s") as info:
        EcuSession(config).open()
    assert isinstance(info.value, TimeoutError)


def test_an_ecu_that_stops_answering_times_out(can_channel):
    bench = SimulatedBench(channel=can_channel, speed=20.0)
    bench.start()
    session = EcuSession(sim_config(bench, can_channel, timeout_s=0.2))
    try:
        session.open()
        bench.stop()
        with pytest.raises(EcuTimeoutError, match="SHORT_UPLOAD: no answer from the ECU within 0.2 s"):
            session.read(AMPLITUDE)
    finally:
        session.close()
        bench.stop()
    with pytest.raises(EcuError, match="not open"):
        session.read(AMPLITUDE)


def test_ecu_clock_follows_the_simulated_time(bench, can_channel):
    with EcuSession(sim_config(bench, can_channel)) as ecu:
        for _ in range(3):
            low = bench.ecu.timestamp_us / 1e6
            now = ecu.ecu_time_s()
            high = bench.ecu.timestamp_us / 1e6
            assert low <= now <= high


def test_ecu_clock_is_unwrapped_across_the_32_bit_wrap(can_channel):
    wrap_s = 2**32 / 1e6
    # The ECU clock wraps 20 s (1 s of wall time) after the bench starts.
    with SimulatedBench(channel=can_channel, speed=20.0, clock_offset_us=2**32 - 20_000_000) as bench:
        with EcuSession(sim_config(bench, can_channel)) as ecu:
            first = ecu.ecu_time_s()
            while bench.ecu.time_s < 21.0:
                time.sleep(0.01)
            second = ecu.ecu_time_s()
    assert first < wrap_s < second < wrap_s + 10


@pytest.fixture(scope="module")
def fixture_session():
    """A session on the hand-made A2L, never opened: check_write needs no ECU."""
    from pathlib import Path

    config = EcuConfig(transport=CanTransport(interface="virtual", channel="unused"),
                       a2l=Path(__file__).parent / "data" / "ecu_symbols.a2l", limits={"DutyLimit": (10.0, 100.0)})
    return EcuSession(config)


@pytest.mark.parametrize(
    ("name", "value", "raw", "physical"),
    [
        ("Mode", "RUN", 2, 2.0),  # TAB_VERB by text
        ("Mode", 1.0, 1, 1.0),
        ("TempThreshold", 25.0, 650, 25.0),  # RAT_FUNC
        ("DutyLimit", 99.996, 10000, 100.0),  # rounds onto the limit: allowed
        ("Kp", 9.5, 9.5, 9.5),
    ],
)
def test_check_write_accepts(fixture_session, name, value, raw, physical):
    encoded = fixture_session.check_write(name, value)
    assert (encoded.raw_value, encoded.physical) == (raw, pytest.approx(physical))


@pytest.mark.parametrize(
    ("name", "value", "error", "message"),
    [
        ("ReadOnlyCal", 0.5, CalibrationError, "ReadOnlyCal: is read-only in the A2L; not written"),
        ("Kp", 15.0, LimitError, r"Kp: 15 is outside \[0, 10\] \(A2L\) \(all limits: \[0, 10\] \(A2L\), "
                                 r"\[-1, 20\] \(A2L EXTENDED_LIMITS\)\)"),
        ("Kp", 25.0, LimitError, r"outside \[0, 10\] \(A2L\)"),
        ("DutyLimit", 100.004, LimitError, r"DutyLimit: 100.004 % is outside \[0, 100\] \(A2L\)"),
        ("DutyLimit", 5.0, LimitError, r"DutyLimit: 5 % is outside \[10, 100\] \(plan\)"),
        ("Mode", "FAST", SymbolError, "'FAST' is not one of the texts"),
        ("Hw", 1.0, CalibrationError, "Hw: is a measurement, not a calibration object"),
    ],
)
def test_check_write_refuses(fixture_session, name, value, error, message):
    with pytest.raises(error, match=message):
        fixture_session.check_write(name, value)
