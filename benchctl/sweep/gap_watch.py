"""Whether a later auto tuning must fill a gap: did the earlier tunings come near a crossing there?

Later auto tunings start from the previous tuning's crossings and fill a gap wider than
``max_gap_octaves`` only where the previous tuning came within ``watch_phase_deg`` of
-180 deg or ``watch_gain_db`` of 0 dB inside it, had a crossing there that is not carried,
or measured nothing there (:func:`previous_came_near`).
"""

from __future__ import annotations

from collections.abc import Sequence

from benchctl.estimation.types import PointEstimate
from benchctl.sweep.placement import Bracket, ResponseReading, octaves_between, read_response, response_change
from benchctl.sweep.planner_settings import PlacementSettings


def previous_came_near(lo_rad_s: float, hi_rad_s: float, reading: ResponseReading,
                       history: Sequence[Sequence[PointEstimate]], previous: Sequence[PointEstimate],
                       carried: Sequence[Bracket], settings: PlacementSettings) -> bool:
    """Whether the previous tuning, between ``lo`` and ``hi``, came near a crossing.

    When this tuning has measured both ends, the previous tuning's points inside are
    taken with the change measured at the ends (this tuning minus the previous one,
    gain in dB and phase in deg, interpolated in log frequency between the ends):
    the prediction a gap's interior is skipped on is the previous response moved as
    this tuning was measured to move there, not the previous response as it was.
    When the previous tuning skipped the gap, the latest earlier tuning that
    measured inside it stands in (with the change measured from it), and only if
    this tuning measured both ends.

    Parameters
    ----------
    lo_rad_s, hi_rad_s : float
        The gap's ends.
    reading : ResponseReading
        This tuning's points so far.
    history : sequence of sequences of PointEstimate
        The earlier tunings' points, oldest first (the previous tuning's last).
    previous : sequence of PointEstimate
        The previous tuning's points.
    carried : sequence of Bracket
        The previous tuning's crossings this tuning started from.
    settings : PlacementSettings
    """
    margin = settings.near_resolution_octaves  # the gap's ends are this tuning's points: not its inside
    for k in range(len(history) - 1, -1, -1):
        # the latest tuning that measured inside the gap (a tuning that skipped it did not)
        points = history[k]
        earlier = read_response(points)
        inside = [i for i, w in enumerate(earlier.omega_rad_s)
                  if octaves_between(lo_rad_s, w) > margin and octaves_between(w, hi_rad_s) > margin
                  and lo_rad_s < w < hi_rad_s]
        if inside:
            break
    else:
        return True
    both_ends = lo_rad_s in reading.omega_rad_s and hi_rad_s in reading.omega_rad_s
    if points is not previous and not both_ends:
        return True  # the change from an older tuning must be measured there, not assumed
    change = response_change(earlier, reading, lo_rad_s, hi_rad_s)
    later = [read_response(p) for p in history[k + 1:]]
    if any(lo_rad_s < b.omega_rad_s < hi_rad_s and (points is not previous or b not in carried)
           and not any(superseded(b, r, margin) for r in later)
           for b in earlier.brackets):
        return True
    for i in inside:
        d_gain, d_phase = change(earlier.omega_rad_s[i])
        phase, gain = earlier.phase_deg[i] + d_phase, earlier.gain_db[i] + d_gain
        level = -180.0 + 360.0 * round((phase + 180.0) / 360.0)
        if abs(phase - level) <= settings.watch_phase_deg or abs(gain) <= settings.watch_gain_db:
            return True
    return False


def superseded(bracket: Bracket, later: ResponseReading, radius_octaves: float) -> bool:
    """Whether a later tuning measured either side of an older tuning's crossing, each
    within ``radius_octaves`` of it, and read no crossing of its kind between them: the
    older crossing is outdated there (P = 0.2's -180 deg crossing near 5.5 rad/s, which P =
    0.4's pair at 5.1 and 5.9 rad/s found gone, no longer makes P = 0.6 fill 1.9-6 rad/s).

    Parameters
    ----------
    bracket : Bracket
        The older tuning's crossing.
    later : ResponseReading
        A later tuning's points.
    radius_octaves : float
        How far from the crossing the later points may lie.
    """
    centre = bracket.omega_rad_s
    below = [w for w in later.omega_rad_s if w < centre and octaves_between(w, centre) <= radius_octaves]
    above = [w for w in later.omega_rad_s if w > centre and octaves_between(w, centre) <= radius_octaves]
    if not below or not above:
        return False
    lo, hi = min(below), max(above)
    return not any(b.kind == bracket.kind and lo <= b.omega_rad_s <= hi for b in later.brackets)


__all__ = ["previous_came_near", "superseded"]
