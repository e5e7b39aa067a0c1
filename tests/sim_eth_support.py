"""Helpers for the tests against ``python -m sim --eth`` in a subprocess (127.0.0.1 only).

:func:`sim_process` starts the simulator, waits for its ready line and always
terminates it. :class:`RawXcpEth` is a minimal XCP-on-Ethernet master that shows the
wire as it is: every packet with its CTR and its arrival time.
"""

from __future__ import annotations

import os
import queue
import re
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
READY = re.compile(r"^sim: serving XCP on (udp|tcp):([\d.]+):(\d+) ")
HEADER = struct.Struct("<HH")
START_LIMIT_S = 60.0  # generous: the machine is shared

# Command packets (ASAM XCP), Intel byte order.
CONNECT = bytes((0xFF, 0x00))
DISCONNECT = bytes((0xFE,))
GET_STATUS = bytes((0xFD,))
GET_DAQ_CLOCK = bytes((0xDC,))
FREE_DAQ = bytes((0xD6,))
PID_RES, PID_ERR = 0xFF, 0xFE
ERR_CMD_BUSY, ERR_OUT_OF_RANGE = 0x10, 0x22


def short_upload(address: int, length: int) -> bytes:
    return struct.pack("<BBBBI", 0xF4, length, 0, 0, address)


def set_mta(address: int) -> bytes:
    return struct.pack("<BBBBI", 0xF6, 0, 0, 0, address)


def download(data: bytes) -> bytes:
    return bytes((0xF0, len(data))) + data


