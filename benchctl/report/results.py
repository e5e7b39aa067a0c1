"""The sweep's results document, ``results.json``, kept valid on disk at every moment.

:class:`ResultsFile` holds the document as a plain dict and rewrites the whole file
atomically after every change (temp file in the same directory, flush + fsync,
``os.replace``, fsync of the directory). A reader -- or the engineer after a power cut
or ``kill -9`` -- therefore always finds either the previous or the new document, never
a torn one. The document is strict JSON: NaN and infinities become ``null``, numpy
scalars and arrays become plain numbers and lists.

Shape of the document::

    {"plan": str | None,
     "status": "running" | "completed" | "stopped_early" | "failed",
     "stop_reason": str | None,
     "bench_time_s": float | None,
     "calibration_initial": {...} | None,
     "calibration_final": {...} | None,
     "tunings": [{"name": str,
                  "calibration": {...} | None,
                  "points": [point, ...],        # fields of ``benchctl analyze`` points
                  "margins": {...} | None,       # fields of ``benchctl analyze`` margins
                  "truth": {"points": [...], "margins": {...}}}]}   # dry run only

Fields a sweep adds (:mod:`benchctl.sweep.resume`, :mod:`benchctl.sweep.restore`)::

    "plan_file": "plan.yaml",          # the plan's copy in the results directory
    "plan_source": str,                # where the plan was when the sweep started
    "plan_fingerprint": "sha256:...",  # tunings, frequencies, setup, oscillator, ECU, sim
    "mode": "run" | "dry-run",
    "stop_kind": null | "threshold" | "instability" | "watchdog" | "signal" | "fault"
                 | "output" | "internal" | "host_died",
    "resumed": [{"at", "reason_before", "status_before", "stop_kind_before",
                 "bench_time_s_before", "recording", "tunings_skipped", "points_kept"}],
    "restored": {"at", "ok", "calibration_final", "problems", "notes"}

This module works on plain dicts only; turning estimation results into dicts is the job
of :mod:`benchctl.report.serialize`, reading a file back (:func:`load_results`, the shape
check :func:`validate_results`) that of :mod:`benchctl.report.results_check`, re-exported here.
"""

from __future__ import annotations

import copy
import json
import math
import os
import secrets
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from benchctl.report.results_check import STATUSES, load_results, validate_results

FINAL_STATUSES = ("completed", "stopped_early", "failed")

TuningRef = int | str
"""A tuning is named by its index in ``tunings`` (negative counts from the end) or by name."""


# ----------------------------------------------------------------------------- JSON values


def to_json_value(value: Any, key: str = "") -> Any:
    """Return a strict-JSON copy of ``value``: NaN/inf -> ``None``, numpy -> plain Python.

    Parameters
    ----------
    value : Any
        ``None``, bool, int, float, str, a mapping with str keys, a list/tuple, a numpy
        scalar or array, nested in any way.
    key : str, optional
        Key path of ``value`` in the enclosing document, used in error messages.

    Returns
    -------
    Any
        A new structure of dicts, lists, str, int, float (finite), bool and ``None``.
        A value JSON cannot represent (a set, an object, a non-str key) is a TypeError.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        number = float(value)
        return number if math.isfinite(number) else None
    if isinstance(value, Mapping):
        result = {}
        for sub_key, sub_value in value.items():
            if not isinstance(sub_key, str):
                raise TypeError(f"{key or '<document>'}: mapping key {sub_key!r} is not a str")
            result[sub_key] = to_json_value(sub_value, _join(key, sub_key))
        return result
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [to_json_value(item, f"{key}[{i}]") for i, item in enumerate(value)]
    raise TypeError(f"{key or '<document>'}: {type(value).__name__} is not JSON serialisable")


def dumps_strict(document: Any) -> str:
    """Return ``document`` (anything :func:`to_json_value` takes) as indented strict JSON."""
    text = json.dumps(to_json_value(document), allow_nan=False, indent=2, ensure_ascii=False)
    return text + "\n"


# ----------------------------------------------------------------------------- atomic write


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Replace the file at ``path`` by ``data`` so that it is never seen half written.

    The bytes go to a uniquely named temp file in the same directory, which is flushed
    and fsynced, then renamed over ``path`` with :func:`os.replace`; finally the
    directory is fsynced so that the rename itself survives a power cut (POSIX).

    Parameters
    ----------
    path : path-like
        The file to (re)write; its directory must exist.
    data : bytes
        The complete new content.

    Returns
    -------
    pathlib.Path
        ``path``. An ``OSError`` while writing or renaming propagates; the old file is
        then untouched and the temp file removed.
    """
    target = Path(path)
    directory = target.parent
    temp = directory / f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    fd = os.open(temp, flags, 0o666)  # 0o666 & ~umask, like an ordinary open()
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temp, target)
    except BaseException:
        try:
            os.unlink(temp)
        except OSError:
            pass
        raise
    _fsync_directory(directory)
    return target


