"""What the sweep tells a display while it runs (the CLI implements it)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol


class PointLike(Protocol):
    """A point to measure: a plan's frequency or a planner's choice."""

    @property
    def period_s(self) -> float: ...
    @property
    def omega_rad_s(self) -> float: ...
    @property
    def amplitude(self) -> float: ...


@dataclass(frozen=True)
class PointStatus:
    """The state of the point being measured.

    Attributes
    ----------
    tuning_index, point_index : int
    point : PointLike
    state : str
        ``waiting for period``, ``settling``, ``integrating`` or ``done``.
    periods_collected : int
    live : PointEstimate or None
        Current estimate with its confidence interval.
    t_start_s : float or None
        ECU time the point's oscillator writes were made.
    """

    tuning_index: int
    point_index: int
    point: PointLike
    state: str
    periods_collected: int
    live: Any
    t_start_s: float | None


class SweepObserver:
    """Base observer: every hook does nothing. Override what a display needs."""

    def sweep_started(self, plan: Any, n_tunings: int, n_points: int) -> None:
        """The sweep begins: ``n_tunings`` x ``n_points`` points."""

    def tuning_started(self, index: int, tuning: Any) -> None:
        """A tuning's calibration is about to be written."""

    def point_update(self, status: PointStatus) -> None:
        """New data for the current point (a few times a second)."""

    def point_done(self, tuning_index: int, point_index: int, point: Any, margins: Any) -> None:
        """A point is finished; ``margins`` are the tuning's margins so far."""

    def sweep_finished(self, status: str, reason: str | None) -> None:
        """The sweep ended (after the safe state)."""

    def note(self, text: str) -> None:
        """Something the operator should know (one line)."""


NullObserver = SweepObserver
