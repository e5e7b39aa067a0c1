"""What the runner needs of a slave transport (CAN, Ethernet): a structural type."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol

from sim.xcp.can_transport import TransportCounters


class SlaveTransport(Protocol):
    """Receives XCP command packets and sends XCP packets.

    :class:`sim.xcp.can_transport.CanSlaveTransport` and
    :class:`sim.xcp.eth_transport.EthSlaveTransport` are two. A transport may also
    offer ``lose(payloads)`` (packets lost on the way still counted, e.g. the
    Ethernet CTR) and ``reset()`` (the ECU rebooted); the runner uses them when
    present.
    """

    @property
    def counters(self) -> TransportCounters: ...

    def receive(self, timeout_s: float = 0.0) -> bytes | None: ...

    def send(self, payload: bytes) -> None: ...

    def send_all(self, payloads: Iterable[bytes]) -> None: ...
