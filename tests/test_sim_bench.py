"""The threaded bench runner, raw XCP-on-CAN frames through it, and the ``python -m sim`` CLI."""

from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import can
import can.interfaces.virtual
import pytest

from sim.__main__ import main
from sim.bench import SimulatedBench
from sim.config import SimConfig

REPLY_TIMEOUT_S = 5.0
SILENCE_S = 0.3


def exchange(bus: can.BusABC, frame: bytes, *, can_id: int = 0x7E0, extended: bool = False,
             reply_id: int = 0x7E1, timeout_s: float = REPLY_TIMEOUT_S) -> bytes | None:  # fmt: skip
    """Send one command frame and return the first frame on ``reply_id`` (None on timeout)."""
    bus.send(can.Message(arbitration_id=can_id, is_extended_id=extended, data=frame))
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        message = bus.recv(remaining)
        if message is not None and message.arbitration_id == reply_id and message.is_extended_id == extended:
            return bytes(message.data)
    return None


@pytest.fixture
def bench_and_bus(can_channel: str):
    bench = SimulatedBench(channel=can_channel, speed=20.0)
    bench.start()
    bus = can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False)
    yield bench, bus
    bus.shutdown()
    bench.stop()


def u16(value: int) -> bytes:
    return struct.pack("<H", value)


# -- raw frames -----------------------------------------------------------------------


def test_silent_before_connect_then_answers(bench_and_bus) -> None:
    _, bus = bench_and_bus
    assert exchange(bus, b"\xfd", timeout_s=SILENCE_S) is None
    assert exchange(bus, b"\xf5\x04", timeout_s=SILENCE_S) is None
    reply = exchange(bus, b"\xff\x00")
    assert reply is not None and reply[:4] == bytes((0xFF, 0x05, 0xC0, 8))


@pytest.mark.parametrize(
    ("setup", "frame", "expected"),
    [
        ([], b"\x42\x00", b"\xfe\x20"),  # unknown command
        ([], b"\xc0\x00\x00", b"\xfe\x20"),  # level-1 commands are not implemented
        ([], b"\xf6\x00\x00\x00", b"\xfe\x21"),  # SET_MTA truncated
        ([], b"\xf4\x02\x00", b"\xfe\x21"),  # SHORT_UPLOAD truncated
        ([b"\xd6"], b"\xd4\x00" + u16(0) + b"\x01", b"\xfe\x29"),  # ALLOC_ODT before ALLOC_DAQ
        ([b"\xd6", b"\xd5\x00" + u16(1)], b"\xde\x02" + u16(0), b"\xfe\x2a"),  # select an empty list
        ([b"\xd6"], b"\xd5\x00" + u16(300), b"\xfe\x30"),  # more lists than DAQ memory
        ([], b"\xf4\x04\x00\x00" + struct.pack("<I", 0x6000_0000 + 0x10_0000), b"\xfe\x22"),  # unmapped
    ],
)
def test_raw_error_answers(bench_and_bus, setup: list[bytes], frame: bytes, expected: bytes) -> None:
    _, bus = bench_and_bus
    assert exchange(bus, b"\xff\x00") is not None
    for step in setup:
        assert exchange(bus, step) == b"\xff"
    assert exchange(bus, frame) == expected


def test_extended_ids(can_channel: str) -> None:
    with SimulatedBench(channel=can_channel, can_id_master=0x18DA00F1, can_id_slave=0x18DAF100, extended_id=True):
        with can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False) as bus:
            assert exchange(bus, b"\xff\x00", can_id=0x7E0, reply_id=0x7E1, timeout_s=SILENCE_S) is None
            reply = exchange(bus, b"\xff\x00", can_id=0x18DA00F1, extended=True, reply_id=0x18DAF100)
            assert reply is not None and reply[0] == 0xFF


def test_calibration_write_reaches_the_loop_task(bench_and_bus) -> None:
    bench, bus = bench_and_bus
    memory = bench.ecu.memory
    amplitude = memory.symbol("cVcAesCo_X_OscrAmp")
    assert exchange(bus, b"\xff\x00") is not None
    assert exchange(bus, b"\xf6\x00\x00\x00" + struct.pack("<I", amplitude.address)) == b"\xff"
    assert exchange(bus, b"\xf0\x04" + struct.pack("<f", 2.5)) == b"\xff"
    deadline = time.monotonic() + REPLY_TIMEOUT_S
    while bench.ecu.calibration_values()["cVcAesCo_X_OscrAmp"] != 2.5:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert memory.get("cVcAesCo_X_OscrAmp") == 2.5


