"""Estimation results -> plain JSON-ready dicts (the ``benchctl analyze --json`` fields).

A point::

    {"period_s", "omega_rad_s", "gain", "gain_db", "phase_deg",
     "gain_db_ci": [lo, hi], "phase_deg_ci": [lo, hi],
     "periods_used", "samples_used", "settled", "t_start_s", "t_end_s",
     "reason", "snr_hw_db", "snr_ch_db", "gaps", "estimator", "ci_method",
     "ci_selection_factor", "ci_serial_factor_gain", "ci_serial_factor_phase",
     "ci_lag1_gain", "ci_lag1_phase"}

(the last five: how much the reported intervals were widened for the stop rule's
selection and for the serial correlation of the periods, and that correlation;
1.0 / null where not applied).

Margins::

    {"gm", "gm_db", "omega_pc_rad_s", "pm_deg", "omega_gc_rad_s", "modulus_margin",
     "gm_db_ci": [lo, hi], "pm_deg_ci": [lo, hi],
     "omega_mm_rad_s", "gm_bracketed", "pm_bracketed", "omega_range_rad_s": [lo, hi],
     "gm_db_interpolated", "pm_deg_interpolated", "gm_bracket_octaves", "pm_bracket_octaves",
     "phase_crossings": [{"omega_rad_s", "gain_db", "phase_deg", "gm_db"}],
     "gain_crossings": [{"omega_rad_s", "gain_db", "phase_deg", "pm_deg"}],
     "notes": [str]}

A margin whose crossing is bracketed more than 0.5 octave wide is not measured:
``gm_db`` (``pm_deg``) is ``null`` and ``gm_db_interpolated`` (``pm_deg_interpolated``)
holds the value read across the bracket, ``gm_bracket_octaves`` its width.

A point may also carry what the planner asked for (``amplitude``, ``role``, ``added``,
``plan_reason``), passed by the sweep as ``planned=``.

What cannot be determined is ``null`` (an unknown interval is ``[null, null]``); NaN
and infinities never reach the JSON.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from benchctl.estimation.types import Crossing, Interval, Margins, PointEstimate


def _num(value: float | None) -> float | None:
    """A finite float, or ``None``."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _interval(ci: Interval | None) -> list[float | None]:
    if ci is None:
        return [None, None]
    return [_num(ci.lo), _num(ci.hi)]


def planned_to_dict(planned: Any) -> dict[str, Any]:
    """The planner's fields of a point (a :class:`~benchctl.sweep.planner.PlannedPoint`)."""
    return {"amplitude": _num(planned.amplitude), "role": planned.role,
            "added": bool(planned.added), "plan_reason": planned.reason}


def point_to_dict(point: PointEstimate, planned: Any = None) -> dict[str, Any]:
    """The JSON fields of one point (see the module docstring), with the planner's
    (``amplitude``, ``role``, ``added``, ``plan_reason``) when ``planned`` is given."""
    extra = {} if planned is None else planned_to_dict(planned)
    return {**_point_fields(point), **extra}


def _point_fields(point: PointEstimate) -> dict[str, Any]:
    return {
        "period_s": _num(point.period_s),
        "omega_rad_s": _num(point.omega_rad_s),
        "gain": _num(point.gain),
        "gain_db": _num(point.gain_db),
        "phase_deg": _num(point.phase_deg),
        "gain_db_ci": _interval(point.gain_db_ci),
        "phase_deg_ci": _interval(point.phase_deg_ci),
        "periods_used": int(point.periods_used),
        "samples_used": int(point.samples_used),
        "settled": bool(point.settled),
        "t_start_s": _num(point.t_start_s),
        "t_end_s": _num(point.t_end_s),
        "reason": point.reason,
        "snr_hw_db": _num(point.snr_hw_db),
        "snr_ch_db": _num(point.snr_ch_db),
        "gaps": int(point.gaps),
        "estimator": point.estimator,
        "ci_method": point.ci_method,
        "ci_selection_factor": _num(point.ci_selection_factor),
        "ci_serial_factor_gain": _num(point.ci_serial_factor_gain),
        "ci_serial_factor_phase": _num(point.ci_serial_factor_phase),
        "ci_lag1_gain": _num(point.ci_lag1_gain),
        "ci_lag1_phase": _num(point.ci_lag1_phase),
    }


def _crossing(c: Crossing, margin_key: str) -> dict[str, Any]:
    margin = c.gm_db if margin_key == "gm_db" else c.pm_deg
    return {"omega_rad_s": _num(c.omega_rad_s), "gain_db": _num(c.gain_db),
            "phase_deg": _num(c.phase_deg), margin_key: _num(margin)}


def margins_to_dict(margins: Margins) -> dict[str, Any]:
    """The JSON fields of the margins (see the module docstring)."""
    return {
        "gm": _num(margins.gm),
        "gm_db": _num(margins.gm_db),
        "omega_pc_rad_s": _num(margins.omega_pc_rad_s),
        "pm_deg": _num(margins.pm_deg),
        "omega_gc_rad_s": _num(margins.omega_gc_rad_s),
        "modulus_margin": _num(margins.modulus_margin),
        "gm_db_ci": _interval(margins.gm_db_ci),
        "pm_deg_ci": _interval(margins.pm_deg_ci),
        "omega_mm_rad_s": _num(margins.omega_mm_rad_s),
        "gm_bracketed": bool(margins.gm_bracketed),
        "pm_bracketed": bool(margins.pm_bracketed),
        "omega_range_rad_s": _interval(margins.omega_range_rad_s),
        "gm_db_interpolated": _num(margins.gm_db_interpolated),
        "pm_deg_interpolated": _num(margins.pm_deg_interpolated),
        "gm_bracket_octaves": _num(margins.gm_bracket_octaves),
        "pm_bracket_octaves": _num(margins.pm_bracket_octaves),
        "phase_crossings": [_crossing(c, "gm_db") for c in margins.phase_crossings],
        "gain_crossings": [_crossing(c, "pm_deg") for c in margins.gain_crossings],
        "notes": list(margins.notes),
    }


def analysis_to_dict(estimator: str, points: Sequence[PointEstimate],
                     margins: Margins | None) -> dict[str, Any]:
    """The whole ``benchctl analyze --json`` document.

    Parameters
    ----------
    estimator : str
        Name of the estimator used.
    points : sequence of PointEstimate
        Written in the order given (``analyze`` passes them sorted by frequency, phases
        unwrapped).
    margins : Margins or None
        ``None`` writes ``"margins": null``.
    """
    return {"estimator": estimator,
            "points": [point_to_dict(p) for p in points],
            "margins": None if margins is None else margins_to_dict(margins)}
