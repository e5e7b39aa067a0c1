"""XCP on CAN framing for the slave side, on any python-can bus.

XCP on CAN has no header: one CAN frame carries one XCP packet. The master sends
commands on ``can_id_master``; the slave answers (RES/ERR/EV) and sends DAQ DTOs on
``can_id_slave``. On classic CAN frames are sent with the packet's own length (no
padding to 8): pyxcp trims to the frame length, and padded block-mode UPLOAD frames
would add bytes to the data it returns.

On CAN FD (:class:`CanFrameFormat` with ``fd=True``) a frame carries up to 64 bytes,
but only the discrete lengths 0..8, 12, 16, 20, 24, 32, 48 and 64 exist: a packet of
another length is padded to the next one with ``padding_value`` (ASAM XCP on CAN,
"CAN FD"; AUTOSAR SRS_Can_01160). With ``max_dlc_required`` every frame is padded to
``max_dlc`` bytes. Frames are sent as FD frames with the bit-rate-switch flag (the data
phase at the data bit rate) unless ``bitrate_switch`` is off. Received commands may be
padded the same way; the slave's command processor ignores the bytes past a command.

On python-can's ``virtual`` bus the slave hands each frame to its peers' queues itself:
what ``VirtualBus.send`` does, with one new message per peer instead of a deep copy of
one (the copy was most of a DAQ frame's cost in a dry run).

The slave's bus must be drained: python-can's ``virtual`` bus queues every frame a
peer sends until someone reads it, so :meth:`CanSlaveTransport.receive` is called
on every ECU tick by the runner.
"""

from __future__ import annotations

import logging
import queue
import time
from bisect import bisect_left
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

_LOG = logging.getLogger(__name__)

CAN_EXTENDED_FLAG = 0x8000_0000
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFF_FFFF
MAX_CLASSIC_DLC_BYTES = 8
CAN_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
"""The data lengths a CAN FD frame can have (DLC 0..15), in bytes."""
MAX_FD_DLC_BYTES = CAN_FD_LENGTHS[-1]


def fd_frame_length(payload_bytes: int) -> int:
    """The shortest CAN FD data length (bytes) that holds ``payload_bytes``.

    Raises
    ------
    ValueError
        If ``payload_bytes`` is negative or more than 64.
    """
    if not 0 <= payload_bytes <= MAX_FD_DLC_BYTES:
        raise ValueError(f"a CAN FD frame carries 0..{MAX_FD_DLC_BYTES} bytes, not {payload_bytes}")
    return CAN_FD_LENGTHS[bisect_left(CAN_FD_LENGTHS, payload_bytes)]


@dataclass(frozen=True)
class CanFrameFormat:
    """How the slave frames its packets: classic CAN (the default) or CAN FD.

    Attributes
    ----------
    fd : bool
        CAN FD frames (up to 64 bytes); False: classic CAN (up to 8).
    max_dlc : int
        Longest frame in bytes (``MAX_DLC`` of the A2L's ``CAN_FD`` block): 8 on classic
        CAN, one of 8, 12, 16, 20, 24, 32, 48, 64 on CAN FD. The XCP slave's MAX_CTO and
        MAX_DTO must not exceed it.
    bitrate_switch : bool
        CAN FD: send with the bit-rate-switch flag (data phase at the data bit rate).
    max_dlc_required : bool
        Pad every frame to ``max_dlc`` bytes (else only to the next discrete length).
    padding_value : int
        The fill byte.
    data_bitrate : int
        CAN FD data-phase bit rate in bit/s (announced in the A2L only).

    Raises
    ------
    ValueError
        If ``max_dlc`` is not a frame length of the mode, or ``padding_value`` not a byte.
    """

    fd: bool = False
    max_dlc: int = MAX_CLASSIC_DLC_BYTES
    bitrate_switch: bool = True
    max_dlc_required: bool = False
    padding_value: int = 0x00
    data_bitrate: int = 2_000_000

    def __post_init__(self) -> None:
        allowed = CAN_FD_LENGTHS[8:] if self.fd else (MAX_CLASSIC_DLC_BYTES,)
        if self.max_dlc not in allowed:
            raise ValueError(f"max_dlc must be one of {', '.join(map(str, allowed))}, not {self.max_dlc}")
        if not 0 <= self.padding_value <= 0xFF:
            raise ValueError(f"padding_value must be a byte, not {self.padding_value}")
        if self.data_bitrate <= 0:
            raise ValueError(f"data_bitrate must be > 0, not {self.data_bitrate}")

    @classmethod
    def can_fd(cls, max_dlc: int = MAX_FD_DLC_BYTES, **options: object) -> CanFrameFormat:
        """CAN FD frames of up to ``max_dlc`` bytes (default 64)."""
        return cls(fd=True, max_dlc=max_dlc, **options)  # type: ignore[arg-type]

    def frame_length(self, payload_bytes: int) -> int:
        """Bytes on the wire for a packet of ``payload_bytes`` (padding included).

        Raises
        ------
        ValueError
            If the packet does not fit in one frame.
        """
        if payload_bytes > self.max_dlc:
            raise ValueError(f"{payload_bytes}-byte packet exceeds the {self.max_dlc}-byte frames")
        if self.max_dlc_required:
            return self.max_dlc
        return fd_frame_length(payload_bytes) if self.fd else payload_bytes

    def frame_data(self, payload: bytes) -> bytes:
        """``payload`` padded to its frame length."""
        length = self.frame_length(len(payload))
        return payload if length == len(payload) else payload + bytes((self.padding_value,)) * (length - len(payload))