def test_truth_follows_the_calibration_written_over_xcp(can_channel: str) -> None:
    config = SimConfig.from_mapping({"model": "loop"})
    with SimulatedBench(config, channel=can_channel, speed=20.0) as bench:
        default_pm_deg = bench.truth().pm_deg
        p_gain = bench.ecu.memory.symbol(config.gain_calibration)
        with can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False) as bus:
            assert exchange(bus, b"\xff\x00") is not None
            assert exchange(bus, b"\xf6\x00\x00\x00" + struct.pack("<I", p_gain.address)) == b"\xff"
            assert exchange(bus, b"\xf0\x04" + struct.pack("<f", 2.0 * bench.ecu.memory.get(p_gain.name))) == b"\xff"
        live = bench.truth()
    assert live.pm_deg != pytest.approx(default_pm_deg)
    assert live.pm_deg == pytest.approx(bench.ecu.truth().pm_deg)  # stopped: the ECU itself agrees


# -- lifecycle --------------------------------------------------------------------------


def test_stop_is_idempotent_and_releases_its_bus(can_channel: str) -> None:
    bench = SimulatedBench(channel=can_channel)
    bench.start()
    assert can_channel in can.interfaces.virtual.channels
    with pytest.raises(RuntimeError):
        bench.start()
    bench.stop()
    bench.stop()
    assert can_channel not in can.interfaces.virtual.channels
    assert not bench.status().running


def test_given_bus_is_left_open(can_channel: str) -> None:
    with can.Bus(interface="virtual", channel=can_channel) as bus:
        with SimulatedBench(channel=can_channel, bus=bus) as bench:
            assert bench.status().running
        bus.send(can.Message(arbitration_id=0x123, data=b"\x01"))  # still usable


@pytest.mark.parametrize("speed", [-1.0, math.nan])
def test_bad_speed(can_channel: str, speed: float) -> None:
    with pytest.raises(ValueError, match="speed"):
        SimulatedBench(channel=can_channel, speed=speed)


@pytest.mark.parametrize(("config_lock", "argument", "locked"), [(False, None, False), (True, None, True), (True, False, False)])
def test_seed_key_setting(can_channel: str, config_lock: bool, argument: bool | None, locked: bool) -> None:
    config = SimConfig.from_mapping({"seed_key": config_lock})
    bench = SimulatedBench(config, channel=can_channel, seed_key_required=argument)
    assert bench.slave.options.seed_key_required is locked


def test_as_fast_as_possible_and_truth_while_running(can_channel: str) -> None:
    with SimulatedBench(channel=can_channel, speed=0) as bench:
        assert bench.speed == math.inf
        deadline = time.monotonic() + 60.0
        while bench.status().sim_time_s < 2.0:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        truth = bench.truth()
        status = bench.status()
    assert truth.stable and math.isfinite(truth.pm_deg)
    assert status.ticks >= 2000 and status.error is None


def test_runner_failure_is_recorded(can_channel: str, caplog: pytest.LogCaptureFixture) -> None:
    bench = SimulatedBench(channel=can_channel, speed=0)

    def broken_step() -> tuple[int, ...]:
        raise ArithmeticError("model diverged")

    bench.ecu.step = broken_step  # type: ignore[method-assign]
    bench.start()
    deadline = time.monotonic() + 30.0
    while bench.status().running:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    bench.stop()
    assert bench.status().error == "ArithmeticError: model diverged"
    assert "model diverged" in caplog.text


def test_write_a2l(can_channel: str, tmp_path: Path) -> None:
    bench = SimulatedBench(channel=can_channel, can_id_master=0x600, can_id_slave=0x601)
    path = bench.write_a2l(tmp_path / "sim.a2l")
    text = path.read_text(encoding="latin-1")
    assert "CAN_ID_MASTER 0x600" in text and "CAN_ID_SLAVE 0x601" in text
    assert text.count("/begin CHARACTERISTIC") == len(bench.ecu.memory.names("calibration"))


# -- CLI --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [("model: loopy\n", "model"), ("noise: {hww: 1}\n", "noise.hww"), ("calibration: {nope: 1}\n", "calibration.nope")],
)
def test_cli_bad_config(tmp_path: Path, capsys: pytest.CaptureFixture[str], yaml_text: str, message: str) -> None:
    config = tmp_path / "sim.yaml"
    config.write_text(yaml_text)
    assert main(["--config", str(config), "--channel", "unused"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and str(config) in err


def test_cli_bad_interface(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--interface", "no-such-interface", "--channel", "x"]) == 1
    assert capsys.readouterr().err.startswith("sim: error:")


def test_cli_runs_until_interrupted(tmp_path: Path, can_channel: str) -> None:
    a2l = tmp_path / "out.a2l"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    process = subprocess.Popen(
        [sys.executable, "-m", "sim", "--channel", can_channel, "--speed", "50", "--a2l", str(a2l)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        assert process.stdout is not None
        status_line = process.stdout.readline()
        assert "Ctrl-C to stop" in status_line and "speed 50x" in status_line
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, err
    assert "stopped after" in out and a2l.exists()
