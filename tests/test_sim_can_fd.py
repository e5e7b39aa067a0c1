"""XCP on CAN FD in the simulator: frame lengths and padding, the slave at MAX_CTO/MAX_DTO 64,
the A2L's CAN_FD block, and pyxcp as the master over FD frames on a virtual channel."""

from __future__ import annotations

import struct
import sys
import threading
import time

import can
import numpy as np
import pytest

from sim.a2l import render_a2l, write_a2l
from sim.bench import SimulatedBench
from sim.ecu import SimulatedEcu
from sim.xcp.can_transport import CAN_FD, CLASSIC_CAN, CanFrameFormat, CanIds, CanSlaveTransport, fd_frame_length
from sim.xcp.slave import XcpSlave

_hooks = sys.excepthook, sys.displayhook
import pya2l  # noqa: E402
import pya2l.model as a2l_model  # noqa: E402
from pyxcp.config import create_application_from_config, set_application  # noqa: E402
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy  # noqa: E402
from pyxcp.master import Master  # noqa: E402

sys.excepthook, sys.displayhook = _hooks

HW, CH, OSC, PERIOD = "sVcAesHw_X_ThrTar", "sVcAesCh_X_ThrPosnTar", "sVcAesCo_Z_Oscr", "rVcAesCo_t_OscrPerd"
SIGNALS_SW2 = (HW, CH, OSC, PERIOD, "Scm_EfThrAngl", "nEng")  # the static-waves-2 signal set
LOOP_COUNTER = "OsTsk_ctr_LoopTask"
P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"
WAIT_LIMIT_S = 120.0


@pytest.mark.parametrize(("payload", "frame"), [
    (0, 0), (1, 1), (8, 8), (9, 12), (12, 12), (13, 16), (17, 20), (21, 24), (25, 32), (29, 32), (33, 48),
    (49, 64), (64, 64),
])
def test_fd_frame_length_is_the_next_discrete_dlc(payload: int, frame: int) -> None:
    assert fd_frame_length(payload) == frame


@pytest.mark.parametrize("payload", [-1, 65])
def test_fd_frame_length_out_of_range(payload: int) -> None:
    with pytest.raises(ValueError, match="0..64"):
        fd_frame_length(payload)


@pytest.mark.parametrize(("fmt", "payload", "expected"), [
    (CLASSIC_CAN, b"\xff\x01", b"\xff\x01"),                                   # classic: own length
    (CAN_FD, b"\xff" * 8, b"\xff" * 8),                                         # <= 8: no padding
    (CAN_FD, b"\x01" * 9, b"\x01" * 9 + b"\x00" * 3),                           # padded to 12
    (CanFrameFormat.can_fd(padding_value=0xAA), b"\x01" * 30, b"\x01" * 30 + b"\xaa" * 2),
    (CanFrameFormat.can_fd(max_dlc=32, max_dlc_required=True), b"\xff", b"\xff" + b"\x00" * 31),
    (CanFrameFormat(max_dlc_required=True), b"\xff", b"\xff" + b"\x00" * 7),   # classic MAX_DLC_REQUIRED
])
def test_frame_data_pads(fmt: CanFrameFormat, payload: bytes, expected: bytes) -> None:
    assert fmt.frame_data(payload) == expected


