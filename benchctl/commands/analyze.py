"""``benchctl analyze RECORDING...``: Bode points and stability margins from recordings.

Each segment of constant nonzero oscillator period becomes one frequency point: its
transient is detected and the rest of the segment is used. The points and the margins
are printed as a table, and with ``--json OUT`` written (atomically) as JSON.

Several recordings (or a sweep's results directory, whose ``recording.mf4``,
``recording-2.mf4``, ... a resumed sweep wrote) are analysed each on its own time base
and their points pooled (points at one frequency are merged by the margins).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

from benchctl.errors import EXIT_OK, EstimationError, RecordingError
from benchctl.estimation import (
    NoSegmentError,
    SegmentTooShortError,
    bode_order,
    compute_margins,
    estimate_segments,
    unwrap_points,
)
from benchctl.estimation.serialcorr import widen_for_mode
from benchctl.estimation.types import Margins, PointEstimate
from benchctl.recording.readers import THESIS_SIGNALS, Recording, parse_signal_map, read_recording
from benchctl.recording.sweep_dir import recording_paths
from benchctl.report.serialize import analysis_to_dict
from benchctl.sweep.ringing import ring_time_constant_s

NAME = "analyze"
HELP = "estimate Bode points and stability margins from a CSV or MDF4 recording"

_SIGNALS_HELP = (
    "which signals to use, as hw=NAME,ch=NAME,period=NAME[,osc=NAME][,time=NAME] "
    "(any subset). CSV default: columns time, hw, ch, period, osc. MDF4 default: the "
    f"thesis's INCA names hw={THESIS_SIGNALS.hw}, ch={THESIS_SIGNALS.ch}, "
    f"period={THESIS_SIGNALS.period}, osc={THESIS_SIGNALS.osc} (osc used if present); a "
    "name also matches a channel with a device suffix such as \\ETKC:1 or .ETKC.1"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``RECORDING``, ``--estimator``, ``--json`` and ``--signals``."""
    parser.add_argument("recording", metavar="RECORDING", nargs="+",
                        help="CSV (.csv, .csv.gz) or MDF4 (.mf4) recording(s), or a sweep's "
                             "results directory (its recording.mf4, recording-2.mf4, ... together)")
    parser.add_argument("--estimator", choices=("default", "thesis"), default="default",
                        help="default: least-squares sine fit with confidence intervals; "
                             "thesis: the thesis's zero-crossing / absolute-value method")
    parser.add_argument("--json", metavar="OUT", dest="json_out",
                        help="also write points and margins to this JSON file")
    parser.add_argument("--signals", metavar="MAP", help=_SIGNALS_HELP)
    parser.add_argument("--tuning", metavar="NAME",
                        help="a benchctl sweep recording holds every tuning: analyse this one")
    parser.add_argument("--skip-short", action="store_true",
                        help="leave out segments shorter than one period (e.g. the point an "
                             "early stop cut) instead of failing")


def run(args: argparse.Namespace) -> int:
    """Analyse ``args.recording``; return 0 (errors raise RecordingError, exit 2)."""
    signal_map = parse_signal_map(args.signals) if args.signals else None
    recordings = [read_recording(path, signal_map) for path in recording_paths(args.recording)]
    parts = _select_tunings(recordings, args.tuning)
    estimated = [p for part in parts for p in _estimate(part, args.estimator, skip_short=args.skip_short)]
    recording = parts[0] if len(parts) == 1 else _pooled(parts)
    measured = unwrap_points(estimated)   # finite points: sorted, phase unwrapped
    if not measured:
        raise RecordingError("no segment gave a finite gain and phase (is the oscillator "
                             "visible in Hw?)", file=recording.source)
    margins = compute_margins(measured)
    points = bode_order(estimated)
    if args.json_out:
        write_json_atomic(Path(args.json_out), analysis_to_dict(args.estimator, points, margins))
    console = Console(highlight=False, soft_wrap=True)
    _print(console, recording, args.estimator, points, margins, sum(p.n_samples for p in parts))
    if args.json_out:
        console.print(f"wrote {args.json_out}", markup=False)
    return EXIT_OK


def _select_tunings(recordings: list[Recording], name: str | None) -> list[Recording]:
    """Each recording's window of one tuning (a resumed tuning spans two segments)."""
    if len(recordings) == 1:
        return [_select_tuning(recordings[0], name)]
    names = list(dict.fromkeys(w.name for r in recordings for w in r.tunings))
    source = ", ".join(r.source for r in recordings)
    if name is None and len(names) > 1:
        raise RecordingError(f"the recordings hold {len(names)} tunings ({', '.join(names)}); "
                             "choose one with --tuning NAME", file=source)
    if name is None:
        return [_select_tuning(r, None) for r in recordings]
    if name not in names:
        known = ", ".join(names) if names else "none: not benchctl sweep recordings"
        raise RecordingError(f"no tuning {name!r} in the recordings (tunings: {known})", file=source)
    return [_select_tuning(r, name) for r in recordings if any(w.name == name for w in r.tunings)]


def _pooled(parts: list[Recording]) -> Recording:
    """A stand-in naming every part, for the printed header (its arrays: the first part's)."""
    from dataclasses import replace

    return replace(parts[0], source=", ".join(dict.fromkeys(p.source for p in parts)))


