"""Frequency response from measured points, and the stability margins.

The response between measured points is interpolated linearly in ``log omega``: gain
in dB and phase in degrees are straight lines between consecutive points (the thesis's
``bode_interp_plot`` interpolated linearly in omega; log-omega is what a Bode plot
shows and is kinder to widely spaced points). The phase is unwrapped along increasing
frequency (adjacent points must differ by less than 180 deg) and the lowest point's
phase is put in (-270, 90] deg. Nothing is extrapolated beyond the measured range.

Margins follow python-control's ``stability_margins``: every -180 deg (mod 360)
crossing gives a gain margin ``-gain_db``, every 0 dB crossing a phase margin
``180 + phase`` (wrapped into (-180, 180]); the one with the smallest magnitude is
reported. The modulus margin is ``min |1 + L|`` over the interpolated response.

A margin is only *measured* where its crossing is bracketed by two points at most
:data:`MAX_BRACKET_OCTAVES` apart. Across a wider bracket the straight line can miss the
response by several dB (the throttle loop's -180 deg crossing at P = 0.2 lies in a
3-octave gap of the thesis's periods): the margin is then ``None`` and the value read
on the line is kept beside it (``gm_db_interpolated``), with a note, never as a margin.
The reported crossing is still the one with the smallest margin, so a closely
bracketed crossing with a larger margin does not stand in for a wide one.

Margin intervals (``gm_db_ci``, ``pm_deg_ci``) are 95 % intervals from the points' CIs.
For the gain margin, the margin read on the line is ``-gain`` at the crossing, and an
error in a point's phase moves the crossing: to first order the margin's error is
``(1 - t) (dV_i - s dL_i) + t (dV_{i+1} - s dL_{i+1})`` for a crossing at the fraction
``t`` of segment ``i``, with ``dV`` the points' gain errors, ``dL`` their phase errors and
``s`` the segment's gain slope over its phase slope. The points are measured apart, and
a point's gain (log magnitude) and phase errors are uncorrelated for the stationary noise
of a loop (the error of ``L`` is circular), so the half-width is the root sum of squares
of the four terms' half-widths (:func:`crossing_spread`). Likewise for the phase margin
with gain and phase swapped. Where the band (the interpolated CIs) holds the crossing's
level across a point, the crossing may move into the next segment: the larger of the two
segments' half-widths is used. Where it holds it across more than two segments (a
crossing so shallow that the first-order terms do not describe it), the interval is the
pointwise one: the margin's range over every response inside the band there. If the band
holds the level up to the end of the measured range, the crossing might lie outside it
and the interval is ``None``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from scipy import optimize

from benchctl.errors import EstimationError
from benchctl.estimation.types import Crossing, Interval, Margins, PointEstimate

_SAME_OMEGA_REL = 1e-9
_Z95 = 1.959963984540054
_MM_SAMPLES_PER_SEGMENT = 64

CrossingKind = Literal["phase", "gain"]
"""``phase``: a -180 deg (mod 360) crossing, where the gain margin is read; ``gain``: a
0 dB crossing, where the phase margin is read."""


@dataclass(frozen=True)
class FrequencyResponse:
    """Measured points ready for interpolation: sorted, merged, phase unwrapped.

    Attributes
    ----------
    omega_rad_s, gain_db, phase_deg : numpy.ndarray
        Strictly increasing frequencies (rad/s), gains (dB), unwrapped phases (deg).
    gain_db_lo, gain_db_hi, phase_deg_lo, phase_deg_hi : numpy.ndarray
        95 % CI band at the points; NaN where a point has no CI.
    """

    omega_rad_s: np.ndarray
    gain_db: np.ndarray
    phase_deg: np.ndarray
    gain_db_lo: np.ndarray
    gain_db_hi: np.ndarray
    phase_deg_lo: np.ndarray
    phase_deg_hi: np.ndarray

    @property
    def log_omega(self) -> np.ndarray:
        """Natural log of the frequencies, the interpolation variable."""
        return np.log(self.omega_rad_s)

    @property
    def has_band(self) -> bool:
        """Whether every point has both CIs."""
        return bool(np.all(np.isfinite(np.stack((self.gain_db_lo, self.gain_db_hi,
                                                  self.phase_deg_lo, self.phase_deg_hi)))))


@dataclass(frozen=True)
class ResponseCurve:
    """The interpolated response on a dense grid, for plotting.

    Attributes
    ----------
    omega_rad_s, gain_db, phase_deg : numpy.ndarray
        Grid (rad/s, log-spaced, including every measured frequency), gain (dB) and
        unwrapped phase (deg).
    gain_db_lo, gain_db_hi, phase_deg_lo, phase_deg_hi : numpy.ndarray
        The interpolated 95 % CI band (NaN where unknown).
    """

    omega_rad_s: np.ndarray
    gain_db: np.ndarray
    phase_deg: np.ndarray
    gain_db_lo: np.ndarray
    gain_db_hi: np.ndarray
    phase_deg_lo: np.ndarray
    phase_deg_hi: np.ndarray


def unwrap_points(points: Sequence[PointEstimate]) -> list[PointEstimate]:
    """The points with a finite response, sorted by frequency, phase unwrapped.

    Parameters
    ----------
    points : sequence of PointEstimate
        In any order; phases in any range.

    Returns
    -------
    list of PointEstimate
        Copies whose ``phase_deg`` (and ``phase_deg_ci``) are shifted by multiples of
        360 deg so that the phase is continuous along frequency and the first lies in
        (-270, 90]. Points at the same frequency are kept (and get the same branch).
    """
    good = sorted((p for p in points if _finite_point(p)), key=lambda p: p.omega_rad_s)
    if not good:
        return []
    raw = np.array([p.phase_deg for p in good])
    unwrapped = np.unwrap(raw, period=360.0)
    unwrapped -= 360.0 * math.ceil((unwrapped[0] - 90.0) / 360.0)
    out = []
    for p, new in zip(good, unwrapped):
        shift = float(new - p.phase_deg)
        ci = None if p.phase_deg_ci is None else p.phase_deg_ci.shifted(shift)
        out.append(replace(p, phase_deg=float(new), phase_deg_ci=ci))
    return out


def bode_order(points: Sequence[PointEstimate]) -> list[PointEstimate]:
    """Every point, sorted by frequency, finite ones with the phase unwrapped.

    The order the margins, ``results.json``, ``analyze`` and the Bode plot use. Points
    without a finite response are kept for the record, at their frequency (or last).
    """
    unusable = [p for p in points if not _finite_point(p)]
    return sorted(unwrap_points(points) + unusable,
                  key=lambda p: (not math.isfinite(p.omega_rad_s), p.omega_rad_s))


def frequency_response(points: Sequence[PointEstimate]) -> FrequencyResponse:
    """Sorted, unwrapped response with points at the same frequency merged.

    Points at one frequency are averaged with inverse-variance weights (from their CI
    half-widths; equal weights if one has no CI).

    Raises
    ------
    EstimationError
        No point with a finite gain and phase.
    """
    pts = unwrap_points(points)
    if not pts:
        raise EstimationError("no measured point with a finite gain and phase")
    groups: list[list[PointEstimate]] = [[pts[0]]]
    for p in pts[1:]:
        ref = groups[-1][0].omega_rad_s
        if abs(p.omega_rad_s - ref) <= _SAME_OMEGA_REL * ref:
            groups[-1].append(p)
        else:
            groups.append([p])
    rows = [_merge(g) for g in groups]
    arr = np.array(rows, dtype=float)
    return FrequencyResponse(*(arr[:, i] for i in range(7)))


def _merge(group: list[PointEstimate]) -> tuple[float, ...]:
    if len(group) == 1:
        p = group[0]
        g_lo, g_hi = p.gain_db_ci if p.gain_db_ci is not None else (math.nan, math.nan)
        p_lo, p_hi = p.phase_deg_ci if p.phase_deg_ci is not None else (math.nan, math.nan)
        return p.omega_rad_s, p.gain_db, p.phase_deg, g_lo, g_hi, p_lo, p_hi
    omega = float(np.mean([p.omega_rad_s for p in group]))
    out = [omega]
    for value, ci in (("gain_db", "gain_db_ci"), ("phase_deg", "phase_deg_ci")):
        values = np.array([getattr(p, value) for p in group])
        halves = np.array([math.nan if getattr(p, ci) is None else getattr(p, ci).half_width
                           for p in group])
        if value == "phase_deg":  # same branch as the group's first point
            values = values[0] + np.remainder(values - values[0] + 180.0, 360.0) - 180.0
        if np.all(np.isfinite(halves)) and np.all(halves > 0):
            weights = 1.0 / halves ** 2
            half = 1.0 / math.sqrt(weights.sum())
        else:
            weights = np.ones_like(values)
            half = math.nan
        centre = float(np.sum(weights * values) / weights.sum())
        out += [centre, centre - half, centre + half]
    return out[0], out[1], out[4], out[2], out[3], out[5], out[6]


def response_curve(points: Sequence[PointEstimate], points_per_decade: int = 100
                   ) -> ResponseCurve:
    """The interpolated response between the lowest and the highest measured frequency.

    Parameters
    ----------
    points : sequence of PointEstimate
        Measured points.
    points_per_decade : int
        Grid density.

    Returns
    -------
    ResponseCurve
        Interpolated exactly as the margins are computed.
    """
    fr = frequency_response(points)
    u = fr.log_omega
    decades = (u[-1] - u[0]) / math.log(10.0)
    n = max(int(math.ceil(decades * points_per_decade)), 1) + 1
    grid = np.union1d(np.linspace(u[0], u[-1], n), u)
    curves = [np.interp(grid, u, y) for y in (fr.gain_db, fr.phase_deg, fr.gain_db_lo,
                                             fr.gain_db_hi, fr.phase_deg_lo, fr.phase_deg_hi)]
    return ResponseCurve(np.exp(grid), *curves)


def crossings_of(u: np.ndarray, values: np.ndarray, level: float) -> np.ndarray:
    """Where a piecewise-linear function of ``u`` equals ``level`` (sorted, unique).

    Parameters
    ----------
    u, values : numpy.ndarray
        Nodes (increasing) and the function's values there.
    level : float
        The level.

    Returns
    -------
    numpy.ndarray
        Values of ``u``; a node exactly at the level is reported once.
    """
    d = values - level
    out = list(u[d == 0.0])
    i = np.flatnonzero(d[:-1] * d[1:] < 0.0)
    out += list(u[i] + (u[i + 1] - u[i]) * d[i] / (d[i] - d[i + 1]))
    return np.unique(np.array(out, dtype=float))


MAX_BRACKET_OCTAVES = 0.5
"""Widest bracket (octaves between the two points around a crossing) a margin is
measured from; across a wider one it is only interpolated."""

GAP_OCTAVES = 1.5
"""Adjacent points further apart than this (octaves) get a note: between them the
response is interpolated, and a crossing there may be missed or misplaced."""


def frequency_gap_notes(omega_rad_s: Sequence[float] | np.ndarray) -> list[str]:
    """A note for each pair of adjacent frequencies more than :data:`GAP_OCTAVES` apart."""
    omega_rad_s = np.sort(np.asarray(omega_rad_s, dtype=float))
    notes = []
    for lo, hi in zip(omega_rad_s[:-1], omega_rad_s[1:]):
        octaves = math.log2(hi / lo) if lo > 0 else math.inf
        if octaves > GAP_OCTAVES:
            notes.append(
                f"{lo:.3g} and {hi:.3g} rad/s are {octaves:.1f} octaves apart: the response "
                "between them is interpolated, a crossing there may be missed; measure a "
                "frequency in between to be sure"
            )
    return notes


def compute_margins(points: Sequence[PointEstimate]) -> Margins:
    """Gain, phase and modulus margins of the measured loop, with bounds.

    Parameters
    ----------
    points : sequence of PointEstimate
        Measured points (any order; points without a finite response are ignored).

    Returns
    -------
    Margins
        See :class:`~benchctl.estimation.types.Margins`. With a single point no
        crossing can be bracketed.

    Raises
    ------
    EstimationError
        No point with a finite gain and phase.
    """
    fr = frequency_response(points)
    u, gain, phase = fr.log_omega, fr.gain_db, fr.phase_deg
    notes: list[str] = []
    omega_range = Interval(float(fr.omega_rad_s[0]), float(fr.omega_rad_s[-1]))
    span = f"{omega_range.lo:.3g}-{omega_range.hi:.3g} rad/s"

    phase_x = []
    for level in _phase_levels(phase):
        for x in crossings_of(u, phase, level):
            phase_x.append(Crossing(math.exp(x), float(np.interp(x, u, gain)), level))
    phase_x.sort(key=lambda c: c.omega_rad_s)
    gain_x = [Crossing(math.exp(x), 0.0, float(np.interp(x, u, phase)))
              for x in crossings_of(u, gain, 0.0)]

    gm = gm_db = omega_pc = gm_interp = gm_octaves = None
    gm_ci = None
    if phase_x:
        best = min(phase_x, key=lambda c: abs(c.gm_db))
        gm_interp, omega_pc = best.gm_db, best.omega_rad_s
        gm_octaves = _bracket_octaves(fr.omega_rad_s, omega_pc)
        if gm_octaves <= MAX_BRACKET_OCTAVES + 1e-9:
            gm_db = gm_interp
            gm = 10.0 ** (gm_db / 20.0)
            if fr.has_band:
                bounds = margin_interval(fr, "phase", best.phase_deg, math.log(omega_pc))
                gm_ci = None if bounds is None else Interval(-bounds[1], -bounds[0])
        else:
            notes.append(_not_measured("gain margin", f"{gm_interp:.2f} dB", omega_pc,
                                       gm_octaves, fr.omega_rad_s))
    else:
        notes.append(f"no -180 deg crossing in {span} (phase {phase.min():.1f} to "
                     f"{phase.max():.1f} deg): gain margin not bracketed")

    pm = omega_gc = pm_interp = pm_octaves = None
    pm_ci = None
    if gain_x:
        best = min(gain_x, key=lambda c: abs(c.pm_deg))
        pm_interp, omega_gc = best.pm_deg, best.omega_rad_s
        pm_octaves = _bracket_octaves(fr.omega_rad_s, omega_gc)
        if pm_octaves <= MAX_BRACKET_OCTAVES + 1e-9:
            pm = pm_interp
            if fr.has_band:
                bounds = margin_interval(fr, "gain", 0.0, math.log(omega_gc))
                offset = pm - best.phase_deg
                pm_ci = None if bounds is None else Interval(bounds[0] + offset, bounds[1] + offset)
        else:
            notes.append(_not_measured("phase margin", f"{pm_interp:.1f} deg", omega_gc,
                                       pm_octaves, fr.omega_rad_s))
    else:
        notes.append(f"no 0 dB crossing in {span} (gain {gain.min():.2f} to "
                     f"{gain.max():.2f} dB): phase margin not bracketed")

    notes += frequency_gap_notes(fr.omega_rad_s)
    mm, omega_mm = _modulus_margin(u, gain, phase)
    return Margins(gm=gm, gm_db=gm_db, omega_pc_rad_s=omega_pc, pm_deg=pm,
                   omega_gc_rad_s=omega_gc, modulus_margin=mm, omega_mm_rad_s=omega_mm,
                   gm_db_ci=gm_ci, pm_deg_ci=pm_ci, gm_bracketed=bool(phase_x),
                   pm_bracketed=bool(gain_x), phase_crossings=tuple(phase_x),
                   gain_crossings=tuple(gain_x), omega_range_rad_s=omega_range,
                   notes=tuple(notes), gm_db_interpolated=gm_interp, pm_deg_interpolated=pm_interp,
                   gm_bracket_octaves=gm_octaves, pm_bracket_octaves=pm_octaves)


def _bracket_octaves(omega_rad_s: np.ndarray, omega_x: float) -> float:
    """Octaves between the measured points either side of ``omega_x`` (0 on a point)."""
    if np.any(np.abs(omega_rad_s - omega_x) <= _SAME_OMEGA_REL * omega_x):
        return 0.0
    i = int(np.searchsorted(omega_rad_s, omega_x))
    i = min(max(i, 1), omega_rad_s.size - 1)
    return math.log2(float(omega_rad_s[i] / omega_rad_s[i - 1]))


def _not_measured(what: str, value: str, omega_x: float, octaves: float,
                  omega_rad_s: np.ndarray) -> str:
    i = min(max(int(np.searchsorted(omega_rad_s, omega_x)), 1), omega_rad_s.size - 1)
    return (f"{what} not measured: its crossing near {omega_x:.3g} rad/s lies between "
            f"{omega_rad_s[i - 1]:.3g} and {omega_rad_s[i]:.3g} rad/s, a bracket of {octaves:.2f} octave "
            f"(a margin needs at most {MAX_BRACKET_OCTAVES:g}); interpolated {value}, not a margin")


def _phase_levels(phase: np.ndarray) -> list[float]:
    """Every -180 + 360 k within the phase's range."""
    k_lo = math.ceil((phase.min() + 180.0) / 360.0)
    k_hi = math.floor((phase.max() + 180.0) / 360.0)
    return [-180.0 + 360.0 * k for k in range(k_lo, k_hi + 1)]