@pytest.mark.parametrize(("options", "message"), [
    ({"fd": True, "max_dlc": 10}, "max_dlc must be one of 8, 12, 16"),
    ({"fd": False, "max_dlc": 64}, "max_dlc must be one of 8, not 64"),
    ({"fd": True, "max_dlc": 64, "padding_value": 256}, "padding_value"),
])
def test_frame_format_rejects(options: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        CanFrameFormat(**options)  # type: ignore[arg-type]


def test_packet_longer_than_the_frame_is_refused() -> None:
    with pytest.raises(ValueError, match="exceeds the 8-byte"):
        CLASSIC_CAN.frame_data(bytes(9))


def test_transport_sends_fd_frames_with_bit_rate_switch(can_channel: str) -> None:
    slave_bus = can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False)
    sniffer = can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False)
    try:
        transport = CanSlaveTransport(slave_bus, CanIds(), frame_format=CAN_FD)
        transport.send(bytes(range(20)))
        transport.frame_format = CanFrameFormat.can_fd(bitrate_switch=False)
        transport.send(b"\xff\x00")
        first, second = sniffer.recv(1.0), sniffer.recv(1.0)
    finally:
        slave_bus.shutdown()
        sniffer.shutdown()
    assert first is not None and second is not None
    assert (first.is_fd, first.bitrate_switch, first.dlc, bytes(first.data)) == (True, True, 20, bytes(range(20)))
    assert (second.is_fd, second.bitrate_switch, bytes(second.data)) == (True, False, b"\xff\x00")


# -- the slave at MAX_CTO = MAX_DTO = 64 ----------------------------------------------------


def _fd_slave() -> XcpSlave:
    slave = XcpSlave(SimulatedEcu(), max_cto=64, max_dto=64)
    assert slave.handle(b"\xff\x00")[0][:5] == bytes((0xFF, 0x05, 0xC0, 64, 64))
    return slave


@pytest.mark.parametrize(("max_cto", "max_dto"), [(7, 8), (8, 65), (65, 64)])
def test_slave_refuses_packet_sizes_outside_8_to_64(max_cto: int, max_dto: int) -> None:
    with pytest.raises(ValueError, match="must be in 8..64"):
        XcpSlave(SimulatedEcu(), max_cto=max_cto, max_dto=max_dto)


def test_fd_slave_uploads_and_downloads_in_one_frame() -> None:
    slave = _fd_slave()
    memory = slave.ecu.memory
    address = memory.calibration_range[0] + 0x100
    data = bytes((7 * i + 1) & 0xFF for i in range(62))
    set_mta = b"\xf6\x00\x00\x00" + struct.pack("<I", address)
    assert slave.handle(set_mta) == [b"\xff"]
    assert slave.handle(bytes((0xF0, 62)) + data) == [b"\xff"]  # DOWNLOAD of MAX_CTO - 2 bytes
    assert memory.read(address, 62) == data
    reply = slave.handle(bytes((0xF4, 63, 0, 0)) + struct.pack("<I", address))  # SHORT_UPLOAD of 63
    assert reply == [b"\xff" + data + memory.read(address + 62, 1)]
    assert slave.handle(set_mta) == [b"\xff"]
    assert slave.handle(bytes((0xF5, 62))) == [b"\xff" + data]  # UPLOAD: one frame
    assert slave.handle(bytes((0xF4, 64, 0, 0)) + struct.pack("<I", address))[0][:2] == b"\xfe\x22"


def test_fd_slave_accepts_a_command_padded_to_64_bytes() -> None:
    slave = _fd_slave()
    assert slave.handle(b"\xfd".ljust(64, b"\xaa"))[0][0] == 0xFF  # GET_STATUS, padded
    assert slave.handle(b"\xfd".ljust(65, b"\xaa"))[0][:2] == b"\xfe\x21"


def test_fd_slave_packs_an_odt_up_to_max_dto() -> None:
    slave = _fd_slave()
    memory = slave.ecu.memory
    names = (*SIGNALS_SW2, LOOP_COUNTER)
    for command in (b"\xd6", b"\xd5\x00\x01\x00", b"\xd4\x00\x00\x00\x01", bytes((0xD3, 0, 0, 0, 0, len(names))),
                    b"\xe2\x00\x00\x00\x00\x00"):
        assert slave.handle(command) == [b"\xff"], command
    for name in names:
        symbol = memory.symbol(name)
        assert slave.handle(bytes((0xE1, 0xFF, symbol.size, 0)) + struct.pack("<I", symbol.address)) == [b"\xff"]
    assert slave.handle(b"\xe0\x10\x00\x00\x00\x00\x01\x00") == [b"\xff"]  # timestamps, event 0
    assert slave.handle(b"\xde\x02\x00\x00") == [b"\xff\x00"]
    assert slave.handle(b"\xdd\x01") == [b"\xff"]
    frames = slave.sample((0,))
    assert len(frames) == 1 and len(frames[0]) == 1 + 4 + 4 * 7  # PID, timestamp, 7 x 4 bytes
    assert frames[0][5:9] == memory.read(memory.symbol(HW).address, 4)


