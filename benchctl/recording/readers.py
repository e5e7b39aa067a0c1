"""Read CSV and MDF4 recordings into one neutral :class:`Recording` of arrays.

CSV (also gzip-compressed): a header line naming the columns ``time`` (s), ``hw``,
``ch``, ``period`` (oscillator period in s; 0 or empty when the oscillator is off) and
optionally ``osc``; other columns are ignored. The separator (``,``, ``;`` or tab) is
taken from the header. Parsing uses pandas' C reader; a bad line is then located by a
slow scan so that the error names it.

MDF4 (and MDF3) via asammdf: signals named by :class:`SignalNames` (default: the
thesis's INCA names). A name also matches a channel carrying a device suffix such as
``\\ETKC:1`` or ``.ETKC.1`` when the exact name is absent and the match is unique.
Signals may sit in different channel groups at different rates: everything is put on
Hw's time base, restricted to the time span all signals cover (Ch and osc by linear
interpolation, the period by zero-order hold).

Every problem raises :class:`~benchctl.errors.RecordingError` naming the file, and for
CSV the line.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from benchctl.errors import RecordingError

_GZIP_MAGIC = b"\x1f\x8b"
_MDF_MAGIC = (b"MDF     ", b"UnFinMF ")
_SUFFIX = re.compile(r"[\\.:/][^\s]+")


@dataclass(frozen=True)
class SignalNames:
    """Which recorded signal plays which role.

    Attributes
    ----------
    hw, ch, period : str
        Names of Hw, Ch and the oscillator period signal.
    osc : str or None
        Name of the oscillator output; used if present (required if
        ``osc_required``).
    time : str
        CSV only: the time column.
    osc_required : bool
        Whether a missing ``osc`` is an error (it is when the user named it).
    """

    hw: str = "hw"
    ch: str = "ch"
    period: str = "period"
    osc: str | None = "osc"
    time: str = "time"
    osc_required: bool = False


CSV_SIGNALS = SignalNames()
"""Default CSV column names."""

THESIS_SIGNALS = SignalNames(hw="sVcAesHw_X_ThrTar", ch="sVcAesCh_X_ThrPosnTar",
                             period="rVcAesCo_t_OscrPerd", osc="sVcAesCo_Z_Oscr")
"""Default MDF4 signal names: the thesis's INCA signals."""

SIGNAL_KEYS = ("hw", "ch", "period", "osc", "time")


@dataclass(frozen=True)
class TuningWindow:
    """The stretch of a benchctl sweep recording that belongs to one tuning.

    Attributes
    ----------
    name : str
    t_start_s, t_end_s : float
        ECU time window ``[t_start_s, t_end_s)``; the last tuning ends at ``inf``.
    """

    name: str
    t_start_s: float
    t_end_s: float


TUNING_EVENT_PREFIX = "next: tuning "
POINT_EVENT_PREFIX = "next: point "
"""Event texts of a benchctl sweep recording: a tuning's window starts at its first point
(the quiet check with the oscillator at 0 between the two is no measurement)."""
"""How the sweep marks, in the recording's event group, that a tuning begins."""


