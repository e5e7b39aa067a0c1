"""How a later auto tuning follows the previous tuning's crossings (pure numerics).

:class:`~benchctl.sweep.planner_auto.AdaptivePlanner` seeds a later tuning with a pair of
points around each crossing it carries (:func:`brackets_to_carry`). When the pair shows
the crossing outside it, the straight line through the pair says where it went
(:func:`extension_omega`), unless the crossing is gone rather than moved
(:func:`crossing_gone`, which this line's target feeds); a pair clear of the level on one
side is :func:`crossing_left_pair`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from benchctl.estimation.margins import frequency_response
from benchctl.estimation.types import PointEstimate
from benchctl.sweep.placement import Bracket, ResponseReading, octaves_between, read_response
from benchctl.sweep.planner_settings import PlacementSettings

_LN2 = math.log(2.0)


def brackets_to_carry(previous: Sequence[PointEstimate], earlier: Sequence[Sequence[PointEstimate]]
                      ) -> tuple[list[Bracket], list[Bracket]]:
    """The previous tuning's crossings, and of a kind it found none of (its margin not
    measured: a crossing lost on the way), the latest earlier tuning's: without them a
    lost 0 dB crossing stayed lost for every later tuning (the gap rules look only where
    a tuning came near a crossing, and a crossing at the band's low end is within a gap
    they accept).

    Parameters
    ----------
    previous : sequence of PointEstimate
        The previous tuning's points.
    earlier : sequence of sequences of PointEstimate
        The tunings before it, oldest first.

    Returns
    -------
    (list of Bracket, list of Bracket)
        All the crossings to carry, and those of them taken from an earlier tuning.
    """
    brackets = list(read_response(previous).brackets) if previous else []
    from_earlier: list[Bracket] = []
    for kind in ("phase", "gain"):
        if any(b.kind == kind for b in brackets):
            continue
        for points in reversed(earlier):
            older = [b for b in read_response(points).brackets if b.kind == kind]
            if older:
                from_earlier += older
                break
    return brackets + from_earlier, from_earlier


def pair_radius_octaves(settings: PlacementSettings) -> float:
    """How far from a carried crossing its pair's points lie at most (with slack)."""
    s = settings
    return 1.5 * max(s.bracket_half_octaves, s.far_end_octaves if s.read_offset_octaves > 0 else 0.0)


def rebracketed(carried: Bracket, reading: ResponseReading, settings: PlacementSettings) -> bool:
    """Whether this tuning brackets a crossing of the carried one's kind near it."""
    return any(b.kind == carried.kind
               and octaves_between(b.omega_rad_s, carried.predicted_omega_rad_s) <= settings.coarse_octaves
               for b in reading.brackets)


def pair_ends(carried: Bracket, reading: ResponseReading, settings: PlacementSettings
              ) -> tuple[float, float] | None:
    """The lowest and highest frequency measured around a carried crossing (None: under two)."""
    centre = carried.predicted_omega_rad_s
    radius = pair_radius_octaves(settings)
    pair = [w for w in reading.omega_rad_s if octaves_between(w, centre) <= radius]
    return (min(pair), max(pair)) if len(pair) >= 2 else None


def level_distance(carried: Bracket, reading: ResponseReading, lo: float, hi: float) -> tuple[float, float]:
    """Value minus level at the pair's two ends (phase in deg or gain in dB)."""
    v_lo, v_hi = reading.value_at(carried.kind, lo), reading.value_at(carried.kind, hi)
    level = 0.0
    if carried.kind == "phase":  # the -180 + 360 k nearest the pair (unwrapping may differ)
        level = -180.0 + 360.0 * round((0.5 * (v_lo + v_hi) + 180.0) / 360.0)
    return v_lo - level, v_hi - level


def extension_omega(carried: Bracket, reading: ResponseReading, settings: PlacementSettings) -> float | None:
    """Where the straight line through the pair reaches the level, at least the pair's
    offset (``bracket_half_octaves``) and at most an octave beyond it (None: inside the
    pair, or no pair). Not clipped to the band.

    At least as far beyond as the pair's points lie from the crossing: where the line
    reaches the level right at an end (P = 0.4 -> 1.2: the 0 dB pair's near end at -0.00
    dB) a point next to that end would be too close to place, and the crossing was left
    unbracketed.
    """
    pair = pair_ends(carried, reading, settings)
    if pair is None:
        return None
    lo, hi = pair
    d_lo, d_hi = level_distance(carried, reading, lo, hi)
    if d_lo == d_hi:
        return None
    x = d_lo / (d_lo - d_hi)  # where the line reaches the level, in units of the pair
    u_lo, u_hi = math.log(lo), math.log(hi)
    u = u_lo + x * (u_hi - u_lo)
    if u_lo <= u <= u_hi:
        return None
    least, most = settings.bracket_half_octaves * _LN2, _LN2
    u = min(u, u_lo - least) if u < u_lo else max(u, u_hi + least)
    u = min(max(u, u_lo - most), u_hi + most)
    return math.exp(u)


def _pair_points(carried: Bracket, measured: Sequence[PointEstimate], radius_octaves: float
                 ) -> list[PointEstimate]:
    """This tuning's points with a phase within ``radius_octaves`` of a carried crossing."""
    centre = carried.predicted_omega_rad_s
    return [p for p in measured if math.isfinite(p.omega_rad_s) and math.isfinite(p.phase_deg)
            and octaves_between(p.omega_rad_s, centre) <= radius_octaves]


