"""The early-stop rule: is what is known so far already below a threshold?

Checked after every point with the tuning's points measured so far:

1. the gain margin's lower 95 % confidence bound (or the margin itself when it has no
   bound) is below ``min_gain_margin_db``;
2. the phase margin's lower bound is below ``min_phase_margin_deg``;
A margin that is not measured (its crossing bracketed too widely, ``gm_db`` ``None``)
is checked through its interpolated value (``gm_db_interpolated``): a stop on it errs
on the safe side.

3. a single point near -180 degrees already implies a gain margin below the threshold:
   its phase confidence interval, widened by ``PHASE_NEAR_DEG``, contains -180 (mod
   360) and its gain's upper bound is above ``-min_gain_margin_db``. This catches a
   tuning whose phase crossover has not been bracketed yet, before the sweep measures
   the next, possibly unstable, frequency.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

PHASE_NEAR_DEG = 10.0
"""How far (degrees) outside its CI a point's phase may be from -180 to count as 'near'."""


def _lower(value: Any, ci: Any) -> float | None:
    if ci is not None:
        lo = ci[0]
        if lo is not None and math.isfinite(lo):
            return float(lo)
    if value is not None and math.isfinite(value):
        return float(value)
    return None


def threshold_breach(
    margins: Any,
    points: Sequence[Any],
    *,
    min_gain_margin_db: float | None,
    min_phase_margin_deg: float | None,
) -> str | None:
    """Return why the sweep must stop, or ``None``.

    Parameters
    ----------
    margins : Margins
        The tuning's margins so far (attributes ``gm_db``, ``gm_db_ci``, ``pm_deg``,
        ``pm_deg_ci``, ``omega_pc_rad_s``, ``omega_gc_rad_s``).
    points : sequence of PointEstimate
        The tuning's points so far (``omega_rad_s``, ``gain_db``, ``gain_db_ci``,
        ``phase_deg``, ``phase_deg_ci``).
    min_gain_margin_db, min_phase_margin_deg : float or None
        The plan's thresholds; ``None`` disables one.

    Returns
    -------
    str or None
        A one-line reason naming the margin, its bound and the threshold.
    """
    if min_gain_margin_db is not None and margins is not None:
        gm_lo = _lower(margins.gm_db, margins.gm_db_ci)
        interpolated = getattr(margins, "gm_db_interpolated", None)
        if margins.gm_db is None and interpolated is not None and interpolated < min_gain_margin_db:
            return (f"gain margin not measured, interpolated {interpolated:.2f} dB near "
                    f"{margins.omega_pc_rad_s:.3g} rad/s is below the threshold "
                    f"{min_gain_margin_db:g} dB")
        if gm_lo is not None and gm_lo < min_gain_margin_db:
            return (
                f"gain margin {margins.gm_db:.2f} dB (95% lower bound {gm_lo:.2f} dB) at "
                f"{margins.omega_pc_rad_s:.3g} rad/s is below the threshold "
                f"{min_gain_margin_db:g} dB"
            )
    if min_phase_margin_deg is not None and margins is not None:
        pm_lo = _lower(margins.pm_deg, margins.pm_deg_ci)
        interpolated = getattr(margins, "pm_deg_interpolated", None)
        if margins.pm_deg is None and interpolated is not None and interpolated < min_phase_margin_deg:
            return (f"phase margin not measured, interpolated {interpolated:.1f} deg near "
                    f"{margins.omega_gc_rad_s:.3g} rad/s is below the threshold "
                    f"{min_phase_margin_deg:g} deg")
        if pm_lo is not None and pm_lo < min_phase_margin_deg:
            return (
                f"phase margin {margins.pm_deg:.1f} deg (95% lower bound {pm_lo:.1f} deg) at "
                f"{margins.omega_gc_rad_s:.3g} rad/s is below the threshold "
                f"{min_phase_margin_deg:g} deg"
            )
    if min_gain_margin_db is not None:
        for p in points:
            if p.phase_deg is None or p.gain_db is None or not math.isfinite(p.phase_deg):
                continue
            k = round((p.phase_deg + 180.0) / 360.0)
            target = -180.0 + 360.0 * k
            lo, hi = p.phase_deg_ci if p.phase_deg_ci is not None else (p.phase_deg, p.phase_deg)
            lo = p.phase_deg if lo is None or not math.isfinite(lo) else lo
            hi = p.phase_deg if hi is None or not math.isfinite(hi) else hi
            if not (lo - PHASE_NEAR_DEG <= target <= hi + PHASE_NEAR_DEG):
                continue
            gain_hi = p.gain_db_ci[1] if p.gain_db_ci is not None else p.gain_db
            if gain_hi is None or not math.isfinite(gain_hi):
                gain_hi = p.gain_db
            if -gain_hi < min_gain_margin_db:
                return (
                    f"point at {p.omega_rad_s:.3g} rad/s has phase {p.phase_deg:.1f} deg "
                    f"(near -180) and gain up to {gain_hi:.2f} dB: gain margin below the "
                    f"threshold {min_gain_margin_db:g} dB"
                )
    return None
