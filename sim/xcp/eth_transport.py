"""XCP on Ethernet (UDP or TCP) for the slave side.

ASAM XCP on Ethernet frames every XCP packet as ``LEN (u16) CTR (u16) packet``,
little-endian; LEN is the packet's length, CTR counts the sender's packets (the
slave's counter starts at 0 and wraps at 2**16; the master's is read and ignored).
Over UDP one datagram may carry several packets: the slave packs the packets of one
:meth:`EthSlaveTransport.send_all` into datagrams of at most ``max_datagram_bytes``
and answers the address the last command came from. Over TCP the packets are a
stream; the slave serves one master connection at a time (a new one replaces it).

The interface is the one :class:`sim.xcp.can_transport.CanSlaveTransport` offers the
runner - :meth:`receive`, :meth:`send`, :meth:`send_all`, ``counters`` - plus what
fault injection needs: :meth:`lose` (a packet lost on the way still takes its CTR, so
the master sees the gap) and :meth:`reset` (an ECU reboot: the counter restarts and a
TCP connection is closed). Only addresses on this machine are used by the tests; the
transport itself binds whatever it is given.
"""

from __future__ import annotations

import logging
import re
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from sim.xcp.can_transport import TransportCounters
from sim.xcp.constants import MAX_CTO, MAX_DTO

_LOG = logging.getLogger(__name__)

HEADER = struct.Struct("<HH")
MAX_UDP_DATAGRAM_BYTES = 1472  # an Ethernet MTU of 1500 minus IP and UDP headers
_RECV_BYTES = 65536
_ENDPOINT = re.compile(r"^(udp|tcp):(.+):(\d{1,5})$")


@dataclass(frozen=True)
class EthEndpoint:
    """Where an XCP-on-Ethernet slave listens.

    Attributes
    ----------
    protocol : {"udp", "tcp"}
    host : str
        Address to bind (the tests use 127.0.0.1 only).
    port : int
        Port; 0 lets the system pick a free one.
    """

    protocol: Literal["udp", "tcp"]
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.protocol}:{self.host}:{self.port}"


def parse_endpoint(text: str) -> EthEndpoint:
    """Parse ``udp:HOST:PORT`` or ``tcp:HOST:PORT``.

    Raises
    ------
    ValueError
        If the text is not of that form or the port is above 65535.
    """
    match = _ENDPOINT.match(text.strip())
    if not match:
        raise ValueError(f"--eth expects udp:HOST:PORT or tcp:HOST:PORT, not {text!r}")
    protocol, host, port = match.group(1), match.group(2), int(match.group(3))
    if port > 65535:
        raise ValueError(f"port {port} out of range 0..65535")
    return EthEndpoint("udp" if protocol == "udp" else "tcp", host, port)


@dataclass
class EthCounters(TransportCounters):
    """Packet counters of an Ethernet transport (``lost``: counted but not sent, by a fault)."""

    lost: int = 0
    connections: int = 0


