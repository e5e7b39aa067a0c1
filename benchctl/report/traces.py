"""What the report takes from ``recording.mf4``: Hw, Ch and the oscillator, the writes, the events.

The recording (see :mod:`benchctl.recording.mdf_writer`) has one DAQ group (every
recorded signal on the ECU's time axis), ``calibration_writes`` (time, name, raw,
physical) and ``sweep_events`` (time, text). Which DAQ channel is Hw, Ch and the
oscillator is taken, in this order, from ``results.json``'s ``signals`` (when the sweep
writes it), from the plan the recording names in its header (``source``), from the
thesis's signal names when the file has them, and last from the DAQ order the sweep
uses (hw, ch, osc, period, extra).

A recording that cannot be read (a sweep killed before its first flush, a damaged
file) is not an error here: :class:`RecordingData` then carries ``problem`` and no
data, and the report says so.
"""

from __future__ import annotations

import gc
import math
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchctl.recording.mdf_records import (
    CAL_NAME_CHANNEL,
    CAL_PHYSICAL_CHANNEL,
    CAL_RAW_CHANNEL,
    EVENT_TEXT_CHANNEL,
    MASTER_NAME,
)
from benchctl.recording.readers import THESIS_SIGNALS

MAX_TRACE_SAMPLES = 400
"""Most samples per signal kept for one point's plot (min/max pairs past that)."""

READBACK_CHANNEL = "calibration_readback"
"""A read-back channel beside the writes, used when a recorder writes one."""


@dataclass(frozen=True)
class SignalRoles:
    """Which recorded channel is Hw, Ch and the oscillator output (None: not recorded)."""

    hw: str | None
    ch: str | None
    osc: str | None
    source: str
    """Where the roles came from (``results.json``, ``plan FILE``, ``thesis names``, ``DAQ order``)."""


@dataclass(frozen=True)
class LogEntry:
    """One line of the events log.

    Attributes
    ----------
    time_s : float
        ECU time, s.
    kind : str
        ``"write"``, ``"watchdog"``, ``"link"``, ``"stop"`` or ``"sweep"``.
    text : str
        The event's text, or for a write ``NAME = physical (raw R)``.
    readback : str
        Writes only: what the read-back gave (empty for events).
    """

    time_s: float
    kind: str
    text: str
    readback: str = ""


@dataclass(frozen=True)
class PointTrace:
    """Hw, Ch and the oscillator over one point's measured window, downsampled."""

    time_s: np.ndarray
    signals: dict[str, np.ndarray]
    """Role (``hw``, ``ch``, ``osc``) -> values on ``time_s``."""
    names: dict[str, str]
    """Role -> the recorded channel's name."""
    samples_in_window: int


@dataclass(frozen=True)
class RecordingData:
    """The parts of one recording the report shows."""

    path: Path | None
    roles: SignalRoles | None = None
    time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    log: tuple[LogEntry, ...] = ()
    problem: str | None = None

    def trace(self, t_start_s: Any, t_end_s: Any,
              max_samples: int = MAX_TRACE_SAMPLES) -> PointTrace | None:
        """The window ``[t_start_s, t_end_s]`` of every role recorded; None when empty."""
        if not (_finite(t_start_s) and _finite(t_end_s)) or not self.signals:
            return None
        lo, hi = np.searchsorted(self.time_s, [float(t_start_s), float(t_end_s)], side="left")
        hi = min(int(hi) + 1, self.time_s.size)
        if hi - lo < 2:
            return None
        keep = decimation_index(self.signals, int(lo), hi, max_samples)
        assert self.roles is not None
        names = {role: getattr(self.roles, role) for role in self.signals}
        return PointTrace(time_s=self.time_s[keep],
                          signals={r: v[keep] for r, v in self.signals.items()},
                          names=names, samples_in_window=hi - int(lo))


