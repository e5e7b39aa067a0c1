"""The XCP slave's command processor, driven directly with hand-made packets (no bus, no thread)."""

from __future__ import annotations

import struct
import sys

import pytest

from sim.config import SimConfig
from sim.ecu import SimulatedEcu
from sim.seedkey import compute_key
from sim.xcp.constants import Command, ErrorCode, Resource
from sim.xcp.daq import DaqLimits
from sim.xcp.options import SlaveOptions
from sim.xcp.slave import XcpSlave

_hook = sys.excepthook
import pyxcp.types  # noqa: E402  (cross-check of the error table)

sys.excepthook = _hook

HW = "sVcAesHw_X_ThrTar"
CH = "sVcAesCh_X_ThrPosnTar"
P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"
D_GAIN = "tVcAesCt_Z_ThrCtrlDEst"
OK = b"\xff"


def err(code: ErrorCode) -> list[bytes]:
    return [bytes((0xFE, int(code)))]


def u16(value: int) -> tuple[int, int]:
    return tuple(struct.pack("<H", value))  # type: ignore[return-value]


def u32(value: int) -> tuple[int, ...]:
    return tuple(struct.pack("<I", value))


@pytest.fixture(scope="module")
def ecu_template() -> SimulatedEcu:
    return SimulatedEcu(SimConfig.default())


@pytest.fixture
def ecu() -> SimulatedEcu:
    return SimulatedEcu(SimConfig.default())


def make_slave(ecu: SimulatedEcu, **options) -> XcpSlave:
    slave = XcpSlave(ecu, SlaveOptions(rng_seed=7, **options))
    assert slave.handle(bytes((0xFF, 0x00)))[0][0] == 0xFF
    return slave


def set_mta(slave: XcpSlave, address: int) -> None:
    assert slave.handle(bytes((0xF6, 0, 0, 0, *u32(address)))) == [OK]


def configure_daq(slave: XcpSlave, entries: list[tuple[int, int]], *, event: int = 0, timestamp: bool = True) -> None:
    """FREE..START_STOP_SYNCH for one list with one entry per ODT (ODT 0 empty when timestamped)."""
    odts = ([[]] if timestamp else []) + [[entry] for entry in entries]
    frames = [bytes((0xD6,)), bytes((0xD5, 0, *u16(1))), bytes((0xD4, 0, *u16(0), len(odts)))]
    frames += [bytes((0xD3, 0, *u16(0), number, len(odt))) for number, odt in enumerate(odts)]
    for number, odt in enumerate(odts):
        if odt:
            frames.append(bytes((0xE2, 0, *u16(0), number, 0)))
            frames += [bytes((0xE1, 0xFF, size, 0, *u32(address))) for address, size in odt]
    frames.append(bytes((0xE0, 0x10 if timestamp else 0, *u16(0), *u16(event), 1, 0)))
    for frame in frames:
        assert slave.handle(frame) == [OK], frame.hex(" ")
    assert slave.handle(bytes((0xDE, 2, *u16(0)))) == [bytes((0xFF, 0))]
    assert slave.handle(bytes((0xDD, 1))) == [OK]


# -- tables ---------------------------------------------------------------------------


def test_error_table_matches_pyxcp() -> None:
    ours = {code.name: int(code) for code in ErrorCode}
    theirs = {name: int(value) for name, value in pyxcp.types.XcpError.encmapping.items() if name != "ERR_TIMEOUT"}
    assert ours == theirs
    assert all(code.text and code.severity in ("S0", "S1", "S2", "S3") for code in ErrorCode)


def test_command_codes_match_pyxcp() -> None:
    for command in Command:
        assert pyxcp.types.Command[command.name] == command.value


# -- session --------------------------------------------------------------------------


@pytest.mark.parametrize("frame", [b"\xfd", b"\xfc", b"\xf5\x04", b"\x00", b"", b"\xff"])
def test_silent_before_connect(ecu_template: SimulatedEcu, frame: bytes) -> None:
    assert XcpSlave(ecu_template).handle(frame) == []


