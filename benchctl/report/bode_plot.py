"""The Bode plot of a sweep: every tuning overlaid, with confidence intervals and margins.

Drawn like the thesis's Figure 37 and MATLAB's ``bode``: magnitude in dB over phase in
degrees, both against omega in rad/s on a log axis, one colour (and marker shape) per
tuning. Measured points carry their confidence intervals as error bars; points that did
not settle are drawn hollow; consecutive points are joined by straight lines in
log-omega, which is the interpolation the margin computation uses. A dry run's true
response is a thin dashed line in the tuning's colour. The gain margin is a vertical
dotted segment at the phase crossover from the gain to 0 dB, the phase margin one at the
gain crossover from the phase to -180 deg; the legend gives "GM x.x dB / PM yy deg".

The figure is built with :class:`matplotlib.figure.Figure` and the Agg canvas directly:
no pyplot, no global state, safe in threads and in a headless CLI.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, LogLocator, MultipleLocator, NullFormatter

from benchctl.errors import InputError
from benchctl.report.results import atomic_write_bytes, validate_results

DEFAULT_SIZE_PX = (1400, 900)
"""Width and height of the image in pixels (at :data:`DPI`)."""

DPI = 100
FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}
"""File suffix -> matplotlib format; the suffix of ``path`` chooses."""

MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "h")
REFERENCE_STYLE = {"color": "0.25", "linewidth": 1.0, "linestyle": "-", "zorder": 1}
_PHASE_TICK_STEPS_DEG = (15, 30, 45, 90, 180, 360)
_STATUS_COLOURS = {"completed": "0.2", "running": "tab:blue", "stopped_early": "firebrick",
                   "failed": "firebrick"}


@dataclass(frozen=True)
class _Response:
    """Finite points of one frequency response, sorted by omega (arrays of equal length)."""

    omega_rad_s: np.ndarray
    gain_db: np.ndarray
    phase_deg: np.ndarray
    gain_db_ci: np.ndarray    # shape (n, 2), NaN where unknown
    phase_deg_ci: np.ndarray  # shape (n, 2)
    settled: np.ndarray       # bool; a point with unknown "settled" counts as settled


def plot_bode(
    results: dict[str, Any],
    path: str | os.PathLike[str],
    *,
    title: str | None = None,
    size_px: tuple[int, int] = DEFAULT_SIZE_PX,
) -> Path:
    """Draw the Bode plot of every tuning in ``results`` and write it atomically to ``path``.

    Parameters
    ----------
    results : dict
        A results document (see :mod:`benchctl.report.results`).
    path : path-like
        Image file to write; its suffix (``.png``, ``.svg``, ``.pdf``) picks the format.
    title : str, optional
        Heading of the figure; the plan name by default. The status line is always shown.
    size_px : (int, int), optional
        Width and height of the image in pixels.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        If ``results`` does not have the shape of a results document, or the suffix of
        ``path`` is not a supported format.
    """
    target = Path(path)
    image_format = FORMATS.get(target.suffix.lower())
    if image_format is None:
        suffix = target.suffix or "(no suffix)"
        raise InputError(f"cannot write a plot as {suffix}; use {', '.join(FORMATS)}",
                         file=str(target))
    figure = render_bode(results, title=title, size_px=size_px)
    buffer = io.BytesIO()
    figure.savefig(buffer, format=image_format, dpi=DPI)
    return atomic_write_bytes(target, buffer.getvalue())


def render_bode(
    results: dict[str, Any],
    *,
    title: str | None = None,
    size_px: tuple[int, int] = DEFAULT_SIZE_PX,
) -> Figure:
    """Build the Bode figure of ``results`` without writing it (see :func:`plot_bode`).

    Every artist that shows data has a ``gid`` naming what it is and for which tuning:
    ``"gain:<name>"``/``"phase:<name>"`` (curve), ``"gain-settled:<name>"``,
    ``"gain-unsettled:<name>"`` (markers, same for phase), ``"gain-ci:<name>"``,
    ``"truth-gain:<name>"``, ``"gm:<name>"``, ``"pm:<name>"``.

    Parameters
    ----------
    results : dict
        A results document.
    title : str, optional
        Heading of the figure; the plan name by default.
    size_px : (int, int), optional
        Width and height in pixels.

    Returns
    -------
    matplotlib.figure.Figure
        The figure, attached to an Agg canvas; axes ``[magnitude, phase]``.
    """
    validate_results(results)
    width_px, height_px = size_px
    figure = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    ax_gain, ax_phase = figure.subplots(2, 1, sharex=True)
    tunings = results["tunings"]
    responses = [_response(tuning["points"]) for tuning in tunings]
    omega_lim = _omega_limits(responses, [t.get("margins") or {} for t in tunings])
    colours = _colours(len(tunings))
    handles = []
    for i, (tuning, response) in enumerate(zip(tunings, responses)):
        style = {"color": colours[i], "marker": MARKERS[i % len(MARKERS)]}
        _draw_response(ax_gain, ax_phase, tuning["name"], response, style)
        truth = _response((tuning.get("truth") or {}).get("points", []))
        _draw_truth(ax_gain, ax_phase, tuning["name"], truth, omega_lim, colours[i])
        df_truth = _response(((tuning.get("truth") or {}).get("describing_function") or {}).get("points", []))
        _draw_truth(ax_gain, ax_phase, tuning["name"], df_truth, omega_lim, colours[i], kind="truth-df")
        _draw_margins(ax_gain, ax_phase, tuning["name"], tuning.get("margins") or {},
                      response, colours[i])
        label = f"{tuning['name']}: {margins_text(tuning.get('margins'))}"
        if response.omega_rad_s.size == 0:
            label += " (no points)"
        handles.append(Line2D([], [], linewidth=1.2, markersize=6, label=label, **style))
    if not any(r.omega_rad_s.size for r in responses):
        ax_gain.text(0.5, 0.5, "no measured points", transform=ax_gain.transAxes,
                     ha="center", va="center", color="0.4")
    _style_axes(ax_gain, ax_phase, omega_lim)
    figure.legend(handles=handles, loc="outside right upper", fontsize=8,
                  title="tuning: margins", title_fontsize=9)
    has_truth = any((t.get("truth") or {}).get("points") for t in tunings)
    figure.legend(handles=_key_handles(has_truth, _df_amplitude_text(tunings)), loc="outside right lower",
                  fontsize=8)
    figure.suptitle(title or results.get("plan") or "benchctl sweep", fontsize=13)
    status = results["status"]
    ax_gain.set_title(status_text(results), fontsize=9, loc="left",
                      color=_STATUS_COLOURS.get(status, "0.2"))
    return figure


def margins_text(margins: Mapping[str, Any] | None) -> str:
    """Return ``"GM x.x dB / PM yy deg"`` for a margins dict, ``n/a`` for unknown values
    and ``not measured (~x.x dB)`` for a margin only interpolated across a wide bracket.

    Parameters
    ----------
    margins : mapping or None
        ``benchctl analyze`` margin fields (``gm_db``, ``pm_deg``).

    Returns
    -------
    str
        The one-line summary.
    """
    margins = margins or {}
    gm_db, pm_deg = _number(margins.get("gm_db")), _number(margins.get("pm_deg"))
    gm_guess = _number(margins.get("gm_db_interpolated"))
    pm_guess = _number(margins.get("pm_deg_interpolated"))
    gm = (f"{gm_db:.1f} dB" if math.isfinite(gm_db) else
          f"not measured (~{gm_guess:.1f} dB)" if math.isfinite(gm_guess) else "n/a")
    pm = (f"{pm_deg:.0f} deg" if math.isfinite(pm_deg) else
          f"not measured (~{pm_guess:.0f} deg)" if math.isfinite(pm_guess) else "n/a")
    return f"GM {gm} / PM {pm}"


MAX_REASON_CHARS = 140
"""Longest stop reason shown on the plot (a safe-state failure lists every object)."""


def status_text(results: Mapping[str, Any]) -> str:
    """Return the status line of the plot: status, stop reason and bench time.

    Parameters
    ----------
    results : dict
        A results document.

    Returns
    -------
    str
        E.g. ``"stopped early: GM 1.2 dB < 3 dB at P=2.0 | bench time 812 s"``.
    """
    status = str(results.get("status"))
    text = {"running": "running (incomplete)", "stopped_early": "stopped early"}.get(status, status)
    if results.get("stop_reason") and status != "completed":
        reason = str(results["stop_reason"])
        if len(reason) > MAX_REASON_CHARS:  # the whole reason is in results.json
            reason = reason[: MAX_REASON_CHARS - 3].rstrip() + "..."
        text += f": {reason}"
    bench_time_s = _number(results.get("bench_time_s"))
    if math.isfinite(bench_time_s):
        text += f" | bench time {bench_time_s:.0f} s"
    return text


# ----------------------------------------------------------------------------- data


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def _interval(value: Any) -> tuple[float, float]:
    if not isinstance(value, Sequence) or len(value) != 2:
        return math.nan, math.nan
    return _number(value[0]), _number(value[1])


def _response(points: Sequence[Mapping[str, Any]]) -> _Response:
    """Points with a finite positive omega and a finite gain or phase, sorted by omega."""
    omega = np.array([_number(p.get("omega_rad_s")) for p in points], dtype=float)
    gain = np.array([_number(p.get("gain_db")) for p in points], dtype=float)
    phase = np.array([_number(p.get("phase_deg")) for p in points], dtype=float)
    keep = np.isfinite(omega) & (omega > 0) & (np.isfinite(gain) | np.isfinite(phase))
    order = np.argsort(omega[keep], kind="stable")
    kept = [p for p, k in zip(points, keep) if k]

    def column(key: str) -> np.ndarray:
        return np.array([_interval(p.get(key)) for p in kept], dtype=float).reshape(-1, 2)[order]

    return _Response(
        omega_rad_s=omega[keep][order],
        gain_db=gain[keep][order],
        phase_deg=phase[keep][order],
        gain_db_ci=column("gain_db_ci"),
        phase_deg_ci=column("phase_deg_ci"),
        settled=np.array([p.get("settled") is not False for p in kept], dtype=bool)[order],
    )


def _omega_limits(responses: Sequence[_Response], margins: Sequence[Mapping[str, Any]]
                  ) -> tuple[float, float]:
    """x range: every measured omega and crossover, padded by a factor 1.25 each side."""
    omegas = [r.omega_rad_s for r in responses]
    omegas += [np.array([_number(m.get(k)) for k in ("omega_pc_rad_s", "omega_gc_rad_s")])
               for m in margins]
    values = np.concatenate(omegas) if omegas else np.array([])
    values = values[np.isfinite(values) & (values > 0)]
    if values.size == 0:
        return 1.0, 10.0
    low, high = float(values.min()), float(values.max())
    if high / low < 2.0:
        centre = math.sqrt(low * high)
        low, high = centre / math.sqrt(2.0), centre * math.sqrt(2.0)
    return low / 1.25, high * 1.25


def _colours(count: int) -> list[Any]:
    if count <= 10:
        return list(colormaps["tab10"].colors[:count])  # type: ignore[attr-defined]  # a ListedColormap
    return list(colormaps["viridis"](np.linspace(0.0, 0.9, count)))


def _interp_log(omega_rad_s: float, omegas: np.ndarray, values: np.ndarray) -> float:
    """Straight-line interpolation in log-omega; NaN outside the measured range."""
    finite = np.isfinite(values)
    omegas, values = omegas[finite], values[finite]
    if omegas.size == 0 or not omegas[0] <= omega_rad_s <= omegas[-1]:
        return math.nan
    return float(np.interp(math.log(omega_rad_s), np.log(omegas), values))


# ----------------------------------------------------------------------------- drawing


def _draw_response(ax_gain: Any, ax_phase: Any, name: str, response: _Response,
                   style: dict[str, Any]) -> None:
    """Curve, error bars and markers (hollow where not settled) on both axes."""
    colour = style["color"]
    for ax, key, values, ci in ((ax_gain, "gain", response.gain_db, response.gain_db_ci),
                                (ax_phase, "phase", response.phase_deg, response.phase_deg_ci)):
        finite = np.isfinite(values)
        omega, values, ci, settled = (response.omega_rad_s[finite], values[finite], ci[finite],
                                      response.settled[finite])
        ax.plot(omega, values, color=colour, linewidth=1.2, zorder=3, gid=f"{key}:{name}")
        has_ci = np.isfinite(ci).all(axis=1)
        if has_ci.any():
            errors = np.clip([values[has_ci] - ci[has_ci, 0], ci[has_ci, 1] - values[has_ci]],
                             0.0, None)
            bars = ax.errorbar(omega[has_ci], values[has_ci], yerr=errors, fmt="none",
                               ecolor=colour, elinewidth=0.9, capsize=2.5, alpha=0.8, zorder=2)
            bars.lines[2][0].set_gid(f"{key}-ci:{name}")
        for kind, mask, face in (("settled", settled, colour), ("unsettled", ~settled, "white")):
            if mask.any():
                ax.plot(omega[mask], values[mask], linestyle="none", marker=style["marker"],
                        markersize=5.5, color=colour, markerfacecolor=face,
                        markeredgewidth=1.2, zorder=4, gid=f"{key}-{kind}:{name}")


_TRUTH_LINES = {"truth": "--", "truth-df": ":"}  # linear truth dashed, describing function dotted


def _draw_truth(ax_gain: Any, ax_phase: Any, name: str, truth: _Response,
                omega_lim: tuple[float, float], colour: Any, kind: str = "truth") -> None:
    """A true response inside the x range, thin: the linear one dashed, the describing function dotted."""
    visible = (truth.omega_rad_s >= omega_lim[0]) & (truth.omega_rad_s <= omega_lim[1])
    for ax, key, values in ((ax_gain, "gain", truth.gain_db), (ax_phase, "phase", truth.phase_deg)):
        mask = visible & np.isfinite(values)
        if mask.any():
            ax.plot(truth.omega_rad_s[mask], values[mask], color=colour, linewidth=0.9,
                    linestyle=_TRUTH_LINES[kind], alpha=0.9, zorder=2, gid=f"{kind}-{key}:{name}")


def _draw_margins(ax_gain: Any, ax_phase: Any, name: str, margins: Mapping[str, Any],
                  response: _Response, colour: Any) -> None:
    """GM: at omega_pc from -GM dB to 0 dB. PM: at omega_gc from the phase to -180 deg."""
    segment = {"color": colour, "linewidth": 2.4, "linestyle": ":", "zorder": 5,
               "solid_capstyle": "butt"}
    omega_pc, gm_db = _number(margins.get("omega_pc_rad_s")), _number(margins.get("gm_db"))
    if math.isfinite(omega_pc) and math.isfinite(gm_db) and omega_pc > 0:
        ax_gain.plot([omega_pc, omega_pc], [-gm_db, 0.0], gid=f"gm:{name}", **segment)
    omega_gc, pm_deg = _number(margins.get("omega_gc_rad_s")), _number(margins.get("pm_deg"))
    if math.isfinite(omega_gc) and math.isfinite(pm_deg) and omega_gc > 0:
        phase_deg = _interp_log(omega_gc, response.omega_rad_s, response.phase_deg)
        if not math.isfinite(phase_deg):
            phase_deg = pm_deg - 180.0
        # The -180 deg line (mod 360) this PM refers to: unwrapped phases may sit at -540.
        reference_deg = -180.0 + 360.0 * round((phase_deg - pm_deg + 180.0) / 360.0)
        ax_phase.plot([omega_gc, omega_gc], [reference_deg + pm_deg, reference_deg],
                      gid=f"pm:{name}", **segment)


def _style_axes(ax_gain: Any, ax_phase: Any, omega_lim: tuple[float, float]) -> None:
    """Log omega axis, grids, reference lines at 0 dB and -180 deg (mod 360), labels."""
    ax_gain.axhline(0.0, gid="reference:0dB", **REFERENCE_STYLE)
    ax_phase.axhline(-180.0, gid="reference:-180deg", **REFERENCE_STYLE)
    ax_phase.set_xscale("log")
    ax_phase.set_xlim(*omega_lim)
    if omega_lim[1] / omega_lim[0] < 1e3:  # label 1-2-5 in plain numbers, not 10^k only
        ax_phase.xaxis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
        ax_phase.xaxis.set_major_formatter(FuncFormatter(lambda x, _pos: f"{x:g}"))
        ax_phase.xaxis.set_minor_formatter(NullFormatter())  # no "3x10^0" minor labels
    low_deg, high_deg = ax_phase.get_ylim()
    for k in range(1, 8):  # the -180 line repeats every 360 deg for unwrapped phase
        for level in (-180.0 - 360.0 * k, -180.0 + 360.0 * k):
            if low_deg < level < high_deg:
                ax_phase.axhline(level, gid=f"reference:{level:.0f}deg",
                                 **{**REFERENCE_STYLE, "linestyle": "--", "linewidth": 0.8})
    span_deg = high_deg - low_deg
    step_deg = next((s for s in _PHASE_TICK_STEPS_DEG if span_deg / s <= 8), 720)
    ax_phase.yaxis.set_major_locator(MultipleLocator(step_deg))
    for ax in (ax_gain, ax_phase):
        ax.grid(True, which="major", alpha=0.45)
        ax.grid(True, which="minor", axis="x", alpha=0.2)
    ax_gain.set_ylabel("Magnitude [dB]")
    ax_phase.set_ylabel("Phase [deg]")
    ax_phase.set_xlabel("Frequency ω [rad/s]")
    ax_gain.tick_params(labelbottom=False)


def _df_amplitude_text(tunings: Sequence[Mapping[str, Any]]) -> str:
    """The amplitudes of the tunings' describing-function truths: ``1`` or ``0.25-2 (the points')``."""
    single: set[float] = set()
    per_point: list[float] = []
    for tuning in tunings:
        df = (tuning.get("truth") or {}).get("describing_function") or {}
        if not df.get("points"):
            continue
        if df.get("amplitude") is not None and df.get("amplitude_source") != "measured points":
            single.add(float(df["amplitude"]))
        else:
            per_point += [float(p["amplitude"]) for p in df["points"] if p.get("amplitude") is not None]
    parts = [", ".join(f"{a:g}" for a in sorted(single))] if single else []
    if per_point:
        lo, hi = min(per_point), max(per_point)
        parts.append(f"{lo:.3g}" + (f"-{hi:.3g}" if hi > lo else "") + " (each point's)")
    return "; ".join(parts)


def _key_handles(has_truth: bool, df_amplitudes: str = "") -> list[Line2D]:
    """Legend entries explaining the symbols, in neutral grey."""
    grey = "0.35"
    handles = [
        Line2D([], [], color=grey, marker="o", linestyle="-", label="measured (settled) ± CI"),
        Line2D([], [], color=grey, marker="o", markerfacecolor="white", linestyle="none",
               label="not settled"),
        Line2D([], [], color=grey, linestyle=":", linewidth=2.4, label="GM / PM"),
    ]
    if has_truth:
        handles.insert(2, Line2D([], [], color=grey, linestyle="--", linewidth=0.9,
                                 label="truth, linearised (dry run)"))
    if df_amplitudes:
        handles.insert(3 if has_truth else 2, Line2D([], [], color=grey, linestyle=":", linewidth=0.9,
                                                     label=f"truth, describing function at A = {df_amplitudes}"))
    return handles
