"""The report's tables, as :class:`~benchctl.report.cells.Table` s of numbers with provenance.

- the summary of a sweep (plan, ECU identity, status, bench time, link faults, thresholds);
- the margins in the layout of the thesis's Table 6 (section 7.2): per tuning the gain
  margin in dB and linear, the phase margin, both crossover frequencies, the modulus
  margin, the 95 % intervals, and in a dry run the truth and the difference;
- per tuning its points.

Fields other parts of benchctl add to ``results.json`` are shown when present and as
``n/a`` (or not at all) when absent: ``link``, ``ecu_identity``, ``critical``,
``resumed``, ``restored``, ``thresholds``; per tuning ``quiet_check``, ``prediction``,
``truth.describing_function``; per point ``role``, ``added``, ``amplitude``; margins with
``gm_db: null`` and an interpolated value beside it (not measured).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from benchctl.report.cells import (
    NA,
    Cell,
    Num,
    Source,
    Table,
    difference,
    is_number,
    lookup,
    text_cell,
)

LINK_COUNTERS = ("timeouts", "repeats", "resyncs", "reconnects")
INTERPOLATED_KEYS = ("gm_db_interpolated", "gain_margin_db_interpolated")
"""Where a gain margin read from an interpolated (not measured) crossing may sit."""

STATUS_TEXT = {
    "completed": "completed",
    "stopped_early": "stopped early",
    "failed": "failed",
    "running": "running or cut short (results.json still says \"running\")",
}


# ----------------------------------------------------------------------------- calibration


def varied_calibration(results: Mapping[str, Any]) -> str | None:
    """The one calibration the tunings vary, when they vary exactly one (a one-calibration sweep).

    Returns
    -------
    str or None
        Its name; None when the tunings vary none or several, or set different names.
    """
    calibrations = [t.get("calibration") or {} for t in results["tunings"]]
    if len(calibrations) < 2 or any(set(c) != set(calibrations[0]) for c in calibrations):
        return None
    varied = [k for k in calibrations[0] if len({repr(c[k]) for c in calibrations}) > 1]
    return varied[0] if len(varied) == 1 else None


def calibration_text(calibration: Mapping[str, Any] | None) -> str:
    """``name=value, ...`` (``n/a`` for none)."""
    return ", ".join(f"{k}={v:g}" if is_number(v) else f"{k}={v}"
                     for k, v in (calibration or {}).items()) or NA


# ----------------------------------------------------------------------------- summary


def summary_table(source: Source, label: str, plan_thresholds: Mapping[str, float] | None,
                  plan_file: str | None) -> Table:
    """Key/value rows of one sweep: plan, identity, status, bench time, link, thresholds.

    Parameters
    ----------
    source : Source
        The sweep's results.
    label : str
        The directory's name in the report.
    plan_thresholds : mapping, optional
        ``min_gain_margin_db``/``min_phase_margin_deg`` read from the plan file, used when
        results.json has no ``thresholds``.
    plan_file : str, optional
        Where ``plan_thresholds`` came from.
    """
    r = source.results
    status = str(r.get("status"))
    rows: list[tuple[Cell, ...]] = [
        (text_cell("directory"), text_cell(label)),
        (text_cell("plan"), text_cell(str(r.get("plan") or NA))),
        (text_cell("status"), text_cell(STATUS_TEXT.get(status, status), css=f"status {status}")),
        (text_cell("stop reason"), text_cell(str(r.get("stop_reason") or "none"))),
        (text_cell("bench time"), _with_unit(source.num("bench_time_s", ".1f"), " s")),
    ]
    found = r.get("ecu_identity")
    identity: Mapping[str, Any] = found if isinstance(found, Mapping) else {}
    rows.append((text_cell("ECU identity"),
                 text_cell(f"GET_ID {identity.get('id') or NA}; EPK {identity.get('epk') or NA}")))
    rows.append((text_cell("link faults"), _link_cell(source)))
    rows.append((text_cell("thresholds"), _threshold_cell(source, plan_thresholds, plan_file)))
    quiet = _quiet_cell(source, "quiet_check_initial")
    if quiet is not None:
        rows.append((text_cell("quiet check before the sweep"), quiet))
    forecast = r.get("forecast_next")
    if isinstance(forecast, Mapping):
        rows.append((text_cell("next tuning predicted"), _forecast_cell(source, forecast)))
    if r.get("resumed"):
        rows.append((text_cell("resumed"), text_cell("; ".join(map(str, r["resumed"])))))
    if isinstance(r.get("restored"), Mapping) and r["restored"]:
        rows.append((text_cell("restored"), text_cell(calibration_text(r["restored"]))))
    rows.append((text_cell("tunings"),
                 text_cell(f"{len(r['tunings'])}: " + ", ".join(t["name"] for t in r["tunings"]))))
    return Table(header=("", ""), rows=tuple(rows), css="summary")


def _with_unit(num: Num | None, unit: str) -> Cell:
    return Cell((num, unit)) if num else text_cell(NA, css="na")


def _link_cell(source: Source) -> Cell:
    if not isinstance(source.results.get("link"), Mapping):
        return text_cell(NA + " (not recorded)", css="na")
    parts: list[Num | str] = []
    for name in LINK_COUNTERS:
        num = source.num(f"link.{name}", "d")
        parts += [f"{name} ", num if num else NA, ", "]
    return Cell(tuple(parts[:-1]))


def _threshold_cell(source: Source, plan_thresholds: Mapping[str, float] | None,
                    plan_file: str | None) -> Cell:
    if isinstance(source.results.get("thresholds"), Mapping):
        gm = source.num("thresholds.min_gain_margin_db", "g")
        pm = source.num("thresholds.min_phase_margin_deg", "g")
        return Cell(("GM ≥ ", gm or NA, " dB, PM ≥ ", pm or NA, " deg"))
    if plan_thresholds:
        return text_cell(f"GM ≥ {plan_thresholds['min_gain_margin_db']:g} dB, PM ≥ "
                         f"{plan_thresholds['min_phase_margin_deg']:g} deg (from {plan_file})",
                         css="from-plan")
    return text_cell(NA + " (the plan file is not at hand)", css="na")


# ----------------------------------------------------------------------------- margins


MARGIN_HEADER = ("tuning", "GM [dB]", "GM 95 % [dB]", "GM [-]", "PM [deg]", "PM 95 % [deg]",
                 "ω_pc [rad/s]", "ω_gc [rad/s]", "modulus margin")


def margins_table(source: Source, label: str = "") -> Table:
    """The margins of one sweep's tunings in the layout of Table 6, with truth in a dry run."""
    results = source.results
    tunings = results["tunings"]
    varied = varied_calibration(results)
    has_truth = any(isinstance(t.get("truth"), Mapping) and t["truth"].get("margins")
                    for t in tunings)
    has_df = any(isinstance(describing_function_of(t), Mapping) and describing_function_of(t).get("margins")
                 for t in tunings)
    has_prediction = any(isinstance(t.get("prediction"), Mapping) for t in tunings)
    header = list(MARGIN_HEADER)
    if varied:
        header.insert(1, varied)
    for present, name in ((has_truth, "truth"), (has_df, "truth (DF)")):
        if present:
            header += [f"{name} GM [dB]", "GM − truth [dB]", f"{name} PM [deg]",
                       "PM − truth [deg]"]
    if has_prediction:
        header += ["predicted GM [dB]", "predicted GM 95 % [dB]", "predicted PM [deg]",
                   "predicted PM 95 % [deg]"]
    rows = []
    for i, tuning in enumerate(tunings):
        base = f"tunings[{i}]"
        row = [text_cell(str(tuning["name"]), css="name")]
        if varied:
            row.append(source.cell(f"{base}.calibration.{varied}", "g"))
        row += margin_cells(source, f"{base}.margins")
        for present, name in ((has_truth, "truth"), (has_df, DF_PATH)):
            if present:
                row += _truth_cells(source, base, name)
        if has_prediction:
            row += prediction_cells(source, f"{base}.prediction")
        rows.append(tuple(row))
    caption = "Margins per tuning (the layout of the thesis's Table 6)"
    return Table(header=tuple(header), rows=tuple(rows), css="margins",
                 caption=f"{caption}: {label}" if label else caption)