def test_connect_response(ecu_template: SimulatedEcu) -> None:
    reply = XcpSlave(ecu_template).handle(b"\xff\x00\xaa\xaa\xaa\xaa\xaa\xaa")  # padded like CANape does
    assert reply == [bytes((0xFF, 0x05, 0xC0, 8, 8, 0, 1, 1))]


def test_disconnect_then_silent(ecu_template: SimulatedEcu) -> None:
    slave = make_slave(ecu_template)
    assert slave.handle(b"\xfe") == [OK]
    assert slave.handle(b"\xfd") == []


def test_synch_and_status(ecu_template: SimulatedEcu) -> None:
    slave = make_slave(ecu_template, seed_key_required=True)
    assert slave.handle(b"\xfc") == err(ErrorCode.ERR_CMD_SYNCH)
    assert slave.handle(b"\xfd") == [bytes((0xFF, 0x00, 0x05, 0, 0, 0))]


@pytest.mark.parametrize("code", [0x00, 0x42, 0xF9, 0xF3, 0xED, 0xC0, 0xD8, 0xE3])
def test_unknown_command(ecu_template: SimulatedEcu, code: int) -> None:
    assert make_slave(ecu_template).handle(bytes((code, 0, 0, 0))) == err(ErrorCode.ERR_CMD_UNKNOWN)


@pytest.mark.parametrize(
    "frame",
    [
        b"\xff",  # CONNECT without mode
        b"\xf6\x00\x00\x00\x00\x00\x00",  # SET_MTA one byte short
        b"\xf4\x04\x00\x00\x00\x00",  # SHORT_UPLOAD without full address
        b"\xf0\x04\x01\x02",  # DOWNLOAD of 4 bytes carrying 2
        b"\xf5",  # UPLOAD without length
        b"\xe1\xff\x04\x00\x00",  # WRITE_DAQ truncated
        b"\xe0\x10\x00\x00\x00\x00\x01",  # SET_DAQ_LIST_MODE truncated
        b"\xd5\x00\x01",  # ALLOC_DAQ truncated
        b"\xf0\x08\x01\x02\x03\x04\x05\x06\x07\x08",  # a 10-byte frame cannot exist on classic CAN
    ],
)
def test_malformed_length(ecu_template: SimulatedEcu, frame: bytes) -> None:
    slave = make_slave(ecu_template)
    set_mta(slave, ecu_template.memory.symbol(P_GAIN).address)
    assert slave.handle(frame) == err(ErrorCode.ERR_CMD_SYNTAX)


def test_get_id_then_upload(ecu_template: SimulatedEcu) -> None:
    slave = make_slave(ecu_template, identification="sim ECU 42")
    reply = slave.handle(b"\xfa\x00")
    assert reply == [bytes((0xFF, 0, 0, 0, *u32(10)))]
    assert slave.handle(b"\xf5\x07") == [b"\xffsim ECU"]
    assert slave.handle(b"\xf5\x03") == [b"\xff 42"]
    assert slave.handle(b"\xf5\x01") == err(ErrorCode.ERR_OUT_OF_RANGE)


# -- memory access --------------------------------------------------------------------


def test_upload_slave_block_mode(ecu: SimulatedEcu) -> None:
    slave = make_slave(ecu)
    start = ecu.memory.measurement_range[0]
    set_mta(slave, start)
    frames = slave.handle(b"\xf5\x10")  # 16 bytes: 7 + 7 + 2, each frame starts with 0xFF
    assert [len(f) for f in frames] == [8, 8, 3] and all(f[0] == 0xFF for f in frames)
    assert b"".join(f[1:] for f in frames) == ecu.memory.read(start, 16)


