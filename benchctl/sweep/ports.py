"""The small interfaces through which the sweep reaches the ECU.

:class:`~benchctl.ecu.session.EcuSession` implements :class:`EcuPort` for the bench
and, in a dry run, for the simulator (over XCP on a virtual CAN bus), so the sweep has
one code path; mypy checks that it does (``benchctl/sweep/wiring.py`` passes a session
where a port is expected). Tests implement it with a fake.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np


class DaqBlockLike(Protocol):
    """A block of DAQ samples in ECU time."""

    @property
    def ecu_time_s(self) -> np.ndarray: ...
    @property
    def values(self) -> Mapping[str, np.ndarray]: ...
    @property
    def lost_samples(self) -> int: ...


class WriteRecordLike(Protocol):
    """One verified calibration write."""

    @property
    def name(self) -> str: ...
    @property
    def physical(self) -> float: ...
    @property
    def raw_value(self) -> int | float: ...
    @property
    def ecu_time_s(self) -> float | None: ...


class LinkStatsLike(Protocol):
    """Counts of the link's recoveries (``timeouts``, ``repeats``, ``resyncs``, ``reconnects``)."""

    def to_dict(self) -> dict[str, int]: ...


class ReconnectLike(Protocol):
    """What a reconnection found."""

    @property
    def reset_detected(self) -> bool: ...


class DaqStreamPort(Protocol):
    """A running DAQ stream."""

    def stop(self) -> None:
        """Stop DAQ and deliver the last block; idempotent."""


class EcuPort(Protocol):
    """What the sweep needs from an ECU."""

    on_write: Callable[[Any], None] | None
    """Called with every write record (the session's hook; the sweep sets it)."""

    @property
    def on_link_event(self) -> Callable[[str], None] | None:
        """Called with one line per timeout, repeat, resync and reconnect."""

    @on_link_event.setter
    def on_link_event(self, hook: Callable[[str], None] | None) -> None: ...

    @property
    def link_stats(self) -> LinkStatsLike:
        """The link's recovery counts so far."""

    def reconnect(self, timeout_s: float) -> ReconnectLike:
        """Re-establish the session within ``timeout_s``; raise when it cannot."""

    def read(self, name: str) -> float:
        """Physical value of a calibration or measurement."""

    def write(self, name: str, value: float) -> WriteRecordLike:
        """Write a calibration (limits enforced, read back and verified)."""

    def restore(self) -> Sequence[WriteRecordLike]:
        """Write back every original value and verify; SafeStateError when it cannot."""

    def unit(self, name: str) -> str:
        """Physical unit of a symbol."""

    def identity(self) -> Mapping[str, str | None]:
        """What identifies the ECU (``id``: its GET_ID text; ``epk``), for the results."""

    def start_daq(
        self, signals: Sequence[str], event: int | str, sink: Callable[[Any], None]
    ) -> DaqStreamPort:
        """Stream ``signals`` on ``event``; ``sink`` receives blocks on one thread."""
