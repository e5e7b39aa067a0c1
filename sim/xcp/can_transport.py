"""XCP on CAN framing for the slave side, on any python-can bus.

XCP on CAN has no header: one CAN frame carries one XCP packet. The master sends
commands on ``can_id_master``; the slave answers (RES/ERR/EV) and sends DAQ DTOs on
``can_id_slave``. Frames are sent with the packet's own length (no padding to 8):
pyxcp trims to the frame length, and padded block-mode UPLOAD frames would add
bytes to the data it returns.

The slave's bus must be drained: python-can's ``virtual`` bus queues every frame a
peer sends until someone reads it, so :meth:`CanSlaveTransport.receive` is called
on every ECU tick by the runner.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from dataclasses import dataclass

import can

_LOG = logging.getLogger(__name__)

CAN_EXTENDED_FLAG = 0x8000_0000
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFF_FFFF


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
    """

    def __init__(self, bus: can.BusABC, ids: CanIds, *, send_timeout_s: float = 0.5) -> None:
        self.bus = bus
        self.ids = ids
        self.send_timeout_s = send_timeout_s
        self.counters = TransportCounters()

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
        """Send one XCP packet (1..8 bytes) on the slave identifier."""
        message = can.Message(
            arbitration_id=self.ids.slave,
            is_extended_id=self.ids.extended,
            data=payload,
            dlc=len(payload),
        )
        try:
            self.bus.send(message, timeout=self.send_timeout_s)
        except can.CanError as exc:
            self.counters.send_errors += 1
            _LOG.warning("XCP slave could not send %s: %s", payload.hex(" "), exc)
        else:
            self.counters.sent += 1

    def send_all(self, payloads: Iterable[bytes]) -> None:
        """Send packets in order."""
        for payload in payloads:
            self.send(payload)