def margin_cells(source: Source, path: str) -> list[Cell]:
    """GM dB, its CI, GM linear, PM, its CI, ω_pc, ω_gc, modulus margin of ``path``."""
    return [
        _gm_db_cell(source, path),
        source.interval(f"{path}.gm_db_ci", ".2f"),
        source.cell(f"{path}.gm", ".3g"),
        source.cell(f"{path}.pm_deg", ".1f"),
        source.interval(f"{path}.pm_deg_ci", ".1f"),
        source.cell(f"{path}.omega_pc_rad_s", ".4g"),
        source.cell(f"{path}.omega_gc_rad_s", ".4g"),
        source.cell(f"{path}.modulus_margin", ".3f"),
    ]


def _gm_db_cell(source: Source, path: str) -> Cell:
    """GM in dB; an interpolated (not measured) value is shown beside ``n/a`` as such."""
    num = source.num(f"{path}.gm_db", ".2f")
    if num is not None:
        return Cell((num,), css="num")
    for key in INTERPOLATED_KEYS:
        interpolated = source.num(f"{path}.{key}", ".2f")
        if interpolated is not None:
            return Cell((NA + " (interpolated ", interpolated, ", not measured)"), css="num na",
                        title="the phase crossing lies between measured points "
                              "that do not bracket it well enough to count as measured")
    return Cell((NA,), css="num na")


