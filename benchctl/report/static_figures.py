"""Static PNG fallbacks of the report's Bode and Nyquist plots (matplotlib, Agg, no pyplot).

The page shows them where its script does not run (scripts disabled, a mail viewer,
print); the interactive plotly figures replace them otherwise. The Bode image is the
one ``bode.png`` has (:func:`benchctl.report.bode_plot.render_bode`); several sweeps
are drawn in one image with their tunings named ``SWEEP: TUNING``.
"""

from __future__ import annotations

import base64
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from benchctl.report.bode_plot import render_bode
from benchctl.report.figures import COLOURS, SweepSeries, finite_points, loop_values

PNG_SIZE_PX = (1000, 640)
NYQUIST_SIZE_PX = (800, 640)
DPI = 100
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def merged_results(sweeps: Sequence[SweepSeries]) -> dict[str, Any]:
    """One results document with every sweep's tunings (named ``SWEEP: TUNING`` if several)."""
    if len(sweeps) == 1:
        return dict(sweeps[0].results)
    tunings = [{**t, "name": f"{s.label}: {t['name']}"} for s in sweeps
               for t in s.results["tunings"]]
    first = sweeps[0].results
    return {**first, "plan": " vs ".join(s.label for s in sweeps), "tunings": tunings}


def _png_data_uri(figure: Figure) -> str:
    buffer = io.BytesIO()
    # fast zlib level: about 3 times quicker than the default for ~1.5 times the bytes
    figure.savefig(buffer, format="png", dpi=DPI, pil_kwargs={"compress_level": 1})
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def bode_png(sweeps: Sequence[SweepSeries], existing: Path | None = None) -> str:
    """The Bode plot as a ``data:image/png;base64,...`` URI.

    Parameters
    ----------
    sweeps : sequence of SweepSeries
        What to draw.
    existing : Path, optional
        A ``bode.png`` of the same results (the sweep draws one): inlined as it is
        instead of drawing it again (drawing takes about a second).
    """
    if existing is not None:
        return "data:image/png;base64," + base64.b64encode(existing.read_bytes()).decode("ascii")
    return _png_data_uri(render_bode(merged_results(sweeps), size_px=PNG_SIZE_PX))


def fresh_bode_png(directory: Path, results_path: Path) -> Path | None:
    """``directory/bode.png`` when it is a PNG written after ``results_path``, else None."""
    image = directory / "bode.png"
    try:
        if image.stat().st_mtime_ns < results_path.stat().st_mtime_ns:
            return None
        with open(image, "rb") as handle:
            return image if handle.read(8) == PNG_MAGIC else None
    except OSError:
        return None


def nyquist_png(sweeps: Sequence[SweepSeries]) -> str:
    """The Nyquist plot (critical point, modulus-margin circles) as a PNG data URI."""
    width, height = NYQUIST_SIZE_PX
    figure = Figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    FigureCanvasAgg(figure)
    ax = figure.subplots()
    figure.subplots_adjust(left=0.09, right=0.98, bottom=0.08, top=0.94)  # no layout engine
    circle = np.linspace(0.0, 2.0 * math.pi, 181)
    ax.plot(np.cos(circle), np.sin(circle), color="0.75", linewidth=0.8, label="|L| = 1")
    ax.plot([-1.0], [0.0], marker="x", color="#c00", markersize=10, linestyle="none",
            label="critical point −1")
    many = len(sweeps) > 1
    for series in sweeps:
        for t, tuning in enumerate(series.results["tunings"]):
            colour = COLOURS[t % len(COLOURS)]
            points = sorted(finite_points(tuning.get("points") or []), key=lambda p: p["omega_rad_s"])
            re_l, im_l = loop_values(points)
            name = f"{series.label}: {tuning['name']}" if many else str(tuning["name"])
            ax.plot(re_l, im_l, marker="o", markersize=4, color=colour, linewidth=1.2,
                    label=name)
            modulus = (tuning.get("margins") or {}).get("modulus_margin")
            if isinstance(modulus, (int, float)) and math.isfinite(modulus):
                ax.plot(-1.0 + modulus * np.cos(circle), modulus * np.sin(circle),
                        color=colour, linewidth=0.8, linestyle=":")
    ax.set_xlim(-2.5, 1.0)
    ax.set_ylim(-2.0, 1.0)
    ax.set_aspect("equal")
    ax.axhline(0.0, color="0.4", linewidth=0.6)
    ax.axvline(0.0, color="0.4", linewidth=0.6)
    ax.grid(True, alpha=0.4)
    ax.set_xlabel("Re L(jω)")
    ax.set_ylabel("Im L(jω)")
    ax.set_title("Nyquist plot; dotted: modulus-margin circles around −1", fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    return _png_data_uri(figure)
