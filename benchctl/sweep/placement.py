"""Where the measured response says the next frequency should go (pure numerics).

The planners (:mod:`benchctl.sweep.planner_auto`) read the points measured so far in a
tuning through this module: every 0 dB and -180 deg (mod 360) crossing with the two
measured points around it (a :class:`Bracket`), every place where the response comes
close to a crossing without one between the points (a :class:`NearMiss`), and every
gap wider than a given number of octaves. All of it works on ``u = ln omega``, as the
margins do (:mod:`benchctl.estimation.margins`): the response between two points is a
straight line in ``u``.

A bracket also carries a local fit: a quadratic in ``u`` through the (up to four)
points nearest the crossing, for the gain and for the phase (none where four points
miss one quadratic by more than their CIs allow: :data:`FIT_RESIDUAL_CI`). The difference between
the margin read on the straight line and on the fit estimates the interpolation error
of the margin; a planner refines a bracket until that estimate, and the bracket's
width, are small enough.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from benchctl.estimation.margins import (
    CrossingKind,
    FrequencyResponse,
    crossing_spread,
    crossings_of,
    frequency_response,
    margin_interval,
)
from benchctl.estimation.types import PointEstimate, wrap_deg

_LN2 = math.log(2.0)


@dataclass(frozen=True)
class Bracket:
    """A crossing between two adjacent measured points.

    Attributes
    ----------
    kind : {"phase", "gain"}
        ``phase``: a -180 deg (mod 360) crossing, where the gain margin is read;
        ``gain``: a 0 dB crossing, where the phase margin is read.
    level : float
        The level crossed: ``-180 + 360 k`` deg, or 0 dB.
    omega_lo_rad_s, omega_hi_rad_s : float
        The measured points either side, in rad/s.
    omega_rad_s : float
        The crossing on the straight line between them, in rad/s.
    margin : float
        The margin read there: ``-gain_db`` (dB) for a phase crossing, ``180 + phase``
        wrapped (deg) for a gain crossing.
    omega_fit_rad_s, margin_fit : float or None
        The same from the local quadratic fit; ``None`` with fewer than three points,
        or when the fit has no crossing inside the bracket.
    margin_half_width : float
        The margin's 95 % half-width from the points' CIs, as the margins report it
        (:func:`~benchctl.estimation.margins.margin_interval`: the points' errors in the
        value read, and in the crossed quantity times the slope ratio, combined as
        independent); infinite when a point has no CI.
    level_half_width, value_half_width : float
        The two CI half-widths that went into it, at the crossing: of the crossed
        quantity (phase in deg for a -180 deg crossing, gain in dB for 0 dB) and of the
        value read (the other one).
    slope_ratio : float
        ``|d value / d level|`` along the segment (dB per deg at a -180 deg crossing):
        how far a shift of the crossed quantity moves the margin.
    """

    kind: CrossingKind
    level: float
    omega_lo_rad_s: float
    omega_hi_rad_s: float
    omega_rad_s: float
    margin: float
    omega_fit_rad_s: float | None = None
    margin_fit: float | None = None
    margin_half_width: float = math.inf
    level_half_width: float = math.inf
    value_half_width: float = math.inf
    slope_ratio: float = math.inf

    @property
    def octaves(self) -> float:
        """Width of the bracket in octaves."""
        return math.log2(self.omega_hi_rad_s / self.omega_lo_rad_s)

    @property
    def interpolation_error(self) -> float:
        """``|margin - margin_fit|`` (infinite without a fit)."""
        return math.inf if self.margin_fit is None else abs(self.margin - self.margin_fit)

    @property
    def predicted_omega_rad_s(self) -> float:
        """Best guess of the crossing: the fit's if there is one, else the line's."""
        return self.omega_rad_s if self.omega_fit_rad_s is None else self.omega_fit_rad_s

    def contains(self, omega_rad_s: float) -> bool:
        """Whether ``omega_rad_s`` lies inside the bracket (ends included)."""
        return self.omega_lo_rad_s <= omega_rad_s <= self.omega_hi_rad_s


@dataclass(frozen=True)
class NearMiss:
    """A measured local extremum close to a level with no crossing next to it.

    Attributes
    ----------
    kind : {"phase", "gain"}
        As for :class:`Bracket`.
    level : float
        The level approached (deg or dB).
    omega_rad_s : float
        The extremum's frequency (a measured point), in rad/s.
    distance : float
        How far from the level it stays (deg or dB, positive).
    omega_left_rad_s, omega_right_rad_s : float or None
        The adjacent measured points (``None`` at an end of the measured range).
    """

    kind: CrossingKind
    level: float
    omega_rad_s: float
    distance: float
    omega_left_rad_s: float | None
    omega_right_rad_s: float | None


@dataclass(frozen=True)
class ResponseReading:
    """Everything the planners read from a tuning's points.

    Attributes
    ----------
    omega_rad_s : tuple of float
        The measured frequencies, increasing (points at one frequency merged).
    gain_db, phase_deg : tuple of float
        The response there (phase unwrapped).
    brackets : tuple of Bracket
        Every crossing, in increasing frequency.
    near_misses : tuple of NearMiss
        Every near miss, in increasing frequency.
    """

    omega_rad_s: tuple[float, ...]
    gain_db: tuple[float, ...]
    phase_deg: tuple[float, ...]
    brackets: tuple[Bracket, ...]
    near_misses: tuple[NearMiss, ...]

    def phase_steps(self, max_step_deg: float) -> list[tuple[float, float]]:
        """Adjacent frequencies whose (unwrapped) phases differ by more than ``max_step_deg``."""
        return [(self.omega_rad_s[i], self.omega_rad_s[i + 1]) for i in range(len(self.omega_rad_s) - 1)
                if abs(self.phase_deg[i + 1] - self.phase_deg[i]) > max_step_deg]

    def value_at(self, kind: CrossingKind, omega_rad_s: float) -> float:
        """The phase (deg) or gain (dB) of the measured point nearest ``omega_rad_s``."""
        i = min(range(len(self.omega_rad_s)), key=lambda k: abs(self.omega_rad_s[k] - omega_rad_s))
        return self.phase_deg[i] if kind == "phase" else self.gain_db[i]

    def brackets_of(self, kind: CrossingKind) -> tuple[Bracket, ...]:
        """The brackets of one kind."""
        return tuple(b for b in self.brackets if b.kind == kind)


EMPTY_READING = ResponseReading((), (), (), (), ())


def read_response(points: Sequence[PointEstimate], *, near_phase_deg: float = 20.0,
                  near_gain_db: float = 1.5) -> ResponseReading:
    """Find the crossings and near misses of a set of measured points.

    Parameters
    ----------
    points : sequence of PointEstimate
        One tuning's points, any order; points without a finite response are ignored.
    near_phase_deg, near_gain_db : float
        A local extremum of the phase (gain) that stays within this of -180 deg mod 360
        (0 dB) without crossing is a near miss.

    Returns
    -------
    ResponseReading
        Empty when no point has a finite response.
    """
    usable = [p for p in points if math.isfinite(p.gain_db) and math.isfinite(p.phase_deg)
              and math.isfinite(p.omega_rad_s) and p.omega_rad_s > 0]
    if not usable:
        return EMPTY_READING
    fr = frequency_response(usable)
    brackets = sorted(_phase_brackets(fr) + _gain_brackets(fr), key=lambda b: b.omega_rad_s)
    misses = _near_misses(fr, "phase", near_phase_deg) + _near_misses(fr, "gain", near_gain_db)
    misses.sort(key=lambda m: m.omega_rad_s)
    return ResponseReading(tuple(float(w) for w in fr.omega_rad_s),
                           tuple(float(g) for g in fr.gain_db), tuple(float(p) for p in fr.phase_deg),
                           tuple(brackets), tuple(misses))


def _phase_levels(phase: np.ndarray) -> list[float]:
    k_lo = math.ceil((float(phase.min()) + 180.0) / 360.0)
    k_hi = math.floor((float(phase.max()) + 180.0) / 360.0)
    return [-180.0 + 360.0 * k for k in range(k_lo, k_hi + 1)]


def _segment(u: np.ndarray, x: float) -> int:
    """Index ``i`` with ``u[i] <= x <= u[i+1]``."""
    index = int(np.searchsorted(u, x, side="right")) - 1
    return min(max(index, 0), int(u.size) - 2)


FIT_REACH_OCTAVES = 1.0
"""The local fit uses only points within this many octaves of the bracket's ends."""


