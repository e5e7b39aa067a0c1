"""The coarse pass's last point: the 0 dB crossing it approaches, measured instead of the band's end.

The first tuning's coarse pass runs from the band's top down, one octave apart. Its
lowest points are its longest periods: on the throttle loop the band's end, 1 rad/s, is
a 6.3 s period that took 2-3 periods (13-19 s), and the 0 dB crossing it brackets
(near 1.44 rad/s, from 1.81 rad/s at -2.6 dB) was then refined by one more point at the
crossing (3 periods of 4.4 s). When the two lowest points so far rise toward 0 dB, the
line through them (gain in dB over log frequency) predicts the crossing: the point is
placed :data:`BEYOND_OCTAVES` beyond it, and if its gain lies above 0 dB the crossing
is bracketed within ``max_bracket_octaves`` and the band's end is not measured (the
band's edge is left as any gap under ``max_gap_octaves``). If it lies below, the band's
end is measured after it, and the bracket has its near end already: no more points than
before.

:func:`band_end_replacement` decides from the points measured before the band's end
only, so a resumed tuning replays it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from benchctl.estimation.types import PointEstimate
from benchctl.sweep.placement import octaves_between, shifted_octaves

BEYOND_OCTAVES = 0.1
"""How far beyond the predicted crossing the point goes. The line through the coarse
points missed the throttle's crossing by 0.02-0.04 octave (it predicted 1.48-1.50 rad/s
for 1.445). At 0.05 octave (where a later tuning's near end lies below its crossing) the
point read +0.1 dB with a gain interval reaching under 0 dB, and the phase margin had no
interval (the crossing could lie below the point). At 0.1 octave (+0.5 to +0.6 dB in
dry runs) the point is clear of 0 dB, and the other end's weight in the phase margin
(the coarse point above, at the loose targets) stays about a quarter."""


def band_end_replacement(measured: Sequence[PointEstimate], band_end_rad_s: float, *,
                         max_bracket_octaves: float, min_spacing_octaves: float,
                         offset_octaves: float = BEYOND_OCTAVES) -> float | None:
    """The frequency to measure instead of the coarse pass's last point, or None.

    Parameters
    ----------
    measured : sequence of PointEstimate
        The tuning's points so far (the coarse pass above the band's end).
    band_end_rad_s : float
        The coarse pass's last point (the band's low end).
    offset_octaves : float
        How far beyond the predicted crossing (toward the band's end) to measure.
    max_bracket_octaves : float
        The point must lie within this of the lowest point measured (the bracket it forms
        is then narrow enough), less ``min_spacing_octaves``.
    min_spacing_octaves : float
        It must lie at least this far above the band's end.

    Returns
    -------
    float or None
        rad/s; None when the two lowest points do not rise toward 0 dB below 0 dB, or the
        crossing they predict is not close enough to the lowest.
    """
    points = sorted((p for p in measured if math.isfinite(p.omega_rad_s) and math.isfinite(p.gain_db)
                     and p.omega_rad_s > band_end_rad_s), key=lambda p: p.omega_rad_s)
    if len(points) < 2:
        return None
    low, above = points[0], points[1]
    if not above.gain_db < low.gain_db < 0.0:
        return None
    slope_db_per_octave = (low.gain_db - above.gain_db) / math.log2(low.omega_rad_s / above.omega_rad_s)
    crossing = shifted_octaves(low.omega_rad_s, -low.gain_db / slope_db_per_octave)
    omega = shifted_octaves(crossing, -offset_octaves)
    if octaves_between(omega, low.omega_rad_s) > max_bracket_octaves - min_spacing_octaves:
        return None
    if omega <= shifted_octaves(band_end_rad_s, min_spacing_octaves):
        return None
    return omega


def crossed_zero_db(point: PointEstimate, measured_before: Sequence[PointEstimate]) -> bool:
    """Whether ``point`` lies above 0 dB while the lowest point before it lies below."""
    before = [p for p in measured_before if math.isfinite(p.omega_rad_s) and math.isfinite(p.gain_db)]
    if not before or not math.isfinite(point.gain_db):
        return False
    low = min(before, key=lambda p: p.omega_rad_s)
    return point.gain_db > 0.0 > low.gain_db and point.omega_rad_s < low.omega_rad_s


__all__ = ["BEYOND_OCTAVES", "band_end_replacement", "crossed_zero_db"]