DF_PATH = "truth.describing_function"
"""Where a dry run keeps a tuning's describing-function truth (the nonlinear plant)."""


def describing_function_of(tuning: Mapping[str, Any]) -> Any:
    """A tuning's describing-function truth (``truth.describing_function``), or None."""
    truth = tuning.get("truth")
    return truth.get("describing_function") if isinstance(truth, Mapping) else None


def _truth_cells(source: Source, base: str, name: str) -> list[Cell]:
    estimate_gm = source.num(f"{base}.margins.gm_db", ".2f")
    estimate_pm = source.num(f"{base}.margins.pm_deg", ".1f")
    truth_gm = source.num(f"{base}.{name}.margins.gm_db", ".2f")
    truth_pm = source.num(f"{base}.{name}.margins.pm_deg", ".1f")
    return [Cell((truth_gm,) if truth_gm else (NA,), css="num truth"),
            difference(estimate_gm, truth_gm, "+.2f"),
            Cell((truth_pm,) if truth_pm else (NA,), css="num truth"),
            difference(estimate_pm, truth_pm, "+.1f")]


def prediction_paths(prediction: Any, prefix: str, margin: str) -> tuple[str, str, str] | None:
    """Key paths of a predicted margin's value, lo and hi, in either shape results.json has.

    The sweep writes ``{"gain_margin_db": {"value", "margin", "lo", "hi", "tunings_used"},
    "phase_margin_deg": {...}, "stop_reason"}`` (``value`` is the calibration value the
    margin is predicted at); a flat ``{"gain_margin_db": x, "lo", "hi"}`` is read too.
    """
    if not isinstance(prediction, Mapping):
        return None
    entry = prediction.get(margin)
    if isinstance(entry, Mapping):
        return f"{prefix}.{margin}.margin", f"{prefix}.{margin}.lo", f"{prefix}.{margin}.hi"
    if is_number(entry) and margin == "gain_margin_db":
        return f"{prefix}.{margin}", f"{prefix}.lo", f"{prefix}.hi"
    return None


def prediction_cells(source: Source, path: str) -> list[Cell]:
    """Predicted GM and its interval, predicted PM and its interval (``n/a`` where absent)."""
    prediction = lookup(source.results, path)
    cells = []
    for margin, spec in (("gain_margin_db", ".2f"), ("phase_margin_deg", ".1f")):
        paths = prediction_paths(prediction, path, margin)
        if paths is None:
            cells += [Cell((NA,), css="num na"), Cell((NA,), css="ci na")]
            continue
        lo, hi = source.num(paths[1], spec), source.num(paths[2], spec)
        cells.append(source.cell(paths[0], spec))
        cells.append(Cell(("[", lo, ", ", hi, "]"), css="ci") if lo and hi
                     else Cell((NA,), css="ci na"))
    return cells


def critical_cell(source: Source) -> Cell | None:
    """``NAME = value [lo, hi]`` when results.json has ``critical``; None otherwise."""
    critical = source.results.get("critical")
    if not isinstance(critical, Mapping):
        return None
    value = source.num("critical.value", ".4g")
    lo, hi = source.num("critical.lo", ".4g"), source.num("critical.hi", ".4g")
    parts: list[Num | str] = [f"{critical.get('calibration') or '?'} = ", value or NA]
    if lo and hi:
        parts += [" (95 % ", lo, " … ", hi, ")"]
    return Cell(tuple(parts), css="critical")


