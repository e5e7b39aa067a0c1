"""The margins table as CSV for a spreadsheet: one row per sweep and tuning, full precision.

Columns are :data:`COLUMNS`; a value that is unknown (``null`` in results.json, a
crossing not bracketed) is an empty field. Numbers are written as Python's ``repr`` of
the float in results.json, so they read back bit for bit. The differences from truth
(a dry run) are estimate minus truth.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from benchctl.report.cells import is_number, lookup
from benchctl.report.results import atomic_write_bytes
from benchctl.report.sweep_dir import SweepDir, check_comparable, load_sweep_dirs
from benchctl.report.tables import calibration_text, prediction_paths, varied_calibration

COLUMNS = (
    "sweep", "status", "tuning", "calibration", "varied_calibration", "varied_value",
    "gm_db", "gm_db_lo", "gm_db_hi", "gm", "pm_deg", "pm_deg_lo", "pm_deg_hi",
    "omega_pc_rad_s", "omega_gc_rad_s", "modulus_margin", "gm_db_interpolated",
    "truth_gm_db", "truth_pm_deg", "gm_db_minus_truth", "pm_deg_minus_truth",
    "predicted_gm_db", "predicted_gm_db_lo", "predicted_gm_db_hi",
    "predicted_pm_deg", "predicted_pm_deg_lo", "predicted_pm_deg_hi",
)

_MARGIN_PATHS = {
    "gm_db": "margins.gm_db", "gm_db_lo": "margins.gm_db_ci[0]", "gm_db_hi": "margins.gm_db_ci[1]",
    "gm": "margins.gm", "pm_deg": "margins.pm_deg", "pm_deg_lo": "margins.pm_deg_ci[0]",
    "pm_deg_hi": "margins.pm_deg_ci[1]", "omega_pc_rad_s": "margins.omega_pc_rad_s",
    "omega_gc_rad_s": "margins.omega_gc_rad_s", "modulus_margin": "margins.modulus_margin",
    "truth_gm_db": "truth.margins.gm_db", "truth_pm_deg": "truth.margins.pm_deg",
}


def _field(value: Any) -> str:
    if is_number(value):
        return repr(float(value)) if isinstance(value, float) else str(value)
    return "" if value is None else str(value)


def _difference(a: Any, b: Any) -> float | None:
    return a - b if is_number(a) and is_number(b) else None


def margin_rows(sweep: SweepDir) -> list[dict[str, Any]]:
    """One dict per tuning of ``sweep``, keyed by :data:`COLUMNS`."""
    varied = varied_calibration(sweep.results)
    rows = []
    for tuning in sweep.results["tunings"]:
        row: dict[str, Any] = {"sweep": sweep.label, "status": sweep.results.get("status"),
                               "tuning": tuning["name"],
                               "calibration": calibration_text(tuning.get("calibration")),
                               "varied_calibration": varied}
        calibration = tuning.get("calibration") or {}
        row["varied_value"] = calibration.get(varied) if varied else None
        for column, path in _MARGIN_PATHS.items():
            row[column] = lookup(tuning, path)
        margins = tuning.get("margins") or {}
        row["gm_db_interpolated"] = next(
            (margins[k] for k in ("gm_db_interpolated", "gain_margin_db_interpolated")
             if is_number(margins.get(k))), None)
        for margin, column in (("gain_margin_db", "predicted_gm_db"),
                               ("phase_margin_deg", "predicted_pm_deg")):
            paths = prediction_paths(tuning.get("prediction"), "prediction", margin)
            for k, suffix in enumerate(("", "_lo", "_hi")):
                row[column + suffix] = lookup(tuning, paths[k]) if paths else None
        row["gm_db_minus_truth"] = _difference(row["gm_db"], row["truth_gm_db"])
        row["pm_deg_minus_truth"] = _difference(row["pm_deg"], row["truth_pm_deg"])
        rows.append(row)
    return rows


def margins_csv(sweeps: Sequence[SweepDir]) -> str:
    """The CSV text (header line first, ``\\n`` line ends) of every sweep's margins."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for sweep in sweeps:
        for row in margin_rows(sweep):
            writer.writerow([_field(row[c]) for c in COLUMNS])
    return buffer.getvalue()


def write_margins_csv(dirs: Sequence[Path], out: Path) -> Path:
    """Write the margins of the results directories ``dirs`` as CSV to ``out``, atomically.

    Raises
    ------
    ReportError
        A directory without (or with a damaged) ``results.json``, or sweeps that cannot
        be compared.
    """
    sweeps = load_sweep_dirs(dirs)
    if len(sweeps) > 1:
        check_comparable(sweeps)
    return atomic_write_bytes(Path(out), margins_csv(sweeps).encode("utf-8"))


def read_rows(text: str) -> list[Mapping[str, str]]:
    """The rows of a margins CSV as dicts (for tests and scripts)."""
    return list(csv.DictReader(io.StringIO(text)))
