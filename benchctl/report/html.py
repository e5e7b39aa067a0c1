"""``report.html``: one self-contained page of one sweep, or of several sweeps compared.

Sections: the summary of each sweep; the margins (the thesis's Table 6, with truth in a
dry run, the critical value when results.json has one); the comparison (several
sweeps); the Bode and Nyquist plots (interactive, plotly.js inlined, a PNG behind each);
per tuning its points and per point a plot of Hw, Ch and the oscillator over its
measured window; the events log. Scripts, styles and images are inlined: the page
opens without network.

Every number from ``results.json`` is a ``<span class="n">`` with ``data-key``
(``SWEEP:path``) and ``data-value`` (the exact value); derived numbers (differences)
carry ``data-op`` and ``data-args`` instead. See :mod:`benchctl.report.cells`.
"""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchctl.errors import BenchError
from benchctl.report import page_assets
from benchctl.report.cells import Cell, Num, Source, Table
from benchctl.report.compare import RULE, comparison_table
from benchctl.report.figures import (
    TRACE_COLOURS,
    TRACE_LABELS,
    SweepSeries,
    bode_figure,
    nyquist_figure,
    trace_svg,
)
from benchctl.report.results import atomic_write_bytes
from benchctl.report.static_figures import bode_png, fresh_bode_png, nyquist_png
from benchctl.report.sweep_dir import RESULTS_NAME, SweepDir, check_comparable, load_sweep_dirs
from benchctl.report.tables import (
    STATUS_TEXT,
    critical_cell,
    margins_table,
    points_table,
    quiet_check_cell,
    summary_table,
    varied_calibration,
)
from benchctl.report.traces import RecordingData, read_recording_data

REPORT_NAME = "report.html"


def write_report(dirs: Sequence[Path], out: Path) -> Path:
    """Write the report of one or more results directories to ``out``, atomically.

    The sweep calls this at its end (and after an early stop); ``benchctl report`` too.

    Parameters
    ----------
    dirs : sequence of Path
        Results directories (each with ``results.json``, usually ``recording.mf4``);
        several are compared, the first is the reference.
    out : Path
        The HTML file to write; its directory must exist.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ReportError
        A directory without ``results.json``, a damaged one, or sweeps that cannot be
        compared (one line naming the file).
    OSError
        ``out`` cannot be written (the old file, if any, is then untouched).
    """
    sweeps = load_sweep_dirs(dirs)
    page = render_report(sweeps)
    return atomic_write_bytes(Path(out), page.encode("utf-8"))


def render_report(sweeps: Sequence[SweepDir]) -> str:
    """The report page of ``sweeps`` (loaded with :func:`load_sweep_dirs`) as HTML text.

    Raises
    ------
    ReportError
        Several sweeps that cannot be compared.
    """
    common = check_comparable(sweeps) if len(sweeps) > 1 else None
    sources = [Source(i, s.results) for i, s in enumerate(sweeps)]
    recordings = [read_recording_data(s.recording_path, s.results) for s in sweeps]
    series = [SweepSeries(s.label, s.results) for s in sweeps]
    body = [_header(sweeps)]
    body += [_banner(s) for s in sweeps if s.results.get("status") != "completed"]
    body.append(_nav(common is not None))
    body.append(_section("summary", "Summary", "".join(
        _summary(src, sweep, rec) for src, sweep, rec in zip(sources, sweeps, recordings))))
    body.append(_section("margins", "Margins", "".join(
        _margins(src, sweep, len(sweeps) > 1) for src, sweep in zip(sources, sweeps))))
    if common is not None:
        table = comparison_table(sources, [s.label for s in sweeps], common)
        body.append(_section("comparison", "Comparison",
                             f'<p class="muted">{html.escape(RULE)}.</p>' + render_table(table)))
    body.append(_section("plots", "Bode and Nyquist plots", _plots(sweeps, series)))
    body.append(_section("tunings", "Points per tuning", "".join(
        _tunings(src, sweep, rec, len(sweeps) > 1)
        for src, sweep, rec in zip(sources, sweeps, recordings))))
    body.append(_section("events", "Events log", "".join(
        _events(sweep, rec, len(sweeps) > 1) for sweep, rec in zip(sweeps, recordings))))
    figures = {"bode": bode_figure(series), "nyquist": nyquist_figure(series)}
    scripts = "".join(
        f'<script type="application/json" id="fig-{name}">{_json(spec)}</script>'
        for name, spec in figures.items())
    scripts += f"<script>{page_assets.inline_script(page_assets.plotly_js())}</script>"
    scripts += f"<script>{page_assets.SCRIPT}</script>"
    title = html.escape(_title(sweeps))
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{title}</title><style>{page_assets.CSS}</style></head>"
            f"<body>{''.join(body)}{scripts}</body></html>\n")


def _json(spec: Any) -> str:
    text = json.dumps(spec, allow_nan=False, separators=(",", ":"), ensure_ascii=False)
    return text.replace("</", "<\\/")