def decimation_index(signals: Mapping[str, np.ndarray], lo: int, hi: int,
                     max_samples: int) -> np.ndarray:
    """Indices in ``[lo, hi)`` that keep every signal's peaks: min and max of each bin.

    Parameters
    ----------
    signals : mapping of str to numpy.ndarray
        Equal-length arrays; each bin keeps the min and max of every signal.
    lo, hi : int
        The window.
    max_samples : int
        Roughly the most indices returned (the window itself when it is shorter).

    Returns
    -------
    numpy.ndarray
        Sorted unique indices, the window's first and last included.
    """
    n = hi - lo
    if n <= max_samples:
        return np.arange(lo, hi)
    bins = max(1, max_samples // (2 * max(1, len(signals))))
    edges = np.linspace(lo, hi, bins + 1).astype(int)
    picks = [lo, hi - 1]
    for start, stop in zip(edges[:-1], edges[1:]):
        for values in signals.values():
            segment = values[start:stop]
            if segment.size:
                picks += [start + int(np.argmin(segment)), start + int(np.argmax(segment))]
    return np.unique(np.array(picks, dtype=int))


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


# ----------------------------------------------------------------------------- reading


def read_recording_data(path: Path | None, results: Mapping[str, Any]) -> RecordingData:
    """Read the traces and the log of one sweep's recording.

    Parameters
    ----------
    path : Path or None
        ``recording.mf4``; None when the directory has none.
    results : mapping
        The sweep's ``results.json`` (for ``signals`` and the stop reason).

    Returns
    -------
    RecordingData
        With ``problem`` set, and nothing else, when the file cannot be read.
    """
    if path is None:
        return RecordingData(path=None, problem="no recording.mf4 in the directory")
    from asammdf import MDF  # deferred: asammdf is slow to import

    mdf = _open_mdf(MDF, path)
    if isinstance(mdf, str):
        return RecordingData(path=path, problem=f"recording not readable: {mdf}")
    try:
        roles = _roles(mdf, results)
        time_s, signals = _daq(mdf, roles)
        log = _log(mdf, results)
    except Exception as exc:  # noqa: BLE001 - a damaged or foreign file: say so, report the rest
        return RecordingData(path=path, problem=f"recording not readable: {_first_line(exc)}")
    finally:
        mdf.close()
    return RecordingData(path=path, roles=roles, time_s=time_s, signals=signals, log=log)


def _open_mdf(mdf_class: Any, path: Path) -> Any:
    """``MDF(path)``, or the reason it fails as a str.

    asammdf's half-built object raises in ``__del__`` when its constructor failed (a
    file cut short by ``kill -9``); that noise is kept off stderr here: the report says
    what is wrong with the recording itself.
    """
    hook = sys.unraisablehook
    sys.unraisablehook = lambda _unraisable: None
    try:
        try:
            return mdf_class(str(path))
        except Exception as exc:  # noqa: BLE001 - asammdf raises many types for a bad file
            problem = _first_line(exc)
        gc.collect()
        return problem
    finally:
        sys.unraisablehook = hook


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    line = text[0].rstrip(". ") if text else ""
    return f"{type(exc).__name__}: {line}" if line else type(exc).__name__


def _daq_channels(mdf: Any) -> list[str]:
    """Names of the DAQ group's channels in file order (master excluded)."""
    for group in mdf.groups:
        names = [ch.name for ch in group.channels]
        if CAL_NAME_CHANNEL in names or EVENT_TEXT_CHANNEL in names:
            continue
        return [n for n in names if n != MASTER_NAME]
    return []


def _roles(mdf: Any, results: Mapping[str, Any]) -> SignalRoles:
    channels = _daq_channels(mdf)
    declared = results.get("signals")
    if isinstance(declared, Mapping) and declared.get("hw") in channels:
        return SignalRoles(hw=_present(declared.get("hw"), channels),
                           ch=_present(declared.get("ch"), channels),
                           osc=_present(declared.get("osc"), channels), source="results.json")
    plan_roles = _plan_roles(mdf, channels)
    if plan_roles is not None:
        return plan_roles
    if THESIS_SIGNALS.hw in channels and THESIS_SIGNALS.ch in channels:
        return SignalRoles(hw=THESIS_SIGNALS.hw, ch=THESIS_SIGNALS.ch,
                           osc=_present(THESIS_SIGNALS.osc, channels), source="thesis names")
    ordered: list[str | None] = [*channels, None, None]
    return SignalRoles(hw=ordered[0], ch=ordered[1], osc=None, source="DAQ order (hw, ch)")


def _present(name: Any, channels: Sequence[str]) -> str | None:
    return name if isinstance(name, str) and name in channels else None


def _plan_roles(mdf: Any, channels: Sequence[str]) -> SignalRoles | None:
    """Roles from the plan file the recording's header names, when it still loads."""
    match = re.search(r'<e name="source">([^<]*)</e>', str(mdf.header.comment or ""))
    if match is None:
        return None
    from benchctl.errors import BenchError
    from benchctl.plan import load_plan

    source = match.group(1).replace("&amp;", "&").replace("&lt;", "<").replace("&gt;", ">")
    try:
        signals = load_plan(source).signals
    except (BenchError, OSError):
        return None
    if signals.hw not in channels:
        return None
    return SignalRoles(_present(signals.hw, channels), _present(signals.ch, channels),
                       _present(signals.osc, channels), source=f"plan {source}")


def _daq(mdf: Any, roles: SignalRoles) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    signals: dict[str, np.ndarray] = {}
    time_s = np.zeros(0)
    for role in ("hw", "ch", "osc"):
        name = getattr(roles, role)
        if name is None:
            continue
        sig = mdf.get(name)
        if time_s.size == 0:
            time_s = np.asarray(sig.timestamps, dtype=float)
        values = np.asarray(sig.samples, dtype=float)
        if values.size != time_s.size:
            values = np.interp(time_s, np.asarray(sig.timestamps, dtype=float), values)
        signals[role] = values
    return time_s, signals


def _texts(samples: Any) -> list[str]:
    return [bytes(s).rstrip(b"\0").decode("utf-8", "replace") for s in samples]


def _log(mdf: Any, results: Mapping[str, Any]) -> tuple[LogEntry, ...]:
    entries: list[LogEntry] = []
    if CAL_NAME_CHANNEL in mdf.channels_db:
        names_sig = mdf.get(CAL_NAME_CHANNEL)
        names = _texts(names_sig.samples)
        raw = np.asarray(mdf.get(CAL_RAW_CHANNEL).samples, dtype=float)
        physical = np.asarray(mdf.get(CAL_PHYSICAL_CHANNEL).samples, dtype=float)
        readback = (np.asarray(mdf.get(READBACK_CHANNEL).samples, dtype=float)
                    if READBACK_CHANNEL in mdf.channels_db else None)
        failed = _failed_readback(results.get("stop_reason"))
        last_index = {name: i for i, name in enumerate(names)}
        for i, (t, name) in enumerate(zip(names_sig.timestamps, names)):
            if readback is not None:
                back = f"{readback[i]:.6g}"
            elif name in failed and last_index[name] == i:
                back = "differs: the sweep stopped (see the stop reason)"
            else:
                back = "equal"
            entries.append(LogEntry(float(t), "write",
                                    f"{name} = {physical[i]:.6g} (raw {raw[i]:.6g})", back))
    if EVENT_TEXT_CHANNEL in mdf.channels_db:
        sig = mdf.get(EVENT_TEXT_CHANNEL)
        for t, text in zip(sig.timestamps, _texts(sig.samples)):
            entries.append(LogEntry(float(t), event_kind(text), text))
    entries.sort(key=lambda e: e.time_s)  # stable: a write before the event logged after it
    return tuple(entries)


def _failed_readback(stop_reason: Any) -> set[str]:
    """Calibrations whose read-back the stop reason says differed."""
    return set(re.findall(r"([\w.\[\]]+): read-back ", str(stop_reason or "")))


_KIND_PATTERNS = (
    ("watchdog", re.compile(r"^watchdog|watchdog:", re.I)),
    ("link", re.compile(r"\b(link|timeout|repeat|resync|reconnect)", re.I)),
    ("stop", re.compile(r"^(stop|safe state|restore|interrupted|sweep (stopped|failed))", re.I)),
)


def event_kind(text: str) -> str:
    """The log kind of an event's text (``watchdog``, ``link``, ``stop`` or ``sweep``)."""
    for kind, pattern in _KIND_PATTERNS:
        if pattern.search(text):
            return kind
    return "sweep"