def test_fd_slave_refuses_an_odt_beyond_max_dto() -> None:
    slave = XcpSlave(SimulatedEcu(), max_cto=64, max_dto=16)
    slave.handle(b"\xff\x00")
    address = slave.ecu.memory.symbol(HW).address
    for command in (b"\xd6", b"\xd5\x00\x01\x00", b"\xd4\x00\x00\x00\x01", b"\xd3\x00\x00\x00\x00\x04",
                    b"\xe2\x00\x00\x00\x00\x00"):
        slave.handle(command)
    answers = [slave.handle(b"\xe1\xff\x04\x00" + struct.pack("<I", address + 4 * i))[0] for i in range(4)]
    assert answers[:3] == [b"\xff"] * 3 and answers[3][:2] == b"\xfe\x2a"  # 1 + 16 > 16: ERR_DAQ_CONFIG


# -- the A2L ----------------------------------------------------------------------------------


def test_a2l_describes_can_fd(tmp_path) -> None:
    ecu = SimulatedEcu()
    fmt = CanFrameFormat.can_fd(data_bitrate=4_000_000, max_dlc_required=True)
    path = write_a2l(ecu, tmp_path / "fd.a2l", frame_format=fmt, max_cto=64, max_dto=64)
    session = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    sys.excepthook, sys.displayhook = _hooks
    module = session.query(a2l_model.Module).first()
    (xcp,) = [entry["XCP"] for entry in session.parse_ifdata(module.if_data) if "XCP" in entry]
    blocks = {key: value for part in xcp for key, value in part.items()}
    assert blocks["PROTOCOL_LAYER"][8:10] == [64, 64]
    assert blocks["DAQ"][8] == 63  # MAX_ODT_ENTRY_SIZE_DAQ follows MAX_DTO
    can_params = blocks["XCP_ON_CAN"][0][1]
    fd_block = can_params["CAN_FD"]
    fd_options = fd_block[0] if isinstance(fd_block, list) else fd_block
    assert fd_options["MAX_DLC"] == 64
    assert fd_options["CAN_FD_DATA_TRANSFER_BAUDRATE"] == 4_000_000
    assert "MAX_DLC_REQUIRED" in fd_options


def test_classic_a2l_has_no_can_fd_block() -> None:
    text = render_a2l(SimulatedEcu())
    assert "/begin CAN_FD" not in text and " 8 8 BYTE_ORDER_MSB_LAST" in text


# -- pyxcp over CAN FD ------------------------------------------------------------------------


class _Samples(DaqOnlinePolicy):
    def __init__(self, daq_lists: list[DaqList]) -> None:
        super().__init__(daq_lists)
        self.samples: list[tuple[int, list[float]]] = []
        self.lock = threading.Lock()

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list) -> None:
        with self.lock:
            self.samples.append((timestamp1, list(payload)))


class _FrameCounter(can.Listener):
    def __init__(self) -> None:
        self.lengths: list[int] = []
        self.fd_flags: set[tuple[bool, bool]] = set()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == 0x7E1 and msg.data and msg.data[0] < 0xFC:  # DAQ frames
            self.lengths.append(len(msg.data))
            self.fd_flags.add((msg.is_fd, msg.bitrate_switch))