@dataclass
class SimProcess:
    """A running ``python -m sim --eth`` and what it printed."""

    process: subprocess.Popen[str]
    protocol: str
    port: int
    ready_line: str
    lines: queue.Queue[str] = field(default_factory=queue.Queue)
    seen: list[str] = field(default_factory=list)

    def wait_for(self, pattern: str, limit_s: float = 30.0) -> str:
        """The first stdout line (since start) matching ``pattern``."""
        deadline = time.monotonic() + limit_s
        regex = re.compile(pattern)
        while True:
            for line in self.seen:
                if regex.search(line):
                    return line
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"no line matching {pattern!r}; saw {self.seen}"
            try:
                self.seen.append(self.lines.get(timeout=min(remaining, 0.5)))
            except queue.Empty:
                assert self.process.poll() is None, f"simulator exited ({self.process.returncode}): {self.seen}"

    def stop(self) -> list[str]:
        """Terminate it (SIGTERM) and return every stdout line."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        time.sleep(0.1)
        while not self.lines.empty():
            self.seen.append(self.lines.get())
        return self.seen


def sim_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "sim", *args]


def sim_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@contextmanager
def sim_process(
    tmp_path: Path, protocol: str = "udp", *, config: dict | None = None, args: tuple[str, ...] = ()
) -> Iterator[SimProcess]:
    """``python -m sim --eth PROTO:127.0.0.1:0 [--config FILE] ARGS`` until the block ends."""
    command = ["--eth", f"{protocol}:127.0.0.1:0", *args]
    if config is not None:
        path = tmp_path / f"sim-{protocol}.yaml"
        path.write_text(yaml.safe_dump(config), encoding="utf-8")
        command += ["--config", str(path)]
    process = subprocess.Popen(
        sim_command(*command), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=sim_env(), cwd=ROOT
    )
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert process.stdout is not None
        for line in process.stdout:
            lines.put(line.rstrip("\n"))

    threading.Thread(target=pump, daemon=True).start()
    sim = None
    try:
        deadline = time.monotonic() + START_LIMIT_S
        while sim is None:
            try:
                line = lines.get(timeout=0.5)
            except queue.Empty:
                if process.poll() is not None:
                    raise AssertionError(f"simulator exited {process.returncode}: {process.stderr.read()}") from None
                assert time.monotonic() < deadline, "simulator never printed its ready line"
                continue
            match = READY.match(line)
            if match:
                sim = SimProcess(process, match.group(1), int(match.group(3)), line, lines, [line])
        yield sim
    finally:
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for pipe in (process.stdout, process.stderr):
            if pipe is not None:
                pipe.close()


@dataclass(frozen=True)
class Packet:
    """One XCP packet from the slave, with its CTR and arrival (monotonic seconds)."""

    ctr: int
    data: bytes
    arrival_s: float
    datagram: int  # UDP: index of the datagram it came in

    @property
    def is_answer(self) -> bool:
        return self.data[0] in (PID_RES, PID_ERR)


class RawXcpEth:
    """A bare XCP-on-Ethernet master: frames commands, keeps every packet received."""

    def __init__(self, protocol: str, port: int) -> None:
        self.protocol = protocol
        kind = socket.SOCK_DGRAM if protocol == "udp" else socket.SOCK_STREAM
        self.sock = socket.socket(socket.AF_INET, kind)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.connect(("127.0.0.1", port))
        self.ctr = 0
        self.packets: list[Packet] = []
        self._stream = bytearray()
        self._datagrams = 0
        self._read = 0  # packets consumed by next_answer
        self.closed_by_peer = False

    def close(self) -> None:
        self.sock.close()

    def send(self, packet: bytes) -> None:
        self.sock.sendall(HEADER.pack(len(packet), self.ctr) + packet)
        self.ctr = (self.ctr + 1) & 0xFFFF

    def pump(self, timeout_s: float) -> None:
        """Read whatever arrives within ``timeout_s`` (every datagram already waiting, on UDP)."""
        ready, _, _ = select.select([self.sock], [], [], timeout_s)
        if not ready:
            return
        while True:
            try:
                data = self.sock.recv(65536, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return
            except ConnectionError:
                data = b""
            if not data and self.protocol == "tcp":
                self.closed_by_peer = True
                return
            self._parse(data, time.monotonic())
            if self.protocol == "tcp":
                return

    def _parse(self, data: bytes, now: float) -> None:
        buffer = self._stream if self.protocol == "tcp" else bytearray(data)
        if self.protocol == "tcp":
            buffer += data
        offset = 0
        while len(buffer) - offset >= HEADER.size:
            length, ctr = HEADER.unpack_from(buffer, offset)
            if offset + HEADER.size + length > len(buffer):
                break
            body = bytes(buffer[offset + HEADER.size : offset + HEADER.size + length])
            self.packets.append(Packet(ctr, body, now, self._datagrams))
            offset += HEADER.size + length
        del buffer[:offset]
        assert self.protocol == "tcp" or not buffer, "a UDP datagram ended inside a packet"
        self._datagrams += 1

    def next_answer(self, timeout_s: float = 5.0) -> Packet | None:
        """The next RES/ERR not returned before, or None within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            for index in range(self._read, len(self.packets)):
                if self.packets[index].is_answer:
                    self._read = index + 1
                    return self.packets[index]
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self.closed_by_peer:
                return None
            self.pump(min(remaining, 0.05))

    def command(self, packet: bytes, timeout_s: float = 5.0) -> Packet:
        """Send and return the answer (which must come)."""
        self.send(packet)
        answer = self.next_answer(timeout_s)
        assert answer is not None, f"no answer to {packet.hex(' ')}"
        return answer

    def daq(self) -> list[Packet]:
        """DAQ packets received so far."""
        return [p for p in self.packets if not p.is_answer]

    def collect(self, duration_s: float) -> None:
        deadline = time.monotonic() + duration_s
        while (remaining := deadline - time.monotonic()) > 0:
            self.pump(min(remaining, 0.05))

    def start_counter_daq(self, address: int, event: int = 0) -> None:
        """One DAQ list, one ODT: timestamp + the low 16 bits of a U32 counter at ``address``."""
        steps = [
            FREE_DAQ,
            struct.pack("<BBH", 0xD5, 0, 1),  # ALLOC_DAQ 1
            struct.pack("<BBHB", 0xD4, 0, 0, 1),  # ALLOC_ODT list 0: 1
            struct.pack("<BBHBB", 0xD3, 0, 0, 0, 1),  # ALLOC_ODT_ENTRY list 0 odt 0: 1
            struct.pack("<BBHBB", 0xE2, 0, 0, 0, 0),  # SET_DAQ_PTR 0 0 0
            struct.pack("<BBBBI", 0xE1, 0xFF, 2, 0, address),  # WRITE_DAQ 2 bytes
            struct.pack("<BBHHBB", 0xE0, 0x10, 0, event, 1, 0),  # SET_DAQ_LIST_MODE timestamp
            struct.pack("<BBH", 0xDE, 1, 0),  # START_STOP_DAQ_LIST start list 0
        ]
        for step in steps:
            answer = self.command(step)
            assert answer.data[0] == PID_RES, f"{step.hex(' ')} -> {answer.data.hex(' ')}"


def counter_samples(packets: list[Packet]) -> list[tuple[int, int]]:
    """(timestamp in us, 16-bit counter) of the DAQ packets of :meth:`RawXcpEth.start_counter_daq`."""
    return [struct.unpack_from("<IH", p.data, 1) for p in packets]