class EthSlaveTransport:
    """Receive XCP commands and send XCP packets over UDP or TCP.

    The socket is bound when the object is created, so :attr:`endpoint` carries the
    real port at once.

    Parameters
    ----------
    endpoint : EthEndpoint
        Where to listen.
    max_cto, max_dto : int
        Packet sizes the slave announces on this transport.
    send_timeout_s : float
        TCP: a send that cannot complete in time closes the connection (the stream
        would be corrupt otherwise).
    max_datagram_bytes : int
        UDP: packets of one :meth:`send_all` are packed into datagrams up to this size.

    Raises
    ------
    OSError
        If the socket cannot be bound.
    """

    def __init__(
        self,
        endpoint: EthEndpoint,
        *,
        max_cto: int = MAX_CTO,
        max_dto: int = MAX_DTO,
        send_timeout_s: float = 0.5,
        max_datagram_bytes: int = MAX_UDP_DATAGRAM_BYTES,
    ) -> None:
        self.max_cto = max_cto
        self.max_dto = max_dto
        self.send_timeout_s = send_timeout_s
        self.max_datagram_bytes = max_datagram_bytes
        self.counters = EthCounters()
        self.ctr = 0
        self._udp = endpoint.protocol == "udp"
        kind = socket.SOCK_DGRAM if self._udp else socket.SOCK_STREAM
        self._sock = socket.socket(socket.AF_INET, kind)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind((endpoint.host, endpoint.port))
            if not self._udp:
                self._sock.listen(1)
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        host, port = self._sock.getsockname()[:2]
        self.endpoint = EthEndpoint(endpoint.protocol, host, port)
        self._peer: tuple[str, int] | None = None  # UDP: where the last command came from
        self._client: socket.socket | None = None  # TCP: the master's connection
        self._stream = bytearray()
        self._packets: deque[bytes] = deque()

    # -- receiving -------------------------------------------------------------------
    def _parse(self, buffer: bytearray) -> None:
        """Move every complete packet from ``buffer`` to the queue (TCP keeps the rest)."""
        offset = 0
        while len(buffer) - offset >= HEADER.size:
            length, _ctr = HEADER.unpack_from(buffer, offset)
            end = offset + HEADER.size + length
            if end > len(buffer):
                break
            self._packets.append(bytes(buffer[offset + HEADER.size : end]))
            offset = end
        del buffer[:offset]

    def _readable(self, timeout_s: float) -> socket.socket | None:
        """The socket to read from next: a TCP client first, the listener for a new connection."""
        sockets = [self._sock] if self._client is None else [self._client, self._sock]
        ready, _, _ = select.select(sockets, [], [], max(0.0, timeout_s))
        return ready[0] if ready else None

    def _pump(self, timeout_s: float) -> None:
        """Read what arrived within ``timeout_s`` (accepting a TCP connection on the way)."""
        deadline = time.monotonic() + timeout_s
        while not self._packets:
            sock = self._readable(deadline - time.monotonic())
            if sock is None:
                return
            if self._udp:
                try:
                    data, self._peer = self._sock.recvfrom(_RECV_BYTES)
                except OSError:
                    return
                buffer = bytearray(data)
                self._parse(buffer)
                if buffer:
                    self.counters.ignored += 1
                    _LOG.warning("XCP on UDP: %d bytes of a datagram are not a whole packet", len(buffer))
            elif sock is self._sock:
                self._accept()
            else:
                self._read_stream(sock)
            if time.monotonic() >= deadline and not self._packets:
                return

    def _accept(self) -> None:
        try:
            client, _address = self._sock.accept()
        except OSError:
            return
        self._drop_client()
        client.setblocking(True)
        client.settimeout(self.send_timeout_s)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        self.ctr = 0
        self.counters.connections += 1

    def _read_stream(self, client: socket.socket) -> None:
        try:
            data = client.recv(_RECV_BYTES)
        except (BlockingIOError, TimeoutError):
            return
        except OSError:
            data = b""
        if not data:  # the master closed the connection
            self._drop_client()
            return
        self._stream += data
        self._parse(self._stream)

    def _drop_client(self) -> None:
        if self._client is not None:
            self._client.close()
        self._client = None
        self._stream.clear()

    def receive(self, timeout_s: float = 0.0) -> bytes | None:
        """Return the next command packet, or None if none arrives in ``timeout_s``."""
        if not self._packets:
            self._pump(timeout_s)
            if not self._packets and not self._udp and self._client is not None:
                self._pump(0.0)  # a TCP connection accepted just now: anything already there
        if not self._packets:
            return None
        self.counters.received += 1
        return self._packets.popleft()

    # -- sending ---------------------------------------------------------------------
    def _frame(self, payload: bytes) -> bytes:
        frame = HEADER.pack(len(payload), self.ctr) + payload
        self.ctr = (self.ctr + 1) & 0xFFFF
        return frame

    def send(self, payload: bytes) -> None:
        """Send one XCP packet."""
        self.send_all((payload,))

    def send_all(self, payloads: Iterable[bytes]) -> None:
        """Send packets in order (UDP: as few datagrams as fit ``max_datagram_bytes``)."""
        frames = [self._frame(payload) for payload in payloads]
        if not frames:
            return
        if self._udp:
            self._send_datagrams(frames)
        else:
            self._send_stream(frames)

    def _send_datagrams(self, frames: list[bytes]) -> None:
        if self._peer is None:
            self.counters.send_errors += len(frames)
            return
        datagram = bytearray()
        count = 0
        for frame in frames:
            if datagram and len(datagram) + len(frame) > self.max_datagram_bytes:
                self._send_datagram(bytes(datagram), count)
                datagram.clear()
                count = 0
            datagram += frame
            count += 1
        self._send_datagram(bytes(datagram), count)

    def _send_datagram(self, datagram: bytes, count: int) -> None:
        assert self._peer is not None
        try:
            self._sock.sendto(datagram, self._peer)
        except OSError as exc:  # a full socket buffer: the datagram is lost, as on a network
            self.counters.send_errors += count
            _LOG.debug("XCP on UDP: datagram of %d packets not sent: %s", count, exc)
        else:
            self.counters.sent += count

    def _send_stream(self, frames: list[bytes]) -> None:
        client = self._client
        if client is None:
            self.counters.send_errors += len(frames)
            return
        try:
            client.sendall(b"".join(frames))
        except OSError as exc:
            self.counters.send_errors += len(frames)
            _LOG.warning("XCP on TCP: send failed (%s), connection closed", exc)
            self._drop_client()
        else:
            self.counters.sent += len(frames)

    def lose(self, payloads: Iterable[bytes]) -> None:
        """Packets lost on the way: they take their CTR values but are not sent."""
        for payload in payloads:
            self._frame(payload)
            self.counters.lost += 1

    # -- lifecycle -------------------------------------------------------------------
    def reset(self) -> None:
        """The ECU rebooted: the counter restarts at 0, a TCP connection is closed."""
        self.ctr = 0
        self._packets.clear()
        if not self._udp:
            self._drop_client()

    def close(self) -> None:
        """Close the sockets. Idempotent."""
        self._drop_client()
        self._sock.close()

    def __enter__(self) -> EthSlaveTransport:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