@dataclass(frozen=True)
class Recording:
    """A recording's samples on one time base.

    Attributes
    ----------
    source : str
        The file read.
    time_s : numpy.ndarray
        Strictly increasing time in s.
    hw, ch : numpy.ndarray
        Hw and Ch.
    period_s : numpy.ndarray
        Oscillator period in s per sample; 0 when the oscillator is off.
    osc : numpy.ndarray or None
        Oscillator output, if recorded.
    signals : SignalNames
        The names actually used (MDF: the matched channel names).
    data_start_line : int or None
        CSV: 1-based line number of the first data row (sample ``i`` is on line
        ``data_start_line + i``); ``None`` for MDF.
    tunings : tuple of TuningWindow
        A benchctl sweep recording: where each tuning's data lies (empty otherwise).
    """

    source: str
    time_s: np.ndarray
    hw: np.ndarray
    ch: np.ndarray
    period_s: np.ndarray
    osc: np.ndarray | None
    signals: SignalNames
    data_start_line: int | None = None
    tunings: tuple[TuningWindow, ...] = ()

    def window(self, t_start_s: float, t_end_s: float) -> Recording:
        """The samples with ``t_start_s <= time < t_end_s`` (no tuning windows)."""
        keep = (self.time_s >= t_start_s) & (self.time_s < t_end_s)
        first = int(np.argmax(keep)) if keep.any() else 0
        return replace(
            self, time_s=self.time_s[keep], hw=self.hw[keep], ch=self.ch[keep],
            period_s=self.period_s[keep], osc=None if self.osc is None else self.osc[keep],
            data_start_line=None if self.data_start_line is None else self.data_start_line + first,
            tunings=())

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.time_s.size)

    def line_of(self, index: int) -> int | None:
        """CSV line number of sample ``index`` (``None`` for MDF)."""
        return None if self.data_start_line is None else self.data_start_line + int(index)


def parse_signal_map(text: str) -> dict[str, str]:
    """Parse ``hw=NAME,ch=NAME,period=NAME[,osc=NAME][,time=NAME]``.

    Parameters
    ----------
    text : str
        The ``--signals`` argument; any subset of the keys.

    Returns
    -------
    dict of str to str
        Role -> signal name, for :func:`read_recording`.

    Raises
    ------
    RecordingError
        Malformed item, unknown or repeated key (``key="--signals"``).
    """
    values: dict[str, str] = {}
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        key, sep, name = item.partition("=")
        key, name = key.strip().lower(), name.strip()
        if not sep or not name:
            raise RecordingError(f"expected KEY=NAME, got {item!r}", key="--signals")
        if key not in SIGNAL_KEYS:
            raise RecordingError(f"unknown key {key!r} (keys: {', '.join(SIGNAL_KEYS)})",
                                 key="--signals")
        if key in values:
            raise RecordingError(f"key {key!r} given twice", key="--signals")
        values[key] = name
    if not values:
        raise RecordingError("empty signal map", key="--signals")
    return values


def with_overrides(base: SignalNames, signal_map: Mapping[str, str] | None) -> SignalNames:
    """``base`` with the roles in ``signal_map`` renamed (naming ``osc`` requires it)."""
    if not signal_map:
        return base
    unknown = set(signal_map) - set(SIGNAL_KEYS)
    if unknown:
        raise RecordingError(f"unknown key {sorted(unknown)[0]!r}", key="--signals")
    return replace(base, **signal_map, osc_required="osc" in signal_map or base.osc_required)