@pytest.mark.parametrize(
    ("where", "expected"),
    [
        ("measurement", ErrorCode.ERR_ACCESS_DENIED),
        ("unmapped", ErrorCode.ERR_OUT_OF_RANGE),
        ("calibration_end", ErrorCode.ERR_OUT_OF_RANGE),
    ],
)
def test_bad_download(ecu: SimulatedEcu, where: str, expected: ErrorCode) -> None:
    address = {
        "measurement": ecu.memory.symbol(HW).address,
        "unmapped": 0x1000,
        "calibration_end": ecu.memory.calibration_range[1] - 2,
    }[where]
    slave = make_slave(ecu)
    before = ecu.memory.read(ecu.memory.calibration_range[0], 64)
    set_mta(slave, address)
    assert slave.handle(b"\xf0\x04\x00\x00\x80\x3f") == err(expected)
    assert ecu.memory.read(ecu.memory.calibration_range[0], 64) == before


@pytest.mark.parametrize(
    ("frame", "expected"),
    [
        (bytes((0xF4, 4, 0, 0, *u32(0x10))), ErrorCode.ERR_OUT_OF_RANGE),  # unmapped
        (bytes((0xF4, 8, 0, 0, *u32(0x6000_0000))), ErrorCode.ERR_OUT_OF_RANGE),  # > 7 bytes
        (bytes((0xF4, 4, 0, 1, *u32(0x6000_0000))), ErrorCode.ERR_OUT_OF_RANGE),  # address extension 1
        (bytes((0xF6, 0, 0, 2, *u32(0x6000_0000))), ErrorCode.ERR_OUT_OF_RANGE),  # SET_MTA extension 2
    ],
)
def test_bad_read(ecu_template: SimulatedEcu, frame: bytes, expected: ErrorCode) -> None:
    assert make_slave(ecu_template).handle(frame) == err(expected)


def test_master_block_download_is_atomic(ecu: SimulatedEcu) -> None:
    slave = make_slave(ecu)
    p_gain = ecu.memory.symbol(P_GAIN)
    data = struct.pack("<fff", 1.5, 0.25, 0.125)
    before = ecu.memory.read(p_gain.address, 12)
    set_mta(slave, p_gain.address)
    assert slave.handle(bytes((0xF0, 12, *data[:6]))) == []  # block start: no answer yet
    assert ecu.memory.read(p_gain.address, 12) == before  # nothing written yet
    assert slave.handle(bytes((0xEF, 6, *data[6:]))) == [OK]
    assert ecu.memory.read(p_gain.address, 12) == data
    assert slave.handle(b"\xf5\x01") == [bytes((0xFF, *ecu.memory.read(p_gain.address + 12, 1)))]  # MTA moved on


def test_block_download_wrong_remaining_count(ecu: SimulatedEcu) -> None:
    slave = make_slave(ecu)
    set_mta(slave, ecu.memory.symbol(P_GAIN).address)
    assert slave.handle(bytes((0xF0, 12, 1, 2, 3, 4, 5, 6))) == []
    assert slave.handle(bytes((0xEF, 5, 1, 2, 3, 4, 5, 6))) == [bytes((0xFE, 0x29, 6))]
    assert slave.handle(bytes((0xEF, 6, 1, 2, 3, 4, 5, 6))) == err(ErrorCode.ERR_SEQUENCE)  # block was dropped


def test_locked_block_download_answers_once(ecu: SimulatedEcu) -> None:
    slave = make_slave(ecu, seed_key_required=True)
    set_mta(slave, ecu.memory.symbol(P_GAIN).address)
    assert slave.handle(bytes((0xF0, 14, 1, 2, 3, 4, 5, 6))) == []
    assert slave.handle(bytes((0xEF, 8, 1, 2, 3, 4, 5, 6))) == []
    assert slave.handle(bytes((0xEF, 2, 1, 2))) == err(ErrorCode.ERR_ACCESS_LOCKED)


def test_pyxcp_style_second_download_completes_block(ecu: SimulatedEcu) -> None:
    slave = make_slave(ecu)
    address = ecu.memory.calibration_range[0] + 0x100
    set_mta(slave, address)
    assert slave.handle(bytes((0xF0, 8, 1, 2, 3, 4, 5, 6))) == []
    assert slave.handle(bytes((0xF0, 2, 7, 8))) == [OK]
    assert ecu.memory.read(address, 8) == bytes(range(1, 9))