def _fsync_directory(directory: Path) -> None:
    """Make a rename in ``directory`` durable; a no-op where directories cannot be opened."""
    if os.name != "posix":  # pragma: no cover
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# ----------------------------------------------------------------------------- the file


class ResultsFile:
    """The results document of one sweep, rewritten atomically after every change.

    Nothing is written before :meth:`start`. Every method that changes the document
    writes the whole file before it returns. If a write fails, the change stays in
    memory, the ``OSError`` propagates, and the next successful write includes it.
    Changing the document before :meth:`start` or after :meth:`finish` raises
    ``RuntimeError``.

    Used as a context manager, a sweep that leaves with an exception while the status
    is still ``"running"`` is recorded as ``"failed"`` with the exception as reason.

    Parameters
    ----------
    path : path-like
        Where ``results.json`` lives; its directory must exist.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self._path = Path(path)
        self._document: dict[str, Any] = _empty_document(None, None)
        self._started = False
        self._encoded: dict[int, dict[str, str]] = {}  # tuning index -> its fields' JSON text (see _write)

    @property
    def path(self) -> Path:
        """pathlib.Path: where the document is written."""
        return self._path

    @property
    def document(self) -> dict[str, Any]:
        """dict: a deep copy of the current document (changing it changes nothing)."""
        return copy.deepcopy(self._document)

    @property
    def status(self) -> str:
        """str: the current status, one of :data:`STATUSES`."""
        return str(self._document["status"])

    @property
    def started(self) -> bool:
        """bool: :meth:`start` (or :meth:`reopen`) was called."""
        return self._started

    def reopen(self, document: Mapping[str, Any]) -> None:
        """Continue an earlier sweep's document (``benchctl resume``): status back to running.

        Parameters
        ----------
        document : mapping
            The earlier ``results.json`` as read by :func:`load_results`.
        """
        if self._started:
            raise RuntimeError(f"{self._path}: results already started")
        self._document = copy.deepcopy(dict(document))
        self._document["status"] = "running"
        self._encoded.clear()
        self._started = True
        self._write()

    def set_field(self, key: str, value: Any) -> None:
        """Set a top-level field (``link``, ``critical``, ``resumed``, ...) and write."""
        if key in ("status", "tunings"):
            raise ValueError(f"{key!r} is set by its own method")
        self._check_open()
        self._document[key] = to_json_value(value, key)
        self._write()

    def set_tuning_field(self, tuning: TuningRef, key: str, value: Any) -> None:
        """Set a per-tuning field (``truth``, ``quiet_check``, ``prediction``, ...) and write."""
        if key in ("name", "points", "margins"):
            raise ValueError(f"{key!r} is set by its own method")
        self._check_open()
        index = self._tuning_index(tuning)
        self._forget(index, key)
        self._document["tunings"][index][key] = to_json_value(value, f"tunings[{index}].{key}")
        self._write()

    def start(self, plan_name: str, calibration_initial: Mapping[str, Any] | None = None) -> None:
        """Begin the document with status ``"running"`` and write it for the first time.

        Parameters
        ----------
        plan_name : str
            Name of the test plan.
        calibration_initial : mapping, optional
            Calibration values read from the ECU before the sweep, name -> value.
        """
        if self._started:
            raise RuntimeError(f"{self._path}: results already started")
        self._document = _empty_document(
            str(plan_name), to_json_value(calibration_initial, "calibration_initial")
        )
        self._started = True
        self._encoded.clear()
        self._write()

    def begin_tuning(self, name: str, calibration: Mapping[str, Any] | None = None) -> int:
        """Append a tuning with no points and no margins yet.

        Parameters
        ----------
        name : str
            The tuning's name; another tuning of the same name is a ``ValueError``.
        calibration : mapping, optional
            The calibration values this tuning applies, name -> value.

        Returns
        -------
        int
            The tuning's index in ``tunings``.
        """
        self._check_open()
        name = str(name)
        if any(t["name"] == name for t in self._document["tunings"]):
            raise ValueError(f"{self._path}: tuning {name!r} already exists")
        index = len(self._document["tunings"])
        self._document["tunings"].append({
            "name": name,
            "calibration": to_json_value(calibration, f"tunings[{index}].calibration"),
            "points": [],
            "margins": None,
        })
        self._write()
        return index

    def add_point(self, tuning: TuningRef, point: Mapping[str, Any]) -> int:
        """Append one frequency point (a dict of ``benchctl analyze`` point fields).

        Parameters
        ----------
        tuning : int or str
            Index or name of the tuning.
        point : mapping
            The point's fields; NaN/inf are stored as ``null``.

        Returns
        -------
        int
            The point's index in the tuning's ``points``.
        """
        self._check_open()
        index = self._tuning_index(tuning)
        self._forget(index, "points")
        points = self._document["tunings"][index]["points"]
        points.append(to_json_value(point, f"tunings[{index}].points[{len(points)}]"))
        self._write()
        return len(points) - 1

    def set_points(self, tuning: TuningRef, points: Sequence[Mapping[str, Any]]) -> None:
        """Replace a tuning's points (e.g. re-sorted by frequency with the phase unwrapped).

        Parameters
        ----------
        tuning : int or str
            Index or name of the tuning.
        points : list of mapping
            Every point of the tuning, in the order to store.
        """
        self._check_open()
        index = self._tuning_index(tuning)
        self._forget(index, "points")
        self._document["tunings"][index]["points"] = [
            to_json_value(point, f"tunings[{index}].points[{i}]") for i, point in enumerate(points)
        ]
        self._write()

    def set_margins(self, tuning: TuningRef, margins: Mapping[str, Any] | None) -> None:
        """Set (or replace) a tuning's margins (``benchctl analyze`` margin fields, or None)."""
        self._check_open()
        index = self._tuning_index(tuning)
        self._forget(index, "margins")
        self._document["tunings"][index]["margins"] = to_json_value(
            margins, f"tunings[{index}].margins"
        )
        self._write()

    def set_truth(self, tuning: TuningRef, truth: Mapping[str, Any]) -> None:
        """Set a tuning's true response (dry run only): ``{"points": [...], "margins": {...}}``."""
        self.set_tuning_field(tuning, "truth", truth)

    def finish(
        self,
        status: str,
        stop_reason: str | None = None,
        bench_time_s: float | None = None,
        calibration_final: Mapping[str, Any] | None = None,
    ) -> None:
        """Record how the sweep ended and write the final document.

        Parameters
        ----------
        status : {"completed", "stopped_early", "failed"}
            How the sweep ended; anything else is a ``ValueError``.
        stop_reason : str, optional
            Why it stopped early or failed.
        bench_time_s : float, optional
            Bench (or simulated) time the sweep took, in seconds.
        calibration_final : mapping, optional
            Calibration values read back after the safe state was restored.
        """
        if status not in FINAL_STATUSES:
            raise ValueError(f"status must be one of {FINAL_STATUSES}, not {status!r}")
        self._check_open()
        self._document.update(
            status=status,
            stop_reason=None if stop_reason is None else str(stop_reason),
            bench_time_s=to_json_value(bench_time_s, "bench_time_s"),
            calibration_final=to_json_value(calibration_final, "calibration_final"),
        )
        self._write()

    def __enter__(self) -> ResultsFile:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is not None and self._started and self.status == "running":
            self.finish("failed", stop_reason=f"{type(exc).__name__}: {exc}")

    def _check_open(self) -> None:
        if not self._started:
            raise RuntimeError(f"{self._path}: results not started; call start() first")
        if self.status != "running":
            raise RuntimeError(f"{self._path}: results already finished ({self.status})")

    def _tuning_index(self, tuning: TuningRef) -> int:
        tunings = self._document["tunings"]
        if isinstance(tuning, str):
            for index, entry in enumerate(tunings):
                if entry["name"] == tuning:
                    return index
            raise KeyError(f"no tuning named {tuning!r}")
        if isinstance(tuning, bool) or not isinstance(tuning, (int, np.integer)):
            raise TypeError(f"a tuning is an index or a name, not {type(tuning).__name__}")
        if not -len(tunings) <= tuning < len(tunings):
            raise IndexError(f"no tuning #{tuning} (there are {len(tunings)})")
        return int(tuning) % len(tunings)

    def _write(self) -> None:
        """Write the document; the same bytes as ``dumps_strict(document)``, but faster.

        The document holds strict-JSON values already (every setter converts), and each
        tuning field's text is kept until that field changes: a sweep rewrites the file
        after every point (twice: points, margins), and re-encoding every tuning (with
        its dry-run truths of hundreds of points) each time cost seconds over a sweep.
        """
        parts = []
        for key, value in self._document.items():
            text = self._tunings_text() if key == "tunings" else _dumps_nested(value, "  ")
            parts.append(f"  {json.dumps(key, ensure_ascii=False)}: {text}")
        atomic_write_bytes(self._path, ("{\n" + ",\n".join(parts) + "\n}\n").encode("utf-8"))

    def _forget(self, index: int, key: str) -> None:
        """Tuning ``index``'s field ``key`` changes: encode it again at the next write."""
        fields = self._encoded.get(index)
        if fields is not None:
            fields.pop(key, None)

    def _tunings_text(self) -> str:
        tunings = self._document["tunings"]
        if not tunings:
            return "[]"
        items = []
        for index, tuning in enumerate(tunings):
            fields = self._encoded.setdefault(index, {})
            parts = []
            for key, value in tuning.items():
                text = fields.get(key)
                if text is None:
                    text = fields[key] = f"      {json.dumps(key, ensure_ascii=False)}: {_dumps_nested(value, '      ')}"
                parts.append(text)
            items.append("    {\n" + ",\n".join(parts) + "\n    }" if parts else "    {}")
        return "[\n" + ",\n".join(items) + "\n  ]"


def _dumps_nested(value: Any, indent: str) -> str:
    """``value`` as indented strict JSON, continuation lines indented by ``indent``."""
    return json.dumps(value, allow_nan=False, indent=2, ensure_ascii=False).replace("\n", "\n" + indent)


def _empty_document(plan: str | None, calibration_initial: Any) -> dict[str, Any]:
    return {
        "plan": plan,
        "status": "running",
        "stop_reason": None,
        "bench_time_s": None,
        "calibration_initial": calibration_initial,
        "calibration_final": None,
        "tunings": [],
    }


def _join(key: str, sub_key: str) -> str:
    return f"{key}.{sub_key}" if key else sub_key


__all__ = ["FINAL_STATUSES", "STATUSES", "ResultsFile", "atomic_write_bytes", "dumps_strict", "load_results",
           "to_json_value", "validate_results"]