CLASSIC_CAN = CanFrameFormat()
CAN_FD = CanFrameFormat.can_fd()


@dataclass(frozen=True)
class CanIds:
    """CAN identifiers of one XCP slave.

    Attributes
    ----------
    master : int
        Identifier of master -> slave frames (CMD), without the 29-bit flag.
    slave : int
        Identifier of slave -> master frames (RES, ERR, EV, DAQ).
    extended : bool
        29-bit identifiers.
    """

    master: int = 0x7E0
    slave: int = 0x7E1
    extended: bool = False

    def __post_init__(self) -> None:
        limit = MAX_EXTENDED_ID if self.extended else MAX_STANDARD_ID
        for name, value in (("master", self.master), ("slave", self.slave)):
            if not 0 <= value <= limit:
                raise ValueError(f"CAN id {name}=0x{value:X} out of range for {'29' if self.extended else '11'}-bit ids")
        if self.master == self.slave:
            raise ValueError("master and slave CAN ids must differ")


@dataclass
class TransportCounters:
    """Frame counters of one transport (diagnostics)."""

    received: int = 0
    ignored: int = 0
    sent: int = 0
    send_errors: int = 0


class CanSlaveTransport:
    """Receive XCP commands and send XCP packets on a python-can bus.

    Parameters
    ----------
    bus : can.BusABC
        The bus (not owned: the caller shuts it down).
    ids : CanIds
        Identifiers.
    send_timeout_s : float
        Timeout of one ``bus.send``; a frame that cannot be sent in time is counted
        and logged, never blocks the ECU forever.
    frame_format : CanFrameFormat
        Classic CAN (default) or CAN FD, padding.
    """

    def __init__(self, bus: can.BusABC, ids: CanIds, *, send_timeout_s: float = 0.5,
                 frame_format: CanFrameFormat = CLASSIC_CAN) -> None:
        self.bus = bus
        self.ids = ids
        self.send_timeout_s = send_timeout_s
        self.frame_format = frame_format
        self.counters = TransportCounters()
        self._virtual = bus if type(bus) is VirtualBus else None  # a subclass keeps its own send

    def _is_command(self, message: can.Message) -> bool:
        return (
            message.arbitration_id == self.ids.master
            and message.is_extended_id == self.ids.extended
            and not message.is_error_frame
            and not message.is_remote_frame
        )

    def receive(self, timeout_s: float = 0.0) -> bytes | None:
        """Return the next command packet, or None if none arrives in ``timeout_s``.

        Frames with other identifiers are dropped (counted in ``counters.ignored``).
        """
        deadline = time.monotonic() + timeout_s
        remaining = timeout_s
        while True:
            message = self.bus.recv(timeout=remaining)
            if message is None:
                return None
            if self._is_command(message):
                self.counters.received += 1
                return bytes(message.data)
            self.counters.ignored += 1
            remaining = max(0.0, deadline - time.monotonic())

    def send(self, payload: bytes) -> None:
        """Send one XCP packet (up to the frame format's ``max_dlc`` bytes) on the slave identifier."""
        data = self.frame_format.frame_data(payload)
        try:
            if self._virtual is not None:
                self._send_virtual(self._virtual, data)
            else:
                self.bus.send(self._message(data), timeout=self.send_timeout_s)
        except can.CanError as exc:
            self.counters.send_errors += 1
            _LOG.warning("XCP slave could not send %s: %s", payload.hex(" "), exc)
        else:
            self.counters.sent += 1

    def _message(self, data: bytes, **fields: Any) -> can.Message:
        """A frame of the slave's identifier and frame format carrying ``data`` (plus ``fields``)."""
        fmt = self.frame_format
        return can.Message(arbitration_id=self.ids.slave, is_extended_id=self.ids.extended, data=data,
                           dlc=len(data), is_fd=fmt.fd, bitrate_switch=fmt.fd and fmt.bitrate_switch, **fields)

    def _send_virtual(self, bus: VirtualBus, data: bytes) -> None:
        """``VirtualBus.send`` of one frame, a new message per peer queue instead of a deep copy."""
        bus._check_if_open()  # python-can's own check of a closed bus
        timestamp = 0.0 if bus.preserve_timestamps else time.time()  # a new message's own timestamp is 0
        all_sent = True
        for bus_queue in bus.channel:
            if bus_queue is bus.queue and not bus.receive_own_messages:
                continue
            message = self._message(data, timestamp=timestamp, channel=bus.channel_id,
                                    is_rx=bus_queue is not bus.queue)
            try:
                bus_queue.put(message, block=True, timeout=self.send_timeout_s)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")

    def send_all(self, payloads: Iterable[bytes]) -> None:
        """Send packets in order."""
        for payload in payloads:
            self.send(payload)