def _title(sweeps: Sequence[SweepDir]) -> str:
    plans = sorted({str(s.results.get("plan") or s.label) for s in sweeps})
    what = "comparison" if len(sweeps) > 1 else "report"
    return f"benchctl {what}: {', '.join(plans)}"


def _header(sweeps: Sequence[SweepDir]) -> str:
    dirs = ", ".join(f"<code>{html.escape(str(s.path))}</code>" for s in sweeps)
    return f"<header><h1>{html.escape(_title(sweeps))}</h1><p class=\"muted\">from {dirs}</p>" \
           "</header>"


def _banner(sweep: SweepDir) -> str:
    status = str(sweep.results.get("status"))
    if status == "running":
        text = (f"{sweep.label}: this sweep is still running or was cut short (results.json "
                "still says \"running\"): the report shows what was written so far.")
    else:
        reason = sweep.results.get("stop_reason") or "no reason recorded"
        text = f"{sweep.label}: {STATUS_TEXT.get(status, status)}: {reason}"
    return f'<div class="banner {html.escape(status)}">{html.escape(text)}</div>'


def _nav(comparison: bool) -> str:
    links = [("summary", "Summary"), ("margins", "Margins")]
    if comparison:
        links.append(("comparison", "Comparison"))
    links += [("plots", "Plots"), ("tunings", "Points"), ("events", "Events")]
    return "<nav>" + "".join(f'<a href="#{k}">{v}</a>' for k, v in links) + "</nav>"


def _section(anchor: str, title: str, content: str) -> str:
    return f'<section id="{anchor}"><h2>{title}</h2>{content}</section>'


# ----------------------------------------------------------------------------- tables


def render_number(num: Num) -> str:
    """A number as a ``span`` carrying where it came from."""
    if num.key is not None:
        attrs = f'data-key="{html.escape(num.key)}" data-value="{num.value!r}"'
    else:
        args = html.escape("|".join(num.args))
        attrs = f'data-op="{num.op}" data-args="{args}" data-value="{num.value!r}"'
    return f'<span class="n" {attrs}>{html.escape(num.text)}</span>'


def render_cell(cell: Cell, tag: str = "td") -> str:
    """One table cell."""
    inner = "".join(render_number(p) if isinstance(p, Num) else html.escape(p)
                    for p in cell.parts)
    attrs = f' class="{cell.css}"' if cell.css else ""
    if cell.title:
        attrs += f' title="{html.escape(cell.title)}"'
    return f"<{tag}{attrs}>{inner}</{tag}>"


def render_table(table: Table) -> str:
    """A :class:`Table` as an HTML table (``data-rows`` is its row count)."""
    caption = f"<caption>{html.escape(table.caption)}</caption>" if table.caption else ""
    header = "".join(f"<th>{html.escape(h)}</th>" for h in table.header)
    thead = f"<thead><tr>{header}</tr></thead>" if any(table.header) else ""
    rows = "".join("<tr>" + "".join(render_cell(c) for c in row) + "</tr>" for row in table.rows)
    return (f'<div class="scroll"><table class="{table.css}" data-rows="{len(table.rows)}">'
            f"{caption}{thead}<tbody>{rows}</tbody></table></div>")


def _heading(sweep: SweepDir, many: bool, level: int = 3) -> str:
    return f"<h{level}>{html.escape(sweep.label)}</h{level}>" if many else ""


def _summary(source: Source, sweep: SweepDir, recording: RecordingData) -> str:
    thresholds, plan_file = _plan_thresholds(recording)
    table = summary_table(source, sweep.label, thresholds, plan_file)
    return _heading(sweep, True) + render_table(table)


def _plan_thresholds(recording: RecordingData) -> tuple[dict[str, float] | None, str | None]:
    """The stop thresholds of the plan the recording names, when it still loads."""
    if recording.roles is None or not recording.roles.source.startswith("plan "):
        return None, None
    from benchctl.plan import load_plan

    plan_file = recording.roles.source[len("plan "):]
    try:
        stop = load_plan(plan_file).stop
    except (BenchError, OSError):
        return None, None
    if stop.min_gain_margin_db is None or stop.min_phase_margin_deg is None:
        return None, None
    return {"min_gain_margin_db": float(stop.min_gain_margin_db),
            "min_phase_margin_deg": float(stop.min_phase_margin_deg)}, plan_file


def _margins(source: Source, sweep: SweepDir, many: bool) -> str:
    table = margins_table(source, sweep.label if many else "")
    parts = [render_table(table)]
    varied = varied_calibration(sweep.results)
    critical = critical_cell(source)
    if critical is not None:
        parts.append(f"<p>Critical value (the loop's gain margin reaches 0 dB): "
                     f"{render_cell(critical, 'strong')}</p>")
    elif varied:
        parts.append(f'<p class="muted">A one-calibration sweep of {html.escape(varied)}; '
                     "critical value: n/a (results.json has none).</p>")
    parts.append('<p class="muted">GM: gain margin, 20 log10 of 1/|L| where the phase crosses '
                 "−180 deg (ω_pc); PM: phase margin at the gain crossover (ω_gc); modulus "
                 "margin: min |1 + L| over the measured frequencies. n/a: not bracketed by the "
                 "measured frequencies (never extrapolated).</p>")
    return _heading(sweep, many) + "".join(parts)


