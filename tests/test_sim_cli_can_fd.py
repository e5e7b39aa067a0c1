"""``python -m sim --can-fd`` / ``--classic-can``: the arguments build the bench a pyxcp master
connects to over that frame format (in-process: python-can's virtual bus does not cross
processes), and the status line says which."""

from __future__ import annotations

import struct
import sys

import can
import pytest

from sim.__main__ import _ready_line, build_parser, main, make_bench
from sim.config import SimConfig

_hooks = sys.excepthook, sys.displayhook
from pyxcp.config import create_application_from_config, set_application  # noqa: E402
from pyxcp.master import Master  # noqa: E402

sys.excepthook, sys.displayhook = _hooks

P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"


@pytest.mark.parametrize(("flags", "fd", "packet_bytes", "status"), [
    (["--can-fd"], True, 64, "XCP on CAN FD, MAX_DLC 64"),
    (["--classic-can"], False, 8, "XCP on classic CAN"),
    ([], False, 8, "XCP on classic CAN"),
])
def test_pyxcp_connects_over_the_frame_format_asked(can_channel: str, flags: list[str], fd: bool,
                                                    packet_bytes: int, status: str) -> None:
    args = build_parser().parse_args(["--channel", can_channel, "--speed", "20", *flags])
    bench = make_bench(args, SimConfig.default())
    assert bench.frame_format.fd is fd
    assert status in _ready_line(bench, args, None, "")
    app = create_application_from_config({
        "Transport": {"CAN": {"interface": "virtual", "channel": can_channel, "can_id_master": 0x7E0,
                              "can_id_slave": 0x7E1, "fd": fd,
                              **({"data_bitrate": 2_000_000} if fd else {})}, "timeout": 2.0},
        "General": {"disable_error_handling": True},
    })
    set_application(app)
    bench.start()
    bus = can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False, fd=fd)
    master = Master("can", config=app, transport_layer_interface=bus)
    try:
        master.transport.connect()
        master.connect()
        assert (master.slaveProperties.maxCto, master.slaveProperties.maxDto) == (packet_bytes, packet_bytes)
        address = bench.ecu.memory.symbol(P_GAIN).address
        master.setMta(address)
        master.download(struct.pack("<f", 1.25))
        assert struct.unpack("<f", master.shortUpload(4, address))[0] == 1.25
        # a whole packet in one frame: an upload of MAX_CTO - 1 bytes
        assert len(master.shortUpload(packet_bytes - 1, address)) == packet_bytes - 1
    finally:
        master.close()
        bus.shutdown()
        bench.stop()
    assert bench.status().error is None


def test_can_fd_and_classic_can_exclude_each_other(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["--channel", "x", "--can-fd", "--classic-can"])
    assert exc.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_can_fd_on_ethernet_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--eth", "udp:127.0.0.1:0", "--can-fd"])
    assert exc.value.code == 2
    assert "--can-fd is for XCP on CAN" in capsys.readouterr().err