def crossing_spread(fr: FrequencyResponse, i: int, x: float, *, crossed: CrossingKind
                    ) -> tuple[float, float, float, float]:
    """95 % half-widths at a crossing on the line through points ``i`` and ``i + 1``.

    Parameters
    ----------
    fr : FrequencyResponse
        The measured response (with its CI band).
    i : int
        The segment: the crossing lies between points ``i`` and ``i + 1`` (a crossing
        outside it is taken at the nearer end).
    x : float
        The crossing, in ``u = ln omega``.
    crossed : {"phase", "gain"}
        What crosses its level there: the phase (the gain margin is read, in dB) or the
        gain (the phase margin is read, in deg).

    Returns
    -------
    (margin, crossed, read, ratio) : tuple of float
        The margin's half-width: the root sum of squares of both points' read CI
        half-widths and their crossed CI half-widths times ``ratio``, each weighted by
        the point's share of the line at the crossing (independent errors, see the
        module's notes); infinite without CIs or when the crossed quantity is flat. Then
        the crossed and the read quantity's half-widths interpolated at the crossing, and
        ``ratio``, the segment's ``|d read / d crossed|`` (dB per deg, or deg per dB).
    """
    u = fr.log_omega
    du = float(u[i + 1] - u[i])
    t = min(max((x - float(u[i])) / du, 0.0), 1.0) if du > 0 else 0.0
    (level, level_lo, level_hi), (value, value_lo, value_hi) = _sides(fr, crossed)
    level_half, value_half = 0.5 * (level_hi - level_lo), 0.5 * (value_hi - value_lo)
    crossed_half = float((1 - t) * level_half[i] + t * level_half[i + 1])
    read_half = float((1 - t) * value_half[i] + t * value_half[i + 1])
    level_step = abs(float(level[i + 1] - level[i]))
    if not (math.isfinite(crossed_half) and math.isfinite(read_half)) or level_step == 0.0:
        return math.inf, crossed_half, read_half, math.inf
    ratio = abs(float(value[i + 1] - value[i])) / level_step
    margin_var = sum(w * w * (float(value_half[k]) ** 2 + (ratio * float(level_half[k])) ** 2)
                     for w, k in ((1 - t, i), (t, i + 1)))
    return math.sqrt(margin_var), crossed_half, read_half, ratio


