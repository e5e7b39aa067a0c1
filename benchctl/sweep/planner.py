"""What the sweep measures next: the planner protocol and the static planner.

The sweep's state machine asks a :class:`Planner` for the next point of a tuning,
measures it, and asks again, until the planner answers ``None``. Planners are pure:
they see only the points measured so far (and, between tunings, the previous tuning's
points), never the ECU or a clock, so they are tested against synthetic loops.

Three planners stand behind the one protocol, chosen by :func:`make_planner`:

- :class:`StaticPlanner`: the plan's frequencies in order with the plan's amplitudes
  (the thesis's protocol, ``refine: false``);
- :class:`~benchctl.sweep.planner_auto.AdaptivePlanner` with the plan's frequencies
  as seeds (``refine: true``, the default in adaptive settle mode): points are added
  where a crossing is not bracketed closely enough or a gap is left;
- :class:`~benchctl.sweep.planner_auto.AdaptivePlanner` over a band
  (``frequencies.auto``): a coarse pass, then brackets and refinement; later tunings
  start from the previous tuning's crossings.

Any of them may set the amplitude per point through an
:class:`~benchctl.sweep.amplitude.AmplitudeController` (``amplitude: {min:, max:}``).

What the engine must do with a :class:`PlannedPoint`: write ``period_s``; ramp the
oscillator amplitude to ``amplitude`` when it changes (not a step: over at least one
period); settle with the per-point CI targets, ``max_periods`` and ``min_periods`` when given (they
replace the plan's targets and ``critical_ci_factor`` is not applied on top); record
``amplitude``, ``role``, ``added`` and ``reason`` with the point in ``results.json``;
and, when the plan limits a recorded signal (``response.signal`` not ``hw``/``ch``),
call :meth:`Planner.observe` with that signal's and Hw's measured amplitudes after the point.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

from benchctl.estimation.types import PointEstimate
from benchctl.plan.model import FrequencyPlan, Plan

PointRole = Literal["plan", "coarse", "bracket", "refine", "gap"]
ROLES: tuple[str, ...] = ("plan", "coarse", "bracket", "refine", "gap")


@dataclass(frozen=True)
class PlannedPoint:
    """One point a planner asks the sweep to measure.

    Attributes
    ----------
    period_s : float
        Oscillator period to write, in s.
    amplitude : float
        Oscillator amplitude to write (physical unit of the amplitude calibration).
    role : {"plan", "coarse", "bracket", "refine", "gap"}
        ``plan``: one of the plan's own frequencies; ``coarse``: the first pass over an
        auto band; ``bracket``: placed to bracket a crossing (around the previous
        tuning's, or to find one near a measured near miss); ``refine``: inside a
        bracket, to read its margin closely enough; ``gap``: filling a gap.
    added : bool
        Not one of the plan's own frequencies.
    ci_gain_db, ci_phase_deg : float or None
        This point's 95 % CI half-width targets, replacing the plan's (``None``: the
        plan's, with its ``critical_ci_factor``).
    max_periods : int or None
        This point's most measured periods, replacing the plan's (``None``: the plan's).
    min_periods : int or None
        This point's fewest measured periods, replacing the plan's (``None``: the
        plan's); the settle rule's own floor (the split-half check) still applies.
    ring_tau_s : float or None
        The closed loop's ring-down time constant at this point as the planner estimated
        it (:func:`benchctl.sweep.ringing.ring_time_constant_s`), for the instability
        detector's allowance after the next switch; ``None``: unknown.
    noise_tau_s : float or None
        The time constant of the closed loop's least damped mode near this point, best
        estimate (:func:`benchctl.sweep.ringing.ring_time_constant_s` without the prior
        factor), for the reported intervals (``SettleCriteria.noise_tau_s``); ``None``:
        unknown.
    settle_s : float or None
        ECU seconds to discard as transient after the switch at least (the closed
        loop's ringing near a lightly damped mode, :mod:`benchctl.sweep.ringing`);
        ``None``: the settle rule's own.
    skip_s : float or None
        ECU seconds after the switch left out of the estimate, a part of a period, where
        the transient is modelled (:func:`benchctl.sweep.ringing.switch_skip_s`: a switch
        from far away rings near the new frequency); ``None``: none.
    stop_when_clear : bool
        The point only looks for crossings: it may stop as soon as it lies clear of 0 dB
        and -180 deg (``SettleCriteria.stop_when_clear``).
    reason : str
        Why the point is measured (for ``results.json`` and the display), e.g.
        ``"bracket the -180 deg crossing near 5.52 rad/s (0.74 octave wide)"``.
    """

    period_s: float
    amplitude: float
    role: PointRole
    added: bool
    ci_gain_db: float | None = None
    ci_phase_deg: float | None = None
    max_periods: int | None = None
    reason: str = ""
    min_periods: int | None = None
    settle_s: float | None = None
    ring_tau_s: float | None = None
    skip_s: float | None = None
    stop_when_clear: bool = False
    noise_tau_s: float | None = None

    @property
    def omega_rad_s(self) -> float:
        """``2 pi / period_s``."""
        return _TWO_PI / self.period_s


_TWO_PI = 6.283185307179586


@dataclass(frozen=True)
class ResponseObservation:
    """The amplitude of the limited response signal measured at one point.

    Attributes
    ----------
    omega_rad_s : float
        The point's frequency, in rad/s.
    amplitude : float
        The oscillator amplitude used there.
    excursion : float
        The response signal's amplitude at that frequency (physical unit of the signal):
        the sine fit's amplitude, or half its peak-to-peak around its mean.
    hw_amplitude : float
        Hw's amplitude at that frequency (the sine fit's), physical unit of Hw.
    """

    omega_rad_s: float
    amplitude: float
    excursion: float
    hw_amplitude: float


class Planner(Protocol):
    """Chooses the points of each tuning (see the module docstring).

    Calls, per tuning: :meth:`start_tuning` once, then :meth:`next_point` with every
    point measured so far in this tuning, until it returns ``None``. ``next_point`` does
    not change the planner: asked twice with the same points, it answers the same.
    """

    def start_tuning(self, index: int, previous: Sequence[PointEstimate] | None,
                     predicted_gm_db: float | None = None, predicted_gm_lo_db: float | None = None) -> None:
        """Begin tuning ``index`` (from 0); ``previous``: the previous tuning's measured
        points, ``None`` for the first tuning (or after a tuning measured nothing);
        ``predicted_gm_db``: this tuning's gain margin as the forecast predicts it
        (:mod:`benchctl.sweep.forecast`), and ``predicted_gm_lo_db`` its lower 95 % bound,
        ``None`` without one."""
        ...

    def next_point(self, measured: Sequence[PointEstimate]) -> PlannedPoint | None:
        """The next point, given every point measured so far in this tuning (in
        measurement order, one per planned point); ``None``: the tuning is done."""
        ...

    def observe(self, observation: ResponseObservation) -> None:
        """Record the limited response signal's measured amplitude at a point (only
        needed when ``frequencies.response.signal`` is a recorded signal)."""
        ...


class StaticPlanner:
    """The plan's own frequencies in order, with the plan's amplitudes.

    Parameters
    ----------
    frequencies : FrequencyPlan
        The plan's ``frequencies:``.
    """

    def __init__(self, frequencies: FrequencyPlan) -> None:
        self._points = tuple(
            PlannedPoint(period_s=p.period_s, amplitude=p.amplitude, role="plan", added=False)
            for p in frequencies.points)

    def start_tuning(self, index: int, previous: Sequence[PointEstimate] | None,
                     predicted_gm_db: float | None = None, predicted_gm_lo_db: float | None = None) -> None:
        """Nothing to prepare: every tuning measures the same points."""

    def next_point(self, measured: Sequence[PointEstimate]) -> PlannedPoint | None:
        """The plan's point number ``len(measured)``, or ``None`` after the last."""
        n = len(measured)
        return self._points[n] if n < len(self._points) else None

    def observe(self, observation: ResponseObservation) -> None:
        """Ignored: the amplitudes are the plan's."""


def make_planner(plan: Plan) -> Planner:
    """The planner a plan asks for.

    Parameters
    ----------
    plan : Plan
        A validated plan.

    Returns
    -------
    Planner
        :class:`StaticPlanner` for a static plan without refinement and without
        amplitude control, else an :class:`~benchctl.sweep.planner_auto.AdaptivePlanner`.
    """
    freq = plan.frequencies
    if freq.auto is None and not freq.refine.enabled and freq.amplitude_range is None:
        return StaticPlanner(freq)
    from benchctl.sweep.planner_auto import AdaptivePlanner  # the static case needs no numerics

    return AdaptivePlanner.from_plan(plan)