def crossing_left_pair(carried: Bracket, measured: Sequence[PointEstimate], radius_octaves: float,
                       near_phase_deg: float) -> bool:
    """Whether the points around a carried -180 deg crossing all lie on one side of -180
    deg, each more than ``near_phase_deg`` (plus its CI) away: the crossing left the pair,
    and a local fit inside it reads nothing (P = 0.4's crossing near 5.5 rad/s, where P =
    0.2's phase dipped to -192 deg, is gone: -148 and -155 deg at the pair, and the fit
    point took 7-9 periods, 8-10 s).

    Parameters
    ----------
    carried : Bracket
        The previous tuning's crossing.
    measured : sequence of PointEstimate
        This tuning's points so far.
    radius_octaves : float
        The pair's points lie at most this far from the predicted crossing.
    near_phase_deg : float
        How far from -180 deg (beyond its CI) each must lie.
    """
    centre = carried.predicted_omega_rad_s
    pair = _pair_points(carried, measured, radius_octaves)
    if len(pair) < 2 or not (min(p.omega_rad_s for p in pair) < centre < max(p.omega_rad_s for p in pair)):
        return False
    offsets = [math.remainder(p.phase_deg + 180.0, 360.0) for p in pair]
    if not (all(d > 0.0 for d in offsets) or all(d < 0.0 for d in offsets)):
        return False
    return all(abs(d) > near_phase_deg + p.phase_ci_half_width_deg for d, p in zip(offsets, pair))


def phase_offset_at(points: Sequence[PointEstimate], omega_rad_s: float) -> tuple[float, float] | None:
    """The phase's offset from the nearest ``-180 + 360 k`` deg at ``omega_rad_s``, on the
    straight line (in ``ln omega``) between the two points around it, with the larger of
    their phase CI half-widths (inf where one has none); None outside the points' range.

    Parameters
    ----------
    points : sequence of PointEstimate
        One tuning's points, any order.
    omega_rad_s : float
        Where to read it.
    """
    usable = [p for p in points if math.isfinite(p.omega_rad_s) and p.omega_rad_s > 0
              and math.isfinite(p.gain_db) and math.isfinite(p.phase_deg)]
    if not usable:
        return None
    fr = frequency_response(usable)
    omega = fr.omega_rad_s
    if omega.size < 2 or not omega[0] <= omega_rad_s <= omega[-1]:
        return None
    i = min(max(int(np.searchsorted(omega, omega_rad_s)), 1), omega.size - 1)
    u = np.log(omega[i - 1:i + 1])
    t = 0.0 if u[1] == u[0] else (math.log(omega_rad_s) - u[0]) / (u[1] - u[0])
    phase_deg = (1.0 - t) * fr.phase_deg[i - 1] + t * fr.phase_deg[i]
    halves = 0.5 * (fr.phase_deg_hi[i - 1:i + 1] - fr.phase_deg_lo[i - 1:i + 1])
    half = float(np.max(halves)) if np.all(np.isfinite(halves)) else math.inf
    return math.remainder(phase_deg + 180.0, 360.0), half


def crossing_gone(carried: Bracket, measured: Sequence[PointEstimate], previous: Sequence[PointEstimate],
                  beyond_rad_s: float, radius_octaves: float, near_phase_deg: float) -> bool:
    """Whether a carried -180 deg crossing is gone rather than moved out of its pair.

    It is gone when all three hold:

    - the pair lies on one side of -180 deg, clear of it (:func:`crossing_left_pair`);
    - at both ends of the pair the phase has moved to that side since the previous
      tuning (the crossing did not slide past the pair: the response rose, or fell, away
      from the level there);
    - where the straight line through the pair would reach -180 deg beyond it
      (``beyond_rad_s``, the extension point's frequency), the previous tuning measured
      the phase on that same side, more than ``near_phase_deg`` beyond its CI.

    The line through the pair then points at a crossing neither tuning shows. P = 0.2's
    phase dips to -190 deg between 5.5 and 9 rad/s; at P = 0.4 the dip stops at -155 deg
    (-155 and -147 deg at the pair, 22-36 deg higher than P = 0.2's there), and the line
    reached -180 deg at 3.3 rad/s, where P = 0.2 read -154 deg: the extension point there
    (1.9 s periods after 0.3 s ones) took 14 s and read -146 deg. A crossing that moved
    leaves the pair on the other side of the level at the extension point, or the phase
    moving towards the level at the pair, and is looked for as before.

    Parameters
    ----------
    carried : Bracket
        The previous tuning's crossing.
    measured, previous : sequence of PointEstimate
        This tuning's points so far, and the previous tuning's.
    beyond_rad_s : float
        Where the line through the pair reaches -180 deg, outside the pair.
    radius_octaves, near_phase_deg : float
        As for :func:`crossing_left_pair`.
    """
    if carried.kind != "phase" or not crossing_left_pair(carried, measured, radius_octaves, near_phase_deg):
        return False
    pair = _pair_points(carried, measured, radius_octaves)
    side = math.copysign(1.0, math.remainder(pair[0].phase_deg + 180.0, 360.0))
    for p in pair:
        then = phase_offset_at(previous, p.omega_rad_s)
        if then is None:
            return False
        now = math.remainder(p.phase_deg + 180.0, 360.0)
        if side * math.remainder(now - then[0], 360.0) <= 0.0:
            return False
    there = phase_offset_at(previous, beyond_rad_s)
    return there is not None and side * there[0] > near_phase_deg + there[1]


__all__ = ["brackets_to_carry", "crossing_gone", "crossing_left_pair", "extension_omega", "level_distance",
           "pair_ends", "pair_radius_octaves", "phase_offset_at", "rebracketed"]