def _select_tuning(recording: Recording, name: str | None) -> Recording:
    """Restrict a sweep recording to one tuning's window (mixing tunings is meaningless)."""
    names = [w.name for w in recording.tunings]
    if name is None:
        if len(names) > 1:
            raise RecordingError(
                f"the recording holds {len(names)} tunings ({', '.join(names)}); "
                "choose one with --tuning NAME", file=recording.source)
        if not names:
            return recording
        name = names[0]
    for window in recording.tunings:
        if window.name == name:
            return recording.window(window.t_start_s, window.t_end_s)
    known = ", ".join(names) if names else "none: not a benchctl sweep recording"
    raise RecordingError(f"no tuning {name!r} in the recording (tunings: {known})",
                         file=recording.source)


def _estimate(recording: Recording, estimator: str, *, skip_short: bool = False
              ) -> list[PointEstimate]:
    """One point per segment; estimation problems become RecordingErrors."""
    try:
        results = estimate_segments(recording.time_s, recording.hw, recording.ch,
                                    recording.period_s, recording.osc, estimator=estimator,
                                    skip_short=skip_short)
    except SegmentTooShortError as exc:
        raise RecordingError(f"{exc} (--skip-short leaves it out)", file=recording.source,
                             line=recording.line_of(exc.segment.start)) from exc
    except NoSegmentError as exc:
        raise RecordingError(f"{exc} (signal {recording.signals.period})",
                             file=recording.source) from exc
    except EstimationError as exc:
        raise RecordingError(str(exc), file=recording.source) from exc
    points = [r.point for r in results]
    # as online: the intervals widened for a lightly damped mode's correlation of the
    # periods, its time constant from the whole tuning's response
    return [widen_for_mode(p, ring_time_constant_s(p.omega_rad_s, points, prior_factor=1.0))
            if math.isfinite(p.omega_rad_s) else p for p in points]


def write_json_atomic(path: Path, document: dict) -> None:
    """Write ``document`` as JSON to ``path`` via a temporary file and a rename.

    Parameters
    ----------
    path : Path
        Destination; its directory must exist.
    document : dict
        JSON-serialisable (no NaN).
    """
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(document, fh, indent=2, allow_nan=False)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _fmt(value: float | None, spec: str = ".3g") -> str:
    return "-" if value is None else format(value, spec)


def _ci(value: float, half: float, spec: str) -> str:
    if half == float("inf"):
        return format(value, spec)
    return f"{format(value, spec)} ±{format(half, spec)}"


def _print(console: Console, recording: Recording, estimator: str,
           points: list[PointEstimate], margins: Margins, n_samples: int | None = None) -> None:
    console.print(f"{recording.source}: {n_samples if n_samples is not None else recording.n_samples} "
                  f"samples, {len(points)} points, estimator {estimator}", markup=False)
    table = Table(show_edge=False, pad_edge=False)
    for title in ("period s", "ω rad/s", "gain dB (95%)", "phase deg (95%)", "periods",
                  "settled"):
        table.add_column(title, justify="right")
    for p in points:
        table.add_row(f"{p.period_s:.4g}", f"{p.omega_rad_s:.4g}",
                      _ci(p.gain_db, p.gain_ci_half_width_db, ".2f"),
                      _ci(p.phase_deg, p.phase_ci_half_width_deg, ".1f"),
                      str(p.periods_used), "yes" if p.settled else "no")
    console.print(table)
    for p in points:
        if not p.settled or p.gaps:
            console.print(f"  T = {p.period_s:.4g} s: {p.reason}", markup=False)
    console.print(_margin_lines(margins), markup=False)


def _margin_lines(m: Margins) -> str:
    lines = []
    if m.gm_db is not None:
        bounds = "" if m.gm_db_ci is None else (
            f", 95% interval [{m.gm_db_ci.lo:.2f}, {m.gm_db_ci.hi:.2f}] dB")
        lines.append(f"gain margin   {m.gm_db:.2f} dB (x{m.gm:.3g}) at "
                     f"{m.omega_pc_rad_s:.4g} rad/s{bounds}")
    elif m.gm_db_interpolated is not None:
        lines.append(f"gain margin   not measured: interpolated {m.gm_db_interpolated:.2f} dB across "
                     f"{m.gm_bracket_octaves:.2f} octave near {m.omega_pc_rad_s:.4g} rad/s")
    else:
        lines.append("gain margin   not bracketed by the measured frequencies")
    if m.pm_deg is not None:
        bounds = "" if m.pm_deg_ci is None else (
            f", 95% interval [{m.pm_deg_ci.lo:.1f}, {m.pm_deg_ci.hi:.1f}] deg")
        lines.append(f"phase margin  {m.pm_deg:.1f} deg at {m.omega_gc_rad_s:.4g} rad/s{bounds}")
    elif m.pm_deg_interpolated is not None:
        lines.append(f"phase margin  not measured: interpolated {m.pm_deg_interpolated:.1f} deg across "
                     f"{m.pm_bracket_octaves:.2f} octave near {m.omega_gc_rad_s:.4g} rad/s")
    else:
        lines.append("phase margin  not bracketed by the measured frequencies")
    lines.append(f"modulus margin {_fmt(m.modulus_margin)} at {_fmt(m.omega_mm_rad_s, '.4g')} "
                 "rad/s (min |1 + L| over the measured range)")
    lines += [f"  note: {n}" for n in m.notes]
    return "\n".join(lines)