def read_recording(path: str | Path, signal_map: Mapping[str, str] | None = None) -> Recording:
    """Read a CSV (plain or gzip) or MDF recording, chosen by the file's content.

    Parameters
    ----------
    path : str or Path
        The recording.
    signal_map : mapping of str to str, optional
        Role (``hw``, ``ch``, ``period``, ``osc``, ``time``) -> signal name, overriding
        :data:`CSV_SIGNALS` for CSV and :data:`THESIS_SIGNALS` for MDF.

    Returns
    -------
    Recording

    Raises
    ------
    RecordingError
        The file cannot be read or does not hold a usable recording.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError as exc:
        raise RecordingError(f"cannot read: {exc.strerror or exc}", file=str(path)) from exc
    if not head:
        raise RecordingError("empty file", file=str(path))
    if head in _MDF_MAGIC:
        return read_mdf_recording(path, with_overrides(THESIS_SIGNALS, signal_map))
    return read_csv_recording(path, with_overrides(CSV_SIGNALS, signal_map))


# ----------------------------------------------------------------------------- CSV


def _open_text(path: Path):
    with open(path, "rb") as fh:
        gz = fh.read(2) == _GZIP_MAGIC
    if gz:
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8-sig", errors="replace",
                                newline="")
    return open(path, encoding="utf-8-sig", errors="replace", newline="")


def read_csv_recording(path: str | Path, signals: SignalNames | None = None) -> Recording:
    """Read a CSV recording (see the module docstring).

    Parameters
    ----------
    path : str or Path
        ``.csv`` or gzip-compressed CSV.
    signals : SignalNames, optional
        Column names, default :data:`CSV_SIGNALS`.

    Returns
    -------
    Recording

    Raises
    ------
    RecordingError
        Unreadable or empty file, missing column, a bad value (with its line),
        NaN, time not increasing.
    """
    import pandas as pd  # deferred: pandas costs ~0.3 s to import

    path = Path(path)
    names = signals or CSV_SIGNALS
    file = str(path)
    try:
        with _open_text(path) as fh:
            header_line = fh.readline()
            first_row = fh.readline()
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise RecordingError(f"cannot read: {exc}", file=file) from exc
    if not header_line.strip():
        raise RecordingError("empty file (no header line)", file=file, line=1)
    sep = max((",", ";", "\t"), key=header_line.count)
    header = next(csv.reader([header_line], delimiter=sep))
    columns = [c.strip() for c in header]
    wanted = {"time": names.time, "hw": names.hw, "ch": names.ch, "period": names.period}
    if names.osc and (names.osc in columns or names.osc_required):
        wanted["osc"] = names.osc
    missing = [name for name in wanted.values() if name not in columns]
    if missing:
        raise RecordingError(f"missing column {', '.join(repr(m) for m in missing)} "
                             f"(columns: {', '.join(columns)})", file=file, line=1)
    if not first_row.strip():
        raise RecordingError("no data rows after the header", file=file, line=2)
    index = {role: columns.index(name) for role, name in wanted.items()}
    try:
        frame = pd.read_csv(path, sep=sep, header=0, names=columns, usecols=list(index.values()),
                            dtype=np.float64, engine="c", skip_blank_lines=False,
                            encoding="utf-8-sig", encoding_errors="replace",
                            compression="gzip" if _is_gzip(path) else None)
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError, OSError, EOFError) as exc:
        raise _locate_csv_error(path, sep, len(columns), index, exc) from exc
    data = {role: frame[columns[col]].to_numpy(dtype=float) for role, col in index.items()}
    if not _separator_count_ok(path, sep, len(columns)):
        problem = _locate_csv_error(path, sep, len(columns), index, None)
        if problem is not None:
            raise problem
    data = _drop_trailing_blank(data)
    n = data["time"].size
    if n == 0:
        raise RecordingError("no data rows after the header", file=file, line=2)
    for role in ("time", "hw", "ch", "osc"):
        if role in data and not np.all(np.isfinite(data[role])):
            i = int(np.flatnonzero(~np.isfinite(data[role]))[0])
            raise RecordingError(f"{wanted[role]} is empty or not a finite number", file=file,
                                 line=2 + i, key=wanted[role])
    period = np.nan_to_num(data["period"], nan=0.0)
    _check_time(data["time"], file, first_line=2)
    used = replace(names, osc=wanted.get("osc"))
    return Recording(source=file, time_s=data["time"], hw=data["hw"], ch=data["ch"],
                     period_s=period, osc=data.get("osc"), signals=used, data_start_line=2)


def _separator_count_ok(path: Path, sep: str, n_columns: int) -> bool:
    """Cheap integrity check: every line has ``n_columns - 1`` separators.

    pandas reads rows with extra or missing fields silently when only some columns are
    used; a mismatch here sends the file to the exact (slow) line scan.
    """
    opener = gzip.open if _is_gzip(path) else open
    with opener(path, "rb") as fh:
        raw = fh.read()
    lines = raw.count(b"\n") + (0 if raw.endswith(b"\n") else 1)
    blank = raw.count(b"\n\n") + raw.count(b"\n\r\n") + (1 if raw.startswith(b"\n") else 0)
    return raw.count(sep.encode()) == (lines - blank) * (n_columns - 1)


def _is_gzip(path: Path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(2) == _GZIP_MAGIC


def _drop_trailing_blank(data: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Remove rows at the end that are entirely empty (blank lines at the file's end)."""
    stacked = np.stack(list(data.values()))
    blank = np.all(np.isnan(stacked), axis=0)
    keep = blank.size - int(np.argmin(blank[::-1])) if not np.all(blank) else 0
    return {k: v[:keep] for k, v in data.items()}


