"""A results directory as the report reads it: ``results.json`` checked, the recording found.

A directory is reportable when it holds a ``results.json`` that parses and has the
document's shape (:func:`benchctl.report.results.load_results`). A sweep still running
or cut short (``"status": "running"``, e.g. after ``kill -9``) is reportable: the report
shows what is there and says so. Anything else is one :class:`~benchctl.errors.ReportError`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchctl.errors import InputError, ReportError
from benchctl.report.results import load_results

RESULTS_NAME = "results.json"
RECORDING_NAME = "recording.mf4"


@dataclass(frozen=True)
class SweepDir:
    """One results directory, loaded.

    Attributes
    ----------
    path : pathlib.Path
        The directory.
    label : str
        How the report names it (the directory's name, made unique among those reported).
    results : dict
        The checked ``results.json`` document.
    recording_path : pathlib.Path or None
        ``recording.mf4`` when the directory has one.
    """

    path: Path
    label: str
    results: dict[str, Any]
    recording_path: Path | None

    @property
    def finished(self) -> bool:
        """bool: the sweep ended (completed, stopped early or failed), not running / cut short."""
        return self.results.get("status") != "running"

    @property
    def tuning_names(self) -> list[str]:
        """list of str: the tunings' names, in sweep order."""
        return [str(t["name"]) for t in self.results["tunings"]]


def load_sweep_dir(path: str | Path, label: str | None = None) -> SweepDir:
    """Load one results directory.

    Parameters
    ----------
    path : str or Path
        A directory holding ``results.json`` (and usually ``recording.mf4``).
    label : str, optional
        The name the report gives it; the directory's name by default.

    Returns
    -------
    SweepDir

    Raises
    ------
    ReportError
        Not a directory, no ``results.json``, or a damaged one (the message names the
        file and, where known, the line or key).
    """
    directory = Path(path)
    if not directory.is_dir():
        what = "does not exist" if not directory.exists() else "is not a directory"
        raise ReportError(f"{what}; expected a results directory", file=str(directory))
    results_path = directory / RESULTS_NAME
    if not results_path.is_file():
        raise ReportError(f"no {RESULTS_NAME}: not a results directory (or the sweep never "
                          "started)", file=str(directory))
    try:
        results = load_results(results_path)
    except InputError as exc:
        raise ReportError(exc.message, file=exc.file, line=exc.line, key=exc.key) from exc
    recording = directory / RECORDING_NAME
    return SweepDir(path=directory, label=label or directory.resolve().name or str(directory),
                    results=results,
                    recording_path=recording if recording.is_file() else None)


def load_sweep_dirs(paths: Sequence[str | Path]) -> list[SweepDir]:
    """Load several directories; labels are their names, suffixed ``#2``... where repeated.

    Raises
    ------
    ReportError
        No directory given, or any one cannot be loaded (see :func:`load_sweep_dir`).
    """
    if not paths:
        raise ReportError("no results directory given")
    names = [Path(p).resolve().name or str(p) for p in paths]
    labels = []
    for i, name in enumerate(names):
        repeat = names[:i].count(name)
        labels.append(name if names.count(name) == 1 else f"{name}#{repeat + 1}")
    return [load_sweep_dir(p, label) for p, label in zip(paths, labels)]


# ----------------------------------------------------------------------------- comparability


def check_comparable(sweeps: Sequence[SweepDir]) -> list[str]:
    """The tunings that two or more sweeps are compared on.

    Sweeps are comparable when they have the same tunings (names, and the same
    calibration for each name), in the same order; a sweep that did not complete
    (stopped early, failed, running or cut short) may have only the first of them.

    Parameters
    ----------
    sweeps : sequence of SweepDir
        At least two.

    Returns
    -------
    list of str
        The tuning names every sweep has, in order.

    Raises
    ------
    ReportError
        Naming the first sweep that does not fit, and why.
    """
    reference = max(sweeps, key=lambda s: len(s.tuning_names))
    ref_names = reference.tuning_names
    ref_tunings = {str(t["name"]): t for t in reference.results["tunings"]}
    common = list(ref_names)
    for sweep in sweeps:
        names = sweep.tuning_names
        complete = sweep.results.get("status") == "completed"
        if names != ref_names[: len(names)] or (complete and names != ref_names):
            raise ReportError(
                f"cannot compare: tunings {_list(names)} differ from {reference.label}'s "
                f"{_list(ref_names)}", file=str(sweep.path / RESULTS_NAME))
        for tuning in sweep.results["tunings"]:
            name = str(tuning["name"])
            mine = tuning.get("calibration") or {}
            theirs = ref_tunings[name].get("calibration") or {}
            if not _same_calibration(mine, theirs):
                raise ReportError(
                    f"cannot compare: tuning {name!r} sets {_cal(mine)} here but {_cal(theirs)} "
                    f"in {reference.label}", file=str(sweep.path / RESULTS_NAME))
        common = [n for n in common if n in names]
    if not common:
        raise ReportError("cannot compare: the sweeps have no tuning in common (one has none)",
                          file=str(min(sweeps, key=lambda s: len(s.tuning_names)).path))
    return common


def _same_calibration(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    if set(a) != set(b):
        return False
    for key, value in a.items():
        other = b[key]
        if isinstance(value, (int, float)) and isinstance(other, (int, float)):
            if not math.isclose(float(value), float(other), rel_tol=1e-9, abs_tol=1e-12):
                return False
        elif value != other:
            return False
    return True


def _list(names: Sequence[str]) -> str:
    return "[" + ", ".join(names) + "]" if names else "[] (none)"


def _cal(calibration: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in calibration.items()) or "nothing"