def margin_interval(fr: FrequencyResponse, crossed: CrossingKind, level: float, u0: float
                    ) -> tuple[float, float] | None:
    """95 % bounds of the value read at a crossing (see the module's notes).

    Parameters
    ----------
    fr : FrequencyResponse
        The measured response with its CI band (:attr:`FrequencyResponse.has_band`).
    crossed : {"phase", "gain"}
        What crosses ``level`` at ``u0``: the phase (the gain, in dB, is read) or the gain
        (the phase, in deg, is read).
    level : float
        The level crossed (``-180 + 360 k`` deg, or 0 dB).
    u0 : float
        The crossing on the interpolated response, in ``u = ln omega``.

    Returns
    -------
    (lo, hi) or None
        Bounds of the gain (dB) or phase (deg) read there; ``None`` if the band holds
        ``level`` up to an end of the measured range.
    """
    u = fr.log_omega
    (_, band_lo, band_hi), (value, value_lo, value_hi) = _sides(fr, crossed)
    region = _band_region(u, band_lo, band_hi, level, u0)
    if region is None:
        return None
    first = min(max(int(np.searchsorted(u, region[0], side="right")) - 1, 0), u.size - 2)
    last = min(max(int(np.searchsorted(u, region[-1], side="left")) - 1, first), u.size - 2)
    if last - first > 1:
        return (float(np.min(np.interp(region, u, value_lo))),
                float(np.max(np.interp(region, u, value_hi))))
    half = max(crossing_spread(fr, i, u0, crossed=crossed)[0] for i in range(first, last + 1))
    centre = float(np.interp(u0, u, value))
    return centre - half, centre + half