def _locate_csv_error(path: Path, sep: str, n_columns: int, index: dict[str, int],
                      exc: Exception | None) -> RecordingError | None:
    """Find the first bad line by a slow scan (run only when the fast path failed).

    Returns the error to raise; ``None`` when ``exc`` is None and no line is bad.
    """
    file = str(path)
    try:
        with _open_text(path) as fh:
            reader = csv.reader(fh, delimiter=sep)
            next(reader, None)
            for row in reader:
                line = reader.line_num
                if not row:
                    continue
                if len(row) != n_columns:
                    return RecordingError(f"expected {n_columns} fields, found {len(row)}",
                                          file=file, line=line)
                for role, col in index.items():
                    text = row[col].strip()
                    if not text and role in ("period", "osc"):
                        continue
                    try:
                        float(text)
                    except ValueError:
                        return RecordingError(f"{text!r} is not a number", file=file, line=line,
                                              key=_column_name(path, sep, col))
    except (OSError, EOFError, gzip.BadGzipFile, csv.Error) as scan_exc:
        return RecordingError(f"cannot read: {scan_exc}", file=file)
    if exc is None:
        return None
    match = re.search(r"line (\d+)", str(exc))
    return RecordingError(f"cannot parse: {str(exc).splitlines()[0]}", file=file,
                          line=int(match.group(1)) if match else None)


def _column_name(path: Path, sep: str, col: int) -> str:
    with _open_text(path) as fh:
        return next(csv.reader([fh.readline()], delimiter=sep))[col].strip()


