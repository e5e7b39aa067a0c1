"""pyxcp as the master against the simulated bench, each test on its own virtual CAN channel."""

from __future__ import annotations

import math
import struct
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import can
import numpy as np
import pytest

from sim.bench import SimulatedBench
from sim.config import SimConfig
from sim.seedkey import compute_key

_hook = sys.excepthook
from pyxcp.config import create_application_from_config, set_application  # noqa: E402
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy  # noqa: E402
from pyxcp.master import Master  # noqa: E402
from pyxcp.types import XcpResponseError  # noqa: E402

sys.excepthook = _hook

HW = "sVcAesHw_X_ThrTar"
CH = "sVcAesCh_X_ThrPosnTar"
OSC = "sVcAesCo_Z_Oscr"
OSC_PERIOD = "rVcAesCo_t_OscrPerd"
LOOP_COUNTER = "OsTsk_ctr_LoopTask"
FAST_COUNTER = "OsTsk_ctr_1ms"
THROTTLE = "Scm_EfThrAngl"
P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"
WAIT_LIMIT_S = 180.0  # generous: the machine is shared; nothing here asserts on speed


class Recorder(DaqOnlinePolicy):
    """Keeps every decoded sample: (list number, ECU time in ns, values)."""

    def __init__(self, daq_lists: list[DaqList]) -> None:
        super().__init__(daq_lists)
        self.samples: list[tuple[int, int, list[float]]] = []
        self._lock = threading.Lock()

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list) -> None:
        with self._lock:
            self.samples.append((daq_list, timestamp1, list(payload)))

    def of_list(self, number: int) -> list[tuple[int, list[float]]]:
        with self._lock:
            return [(ts, values) for n, ts, values in self.samples if n == number]

    def wait_for(self, number: int, count: int) -> None:
        deadline = time.monotonic() + WAIT_LIMIT_S
        while len(self.of_list(number)) < count:
            assert time.monotonic() < deadline, f"only {len(self.of_list(number))} of {count} samples of list {number}"
            time.sleep(0.05)


@dataclass
class Session:
    bench: SimulatedBench
    master: Master
    recorder: Recorder | None

    def address(self, name: str) -> int:
        return self.bench.ecu.memory.symbol(name).address


@contextmanager
def xcp_session(
    channel: str,
    *,
    config: SimConfig | None = None,
    speed: float = 20.0,
    seed_key_required: bool = False,
    daq: list[tuple[str, int, bool, list[str]]] | None = None,
    clock_offset_us: int = 0,
) -> Iterator[Session]:
    """Bench + pyxcp master (configured in code) on ``channel``; DAQ lists as (name, event, timestamps, symbols)."""
    app = create_application_from_config(
        {
            "Transport": {"CAN": {"interface": "virtual", "channel": channel, "can_id_master": 0x7E0,
                                  "can_id_slave": 0x7E1}, "timeout": 2.0},
            "General": {"disable_error_handling": True, "seed_n_key_function": compute_key},
        }
    )  # fmt: skip
    set_application(app)
    bench = SimulatedBench(
        config, channel=channel, speed=speed, seed_key_required=seed_key_required, clock_offset_us=clock_offset_us
    )
    recorder = None
    if daq:
        memory = bench.ecu.memory
        lists = [
            DaqList(name, event, False, stamped, [(n, memory.symbol(n).address, 0, memory.symbol(n).dtype) for n in names])
            for name, event, stamped, names in daq
        ]
        recorder = Recorder(lists)
    bench.start()
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    master = Master("can", config=app, policy=recorder, transport_layer_interface=bus)
    try:
        master.transport.connect()
        master.connect()
        yield Session(bench, master, recorder)
    finally:
        master.close()
        bus.shutdown()
        bench.stop()
    assert bench.status().error is None


