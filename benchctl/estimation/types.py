"""Result types of the estimation layer: one frequency point, a crossing, the margins.

Conventions (see ``docs/contracts.md``): the loop is ``L(jw) = -Ch/Hw``; gains are
``|L|`` (linear) and ``20 log10 |L|`` (dB); phases are ``angle(L)`` in degrees. A point's
phase straight from an estimator lies in (-180, 180]; :func:`~benchctl.estimation.
margins.unwrap_points` unwraps a set of points along frequency. "Undetermined" is
``None`` everywhere (never NaN), so that the JSON report can write ``null``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple


class Interval(NamedTuple):
    """A closed interval ``[lo, hi]`` (a 95 % confidence interval, a frequency range).

    A NamedTuple, so ``lo, hi = interval`` and ``interval[0]`` work as well as
    ``interval.lo``.
    """

    lo: float
    hi: float

    @property
    def half_width(self) -> float:
        """``(hi - lo) / 2``."""
        return 0.5 * (self.hi - self.lo)

    def contains(self, value: float) -> bool:
        """Whether ``lo <= value <= hi``."""
        return self.lo <= value <= self.hi

    def shifted(self, offset: float) -> Interval:
        """The interval moved by ``offset``."""
        return Interval(self.lo + offset, self.hi + offset)


@dataclass(frozen=True)
class PointEstimate:
    """The loop's response at one oscillator frequency, with its uncertainty.

    Attributes
    ----------
    period_s : float
        Realised oscillator period in s (from the data, not from the plan).
    omega_rad_s : float
        ``2 pi / period_s`` in rad/s.
    gain : float
        ``|L(j omega)|``.
    gain_db : float
        ``20 log10 |L(j omega)|`` in dB.
    phase_deg : float
        ``angle(L(j omega))`` in degrees; in (-180, 180] from an estimator, unwrapped
        after :func:`~benchctl.estimation.margins.unwrap_points`.
    gain_db_ci, phase_deg_ci : Interval or None
        95 % confidence intervals of ``gain_db`` (dB) and ``phase_deg`` (deg); ``None``
        when they cannot be determined (too few periods).
    periods_used : int
        Whole oscillator periods the estimate is computed from.
    samples_used : int
        Samples in those periods.
    settled : bool
        Whether the settle criteria were met (adaptive: the CI targets; fixed: all
        ``measure_periods`` were measured).
    t_start_s, t_end_s : float
        ECU time of the first and last sample used, in s.
    reason : str
        Why the point ended the way it did (``"CI targets met"``, ``"max_periods (60)
        reached"``...), plus data notes such as gaps.
    snr_hw_db, snr_ch_db : float or None
        Signal-to-noise ratio of each channel at the oscillator frequency, sine power
        over residual power, in dB; ``None`` if the estimator does not compute it.
    gaps : int
        Time gaps longer than 1.5 sample intervals inside the samples used.
    estimator : str
        Name of the estimator (``"default"`` or ``"thesis"``).
    ci_method : str
        How the CIs were obtained (``"white"``, ``"periods"``, ``"white/periods"`` for
        gain/phase when they differ, ``"period scatter"``, or ``""`` if none).
    first_period : int
        Index (from 0, counted from the first sample fed) of the first period used.
    ci_dof : float or None
        Degrees of freedom of the intervals' noise estimate (the smaller of gain's and
        phase's): ``K - 1`` or, pooled, ``2 (K - 1)`` for the per-period scatter of
        ``K`` periods, ``n - p`` for the white-noise interval; ``None`` if unknown.
    ci_selection_factor : float
        Factor by which an adaptive point's intervals were widened for the stop rule's
        selection (:mod:`benchctl.estimation.sequential`); 1 if not.
    ci_lag1_gain, ci_lag1_phase : float or None
        Lag-1 autocorrelation (bias-corrected) of the periods' contributions to the
        error of ln|L| and of arg L (:mod:`benchctl.estimation.serialcorr`); ``None``
        if not computed (fewer than 3 periods, another estimator).
    ci_serial_factor_gain, ci_serial_factor_phase : float
        Factors by which a final adaptive point's gain and phase intervals were widened
        for that correlation (:func:`~benchctl.estimation.serialcorr.
        widen_for_serial_correlation`); 1 if not.
    """

    period_s: float
    omega_rad_s: float
    gain: float
    gain_db: float
    phase_deg: float
    gain_db_ci: Interval | None
    phase_deg_ci: Interval | None
    periods_used: int
    samples_used: int
    settled: bool
    t_start_s: float
    t_end_s: float
    reason: str = ""
    snr_hw_db: float | None = None
    snr_ch_db: float | None = None
    gaps: int = 0
    estimator: str = ""
    ci_method: str = ""
    first_period: int = 0
    ci_dof: float | None = None
    ci_selection_factor: float = 1.0
    ci_lag1_gain: float | None = None
    ci_lag1_phase: float | None = None
    ci_serial_factor_gain: float = 1.0
    ci_serial_factor_phase: float = 1.0

    @property
    def response(self) -> complex:
        """``L(j omega)`` as a complex number."""
        return self.gain * complex(math.cos(math.radians(self.phase_deg)),
                                   math.sin(math.radians(self.phase_deg)))

    @property
    def gain_ci_half_width_db(self) -> float:
        """Half-width of the gain CI in dB (infinite when there is no CI)."""
        return math.inf if self.gain_db_ci is None else self.gain_db_ci.half_width

    @property
    def phase_ci_half_width_deg(self) -> float:
        """Half-width of the phase CI in degrees (infinite when there is no CI)."""
        return math.inf if self.phase_deg_ci is None else self.phase_deg_ci.half_width


@dataclass(frozen=True)
class Crossing:
    """Where the interpolated response crosses -180 deg (mod 360) or 0 dB.

    Attributes
    ----------
    omega_rad_s : float
        Frequency of the crossing in rad/s.
    gain_db : float
        Interpolated gain there, in dB.
    phase_deg : float
        Interpolated (unwrapped) phase there, in degrees.
    """

    omega_rad_s: float
    gain_db: float
    phase_deg: float

    @property
    def gm_db(self) -> float:
        """Gain margin at this crossing, ``-gain_db`` (meaningful at a phase crossing)."""
        return -self.gain_db

    @property
    def pm_deg(self) -> float:
        """Phase margin ``180 + phase`` in (-180, 180] (meaningful at a gain crossing)."""
        return wrap_deg(180.0 + self.phase_deg)


@dataclass(frozen=True)
class Margins:
    """Stability margins of the loop from its measured frequency response.

    Attributes
    ----------
    gm : float or None
        Gain margin ``1 / |L(j omega_pc)|`` at the reported phase crossing.
    gm_db : float or None
        ``-20 log10 |L(j omega_pc)|`` in dB. The reported crossing is the one whose
        ``|gm_db|`` is smallest (python-control's choice).
    omega_pc_rad_s : float or None
        Phase crossover frequency (phase = -180 deg mod 360) in rad/s: where the reported
        crossing lies, also when its margin is not measured (``gm_db`` ``None``).
    pm_deg : float or None
        Phase margin ``180 + phase(omega_gc)`` in (-180, 180] degrees; the crossing
        with the smallest ``|pm_deg|`` is reported.
    omega_gc_rad_s : float or None
        Gain crossover frequency (gain = 0 dB) in rad/s, also when the phase margin is
        not measured.
    modulus_margin : float or None
        ``min |1 + L|`` over the interpolated response within the measured range (an
        upper bound of the true modulus margin).
    omega_mm_rad_s : float or None
        Where that minimum is, in rad/s.
    gm_db_ci, pm_deg_ci : Interval or None
        95 % interval of the reported margin from the points' confidence intervals,
        their errors combined as independent (see :mod:`~benchctl.estimation.margins`);
        ``None`` when the band allows the crossing outside the measured range.
    gm_bracketed, pm_bracketed : bool
        Whether a -180 deg / 0 dB crossing was found inside the measured frequency
        range. ``False`` means the margin is ``None``: it lies outside the range (or
        does not exist) and is never extrapolated.
    gm_db_interpolated, pm_deg_interpolated : float or None
        The margin read at the reported crossing on the interpolated response, whether
        or not it is measured: equal to ``gm_db`` / ``pm_deg`` when the crossing's two
        points are at most :data:`~benchctl.estimation.margins.MAX_BRACKET_OCTAVES`
        apart; otherwise ``gm_db`` / ``pm_deg`` (and ``gm``, the CIs) are ``None``
        (not measured) and this is the interpolated value, never a margin.
    gm_bracket_octaves, pm_bracket_octaves : float or None
        How far apart (octaves) the two measured points around the reported crossing
        are; ``None`` without a crossing.
    phase_crossings, gain_crossings : tuple of Crossing
        Every crossing found, in increasing frequency.
    omega_range_rad_s : Interval or None
        Lowest and highest measured frequency.
    notes : tuple of str
        Human-readable remarks (why a margin is missing, ...).
    """

    gm: float | None
    gm_db: float | None
    omega_pc_rad_s: float | None
    pm_deg: float | None
    omega_gc_rad_s: float | None
    modulus_margin: float | None
    omega_mm_rad_s: float | None
    gm_db_ci: Interval | None
    pm_deg_ci: Interval | None
    gm_bracketed: bool
    pm_bracketed: bool
    phase_crossings: tuple[Crossing, ...] = ()
    gain_crossings: tuple[Crossing, ...] = ()
    omega_range_rad_s: Interval | None = None
    notes: tuple[str, ...] = ()
    gm_db_interpolated: float | None = None
    pm_deg_interpolated: float | None = None
    gm_bracket_octaves: float | None = None
    pm_bracket_octaves: float | None = None

    @property
    def gm_measured(self) -> bool:
        """Whether the gain margin is measured (bracketed closely enough)."""
        return self.gm_db is not None

    @property
    def pm_measured(self) -> bool:
        """Whether the phase margin is measured (bracketed closely enough)."""
        return self.pm_deg is not None


def wrap_deg(angle_deg: float) -> float:
    """Wrap an angle into (-180, 180] degrees."""
    wrapped = math.fmod(angle_deg + 180.0, 360.0)
    if wrapped <= 0.0:
        wrapped += 360.0
    return wrapped - 180.0