def _check_time(time_s: np.ndarray, file: str, first_line: int | None = None,
                key: str | None = None) -> None:
    bad = np.flatnonzero(np.diff(time_s) <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        line = None if first_line is None else first_line + i
        raise RecordingError(f"time does not increase ({time_s[i]:.9g} s after "
                             f"{time_s[i - 1]:.9g} s)", file=file, line=line, key=key)


# ----------------------------------------------------------------------------- MDF


def read_mdf_recording(path: str | Path, signals: SignalNames | None = None) -> Recording:
    """Read an MDF4 (or MDF3) recording with asammdf (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The ``.mf4`` / ``.mdf`` / ``.dat`` file.
    signals : SignalNames, optional
        Signal names, default :data:`THESIS_SIGNALS`.

    Returns
    -------
    Recording

    Raises
    ------
    RecordingError
        Unreadable file, unknown or ambiguous signal name, non-numeric or NaN samples,
        no common time span, Hw's time not increasing.
    """
    from asammdf import MDF  # deferred: asammdf is slow to import

    path = Path(path)
    file = str(path)
    names = signals or THESIS_SIGNALS
    try:
        mdf = MDF(file)
    except Exception as exc:  # asammdf raises many types for a bad file
        raise RecordingError(f"not a readable MDF file: {exc}", file=file) from exc
    try:
        roles = {"hw": names.hw, "ch": names.ch, "period": names.period}
        if names.osc:
            osc_name = _resolve(mdf, names.osc, file, required=names.osc_required)
            if osc_name is not None:
                roles["osc"] = osc_name
        resolved = {role: (name if role == "osc" else _resolve(mdf, name, file, required=True))
                    for role, name in roles.items()}
        raw = {role: _get_signal(mdf, name, file) for role, name in resolved.items()}
        tunings = _tuning_windows(mdf)
    finally:
        mdf.close()
    t_hw, hw = raw["hw"]
    _check_time(t_hw, file, key=resolved["hw"])
    start = max(float(t[0]) for t, _ in raw.values())
    end = min(float(t[-1]) for t, _ in raw.values())
    keep = (t_hw >= start) & (t_hw <= end)
    if not np.any(keep):
        raise RecordingError("the signals cover no common time span", file=file)
    t = t_hw[keep]
    for role in ("ch", "osc", "period"):
        if role in raw:
            _check_time(raw[role][0], file, key=resolved[role])
    out = {"hw": hw[keep]}
    for role in ("ch", "osc"):
        if role in raw:
            ts, values = raw[role]
            same_base = ts.size == t_hw.size and np.array_equal(ts, t_hw)
            out[role] = values[keep] if same_base else np.interp(t, ts, values)
    tp, vp = raw["period"]
    out["period"] = vp[np.clip(np.searchsorted(tp, t, side="right") - 1, 0, tp.size - 1)]
    used = SignalNames(hw=resolved["hw"], ch=resolved["ch"], period=resolved["period"],
                       osc=resolved.get("osc"), time="", osc_required=names.osc_required)
    return Recording(source=file, time_s=t, hw=out["hw"], ch=out["ch"],
                     period_s=np.nan_to_num(out["period"], nan=0.0), osc=out.get("osc"),
                     signals=used, tunings=tunings)


def _tuning_windows(mdf) -> tuple[TuningWindow, ...]:
    """Tuning windows from a benchctl recording's ``event_text`` group (else none)."""
    if "event_text" not in mdf.channels_db:
        return ()
    try:
        sig = mdf.get("event_text")
    except Exception:  # noqa: BLE001 - not ours, or damaged: no windows
        return ()
    starts: list[tuple[float, str]] = []
    first_point: list[float | None] = []
    for t, text in zip(sig.timestamps, sig.samples):
        text = bytes(text).rstrip(b"\0").decode("utf-8", "replace")
        if text.startswith(TUNING_EVENT_PREFIX):
            starts.append((float(t), text[len(TUNING_EVENT_PREFIX):]))
            first_point.append(None)
        elif text.startswith(POINT_EVENT_PREFIX) and first_point and first_point[-1] is None:
            first_point[-1] = float(t)
    ends = [t for t, _ in starts[1:]] + [math.inf]
    return tuple(TuningWindow(name, t0 if tp is None else tp, t1)
                 for (t0, name), tp, t1 in zip(starts, first_point, ends))


def _resolve(mdf, name: str, file: str, *, required: bool) -> str | None:
    """The channel name in ``mdf`` for ``name``: exact, else a unique suffixed match."""
    db = mdf.channels_db
    if name in db:
        return name
    matches = sorted(n for n in db if n.startswith(name) and _SUFFIX.fullmatch(n[len(name):]))
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise RecordingError(f"ambiguous signal name: matches {', '.join(matches)}",
                             file=file, key=name)
    if not required:
        return None
    known = sorted(n for n in db if n not in ("time", "t"))
    shown = ", ".join(known[:8]) + (", ..." if len(known) > 8 else "")
    raise RecordingError(f"signal not found (signals in the file: {shown})", file=file, key=name)


def _get_signal(mdf, name: str, file: str) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps and physical samples of ``name``; the longest occurrence if repeated."""
    occurrences = mdf.channels_db[name]
    group, index = max(occurrences,
                       key=lambda gi: int(mdf.groups[gi[0]].channel_group.cycles_nr))
    try:
        sig = mdf.get(name, group=group, index=index)
        values = np.asarray(sig.samples, dtype=float)
        times = np.asarray(sig.timestamps, dtype=float)
    except (ValueError, TypeError) as exc:
        raise RecordingError(f"samples are not numeric: {exc}", file=file, key=name) from exc
    except Exception as exc:  # asammdf's MdfException and friends
        raise RecordingError(f"cannot read the signal: {exc}", file=file, key=name) from exc
    if values.ndim != 1 or values.size == 0:
        raise RecordingError("signal has no samples (or is not a scalar signal)", file=file,
                             key=name)
    bad = ~np.isfinite(values)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise RecordingError(f"sample at t = {times[i]:.6g} s is not a finite number",
                             file=file, key=name)
    if not math.isfinite(float(times[0])) or not np.all(np.isfinite(times)):
        raise RecordingError("timestamps are not finite", file=file, key=name)
    return times, values