@pytest.fixture
def fast_switching() -> Iterator[None]:
    """pyxcp decodes DAQ on its listener thread: a short GIL switch interval lets it keep up."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(0.001)
    yield
    sys.setswitchinterval(previous)


def assert_contiguous(samples: list[tuple[int, list[float]]], period_ns: int, counter_index: int | None) -> None:
    """No sample lost, none out of order: timestamps step by exactly one period, counters by one."""
    stamps = np.array([ts for ts, _ in samples], dtype=np.int64)
    steps = np.diff(stamps)
    assert steps.min() == steps.max() == period_ns, f"timestamp steps {np.unique(steps)[:5]}"
    if counter_index is not None:
        counts = np.array([values[counter_index] for _, values in samples], dtype=np.int64)
        assert np.all(np.diff(counts) == 1), "loop counter skipped"


# -- session ------------------------------------------------------------------------


def test_connect_identify_and_unlock(can_channel: str) -> None:
    with xcp_session(can_channel, seed_key_required=True) as session:
        master = session.master
        assert master.slaveProperties.maxCto == 8 and master.slaveProperties.byteOrder == "INTEL"
        assert master.identifier(0) == "benchctl simulated ECU"
        status = master.getStatus().resourceProtectionStatus
        assert status.calpag and status.daq
        master.setMta(session.address(P_GAIN))
        with pytest.raises(XcpResponseError) as locked:
            master.download(struct.pack("<f", 1.0))
        assert locked.value.get_error_code() == "ERR_ACCESS_LOCKED"
        master.cond_unlock()
        status = master.getStatus().resourceProtectionStatus
        assert not status.calpag and not status.daq
        master.setMta(session.address(P_GAIN))
        master.download(struct.pack("<f", 1.25))
        assert struct.unpack("<f", master.shortUpload(4, session.address(P_GAIN)))[0] == 1.25


@pytest.mark.parametrize("length_bytes", [1, 4, 6, 8, 12, 14, 40])
def test_write_and_read_back_by_address(can_channel: str, length_bytes: int) -> None:
    data = bytes((17 * i + 3) & 0xFF for i in range(length_bytes))
    with xcp_session(can_channel) as session:
        master = session.master
        master.getCommModeInfo()  # push() needs the block-mode parameters
        address = session.bench.ecu.memory.calibration_range[0] + 0x200
        master.push(address, 0, data)
        master.setMta(address)
        assert master.fetch(length_bytes) == data
        assert session.bench.ecu.memory.read(address, length_bytes) == data
        assert master.getStatus().sessionStatus.daqRunning is False  # responses still in step


@pytest.mark.parametrize(
    ("target", "expected"),
    [("measurement", "ERR_ACCESS_DENIED"), ("unmapped", "ERR_OUT_OF_RANGE"), ("beyond_calibration", "ERR_OUT_OF_RANGE")],
)
def test_bad_write_rejected(can_channel: str, target: str, expected: str) -> None:
    with xcp_session(can_channel) as session:
        memory = session.bench.ecu.memory
        address = {"measurement": session.address(HW), "unmapped": 0x0100_0000,
                   "beyond_calibration": memory.calibration_range[1] - 2}[target]  # fmt: skip
        master = session.master
        master.setMta(address)
        with pytest.raises(XcpResponseError) as rejected:
            master.download(struct.pack("<f", 3.0))
        assert rejected.value.get_error_code() == expected
        p_gain = session.address(P_GAIN)
        assert master.shortUpload(4, p_gain) == memory.read(p_gain, 4)  # still serving, in step


# -- DAQ ----------------------------------------------------------------------------


def test_daq_10ms_minutes_at_speed_20(can_channel: str, fast_switching: None) -> None:
    sim_duration_s = 120.0
    count = int(sim_duration_s / 0.01)
    daq = [("loop", 0, True, [HW, CH, OSC, OSC_PERIOD]), ("counter", 0, True, [LOOP_COUNTER])]
    with xcp_session(can_channel, speed=20.0, daq=daq) as session:
        recorder = session.recorder
        assert recorder is not None
        recorder.setup()
        recorder.start()
        recorder.wait_for(0, count)
        recorder.wait_for(1, count)
        recorder.stop()
        loop, counter = recorder.of_list(0), recorder.of_list(1)
    assert_contiguous(loop, 10_000_000, None)
    assert_contiguous(counter, 10_000_000, 0)
    assert [ts for ts, _ in loop[:count]] == [ts for ts, _ in counter[:count]]
    assert all(math.isfinite(v) for _, values in loop for v in values)


def test_daq_1ms_in_real_time(can_channel: str, fast_switching: None) -> None:
    count = 10_000  # 10 s of wall time at speed 1
    daq = [("fast", 1, True, [FAST_COUNTER, THROTTLE])]
    with xcp_session(can_channel, speed=1.0, daq=daq) as session:
        recorder = session.recorder
        assert recorder is not None
        recorder.setup()
        recorder.start()
        recorder.wait_for(0, count)
        recorder.stop()
        samples = recorder.of_list(0)
    assert_contiguous(samples, 1_000_000, 0)


def test_daq_timestamps_across_the_4_byte_wrap(can_channel: str, fast_switching: None) -> None:
    offset_us = 2**32 - 3_000_000  # the ECU's 4-byte clock wraps 3 s after power-on
    daq = [("loop", 0, True, [LOOP_COUNTER])]
    with xcp_session(can_channel, speed=20.0, daq=daq, clock_offset_us=offset_us) as session:
        recorder = session.recorder
        assert recorder is not None
        clock_before = session.master.getDaqClock().timestamp
        recorder.setup()
        recorder.start()
        recorder.wait_for(0, 800)
        recorder.stop()
        clock_after = session.master.getDaqClock().timestamp
        samples = recorder.of_list(0)
    assert clock_after < clock_before  # the raw clock wrapped during the run
    assert_contiguous(samples, 10_000_000, 0)  # pyxcp unwrapped it: still exact 10 ms steps


def fit_phasor(t_s: np.ndarray, x: np.ndarray, omega_rad_s: float) -> complex:
    """Least-squares offset + sin + cos at a known frequency; returns the phasor of x."""
    design = np.column_stack([np.ones_like(t_s), np.sin(omega_rad_s * t_s), np.cos(omega_rad_s * t_s)])
    (_, b_sin, c_cos), *_ = np.linalg.lstsq(design, x, rcond=None)
    return complex(c_cos, -b_sin)


def test_sine_through_the_slave_matches_truth(can_channel: str, fast_switching: None) -> None:
    config = SimConfig.from_mapping({"model": "loop", "seed": 11, "noise": {"hw": 0.02, "ch": 0.02}})
    period_s, amplitude, transient_s, periods = 0.5, 1.0, 5.0, 50
    daq = [("loop", 0, True, [HW, CH, OSC, OSC_PERIOD])]
    with xcp_session(can_channel, config=config, speed=20.0, daq=daq) as session:
        master, recorder = session.master, session.recorder
        assert recorder is not None
        for name, fmt, value in (("cVcAesCo_t_OscrPerd", "<f", period_s), ("cVcAesCo_X_OscrAmp", "<f", amplitude),
                                 ("cVcAesCo_B_OscrEna", "<B", 1)):  # fmt: skip
            master.setMta(session.address(name))
            master.download(struct.pack(fmt, value))
        live_truth = session.bench.truth()  # thread-safe while the runner runs
        recorder.setup()
        recorder.start()
        needed = int((transient_s + periods * period_s) / 0.01) + 1
        recorder.wait_for(0, needed)
        recorder.stop()
        samples = recorder.of_list(0)[:needed]
    t_s = np.array([ts for ts, _ in samples], dtype=float) * 1e-9
    values = np.array([v for _, v in samples], dtype=float)
    assert np.all(values[-100:, 3] == np.float32(period_s))  # the period in effect
    keep = t_s >= t_s[-1] - periods * period_s + 0.005  # whole periods after the transient
    omega = 2 * math.pi / period_s
    hw, ch = fit_phasor(t_s[keep], values[keep, 0], omega), fit_phasor(t_s[keep], values[keep, 1], omega)
    loop = -ch / hw
    ref_point = session.bench.ecu.truth([omega])  # the bench has stopped: direct access is safe
    assert ref_point.pm_deg == pytest.approx(live_truth.pm_deg)
    gain_db, phase_deg = 20 * math.log10(abs(loop)), math.degrees(np.angle(loop))
    sigma = 0.02
    n = int(keep.sum())
    rel = 6 * sigma * math.sqrt(2 / n) * (1 / abs(hw) + 1 / abs(ch))  # 6-sigma bound of the phasor ratio
    assert abs(gain_db - ref_point.gain_db[0]) < 20 * math.log10(1 + rel)
    phase_error = (phase_deg - ref_point.phase_deg[0] + 180.0) % 360.0 - 180.0
    assert abs(phase_error) < math.degrees(rel)