def test_pyxcp_over_can_fd_writes_reads_and_streams_one_frame_per_sample(can_channel: str) -> None:
    app = create_application_from_config({
        "Transport": {"CAN": {"interface": "virtual", "channel": can_channel, "can_id_master": 0x7E0,
                              "can_id_slave": 0x7E1, "fd": True, "data_bitrate": 2_000_000}, "timeout": 2.0},
        "General": {"disable_error_handling": True},
    })
    set_application(app)
    bench = SimulatedBench(channel=can_channel, speed=50.0, frame_format=CAN_FD)
    memory = bench.ecu.memory
    names = (*SIGNALS_SW2, LOOP_COUNTER)
    policy = _Samples([DaqList("loop", 0, False, True,
                               [(n, memory.symbol(n).address, 0, memory.symbol(n).dtype) for n in names])])
    sniffer = can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False)
    counter = _FrameCounter()
    notifier = can.Notifier(sniffer, [counter])
    bench.start()
    bus = can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False)
    master = Master("can", config=app, policy=policy, transport_layer_interface=bus)
    previous = sys.getswitchinterval()
    sys.setswitchinterval(0.001)
    try:
        master.transport.connect()
        master.connect()
        assert (master.slaveProperties.maxCto, master.slaveProperties.maxDto) == (64, 64)
        p_gain = memory.symbol(P_GAIN).address
        master.setMta(p_gain)
        master.download(struct.pack("<f", 1.75))
        assert struct.unpack("<f", master.shortUpload(4, p_gain))[0] == 1.75
        address = memory.calibration_range[0] + 0x200
        data = bytes((13 * i + 5) & 0xFF for i in range(100))
        master.getCommModeInfo()
        master.push(address, 0, data)
        master.setMta(address)
        assert master.fetch(len(data)) == data
        policy.setup()
        policy.start()
        count = 1000  # 10 s simulated
        deadline = time.monotonic() + WAIT_LIMIT_S
        while True:
            with policy.lock:
                got = len(policy.samples)
            if got >= count:
                break
            assert time.monotonic() < deadline, f"only {got} of {count} samples"
            time.sleep(0.05)
        master.startStopSynch(0)
    finally:
        sys.setswitchinterval(previous)
        master.close()
        bus.shutdown()
        bench.stop()
        notifier.stop()
        sniffer.shutdown()
    assert bench.status().error is None
    with policy.lock:
        samples = list(policy.samples)
    column = {header[0]: i for i, header in enumerate(policy.daq_lists[0].headers)}  # pyxcp's value order
    stamps = np.array([ts for ts, _ in samples], dtype=np.int64)
    assert np.all(np.diff(stamps) == 10_000_000)
    counts = np.array([values[column[LOOP_COUNTER]] for _, values in samples], dtype=np.int64)
    assert np.all(np.diff(counts) == 1)
    assert len(counter.lengths) >= len(samples)
    assert set(counter.lengths) == {48}  # PID + timestamp + 7 x 4 bytes = 33 -> one 48-byte frame per sample
    assert counter.fd_flags == {(True, True)}
    assert all(10.0 < values[column[HW]] < 30.0 for _, values in samples)  # Hw around the 19 % work point
    assert all(abs(values[column["nEng"]] - 1750.0) < 1e-3 for _, values in samples)


def test_a_paused_bench_holds_its_clock_and_answers_commands(can_channel: str) -> None:
    with SimulatedBench(channel=can_channel, speed=0, frame_format=CAN_FD) as bench:
        master = can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False)
        try:
            with bench.paused():
                held = bench.status().sim_time_s
                master.send(can.Message(arbitration_id=0x7E0, is_extended_id=False, data=b"\xff\x00", is_fd=True))
                reply = master.recv(2.0)
                time.sleep(0.05)
                assert bench.status().sim_time_s == held  # as fast as possible, yet no tick
            deadline = time.monotonic() + 5.0
            while bench.status().sim_time_s <= held and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            master.shutdown()
    assert reply is not None and reply.data[0] == 0xFF and reply.data[3] == 64  # CONNECT: MAX_CTO 64
    assert bench.status().sim_time_s > held