FIT_RESIDUAL_CI = 2.0
"""A four-point local fit whose residual at a point exceeds this many times that point's
95 % CI half-width (about 4 standard errors) does not describe the points: no fit."""


def _fit_indices(u: np.ndarray, i: int) -> list[int]:
    """The points nearest segment ``i`` (3 or 4 of them, within :data:`FIT_REACH_OCTAVES`)."""
    reach = FIT_REACH_OCTAVES * _LN2
    near = [k for k in range(max(i - 1, 0), min(i + 3, u.size))
            if u[i] - reach <= u[k] <= u[i + 1] + reach]
    if len(near) < 3:
        near = [k for k in range(max(i - 2, 0), min(i + 4, u.size))
                if u[i] - reach <= u[k] <= u[i + 1] + reach]
        if len(near) < 3:
            return []
        near = sorted(near, key=lambda k: min(abs(u[k] - u[i]), abs(u[k] - u[i + 1])))[:3]
        near.sort()
    return near


def _local_fits(fr: FrequencyResponse, i: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Quadratic coefficients (phase, gain) through the points nearest segment ``i``
    (:func:`_fit_indices`); ``None`` with fewer than 3, or when four points are not
    described by one quadratic.

    Four points with a residual over :data:`FIT_RESIDUAL_CI` times a point's CI
    half-width (phase or gain) straddle a feature the fit cannot follow, and its crossing
    says nothing: the bracket then counts as not fitted, and the next point goes where
    the line crosses. P = 0.2's shallow -180 deg crossing at 5.5 rad/s, between 5.25 and
    5.9 rad/s, with 3.3 rad/s below and 10.7 rad/s beyond the phase's dip to -192 deg:
    the four-point phase fit missed 5.25 and 5.9 rad/s by 3.4 deg (CIs 0.7-1.5 deg), put
    the crossing at 5.85 rad/s, and the point measured there (7-8 periods at the
    critical targets) read the phase at -182 deg; the crossing was at 5.5 rad/s, where
    the line had it.
    """
    u = fr.log_omega
    near = _fit_indices(u, i)
    if not near:
        return None
    offsets = u[near] - u[i]
    fits = []
    for values, lo, hi in ((fr.phase_deg, fr.phase_deg_lo, fr.phase_deg_hi),
                           (fr.gain_db, fr.gain_db_lo, fr.gain_db_hi)):
        fit = np.polyfit(offsets, values[near], 2)
        if len(near) == 4:
            halves = 0.5 * (hi[near] - lo[near])
            residuals = np.abs(values[near] - np.polyval(fit, offsets))
            if np.all(np.isfinite(halves)) and np.any(residuals > FIT_RESIDUAL_CI * halves):
                return None
        fits.append(fit)
    return fits[0], fits[1]


def _fit_root(coeffs: np.ndarray, level: float, width: float) -> float | None:
    """The root of ``fit(x) = level`` in ``[0, width]`` (x relative to the segment start)."""
    roots = np.roots(coeffs - np.array([0.0, 0.0, level]))
    real = [float(r.real) for r in roots if abs(r.imag) < 1e-12 and -1e-9 <= r.real <= width + 1e-9]
    return min(real, key=lambda r: abs(r - 0.5 * width)) if real else None


def _phase_brackets(fr: FrequencyResponse) -> list[Bracket]:
    u, gain, phase = fr.log_omega, fr.gain_db, fr.phase_deg
    out: list[Bracket] = []
    if u.size < 2:
        return out
    for level in _phase_levels(phase):
        for x in crossings_of(u, phase, level):
            i = _segment(u, float(x))
            margin = -float(np.interp(x, u, gain))
            omega_fit = margin_fit = None
            fits = _local_fits(fr, i)
            if fits is not None:
                phase_fit, gain_fit = fits
                root = _fit_root(phase_fit, level, float(u[i + 1] - u[i]))
                if root is not None:
                    omega_fit = math.exp(float(u[i]) + root)
                    margin_fit = -float(np.polyval(gain_fit, root))
            spread = _spread(fr, i, float(x), "phase", level)
            out.append(Bracket("phase", level, float(fr.omega_rad_s[i]), float(fr.omega_rad_s[i + 1]),
                               math.exp(float(x)), margin, omega_fit, margin_fit, *spread))
    return out


def _gain_brackets(fr: FrequencyResponse) -> list[Bracket]:
    u, gain, phase = fr.log_omega, fr.gain_db, fr.phase_deg
    out: list[Bracket] = []
    if u.size < 2:
        return out
    for x in crossings_of(u, gain, 0.0):
        i = _segment(u, float(x))
        margin = wrap_deg(180.0 + float(np.interp(x, u, phase)))
        omega_fit = margin_fit = None
        fits = _local_fits(fr, i)
        if fits is not None:
            phase_fit, gain_fit = fits
            root = _fit_root(gain_fit, 0.0, float(u[i + 1] - u[i]))
            if root is not None:
                omega_fit = math.exp(float(u[i]) + root)
                margin_fit = wrap_deg(180.0 + float(np.polyval(phase_fit, root)))
        spread = _spread(fr, i, float(x), "gain", 0.0)
        out.append(Bracket("gain", 0.0, float(fr.omega_rad_s[i]), float(fr.omega_rad_s[i + 1]),
                           math.exp(float(x)), margin, omega_fit, margin_fit, *spread))
    return out


def _spread(fr: FrequencyResponse, i: int, x: float, crossed: CrossingKind, level: float
            ) -> tuple[float, float, float, float]:
    """:attr:`Bracket.margin_half_width` and the rest of the bracket's spread at a crossing
    ``x`` of ``level`` in segment ``i``: the half-width of the interval the margins report
    (:func:`~benchctl.estimation.margins.margin_interval`), or the segment's own
    (:func:`~benchctl.estimation.margins.crossing_spread`) where the band reaches an end of
    the range."""
    margin, crossed_half, read_half, ratio = crossing_spread(fr, i, x, crossed=crossed)
    if fr.has_band:
        bounds = margin_interval(fr, crossed, level, x)
        if bounds is not None:
            margin = 0.5 * (bounds[1] - bounds[0])
    return margin, crossed_half, read_half, ratio


def _near_misses(fr: FrequencyResponse, kind: CrossingKind, near: float) -> list[NearMiss]:
    """Local extrema within ``near`` of a crossing's level that do not cross it. With
    confidence bands, an extremum must stand out of its own band on both sides: two
    points a few hundredths of an octave apart (a point read again) differ by their
    noise, and that is not a dip (P = 0.2's 0 dB re-measure at +0.04 dB next to +0.03 dB
    sent the sweep looking either side of a monotonic response for 25 s)."""
    values = fr.phase_deg if kind == "phase" else fr.gain_db
    lo, hi = (fr.phase_deg_lo, fr.phase_deg_hi) if kind == "phase" else (fr.gain_db_lo, fr.gain_db_hi)
    if not fr.has_band:
        lo = hi = values
    omega = fr.omega_rad_s
    n = values.size
    out = []
    for i in range(n):
        left = values[i - 1] if i > 0 else None
        right = values[i + 1] if i < n - 1 else None
        if left is None or right is None:
            continue  # an end of the measured range is not an extremum we can judge
        is_min = hi[i] <= left and hi[i] <= right
        is_max = lo[i] >= left and lo[i] >= right
        if not (is_min or is_max):
            continue
        if kind == "phase":
            # the level just below a minimum, or just above a maximum
            k = math.floor if is_min else math.ceil
            level = -180.0 + 360.0 * k((values[i] + 180.0) / 360.0)
        else:
            level = 0.0
        distance = float(values[i] - level) if is_min else float(level - values[i])
        if 0.0 < distance <= near:
            out.append(NearMiss(kind, level, float(omega[i]), distance, float(omega[i - 1]),
                                float(omega[i + 1])))
    return out


def octaves_between(omega_a_rad_s: float, omega_b_rad_s: float) -> float:
    """``|log2(b / a)|``."""
    return abs(math.log2(omega_b_rad_s / omega_a_rad_s))


def geometric_mean(omega_a_rad_s: float, omega_b_rad_s: float) -> float:
    """The frequency halfway between two others on a log scale."""
    return math.sqrt(omega_a_rad_s * omega_b_rad_s)


def log_grid(lo_rad_s: float, hi_rad_s: float, max_step_octaves: float) -> tuple[float, ...]:
    """Log-spaced frequencies from ``lo`` to ``hi`` (both included), at most ``max_step_octaves`` apart."""
    if hi_rad_s <= lo_rad_s:
        return (lo_rad_s,)
    steps = max(int(math.ceil(octaves_between(lo_rad_s, hi_rad_s) / max_step_octaves - 1e-9)), 1)
    return tuple(float(w) for w in np.geomspace(lo_rad_s, hi_rad_s, steps + 1))


def gaps(omega_rad_s: Sequence[float], max_octaves: float) -> list[tuple[float, float]]:
    """Adjacent frequencies (sorted) more than ``max_octaves`` apart."""
    ordered = sorted(omega_rad_s)
    return [(a, b) for a, b in zip(ordered[:-1], ordered[1:]) if octaves_between(a, b) > max_octaves]


def keep_off_ends(b: Bracket, narrowing_omegas: Sequence[float], *, max_bracket_octaves: float,
                  min_spacing_octaves: float, located_only: bool = False) -> float:
    """How far (share of its log width) a point inside ``b`` stays from its ends.

    A fifth: the point goes where the local fit or the line predicts the crossing.
    But when an end of a bracket still too wide is a point placed to narrow it (the
    crossing was not on the side predicted), the prediction has failed once and the
    point goes far enough in that both halves are within 0.9 ``max_bracket_octaves``
    (a bisection when the bracket is wider than about twice that): P = 0.2's phase
    dips to -197 deg past 5.9 rad/s before it rises through -180 deg near 9 rad/s,
    and the line put three points in turn next to the low end (6.7, 7.3, 7.9 rad/s,
    18-25 s). The narrowing points are this run's: a resumed tuning's earlier ones
    count as predicted (a fifth), which costs at most a point.

    A bracket that is only located (``located_only``: its margin is not read, so
    nothing is gained by a point near the crossing) gets that from its first point:
    one point brings a bracket of up to 1.8 ``max_bracket_octaves`` within the limit
    whichever side the crossing lies on. P = 0.2's rise through -180 deg near 9 rad/s,
    bracketed by 5.9 and 10.7 rad/s (0.85 octave), took two points (6.7 and 7.8 rad/s,
    the line's prediction next to 5.9 rad/s and then the bisection); now one, at 7.9.

    Parameters
    ----------
    b : Bracket
        The bracket a point goes into.
    narrowing_omegas : sequence of float
        This tuning's points placed to narrow a bracket.
    max_bracket_octaves, min_spacing_octaves : float
        The planner's settings.
    located_only : bool
        The bracket's margin is not read.
    """
    ends = (b.omega_lo_rad_s, b.omega_hi_rad_s)
    missed = located_only or any(octaves_between(w, end) < 0.5 * min_spacing_octaves
                                 for w in narrowing_omegas for end in ends)
    if not missed or b.octaves <= max_bracket_octaves:
        return 0.2
    # 0.9: the realised period moves a point a little, and a half of exactly the
    # limit would be narrowed again
    return min(max(0.2, (b.octaves - 0.9 * max_bracket_octaves) / b.octaves), 0.5)


def clip_inside(omega_rad_s: float, lo_rad_s: float, hi_rad_s: float, fraction: float) -> float:
    """``omega`` moved at least ``fraction`` of the (log) width away from both ends."""
    u_lo, u_hi = math.log(lo_rad_s), math.log(hi_rad_s)
    pad = fraction * (u_hi - u_lo)
    return math.exp(min(max(math.log(omega_rad_s), u_lo + pad), u_hi - pad))


def too_close(omega_rad_s: float, taken: Sequence[float], min_octaves: float) -> bool:
    """Whether ``omega`` lies within ``min_octaves`` of any frequency in ``taken``."""
    return any(octaves_between(omega_rad_s, w) < min_octaves for w in taken if w > 0)


def shifted_octaves(omega_rad_s: float, octaves: float) -> float:
    """``omega * 2 ** octaves``."""
    return omega_rad_s * math.exp(octaves * _LN2)


def response_change(previous: ResponseReading, reading: ResponseReading, lo_rad_s: float,
                    hi_rad_s: float) -> Callable[[float], tuple[float, float]]:
    """The change from an earlier tuning to this one across a gap, measured at its ends.

    Parameters
    ----------
    previous, reading : ResponseReading
        The earlier tuning's points and this tuning's.
    lo_rad_s, hi_rad_s : float
        The gap's ends.

    Returns
    -------
    callable
        ``omega -> (gain change in dB, phase change in deg)``: this tuning minus the
        earlier one (interpolated at the end), at both ends, and linear in log frequency
        between them (held outside); no change unless this tuning measured both ends.
    """
    measured = list(reading.omega_rad_s)
    if (lo_rad_s not in measured or hi_rad_s not in measured or len(previous.omega_rad_s) < 2
            or hi_rad_s <= lo_rad_s):
        return lambda _omega: (0.0, 0.0)
    u_prev = np.log(np.asarray(previous.omega_rad_s, dtype=float))

    def at(omega: float) -> tuple[float, float]:
        i = measured.index(omega)
        u = math.log(omega)
        gain = reading.gain_db[i] - float(np.interp(u, u_prev, previous.gain_db))
        phase = wrap_deg(reading.phase_deg[i] - float(np.interp(u, u_prev, previous.phase_deg)))
        return gain, phase

    (g_lo, p_lo), (g_hi, p_hi) = at(lo_rad_s), at(hi_rad_s)
    u_lo, u_hi = math.log(lo_rad_s), math.log(hi_rad_s)

    def change(omega: float) -> tuple[float, float]:
        x = min(max((math.log(omega) - u_lo) / (u_hi - u_lo), 0.0), 1.0)
        return g_lo + x * (g_hi - g_lo), p_lo + x * (p_hi - p_lo)

    return change


def relevant_brackets(brackets: Sequence[Bracket], window_db: float, window_deg: float) -> list[Bracket]:
    """The brackets whose margin is within the window of the smallest of their kind."""
    phase = [b for b in brackets if b.kind == "phase"]
    gain = [b for b in brackets if b.kind == "gain"]
    out = []
    if phase:
        smallest = min(b.margin for b in phase)
        out += [b for b in phase if b.margin <= smallest + window_db]
    if gain:
        smallest = min(abs(b.margin) for b in gain)
        out += [b for b in gain if abs(b.margin) <= smallest + window_deg]
    return out


def what_crossing(b: Bracket) -> str:
    """``"-180 deg crossing near 5.5 rad/s"`` or ``"0 dB crossing near 1.45 rad/s"``."""
    if b.kind == "phase":
        return f"{b.level:g} deg crossing near {b.predicted_omega_rad_s:.3g} rad/s"
    return f"0 dB crossing near {b.predicted_omega_rad_s:.3g} rad/s"
