"""Reading a ``results.json`` back: :func:`load_results` and the shape check
:func:`validate_results` (one clear error naming the file and the key or line).

The writer is :class:`benchctl.report.results.ResultsFile`; the shape is described there.
"""

from __future__ import annotations

import json
import numbers
import os
from pathlib import Path
from typing import Any

import numpy as np

from benchctl.errors import InputError

STATUSES = ("running", "completed", "stopped_early", "failed")
"""Every value ``status`` can take; all but ``"running"`` are final."""


def load_results(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check a ``results.json``; ``NaN``/``Infinity`` literals are read as null.

    Parameters
    ----------
    path : path-like
        The file to read.

    Returns
    -------
    dict
        The document, checked by :func:`validate_results`.

    Raises
    ------
    InputError
        If the file cannot be read, is not JSON, or does not have the document's shape;
        the message names the file and, where known, the line or the key.
    """
    name = str(path)
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except OSError as exc:
        raise InputError(f"cannot read results: {exc.strerror or exc}", file=name) from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"results are not UTF-8 text ({exc.reason})", file=name) from exc
    try:
        document = json.loads(text, parse_constant=lambda _literal: None)
    except json.JSONDecodeError as exc:
        message = f"results are not valid JSON: {exc.msg} (column {exc.colno})"
        raise InputError(message, file=name, line=exc.lineno) from exc
    return validate_results(document, file=name)


def validate_results(document: Any, *, file: str | None = None) -> dict[str, Any]:
    """Check that ``document`` has the shape of a results document.

    Unknown extra keys are allowed. Known keys must have the right JSON type; all may
    be null except ``status``, ``tunings`` and each tuning's ``name`` and ``points``.

    Parameters
    ----------
    document : Any
        The parsed document.
    file : str, optional
        Where it came from, for error messages.

    Returns
    -------
    dict
        ``document`` itself.

    Raises
    ------
    InputError
        Naming the file and the key path of the first problem found.
    """
    _check_object(document, "", _DOCUMENT_FIELDS, file)
    if document.get("status") not in STATUSES:
        message = f"must be one of {', '.join(STATUSES)}, not {document.get('status')!r}"
        raise InputError(message, file=file, key="status")
    for i, tuning in enumerate(_expect(document.get("tunings"), "list", "tunings", file)):
        key = f"tunings[{i}]"
        _check_object(tuning, key, _TUNING_FIELDS, file)
        _expect(tuning.get("name"), "string", f"{key}.name", file)
        truth = tuning.get("truth") or {}
        for sub_key, points in ((f"{key}.points", tuning.get("points")),
                                (f"{key}.truth.points", truth.get("points", []))):
            for j, point in enumerate(_expect(points, "list", sub_key, file)):
                _check_object(point, f"{sub_key}[{j}]", _POINT_FIELDS, file)
        for sub_key, margins in ((f"{key}.margins", tuning.get("margins")),
                                 (f"{key}.truth.margins", truth.get("margins"))):
            if margins is not None:
                _check_object(margins, sub_key, _MARGIN_FIELDS, file)
    return document


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


_KINDS = {  # kind -> test; the kind's name is used in messages ("must be a number")
    "boolean": lambda v: isinstance(v, (bool, np.bool_)),
    "number": _is_number,
    "string": lambda v: isinstance(v, str),
    "object": lambda v: isinstance(v, dict),
    "list": lambda v: isinstance(v, list),
    "interval": lambda v: isinstance(v, list) and len(v) == 2
    and all(x is None or _is_number(x) for x in v),
}
_DOCUMENT_FIELDS = {"plan": "string", "stop_reason": "string", "bench_time_s": "number",
                    "calibration_initial": "object", "calibration_final": "object"}
_TUNING_FIELDS = {"calibration": "object", "margins": "object", "truth": "object"}
_POINT_FIELDS = {
    **dict.fromkeys(("period_s", "omega_rad_s", "gain", "gain_db", "phase_deg", "periods_used",
                     "samples_used", "t_start_s", "t_end_s"), "number"),
    "gain_db_ci": "interval", "phase_deg_ci": "interval", "settled": "boolean",
    "amplitude": "number", "role": "string", "added": "boolean",
    **dict.fromkeys(("ci_selection_factor", "ci_serial_factor_gain", "ci_serial_factor_phase",
                     "ci_lag1_gain", "ci_lag1_phase"), "number"),
}
_MARGIN_FIELDS = {
    **dict.fromkeys(("gm", "gm_db", "omega_pc_rad_s", "pm_deg", "omega_gc_rad_s",
                     "modulus_margin"), "number"),
    "gm_db_ci": "interval", "pm_deg_ci": "interval",
    **dict.fromkeys(("gm_db_interpolated", "pm_deg_interpolated", "gm_bracket_octaves",
                     "pm_bracket_octaves"), "number"),
}


def _expect(value: Any, kind: str, key: str, file: str | None) -> Any:
    """Return ``value`` if it is of ``kind`` (not null), else raise an InputError at ``key``."""
    if not _KINDS[kind](value):
        raise InputError(f"must be {_a(kind)}, not {_kind_of(value)}", file=file, key=key or None)
    return value


def _check_object(entry: Any, key: str, fields: dict[str, str], file: str | None) -> None:
    """Raise an InputError unless ``entry`` is an object, its ``fields`` null or of their kind."""
    _expect(entry, "object", key, file)
    for field, kind in fields.items():
        value = entry.get(field)
        if value is not None and not _KINDS[kind](value):
            message = f"must be {_a(kind)} or null, not {_kind_of(value)}"
            raise InputError(message, file=file, key=_join(key, field))


def _kind_of(value: Any) -> str:
    if value is None:
        return "null"
    kinds = ("boolean", "number", "string", "object", "list")
    kind = next((k for k in kinds if _KINDS[k](value)), None)
    return _a(kind) if kind else type(value).__name__


def _a(kind: str) -> str:
    return "[lo, hi]" if kind == "interval" else ("an " if kind[0] in "aeiou" else "a ") + kind


def _join(key: str, sub_key: str) -> str:
    return f"{key}.{sub_key}" if key else sub_key