# -- seed & key -------------------------------------------------------------------------


def unlock(slave: XcpSlave, resource: Resource, *, wrong: bool = False) -> list[bytes]:
    reply = slave.handle(bytes((0xF8, 0, int(resource))))[0]
    length, seed = reply[1], reply[2:]
    assert reply[0] == 0xFF and length == len(seed) == 4
    key = bytearray(compute_key(int(resource), seed))
    if wrong:
        key[0] ^= 0xFF
    return slave.handle(bytes((0xF7, len(key), *key)))


def test_seed_and_key_unlocks_each_resource(ecu: SimulatedEcu) -> None:
    slave = make_slave(ecu, seed_key_required=True)
    set_mta(slave, ecu.memory.symbol(P_GAIN).address)
    assert slave.handle(b"\xf0\x01\x00") == err(ErrorCode.ERR_ACCESS_LOCKED)
    assert slave.handle(b"\xd6") == err(ErrorCode.ERR_ACCESS_LOCKED)
    assert unlock(slave, Resource.CAL_PAG) == [bytes((0xFF, int(Resource.DAQ)))]
    assert slave.handle(b"\xf0\x01\x00") == [OK]
    assert slave.handle(b"\xd6") == err(ErrorCode.ERR_ACCESS_LOCKED)
    assert unlock(slave, Resource.DAQ) == [bytes((0xFF, 0))]
    assert slave.handle(b"\xd6") == [OK]
    assert slave.handle(bytes((0xF8, 0, 1))) == [bytes((0xFF, 0))]  # unlocked: empty seed


def test_wrong_key_locks_and_disconnects(ecu_template: SimulatedEcu) -> None:
    slave = make_slave(ecu_template, seed_key_required=True)
    assert unlock(slave, Resource.CAL_PAG, wrong=True) == err(ErrorCode.ERR_ACCESS_LOCKED)
    assert slave.handle(b"\xfd") == []


@pytest.mark.parametrize(
    ("frame", "expected"),
    [
        (b"\xf7\x04\x01\x02\x03\x04", ErrorCode.ERR_SEQUENCE),  # UNLOCK without GET_SEED
        (b"\xf8\x01\x01", ErrorCode.ERR_SEQUENCE),  # remaining part first
        (b"\xf8\x00\x03", ErrorCode.ERR_OUT_OF_RANGE),  # two resources at once
        (b"\xf8\x02\x01", ErrorCode.ERR_OUT_OF_RANGE),  # bad mode
    ],
)
def test_seed_and_key_errors(ecu_template: SimulatedEcu, frame: bytes, expected: ErrorCode) -> None:
    assert make_slave(ecu_template, seed_key_required=True).handle(frame) == err(expected)


def test_demo_key_depends_on_seed_and_resource() -> None:
    seed = bytes((1, 2, 3, 4))
    assert compute_key(1, seed) == compute_key(1, bytes(seed))
    assert len({compute_key(1, seed), compute_key(4, seed), compute_key(1, bytes((1, 2, 3, 5)))}) == 3


