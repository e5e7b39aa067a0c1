"""The simulator on XCP on Ethernet in its own process: pyxcp and a bare master against it.

Every test starts ``python -m sim --eth PROTO:127.0.0.1:0`` in a subprocess (two
processes, as on a bench) and talks to it over 127.0.0.1 only.
"""

from __future__ import annotations

import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from sim.__main__ import main as sim_main
from sim.ecu import SimulatedEcu
from tests.sim_eth_support import (
    CONNECT,
    GET_STATUS,
    PID_RES,
    RawXcpEth,
    counter_samples,
    set_mta,
    sim_command,
    sim_env,
    sim_process,
)

_hook = sys.excepthook
from pyxcp.config import create_application_from_config, set_application  # noqa: E402
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy  # noqa: E402
from pyxcp.master import Master  # noqa: E402

sys.excepthook = _hook

PROTOCOLS = ("udp", "tcp")
HW, CH = "sVcAesHw_X_ThrTar", "sVcAesCh_X_ThrPosnTar"
LOOP_COUNTER, FAST_COUNTER = "OsTsk_ctr_LoopTask", "OsTsk_ctr_1ms"
P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"
MEMORY = SimulatedEcu().memory  # the default configuration's memory map, as the subprocess has it
WAIT_LIMIT_S = 120.0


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
            assert time.monotonic() < deadline, f"only {len(self.of_list(number))} of {count} samples"
            time.sleep(0.05)


def _entry(name: str) -> tuple[str, int, int, str]:
    symbol = MEMORY.symbol(name)
    return (name, symbol.address, 0, symbol.dtype)


@contextmanager
def pyxcp_master(protocol: str, port: int, make_policy: Callable[[], Recorder] | None = None) -> Iterator[Master]:
    """A pyxcp master on the simulator; the policy is made after the application is set
    (made before, pyxcp would build its own application from sys.argv)."""
    app = create_application_from_config(
        {"Transport": {"Eth": {"host": "127.0.0.1", "port": port, "protocol": protocol.upper()}, "timeout": 2.0},
         "General": {"disable_error_handling": True}}
    )  # fmt: skip
    set_application(app)
    master = Master("eth", config=app, policy=make_policy() if make_policy else None)
    try:
        master.transport.connect()
        master.connect()
        yield master
    finally:
        master.close()


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_pyxcp_connects_writes_and_reads_back(tmp_path, protocol: str) -> None:
    with sim_process(tmp_path, protocol) as sim, pyxcp_master(protocol, sim.port) as master:
        assert master.slaveProperties.maxCto == 8 and master.slaveProperties.byteOrder == "INTEL"
        assert master.identifier(0) == "benchctl simulated ECU"
        address = MEMORY.symbol(P_GAIN).address
        master.setMta(address)
        master.download(struct.pack("<f", 1.375))
        assert struct.unpack("<f", master.shortUpload(4, address))[0] == 1.375
        master.getCommModeInfo()
        block = bytes(range(40))
        scratch = MEMORY.calibration_range[0] + 0x200
        master.push(scratch, 0, block)  # a master-block DOWNLOAD over several packets
        master.setMta(scratch)
        assert master.fetch(len(block)) == block  # a slave-block UPLOAD
        assert master.getStatus().sessionStatus.daqRunning is False


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_pyxcp_daq_with_timestamps(tmp_path, protocol: str) -> None:
    count = 300
    daq = [DaqList("loop", 0, False, True, [_entry(HW), _entry(CH)]),
           DaqList("counter", 0, False, True, [_entry(LOOP_COUNTER)]),
           DaqList("fast", 1, False, True, [_entry(FAST_COUNTER)])]  # fmt: skip
    made: list[Recorder] = []

    def make() -> Recorder:
        made.append(Recorder(daq))
        return made[0]

    with sim_process(tmp_path, protocol, args=("--speed", "10")) as sim, pyxcp_master(protocol, sim.port, make):
        (recorder,) = made
        recorder.setup()
        recorder.start()
        recorder.wait_for(1, count)
        recorder.wait_for(2, count)
        recorder.stop()
    for number, period_ns in ((1, 10_000_000), (2, 1_000_000)):
        samples = recorder.of_list(number)
        steps = np.diff([ts for ts, _ in samples])
        assert steps.min() == steps.max() == period_ns, f"list {number}: steps {np.unique(steps)[:5]}"
        assert np.all(np.diff([values[0] for _, values in samples]) == 1)
    loop = recorder.of_list(0)
    assert len(loop) >= count - 5 and all(np.isfinite(values).all() for _, values in loop)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_ctr_counts_every_slave_packet(tmp_path, protocol: str) -> None:
    with sim_process(tmp_path, protocol, args=("--speed", "20")) as sim:
        client = RawXcpEth(protocol, sim.port)
        try:
            connect = client.command(CONNECT)
            assert connect.data[0] == PID_RES and connect.data[3] == 8  # MAX_CTO
            for _ in range(5):
                assert client.command(GET_STATUS).data[0] == PID_RES
            client.start_counter_daq(MEMORY.symbol(LOOP_COUNTER).address)
            client.collect(0.5)
        finally:
            client.close()
    ctrs = [p.ctr for p in client.packets]
    assert ctrs == list(range(len(ctrs))), "the slave's CTR counts from 0 without a gap"
    samples = counter_samples(client.daq())
    assert len(samples) > 20
    assert np.all(np.diff([c for _, c in samples]) == 1)
    assert np.all(np.diff([ts for ts, _ in samples]) == 10_000)