def _sides(fr: FrequencyResponse, crossed: CrossingKind
           ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(value, lo, hi)`` of the crossed quantity, then of the one read."""
    phase = (fr.phase_deg, fr.phase_deg_lo, fr.phase_deg_hi)
    gain = (fr.gain_db, fr.gain_db_lo, fr.gain_db_hi)
    return (phase, gain) if crossed == "phase" else (gain, phase)


def _band_region(u: np.ndarray, band_lo: np.ndarray, band_hi: np.ndarray, level: float,
                 u0: float) -> np.ndarray | None:
    """The nodes (points and band crossings, sorted) of the interval around ``u0`` where
    the band contains ``level``; ``None`` if that interval reaches an end of the range."""
    cand = np.unique(np.concatenate((u, crossings_of(u, band_lo, level),
                                     crossings_of(u, band_hi, level), [u0])))
    tol = 1e-9 * max(1.0, abs(level))

    def inside(x: np.ndarray) -> np.ndarray:
        return ((np.interp(x, u, band_lo) <= level + tol)
                & (np.interp(x, u, band_hi) >= level - tol))

    ok_nodes = inside(cand)
    ok_mids = inside(0.5 * (cand[:-1] + cand[1:]))
    i0 = int(np.argmin(np.abs(cand - u0)))
    left = i0
    while left > 0 and ok_mids[left - 1] and ok_nodes[left - 1]:
        left -= 1
    right = i0
    while right < cand.size - 1 and ok_mids[right] and ok_nodes[right + 1]:
        right += 1
    if left == 0 or right == cand.size - 1:
        return None
    return cand[left:right + 1]


def _modulus_margin(u: np.ndarray, gain_db: np.ndarray, phase_deg: np.ndarray
                    ) -> tuple[float, float]:
    """``min |1 + L|`` over the interpolated response and its frequency."""
    def distance(x):
        g = 10.0 ** (np.interp(x, u, gain_db) / 20.0)
        p = np.radians(np.interp(x, u, phase_deg))
        return np.abs(1.0 + g * np.exp(1j * p))

    if u.size == 1:
        return float(distance(u)[0]), float(math.exp(u[0]))
    fine = np.unique(np.concatenate([np.linspace(a, b, _MM_SAMPLES_PER_SEGMENT)
                                     for a, b in zip(u[:-1], u[1:])]))
    d = distance(fine)
    i = int(np.argmin(d))
    lo, hi = fine[max(i - 1, 0)], fine[min(i + 1, fine.size - 1)]
    best_x, best_d = float(fine[i]), float(d[i])
    if hi > lo:
        res = optimize.minimize_scalar(lambda x: float(distance(x)), bounds=(lo, hi),
                                       method="bounded", options={"xatol": 1e-10})
        if res.fun < best_d:
            best_x, best_d = float(res.x), float(res.fun)
    return best_d, math.exp(best_x)


def _finite_point(p: PointEstimate) -> bool:
    return (math.isfinite(p.omega_rad_s) and p.omega_rad_s > 0 and math.isfinite(p.gain_db)
            and math.isfinite(p.phase_deg))