# -- DAQ --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("frames", "expected"),
    [
        ([b"\xd6", bytes((0xD4, 0, *u16(0), 1))], ErrorCode.ERR_SEQUENCE),  # ALLOC_ODT before ALLOC_DAQ
        ([b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xD5, 0, *u16(1)))], ErrorCode.ERR_SEQUENCE),  # twice
        (
            [b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xD4, 0, *u16(0), 1)), bytes((0xD3, 0, *u16(0), 0, 1)),
             bytes((0xD4, 0, *u16(0), 1))],
            ErrorCode.ERR_SEQUENCE,
        ),  # ALLOC_ODT after ALLOC_ODT_ENTRY
        (
            [b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xD4, 0, *u16(0), 1)), bytes((0xD3, 0, *u16(0), 0, 1)),
             bytes((0xE1, 0xFF, 4, 0, *u32(0x6000_0000)))],
            ErrorCode.ERR_SEQUENCE,
        ),  # WRITE_DAQ without SET_DAQ_PTR
        ([b"\xd6", bytes((0xE2, 0, *u16(0), 0, 0))], ErrorCode.ERR_SEQUENCE),  # SET_DAQ_PTR with nothing allocated
        ([b"\xd6", bytes((0xD5, 0, *u16(17)))], ErrorCode.ERR_MEMORY_OVERFLOW),
        ([b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xD4, 0, *u16(0), 253))], ErrorCode.ERR_MEMORY_OVERFLOW),
        ([b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xD4, 0, *u16(1), 1))], ErrorCode.ERR_OUT_OF_RANGE),  # no list 1
        (
            [b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xD4, 0, *u16(0), 1)), bytes((0xD3, 0, *u16(0), 0, 1)),
             bytes((0xDE, 2, *u16(0)))],
            ErrorCode.ERR_DAQ_CONFIG,
        ),  # select a list without event channel / unwritten entry
        (
            [b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xD4, 0, *u16(0), 1)), bytes((0xD3, 0, *u16(0), 0, 2)),
             bytes((0xE2, 0, *u16(0), 0, 0)), bytes((0xE1, 0xFF, 4, 0, *u32(0x6000_0000))),
             bytes((0xE1, 0xFF, 4, 0, *u32(0x6000_0004)))],
            ErrorCode.ERR_DAQ_CONFIG,
        ),  # 8 data bytes in one ODT
        (
            [b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xD4, 0, *u16(0), 1)), bytes((0xD3, 0, *u16(0), 0, 1)),
             bytes((0xE2, 0, *u16(0), 0, 0)), bytes((0xE1, 0xFF, 4, 0, *u32(0x6000_0000))),
             bytes((0xE0, 0x10, *u16(0), *u16(0), 1, 0)), bytes((0xDE, 1, *u16(0)))],
            ErrorCode.ERR_DAQ_CONFIG,
        ),  # timestamp + 4 bytes in the first ODT: 9-byte frame
        ([b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xE0, 0, *u16(0), *u16(5), 1, 0))], ErrorCode.ERR_OUT_OF_RANGE),
        ([b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xE0, 0x02, *u16(0), *u16(0), 1, 0))], ErrorCode.ERR_OUT_OF_RANGE),
        (
            [b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xD4, 0, *u16(0), 1)), bytes((0xD3, 0, *u16(0), 0, 1)),
             bytes((0xE2, 0, *u16(0), 0, 0)), bytes((0xE1, 0xFF, 4, 0, *u32(0x10)))],
            ErrorCode.ERR_OUT_OF_RANGE,
        ),  # WRITE_DAQ of unmapped memory
    ],
)  # fmt: skip
def test_daq_configuration_errors(ecu_template: SimulatedEcu, frames: list[bytes], expected: ErrorCode) -> None:
    slave = make_slave(ecu_template)
    *setup, last = frames
    for frame in setup:
        assert slave.handle(frame) == [OK], frame.hex(" ")
    assert slave.handle(last) == err(expected)


def test_daq_running_list_rejects_changes(ecu: SimulatedEcu) -> None:
    slave = make_slave(ecu)
    configure_daq(slave, [(ecu.memory.symbol(HW).address, 4)])
    assert slave.daq_running
    assert slave.handle(bytes((0xE2, 0, *u16(0), 1, 0))) == err(ErrorCode.ERR_DAQ_ACTIVE)
    assert slave.handle(b"\xfd")[0][1] & 0x40  # GET_STATUS: DAQ running


