"""How the adaptive planner places and measures its points (``PlacementSettings``).

The defaults are the issue's: a margin is read from a bracket at most 0.5 octave wide,
no gap over 1.5 octaves is left, and the margin's interpolation error and CI meet the
plan's critical CI target (``critical_ci_factor`` times ``ci_gain_db`` / ``ci_phase_deg``).
:meth:`PlacementSettings.from_plan` takes what a plan sets; the rest are fixed here.
"""

from __future__ import annotations

from dataclasses import dataclass

from benchctl.estimation.settle_criteria import DEFAULT_TRANSIENT_TAUS_S
from benchctl.estimation.sinefit import TRANSIENT_MIN_PERIOD_FACTOR
from benchctl.plan.model import Plan

MODELLED_FROM_PERIOD_S = TRANSIENT_MIN_PERIOD_FACTOR * max(DEFAULT_TRANSIENT_TAUS_S)
"""The shortest period whose transient the default estimator models in adaptive mode (2 s)."""


@dataclass(frozen=True)
class PlacementSettings:
    """How the adaptive planner places and measures its points.

    Attributes
    ----------
    band_rad_s : tuple of float or None
        ``(lo, hi)`` of ``frequencies.auto``; ``None`` for a static plan.
    refine : bool
        A static plan: add points after its own (``refine.enabled``); without, only the
        amplitudes are chosen. Auto always refines.
    plan_periods_s, plan_amplitudes : tuple of float
        The plan's own frequencies and amplitudes (empty for auto).
    added_amplitude : float
        Amplitude of an added point without amplitude control.
    max_bracket_octaves, max_gap_octaves : float
        ``refine.max_bracket_octaves`` (0.5), ``refine.max_gap_octaves`` (1.5).
    max_added : int
        ``refine.max_added``: most added points per tuning (refine).
    coarse_octaves : float
        ``auto.coarse_octaves``: largest step of the coarse pass.
    max_points : int
        ``auto.max_points``: most points per tuning (auto; a refined plan's limit is its
        own frequencies plus ``max_added``).
    ci_gain_db, ci_phase_deg, critical_ci_factor : float
        The plan's ``settle`` targets.
    loose_ci_factor : float
        CI targets of coarse and gap points, times the plan's.
    loose_max_periods : int
        Most measured periods of a coarse or gap point.
    loose_min_periods : int
        Fewest measured periods of a point where no margin is read (coarse, gap, loose,
        and the far end of a 0 dB pair), replacing ``settle.min_periods``: the settle
        rule's own floor still holds (2 where the transient is modelled, at periods of
        2 s and more, else 4 for the split-half check).
    bracket_half_octaves : float
        Half-width of the pair placed around a previous tuning's crossing.
    min_spacing_octaves : float
        No two points of a tuning closer than this.
    near_phase_deg, near_gain_db, near_resolution_octaves : float
        Near-miss detection and how closely one is explored.
    refine_window_db, refine_window_deg : float
        A crossing whose margin is within this of the smallest of its kind (gain
        margin in dB, phase margin in deg) is refined to the tolerance; the others,
        which cannot be the reported margin, only to ``max_bracket_octaves``.
    carry_window_db, carry_window_deg : float
        The crossings carried to the next tuning: within this of the smallest margin.
    watch_phase_deg, watch_gain_db : float
        Auto, later tunings: a gap is filled only where the previous tuning came within
        this of -180 deg or 0 dB (or measured nothing).
    restart_octaves : float
        Auto: a carried crossing that is lost is searched for at coarse spacing within
        this many octaves of where it was.
    unfitted_gain_octaves : float
        A 0 dB crossing bracketed this narrowly is accepted without a local fit (a third
        point there, at the sweep's longest periods, is the dearest of the tuning; the
        phase read there is smooth). A -180 deg crossing always needs the fit: the gain
        there often peaks (a resonance), and the straight line overstates the margin.
    max_phase_step_deg : float
        Adjacent points whose phases differ by more than this get a point between them.
    hold_ramp_period_s : float
        After a point at least this long in period, the next point keeps its amplitude
        rather than raise it: the engine ramps a change over the old period (and a lower
        amplitude keeps the response inside its limit; only the SNR drops).
    settle_periods : int
        The plan's ``settle.settle_periods``: a point whose ring-down
        (:mod:`benchctl.sweep.ringing`) is longer than this many of its periods gets
        ``settle_s``.
    max_settle_s : float
        Longest ring-down discarded at one point (half the plan's ``settle.max_time_s``).
    modelled_from_period_s : float or None
        The shortest period measured from the switch with the transient modelled
        (:data:`MODELLED_FROM_PERIOD_S`; ``None``: none is, the thesis's estimator or
        fixed mode): such a point after a switch from far away gets ``skip_s``
        (:func:`benchctl.sweep.ringing.switch_skip_s`).
    read_offset_octaves : float
        Auto, later tunings: the pair around a previous 0 dB crossing is placed with one
        point this far below the predicted crossing, where the phase margin is read (the
        interpolation weighs it most), measured first; 0: a symmetric pair
        (``bracket_half_octaves`` either side), both at the critical targets.
    far_end_octaves : float
        The pair's other point, this far above the predicted crossing (a shorter period),
        measured last at the loose targets: it only has to lie beyond the crossing, and
        the margin's own CI is still checked. Before, the far end was measured first,
        0.15 octave out, at the plan's targets: it lost its period 0 to the transient of
        the switch from the short periods, and the near end, switched to from it, took a
        third period in about half the tunings (its period 0 carried that switch's
        transient). The throttle dry run's seven later tunings took 267-284 s then and
        249-266 s now (three runs each).
    """

    band_rad_s: tuple[float, float] | None = None
    refine: bool = True
    plan_periods_s: tuple[float, ...] = ()
    plan_amplitudes: tuple[float, ...] = ()
    added_amplitude: float = 1.0
    max_bracket_octaves: float = 0.5
    max_gap_octaves: float = 1.5
    max_added: int = 10
    coarse_octaves: float = 1.0
    max_points: int = 20
    ci_gain_db: float = 0.5
    ci_phase_deg: float = 3.0
    critical_ci_factor: float = 0.5
    loose_ci_factor: float = 2.0
    loose_max_periods: int = 12
    loose_min_periods: int = 2
    bracket_half_octaves: float = 0.1
    min_spacing_octaves: float = 0.03
    near_phase_deg: float = 20.0
    near_gain_db: float = 1.5
    near_resolution_octaves: float = 0.25
    refine_window_db: float = 3.0
    refine_window_deg: float = 10.0
    carry_window_db: float = 10.0
    carry_window_deg: float = 30.0
    watch_phase_deg: float = 45.0
    watch_gain_db: float = 6.0
    restart_octaves: float = 1.5
    unfitted_gain_octaves: float = 0.5
    max_phase_step_deg: float = 90.0
    hold_ramp_period_s: float = 1.5
    read_offset_octaves: float = 0.05
    far_end_octaves: float = 0.4
    settle_periods: int = 3
    max_settle_s: float = 60.0
    modelled_from_period_s: float | None = MODELLED_FROM_PERIOD_S

    @classmethod
    def from_plan(cls, plan: Plan) -> PlacementSettings:
        """The settings a validated plan asks for."""
        freq, settle = plan.frequencies, plan.settle
        band = None if freq.auto is None else (freq.auto.lo_rad_s, freq.auto.hi_rad_s)
        return cls(
            band_rad_s=band, refine=freq.refine.enabled or freq.auto is not None,
            plan_periods_s=freq.periods_s, plan_amplitudes=freq.amplitudes,
            added_amplitude=freq.amplitude_for_added(),
            max_bracket_octaves=freq.refine.max_bracket_octaves,
            max_gap_octaves=freq.refine.max_gap_octaves, max_added=freq.refine.max_added,
            coarse_octaves=freq.auto.coarse_octaves if freq.auto else 1.0,
            max_points=freq.auto.max_points if freq.auto else len(freq.periods_s) + freq.refine.max_added,
            ci_gain_db=settle.ci_gain_db, ci_phase_deg=settle.ci_phase_deg,
            critical_ci_factor=settle.critical_ci_factor, settle_periods=settle.settle_periods,
            max_settle_s=0.5 * settle.max_time_s if settle.max_time_s else 60.0,
            modelled_from_period_s=(MODELLED_FROM_PERIOD_S if settle.mode == "adaptive"
                                    and freq.estimator == "default" else None),
        )

    @property
    def gm_tolerance_db(self) -> float:
        """Largest interpolation error accepted on a gain margin, in dB."""
        return self.critical_ci_factor * self.ci_gain_db

    @property
    def pm_tolerance_deg(self) -> float:
        """Largest interpolation error accepted on a phase margin, in deg."""
        return self.critical_ci_factor * self.ci_phase_deg
