"""The small interfaces through which the sweep reaches the ECU.

:class:`~benchctl.ecu.session.EcuSession` implements :class:`EcuPort` for the bench
and, in a dry run, for the simulator (over XCP on a virtual CAN bus), so the sweep has
one code path. Tests may implement it with a fake.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np


class DaqBlockLike(Protocol):
    """A block of DAQ samples in ECU time."""

    ecu_time_s: np.ndarray
    values: dict[str, np.ndarray]
    lost_samples: int


class DaqStreamPort(Protocol):
    """A running DAQ stream."""

    def stop(self) -> None:
        """Stop DAQ and deliver the last block; idempotent."""


class EcuPort(Protocol):
    """What the sweep needs from an ECU."""

    on_write: Callable[[Any], None] | None

    def read(self, name: str) -> float:
        """Physical value of a calibration or measurement."""

    def write(self, name: str, value: float) -> Any:
        """Write a calibration (limits enforced, read back and verified)."""

    def restore(self) -> Any:
        """Write back every original value and verify; SafeStateError when it cannot."""

    def unit(self, name: str) -> str:
        """Physical unit of a symbol."""

    def start_daq(
        self, signals: Sequence[str], event: int | str, sink: Callable[[DaqBlockLike], None]
    ) -> DaqStreamPort:
        """Stream ``signals`` on ``event``; ``sink`` receives blocks on one thread."""
