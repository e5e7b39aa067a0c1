"""The report's figures as data: plotly figures (Bode, Nyquist) and small SVG time traces.

The Bode and Nyquist figures are plain plotly figure dicts (``{"data": [...], "layout":
{...}}``, the schema of plotly.js), drawn in the page by the plotly.js the page inlines;
their x/y arrays are the values of ``results.json`` as they are. A point's time trace
(Hw, Ch and the oscillator over its measured window) is a small static SVG: a report
holds about a hundred of them, and SVG costs the browser nothing to draw.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from benchctl.report.cells import is_number
from benchctl.report.tables import describing_function_of
from benchctl.report.traces import PointTrace

COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf")
"""One colour per tuning (plotly's and matplotlib's default cycle)."""
DASHES = ("solid", "dot", "dashdot", "longdash")
SYMBOLS = ("circle", "square", "diamond", "triangle-up")
"""Per sweep in a comparison: line dash and marker shape (truth is always thin "dash")."""

TRACE_COLOURS = {"hw": "#1f77b4", "ch": "#d62728", "osc": "#7f7f7f"}
TRACE_LABELS = {"hw": "Hw", "ch": "Ch", "osc": "oscillator"}


@dataclass(frozen=True)
class SweepSeries:
    """One sweep as the figures draw it: its label and its results."""

    label: str
    results: Mapping[str, Any]


def _colour(index: int) -> str:
    return COLOURS[index % len(COLOURS)]


def finite_points(points: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """Points with a finite positive omega and finite gain and phase, in the order given."""
    return [p for p in points if is_number(p.get("omega_rad_s")) and p["omega_rad_s"] > 0
            and is_number(p.get("gain_db")) and is_number(p.get("phase_deg"))]


def _ci_errors(points: Sequence[Mapping[str, Any]], value_key: str, ci_key: str
               ) -> dict[str, Any] | None:
    plus, minus = [], []
    for p in points:
        ci = p.get(ci_key) or [None, None]
        ok = len(ci) == 2 and is_number(ci[0]) and is_number(ci[1])
        plus.append(ci[1] - p[value_key] if ok else None)
        minus.append(p[value_key] - ci[0] if ok else None)
    if all(v is None for v in plus):
        return None
    return {"type": "data", "symmetric": False, "array": plus, "arrayminus": minus,
            "thickness": 1, "width": 3}


def _name(series: SweepSeries, tuning: str, many: bool) -> str:
    return f"{series.label}: {tuning}" if many else tuning


def bode_figure(sweeps: Sequence[SweepSeries]) -> dict[str, Any]:
    """The tunings' Bode plots overlaid (like the thesis's Figure 37), every sweep given.

    Settled points are filled, unsettled hollow; the 95 % intervals are error bars; the
    gain and phase margins are drawn at their crossover frequencies; a dry run's truth
    is dashed.
    """
    many = len(sweeps) > 1
    omega_range = measured_range(sweeps)
    data: list[dict[str, Any]] = []
    for s, series in enumerate(sweeps):
        for t, tuning in enumerate(series.results["tunings"]):
            name, colour = _name(series, str(tuning["name"]), many), _colour(t)
            group = f"{s}:{t}"
            points = finite_points(tuning.get("points") or [])
            symbol = SYMBOLS[s % len(SYMBOLS)]
            symbols = [symbol if p.get("settled") is not False else f"{symbol}-open"
                       for p in points]
            omega = [p["omega_rad_s"] for p in points]
            hover = [f"T = {p.get('period_s') or 0:.4g} s" + ("" if p.get("settled") is not False
                                                     else " (not settled)") for p in points]
            for axis, key, ci_key, unit in (("y", "gain_db", "gain_db_ci", "dB"),
                                            ("y2", "phase_deg", "phase_deg_ci", "deg")):
                trace = {"type": "scatter", "mode": "lines+markers", "x": omega,
                         "y": [p[key] for p in points], "yaxis": axis, "name": name,
                         "legendgroup": group, "showlegend": axis == "y",
                         "line": {"color": colour, "width": 1.5, "dash": DASHES[s % len(DASHES)]},
                         "marker": {"color": colour, "symbol": symbols, "size": 7},
                         "text": hover,
                         "hovertemplate": f"{name}<br>ω %{{x:.4g}} rad/s<br>%{{y:.2f}} {unit}"
                                          "<br>%{text}<extra></extra>"}
                errors = _ci_errors(points, key, ci_key)
                if errors:
                    trace["error_y"] = {**errors, "color": colour}
                data.append(trace)
            data += _truth_traces(tuning, name, colour, group, omega_range)
            data += _margin_traces(tuning.get("margins") or {}, points, name, colour, group)
    layout = {
        "height": 640, "margin": {"l": 70, "r": 20, "t": 30, "b": 50},
        "xaxis": {"type": "log", "title": {"text": "ω [rad/s]"}, "anchor": "y2",
                  "range": [math.log10(omega_range[0]), math.log10(omega_range[1])]},
        "yaxis": {"domain": [0.54, 1.0], "title": {"text": "magnitude [dB]"},
                  "zeroline": True},
        "yaxis2": {"domain": [0.0, 0.46], "title": {"text": "phase [deg]"}},
        "shapes": [_hline("y", 0.0), _hline("y2", -180.0)],
        "legend": {"font": {"size": 11}}, "hovermode": "closest",
    }
    return {"data": data, "layout": layout}


def _hline(axis: str, level: float) -> dict[str, Any]:
    return {"type": "line", "xref": "paper", "x0": 0, "x1": 1, "yref": axis, "y0": level,
            "y1": level, "line": {"color": "#444", "width": 1}}


def measured_range(sweeps: Sequence[SweepSeries]) -> tuple[float, float]:
    """The ω range of the Bode plot: every measured ω and crossover, padded by 1.25 each side."""
    omegas = []
    for series in sweeps:
        for tuning in series.results["tunings"]:
            omegas += [p["omega_rad_s"] for p in finite_points(tuning.get("points") or [])]
            margins = tuning.get("margins") or {}
            omegas += [margins[k] for k in ("omega_pc_rad_s", "omega_gc_rad_s")
                       if is_number(margins.get(k)) and margins[k] > 0]
    if not omegas:
        return 1.0, 10.0
    low, high = min(omegas), max(omegas)
    if high / low < 2.0:
        centre = math.sqrt(low * high)
        low, high = centre / math.sqrt(2.0), centre * math.sqrt(2.0)
    return low / 1.25, high * 1.25


def _truth_traces(tuning: Mapping[str, Any], name: str, colour: str, group: str,
                  omega_range: tuple[float, float]) -> list[dict[str, Any]]:
    traces = []
    for truth, dash, what in ((tuning.get("truth"), "dash", "truth"),
                              (describing_function_of(tuning), "dot", "truth (DF)")):
        if not isinstance(truth, Mapping):
            continue
        points = [p for p in finite_points(truth.get("points") or [])
                  if omega_range[0] <= p["omega_rad_s"] <= omega_range[1]]
        omega = [p["omega_rad_s"] for p in points]
        for axis, value_key in (("y", "gain_db"), ("y2", "phase_deg")):
            traces.append({"type": "scatter", "mode": "lines", "x": omega,
                           "y": [p[value_key] for p in points], "yaxis": axis,
                           "name": f"{name} {what}", "legendgroup": group, "showlegend": False,
                           "line": {"color": colour, "width": 0.8, "dash": dash},
                           "hoverinfo": "skip"})
    return traces


def _margin_traces(margins: Mapping[str, Any], points: Sequence[Mapping[str, Any]], name: str,
                   colour: str, group: str) -> list[dict[str, Any]]:
    """GM: at ω_pc from −GM dB to 0 dB; PM: at ω_gc from the phase to its −180 deg line."""
    traces = []
    style = {"type": "scatter", "mode": "lines", "legendgroup": group, "showlegend": False,
             "line": {"color": colour, "width": 3, "dash": "dot"}}
    omega_pc, gm_db = margins.get("omega_pc_rad_s"), margins.get("gm_db")
    if is_number(omega_pc) and is_number(gm_db):
        traces.append({**style, "x": [omega_pc, omega_pc], "y": [-gm_db, 0.0], "yaxis": "y",
                       "name": f"{name} GM",
                       "hovertemplate": f"{name}: GM {gm_db:.2f} dB at {omega_pc:.4g} rad/s"
                                        "<extra></extra>"})
    omega_gc, pm_deg = margins.get("omega_gc_rad_s"), margins.get("pm_deg")
    if is_number(omega_gc) and is_number(pm_deg) and points:
        omegas = np.log([p["omega_rad_s"] for p in points])
        order = np.argsort(omegas)
        phase = float(np.interp(math.log(omega_gc), omegas[order],
                                np.array([p["phase_deg"] for p in points])[order]))
        reference = -180.0 + 360.0 * round((phase - pm_deg + 180.0) / 360.0)
        traces.append({**style, "x": [omega_gc, omega_gc], "y": [reference + pm_deg, reference],
                       "yaxis": "y2", "name": f"{name} PM",
                       "hovertemplate": f"{name}: PM {pm_deg:.1f} deg at {omega_gc:.4g} rad/s"
                                        "<extra></extra>"})
    return traces


def nyquist_figure(sweeps: Sequence[SweepSeries]) -> dict[str, Any]:
    """L(jω) in the complex plane: the critical point −1 and each tuning's modulus-margin circle.

    The modulus margin is min |1 + L|, so its circle (centre −1) touches the measured
    curve where the loop comes closest to instability.
    """
    many = len(sweeps) > 1
    circle = np.linspace(0.0, 2.0 * math.pi, 97)
    data: list[dict[str, Any]] = [
        {"type": "scatter", "mode": "lines", "x": np.cos(circle).round(5).tolist(),
         "y": np.sin(circle).round(5).tolist(), "name": "|L| = 1",
         "line": {"color": "#bbb", "width": 1}, "hoverinfo": "skip"},
        {"type": "scatter", "mode": "markers", "x": [-1.0], "y": [0.0],
         "name": "critical point −1", "marker": {"color": "#c00", "symbol": "x", "size": 12},
         "hovertemplate": "critical point −1<extra></extra>"},
    ]
    for s, series in enumerate(sweeps):
        for t, tuning in enumerate(series.results["tunings"]):
            name, colour, group = _name(series, str(tuning["name"]), many), _colour(t), f"{s}:{t}"
            points = sorted(finite_points(tuning.get("points") or []), key=lambda p: p["omega_rad_s"])
            re_l, im_l = loop_values(points)
            symbol = SYMBOLS[s % len(SYMBOLS)]
            data.append({
                "type": "scatter", "mode": "lines+markers", "x": re_l, "y": im_l, "name": name,
                "legendgroup": group,
                "line": {"color": colour, "width": 1.5, "dash": DASHES[s % len(DASHES)]},
                "marker": {"color": colour, "size": 7, "symbol": [
                    symbol if p.get("settled") is not False else f"{symbol}-open"
                    for p in points]},
                "text": [f"ω {p['omega_rad_s']:.4g} rad/s" for p in points],
                "hovertemplate": f"{name}<br>%{{text}}<br>L = %{{x:.3f}} %{{y:+.3f}}j"
                                 "<extra></extra>"})
            truth = tuning.get("truth")
            if isinstance(truth, Mapping):
                re_t, im_t = loop_values(finite_points(truth.get("points") or []))
                data.append({"type": "scatter", "mode": "lines", "x": re_t, "y": im_t,
                             "name": f"{name} truth", "legendgroup": group, "showlegend": False,
                             "line": {"color": colour, "width": 0.8, "dash": "dash"},
                             "hoverinfo": "skip"})
            modulus = (tuning.get("margins") or {}).get("modulus_margin")
            if is_number(modulus):
                data.append({"type": "scatter", "mode": "lines",
                             "x": (-1.0 + modulus * np.cos(circle)).round(5).tolist(),
                             "y": (modulus * np.sin(circle)).round(5).tolist(),
                             "name": f"{name} modulus margin", "legendgroup": group,
                             "showlegend": False,
                             "line": {"color": colour, "width": 1, "dash": "dot"},
                             "hovertemplate": f"{name}: modulus margin {modulus:.3f}"
                                              "<extra></extra>"})
    layout = {
        "height": 560, "margin": {"l": 60, "r": 20, "t": 30, "b": 50},
        "xaxis": {"title": {"text": "Re L(jω)"}, "range": [-2.5, 1.0], "zeroline": True},
        "yaxis": {"title": {"text": "Im L(jω)"}, "range": [-2.0, 1.0], "zeroline": True,
                  "scaleanchor": "x", "scaleratio": 1},
        "legend": {"font": {"size": 11}}, "hovermode": "closest",
    }
    return {"data": data, "layout": layout}


def loop_values(points: Sequence[Mapping[str, Any]]) -> tuple[list[float], list[float]]:
    """Re and Im of L = 10^(gain_db/20) e^(j phase) for each point."""
    gain = np.array([10.0 ** (p["gain_db"] / 20.0) for p in points])
    phase = np.radians([p["phase_deg"] for p in points])
    return (gain * np.cos(phase)).tolist(), (gain * np.sin(phase)).tolist()


# ----------------------------------------------------------------------------- time traces


TRACE_WIDTH_PX, TRACE_HEIGHT_PX = 380, 110


def trace_svg(trace: PointTrace, title: str) -> str:
    """A small SVG of Hw, Ch and the oscillator over a point's window.

    Each signal is drawn less its mean over the window, all on one y scale: the
    amplitude ratio and the phase lag between them are what the point measures, and an
    offset (Hw and Ch sit at the operating point, the oscillator at 0) would flatten
    them. The means are in the tooltip of each line.

    Parameters
    ----------
    trace : PointTrace
        The downsampled window.
    title : str
        Shown as the SVG's tooltip title.

    Returns
    -------
    str
        An ``<svg>`` element with one ``polyline`` per signal (``data-role`` names it).
    """
    w, h, left, bottom = TRACE_WIDTH_PX, TRACE_HEIGHT_PX, 44, 16
    t = trace.time_s
    means = {role: float(np.mean(v)) for role, v in trace.signals.items()}
    ac = {role: v - means[role] for role, v in trace.signals.items()}
    y_hi = max(float(np.max(np.abs(v))) for v in ac.values())
    if y_hi < 1e-12:
        y_hi = 1.0
    y_lo = -y_hi
    t0, t1 = float(t[0]), float(t[-1])
    x = left + (t - t0) / max(t1 - t0, 1e-12) * (w - left - 4)
    lines = []
    for role, series in ac.items():
        y = 4 + (y_hi - series) / (y_hi - y_lo) * (h - bottom - 8)
        coords = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x, y))
        name = html.escape(trace.names.get(role, role))
        lines.append(f'<polyline data-role="{role}" fill="none" stroke="{TRACE_COLOURS[role]}" '
                     f'stroke-width="1" points="{coords}"><title>{TRACE_LABELS[role]}: {name}, '
                     f"mean {means[role]:.4g} removed</title></polyline>")
    axes = (f'<rect x="{left}" y="2" width="{w - left - 2}" height="{h - bottom - 2}" '
            'fill="none" stroke="#ccc"/>'
            f'<text x="{left - 3}" y="12" text-anchor="end">+{y_hi:.3g}</text>'
            f'<text x="{left - 3}" y="{h - bottom}" text-anchor="end">{y_lo:.3g}</text>'
            f'<text x="{left}" y="{h - 3}">{t0:.2f} s</text>'
            f'<text x="{w - 4}" y="{h - 3}" text-anchor="end">{t1:.2f} s (ECU time)</text>')
    return (f'<svg class="trace" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
            f'xmlns="http://www.w3.org/2000/svg" role="img"><title>{html.escape(title)}</title>'
            f'{axes}{"".join(lines)}</svg>')