def test_udp_packs_packets_sent_together_into_one_datagram(tmp_path) -> None:
    with sim_process(tmp_path, "udp") as sim:
        client = RawXcpEth("udp", sim.port)
        try:
            client.command(CONNECT)
            assert client.command(set_mta(MEMORY.symbol(P_GAIN).address)).data[0] == PID_RES
            client.send(bytes((0xF5, 40)))  # UPLOAD 40 bytes: slave block mode, 6 answer packets at once
            client.collect(0.5)
        finally:
            client.close()
    blocks = [p for p in client.packets if p.data[0] == PID_RES][2:]
    assert len(blocks) == 6 and len({p.datagram for p in blocks}) == 1, "one send, one datagram"
    assert b"".join(p.data[1:] for p in blocks)[:4] == MEMORY.read(MEMORY.symbol(P_GAIN).address, 4)
    assert [p.ctr for p in client.packets] == list(range(8))


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a2l_names_the_ethernet_transport(tmp_path, protocol: str) -> None:
    a2l = tmp_path / "sim.a2l"
    with sim_process(tmp_path, protocol, args=("--a2l", str(a2l))) as sim:
        text = a2l.read_text(encoding="latin-1")
        assert str(a2l) in sim.ready_line
    block = "XCP_ON_UDP_IP" if protocol == "udp" else "XCP_ON_TCP_IP"
    assert f'/begin {block} 0x0100 {sim.port} ADDRESS "127.0.0.1"' in text
    assert "XCP_ON_CAN 0x0100" not in text
    from benchctl.ecu.a2l import load_a2l

    description = load_a2l(a2l)
    assert {event.name for event in description.events} == {"10ms", "1ms"}
    assert description.symbols[P_GAIN].address == MEMORY.symbol(P_GAIN).address


@pytest.mark.parametrize(
    ("args", "message"),
    [(["--eth", "udp:127.0.0.1"], "udp:HOST:PORT"), (["--eth", "sctp:127.0.0.1:1"], "udp:HOST:PORT"),
     (["--eth", "udp:127.0.0.1:70000"], "out of range"), (["--eth", "udp:127.0.0.1:0", "--channel", "x"], "not allowed")],
)  # fmt: skip
def test_bad_eth_arguments_exit_2(args: list[str], message: str, capsys) -> None:
    try:
        code = sim_main(args)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    assert message in capsys.readouterr().err


def test_a_port_in_use_exits_1(tmp_path) -> None:
    with sim_process(tmp_path, "tcp") as sim:
        done = subprocess.run(sim_command("--eth", f"tcp:127.0.0.1:{sim.port}"), capture_output=True, text=True,
                              env=sim_env(), timeout=120)  # fmt: skip
    assert done.returncode == 1
    assert f"tcp:127.0.0.1:{sim.port}" in done.stderr and done.stderr.count("\n") == 1


def test_tcp_a_new_connection_replaces_the_old(tmp_path) -> None:
    with sim_process(tmp_path, "tcp") as sim:
        first = RawXcpEth("tcp", sim.port)
        try:
            assert first.command(CONNECT).ctr == 0
            assert first.command(GET_STATUS).ctr == 1
            second = RawXcpEth("tcp", sim.port)  # a master reconnecting without closing its old socket
            try:
                answer = second.command(CONNECT)
            finally:
                second.close()
            first.collect(0.3)
        finally:
            first.close()
    assert answer.data[0] == PID_RES and answer.ctr == 0  # the counter restarts per connection
    assert first.closed_by_peer