# ----------------------------------------------------------------------------- plots


def _plots(sweeps: Sequence[SweepDir], series: Sequence[SweepSeries]) -> str:
    existing = None
    if len(sweeps) == 1:
        existing = fresh_bode_png(sweeps[0].path, sweeps[0].path / RESULTS_NAME)
    images = {"bode": bode_png(series, existing), "nyquist": nyquist_png(series)}
    titles = {"bode": "Bode plot, tunings overlaid (hollow: not settled; bars: 95 % intervals; "
                      "dotted: GM and PM; dashed: truth)",
              "nyquist": "Nyquist plot: the critical point −1 and each tuning's modulus-margin "
                         "circle (dotted)"}
    return "".join(
        f'<h3>{html.escape(titles[name])}</h3><div class="plot" id="{name}" '
        f'data-figure="{name}"><div class="plotly-target"></div>'
        f'<img class="fallback" alt="{name} plot (static image)" src="{uri}"></div>'
        for name, uri in images.items())


def _tunings(source: Source, sweep: SweepDir, recording: RecordingData, many: bool) -> str:
    parts = [_heading(sweep, many)]
    if recording.problem:
        parts.append(f'<p class="na">Time traces: {html.escape(recording.problem)}.</p>')
    tunings = sweep.results["tunings"]
    if not tunings:
        parts.append('<p class="na">No tuning measured yet.</p>')
    for i, tuning in enumerate(tunings):
        name = html.escape(str(tuning["name"]))
        parts.append(f'<h4 id="t{source.index}-{i}">{name}</h4>')
        check = quiet_check_cell(source, i)
        if check is not None:
            parts.append(f"<p>{render_cell(check, 'span')}</p>")
        parts.append(render_table(points_table(source, i)))
        notes = (tuning.get("margins") or {}).get("notes") or []
        if notes:
            parts.append('<ul class="notes">' + "".join(f"<li>{html.escape(str(n))}</li>"
                                                        for n in notes) + "</ul>")
        parts.append(_traces(tuning, recording))
    return "".join(parts)


def _traces(tuning: dict[str, Any], recording: RecordingData) -> str:
    figures = []
    for j, point in enumerate(tuning.get("points") or []):
        trace = recording.trace(point.get("t_start_s"), point.get("t_end_s"))
        if trace is None:
            continue
        period_s = point.get("period_s")
        shown = f"{period_s:.4g}" if isinstance(period_s, (int, float)) else "n/a"
        title = f"point {j + 1}: T = {shown} s"
        caption = (f"{html.escape(title)}: {trace.samples_in_window} samples in the window, "
                   f"{trace.time_s.size} drawn")
        figures.append(f'<figure class="trace" data-point="{j}">{trace_svg(trace, title)}'
                       f"<figcaption>{caption}</figcaption></figure>")
    if not figures:
        return ""
    legend = "".join(f'<span><i style="background:{TRACE_COLOURS[r]}"></i>{TRACE_LABELS[r]}</span>'
                     for r in TRACE_COLOURS)
    count = len(figures)
    return (f"<details><summary>time traces of the {count} point{'s' * (count != 1)} "
            f"(measured window, ECU time; each signal less its mean)</summary><div class=\"legend\">{legend}</div>"
            f'<div class="traces">{"".join(figures)}</div></details>')


def _events(sweep: SweepDir, recording: RecordingData, many: bool) -> str:
    head = _heading(sweep, many)
    if recording.problem:
        return head + f'<p class="na">{html.escape(recording.problem)}.</p>'
    rows = "".join(
        f'<tr><td class="num">{e.time_s:.3f}</td><td class="kind-{e.kind}">{e.kind}</td>'
        f"<td>{html.escape(e.text)}</td><td>{html.escape(e.readback)}</td></tr>"
        for e in recording.log)
    note = ('<p class="muted">ECU time in s. A write\'s read-back: the session reads every '
            "write back and stops the sweep when it differs, so a write the sweep went past "
            "was read back equal.</p>")
    return (head + note + f'<div class="scroll"><table class="events" '
            f'data-rows="{len(recording.log)}"><thead><tr><th>ECU time [s]</th><th>kind</th>'
            f"<th>event</th><th>read-back</th></tr></thead><tbody>{rows}</tbody></table></div>")


def default_output(dirs: Sequence[Path]) -> Path:
    """Where ``benchctl report`` writes without ``--out``: ``DIR/report.html`` for one
    directory, ``comparison.html`` in the current directory for several."""
    return Path(dirs[0]) / REPORT_NAME if len(dirs) == 1 else Path("comparison.html")


__all__ = ["REPORT_NAME", "default_output", "load_sweep_dirs", "render_report", "write_report"]