# ----------------------------------------------------------------------------- points


def points_table(source: Source, index: int) -> Table:
    """The points of tuning ``index``, in the order results.json holds them (Bode order)."""
    tuning = source.results["tunings"][index]
    points = tuning.get("points") or []
    optional = [k for k in ("role", "added", "amplitude") if any(k in p for p in points)]
    header = ["#", "period [s]", "ω [rad/s]", "gain [-]", "gain [dB]", "gain 95 % [dB]",
              "phase [deg]", "phase 95 % [deg]", "periods", "settled", "SNR Hw / Ch [dB]"]
    header += optional
    rows = []
    for j, point in enumerate(points):
        base = f"tunings[{index}].points[{j}]"
        settled = point.get("settled")
        reason = str(point.get("reason") or "")
        settled_text = "yes" if settled else ("no" if settled is False else NA)
        row = [text_cell(str(j + 1)),
               source.cell(f"{base}.period_s", ".4g"),
               source.cell(f"{base}.omega_rad_s", ".4g"),
               source.cell(f"{base}.gain", ".4g"),
               source.cell(f"{base}.gain_db", ".2f"),
               source.interval(f"{base}.gain_db_ci", ".2f"),
               source.cell(f"{base}.phase_deg", ".1f"),
               source.interval(f"{base}.phase_deg_ci", ".1f"),
               source.cell(f"{base}.periods_used", "d"),
               Cell((settled_text + (f": {reason}" if reason else ""),),
                    css="settled" if settled else "unsettled"),
               _snr_cell(source, base)]
        for key in optional:
            row.append(_optional_cell(source, f"{base}.{key}", point.get(key)))
        rows.append(tuple(row))
    return Table(header=tuple(header), rows=tuple(rows), css="points")


def _snr_cell(source: Source, base: str) -> Cell:
    hw, ch = source.num(f"{base}.snr_hw_db", ".1f"), source.num(f"{base}.snr_ch_db", ".1f")
    return Cell((hw or NA, " / ", ch or NA), css="num")


def _optional_cell(source: Source, path: str, value: Any) -> Cell:
    if is_number(value):
        return source.cell(path, "g")
    if isinstance(value, bool):
        return text_cell("yes" if value else "no")
    return text_cell(NA if value is None else str(value))


def _forecast_cell(source: Source, forecast: Mapping[str, Any]) -> Cell:
    """``TUNING: GM x [lo, hi] dB, PM y [lo, hi] deg; stop reason`` of ``forecast_next``."""
    parts: list[Num | str] = [f"{forecast.get('tuning') or NA}: "]
    for margin, label, unit, spec in (("gain_margin_db", "GM ", " dB", ".2f"),
                                      ("phase_margin_deg", ", PM ", " deg", ".1f")):
        paths = prediction_paths(forecast, "forecast_next", margin)
        value = source.num(paths[0], spec) if paths else None
        lo, hi = (source.num(paths[1], spec), source.num(paths[2], spec)) if paths else (None, None)
        parts += [label, value or NA]
        if value and lo and hi:
            parts += [" [", lo, ", ", hi, "]"]
        if value:
            parts.append(unit)
    if forecast.get("stop_reason"):
        parts.append(f"; not written: {forecast['stop_reason']}")
    return Cell(tuple(parts))


def quiet_check_cell(source: Source, index: int) -> Cell | None:
    """One line on tuning ``index``'s quiet check; None when results.json has none."""
    return _quiet_cell(source, f"tunings[{index}].quiet_check")


def _quiet_cell(source: Source, base: str) -> Cell | None:
    check = lookup(source.results, base)
    if not isinstance(check, Mapping):
        return None
    passed = check.get("passed")
    verdict = "passed" if passed is True else ("failed" if passed is False else NA)
    parts: list[Num | str] = [f"quiet check {verdict}"]
    duration = source.num(f"{base}.duration_s", "g")
    ch_pp = source.num(f"{base}.ch_pp", ".4g")
    if duration:
        parts += [" after ", duration, " s"]
    if ch_pp:
        parts += ["; Ch peak-to-peak ", ch_pp]
    if check.get("reason"):
        parts.append(f"; {check['reason']}")
    return Cell(tuple(parts), css="passed" if check.get("passed") else "failed")