def test_daq_frames_and_timestamp_wrap(ecu: SimulatedEcu) -> None:
    near_wrap_us = 2**32 - 15_000
    slave = make_slave(ecu, clock_offset_us=near_wrap_us)
    hw, ch = ecu.memory.symbol(HW), ecu.memory.symbol(CH)
    configure_daq(slave, [(hw.address, 4), (ch.address, 4)])
    stamps = []
    for _ in range(30):
        fired = ecu.step()
        frames = slave.sample(fired)
        if 0 not in fired:
            assert frames == []
            continue
        assert [f[0] for f in frames] == [0, 1, 2] and [len(f) for f in frames] == [5, 5, 5]
        assert frames[1][1:] == ecu.memory.read(hw.address, 4) and frames[2][1:] == ecu.memory.read(ch.address, 4)
        stamps.append(struct.unpack("<I", frames[0][1:5])[0])
    expected = [(ecu.timestamp_us - 10_000 * k + near_wrap_us) % 2**32 for k in (2, 1, 0)]
    assert stamps == expected and stamps[0] > stamps[1]  # the 4-byte clock wrapped
    assert slave.handle(b"\xdc")[0][4:] == struct.pack("<I", (ecu.timestamp_us + near_wrap_us) % 2**32)


def test_daq_prescaler_and_stop(ecu: SimulatedEcu) -> None:
    slave = make_slave(ecu)
    counter = ecu.memory.symbol("OsTsk_ctr_1ms")
    for frame in [b"\xd6", bytes((0xD5, 0, *u16(1))), bytes((0xD4, 0, *u16(0), 1)), bytes((0xD3, 0, *u16(0), 0, 1)),
                  bytes((0xE2, 0, *u16(0), 0, 0)), bytes((0xE1, 0xFF, 4, 0, *u32(counter.address))),
                  bytes((0xE0, 0, *u16(0), *u16(1), 3, 0)), bytes((0xDE, 1, *u16(0)))]:  # fmt: skip
        assert slave.handle(frame) == [OK] or frame[0] == 0xDE
    values = []
    for _ in range(9):
        values += [struct.unpack("<I", f[1:])[0] for f in slave.sample(ecu.step())]
    assert values == [1, 4, 7]
    assert slave.handle(bytes((0xDD, 0))) == [OK]
    assert slave.sample(ecu.step()) == [] and not slave.daq_running


def test_daq_event_info_names_the_channel(ecu_template: SimulatedEcu) -> None:
    slave = make_slave(ecu_template)
    assert slave.handle(bytes((0xD7, 0, *u16(0)))) == [bytes((0xFF, 0x04, 0xFF, 4, 10, 6, 0))]
    assert slave.handle(b"\xf5\x04") == [b"\xff10ms"]
    assert slave.handle(bytes((0xD7, 0, *u16(9)))) == err(ErrorCode.ERR_OUT_OF_RANGE)


def test_daq_limits_are_configurable(ecu_template: SimulatedEcu) -> None:
    slave = make_slave(ecu_template, daq_limits=DaqLimits(max_daq_lists=2))
    assert slave.handle(b"\xda")[0][2:4] == bytes(u16(2))
    assert slave.handle(b"\xd6") == [OK]
    assert slave.handle(bytes((0xD5, 0, *u16(3)))) == err(ErrorCode.ERR_MEMORY_OVERFLOW)


# -- the protocol edge ------------------------------------------------------------------


class _BrokenMemory:
    def __init__(self, memory) -> None:
        self._memory = memory

    def read(self, address: int, length: int) -> bytes:
        raise RuntimeError("simulated fault")

    def write(self, address: int, data: bytes) -> None:
        self._memory.write(address, data)


class _BrokenEcu:
    def __init__(self, ecu: SimulatedEcu) -> None:
        self.memory = _BrokenMemory(ecu.memory)
        self.events = ecu.events
        self.timestamp_us = 0


def test_handler_exception_becomes_err_generic(ecu_template: SimulatedEcu, caplog: pytest.LogCaptureFixture) -> None:
    slave = make_slave(_BrokenEcu(ecu_template))  # type: ignore[arg-type]
    assert slave.handle(bytes((0xF4, 4, 0, 0, *u32(0x6000_0000)))) == err(ErrorCode.ERR_GENERIC)
    assert "simulated fault" in caplog.text
    assert slave.handle(b"\xfd")[0][0] == 0xFF  # still serving
