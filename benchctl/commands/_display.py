"""The sweep's live display: rich on a terminal, plain log lines otherwise."""

from __future__ import annotations

import math
import time
from typing import Any, TextIO

from rich.console import Console, Group
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from benchctl.plan.summary import summarize
from benchctl.sweep.observer import PointStatus, SweepObserver


def _fmt_ci(value: float | None, ci: Any, unit: str, digits: int = 2) -> str:
    if value is None:
        return "-"
    text = f"{value:.{digits}f}"
    if ci is not None and ci[0] is not None and ci[1] is not None:
        text += f" ±{(ci[1] - ci[0]) / 2:.{digits}f}"
    return f"{text} {unit}"


def _branch(phase_deg: float, reference_deg: float | None) -> float:
    """The phase shifted by whole turns to lie nearest the reference (the tuning's last
    point), or, for a tuning's first point, in (-270, 90] as in the Bode plot."""
    if reference_deg is None:
        return phase_deg - 360.0 * math.ceil((phase_deg - 90.0) / 360.0)
    return phase_deg - 360.0 * round((phase_deg - reference_deg) / 360.0)


def _phase_text(estimate: Any, reference_deg: float | None) -> str:
    if estimate is None or estimate.phase_deg is None:
        return "-"
    shifted = _branch(estimate.phase_deg, reference_deg)
    shift = shifted - estimate.phase_deg
    ci = estimate.phase_deg_ci
    ci = None if ci is None else (ci[0] + shift, ci[1] + shift)
    return _fmt_ci(shifted, ci, "deg", 1)


def _margin_texts(margins: Any) -> tuple[str, str]:
    if margins is None:
        return "-", "-"
    gm = _fmt_ci(margins.gm_db, margins.gm_db_ci, "dB") if margins.gm_db is not None else (
        "not bracketed" if not margins.gm_bracketed else _interpolated(margins.gm_db_interpolated, "dB"))
    pm = _fmt_ci(margins.pm_deg, margins.pm_deg_ci, "deg", 1) if margins.pm_deg is not None else (
        "not bracketed" if not margins.pm_bracketed else _interpolated(margins.pm_deg_interpolated, "deg"))
    return gm, pm


def _interpolated(value: Any, unit: str) -> str:
    """A margin read across too wide a bracket: shown as not measured, with its value."""
    return "-" if value is None else f"not measured (~{value:.1f} {unit})"


def _against_thresholds(margins: Any, stop: Any) -> str:
    """``ok`` or ``BELOW ...`` comparing the margins' lower bounds with the thresholds."""
    if margins is None:
        return ""
    below = []
    for value, ci, limit, label in (
        (margins.gm_db, margins.gm_db_ci, stop.min_gain_margin_db, "GM"),
        (margins.pm_deg, margins.pm_deg_ci, stop.min_phase_margin_deg, "PM"),
        # a margin not measured is still compared through its interpolated value
        (None if margins.gm_db is not None else getattr(margins, "gm_db_interpolated", None),
         None, stop.min_gain_margin_db, "GM (interpolated)"),
        (None if margins.pm_deg is not None else getattr(margins, "pm_deg_interpolated", None),
         None, stop.min_phase_margin_deg, "PM (interpolated)"),
    ):
        if value is None or limit is None:
            continue
        low = ci[0] if ci is not None and ci[0] is not None else value
        if low < limit:
            below.append(label)
    return "BELOW: " + ", ".join(below) if below else "ok"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    seconds = max(0.0, seconds)
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


class _Progress:
    """Shared bookkeeping: points done, ECU time, remaining-time estimate."""

    def __init__(self) -> None:
        self.plan: Any = None
        self.n_tunings = self.n_points = 0
        self.done = 0
        self.tuning_rows: list[list[str]] = []
        self.status: PointStatus | None = None
        self.t_first_s: float | None = None
        self.t_now_s: float | None = None
        self._typical_s: list[float] = []
        self.thresholds = ""
        self.phase_reference_deg: float | None = None

    def tuning(self) -> None:
        self.phase_reference_deg = None

    def point_finished(self, point: Any) -> str:
        """Phase text of a finished point; it becomes the reference for the next one."""
        text = _phase_text(point, self.phase_reference_deg)
        if point.phase_deg is not None:
            self.phase_reference_deg = _branch(point.phase_deg, self.phase_reference_deg)
        return text

    def start(self, plan: Any, n_tunings: int, n_points: int) -> None:
        self.plan, self.n_tunings, self.n_points = plan, n_tunings, n_points
        summary = summarize(plan)
        self._typical_s = [p.measure.typical_s + p.switch.typical_s for p in summary.points]
        stop = plan.stop
        parts = []
        if stop.min_gain_margin_db is not None:
            parts.append(f"GM >= {stop.min_gain_margin_db:g} dB")
        if stop.min_phase_margin_deg is not None:
            parts.append(f"PM >= {stop.min_phase_margin_deg:g} deg")
        self.thresholds = ", ".join(parts) or "none"

    def update(self, status: PointStatus) -> None:
        self.status = status
        if status.t_start_s is not None and self.t_first_s is None:
            self.t_first_s = status.t_start_s
        live = status.live
        if live is not None and getattr(live, "t_end_s", None) is not None:
            self.t_now_s = live.t_end_s

    def remaining_s(self) -> float | None:
        if self.done >= self.n_tunings * self.n_points:
            return 0.0
        if not self._typical_s or self.status is None:
            return None
        elapsed_s = self.elapsed_s()
        total = self.n_tunings * self.n_points
        if elapsed_s is not None and self.done >= self.n_points:
            # a whole tuning measured: extrapolate what this bench really takes
            return elapsed_s / self.done * (total - self.done)
        pi, ti = self.status.point_index, self.status.tuning_index
        this_tuning = sum(self._typical_s[pi:])
        later = (self.n_tunings - ti - 1) * sum(self._typical_s)
        return this_tuning + later

    def elapsed_s(self) -> float | None:
        if self.t_first_s is None or self.t_now_s is None:
            return None
        return self.t_now_s - self.t_first_s


class RichDisplay(SweepObserver):
    """A rich Live panel: progress, the current point, margins so far."""

    def __init__(self, console: Console | None = None) -> None:
        self.console = console or Console()
        self.p = _Progress()
        self._live: Live | None = None
        self._last = 0.0

    def sweep_started(self, plan, n_tunings, n_points) -> None:
        self.p.start(plan, n_tunings, n_points)
        self._live = Live(self._render(), console=self.console, refresh_per_second=4,
                          transient=False)
        self._live.start()

    def tuning_started(self, index, tuning) -> None:
        self.p.tuning()
        self.p.tuning_rows.append([tuning.name, "0", "-", "-", ""])
        self._refresh(force=True)

    def point_update(self, status) -> None:
        self.p.update(status)
        self._refresh()

    def point_done(self, tuning_index, point_index, point, margins) -> None:
        self.p.done += 1
        self.p.t_now_s = point.t_end_s
        self.p.point_finished(point)
        gm, pm = _margin_texts(margins)
        self.p.tuning_rows[tuning_index] = [
            self.p.tuning_rows[tuning_index][0], str(point_index + 1), gm, pm,
            _against_thresholds(margins, self.p.plan.stop)]
        self._refresh(force=True)

    def note(self, text: str) -> None:
        self.console.print(f"[yellow]note:[/yellow] {text}")

    def sweep_finished(self, status, reason) -> None:
        if self._live is not None:
            self._live.update(self._render())
            self._live.stop()
            self._live = None

    def _refresh(self, force: bool = False) -> None:
        now = time.monotonic()
        if self._live is not None and (force or now - self._last > 0.2):
            self._last = now
            self._live.update(self._render())

    def _render(self):
        p = self.p
        total = max(p.n_tunings * p.n_points, 1)
        head = Text.assemble(
            (f"{p.plan.name if p.plan else ''}  ", "bold"),
            f"{p.done}/{total} points   bench time {_duration(p.elapsed_s())}   "
            f"remaining ~{_duration(p.remaining_s())}   stop if {p.thresholds}",
        )
        bar = Table.grid(padding=(0, 1))
        bar.add_row(ProgressBar(total=total, completed=p.done, width=60),
                    Text(f"{100 * p.done / total:.0f} %"))
        cur = Text("")
        s = p.status
        if s is not None:
            live = s.live
            gain = _fmt_ci(live.gain_db, live.gain_db_ci, "dB") if live is not None else "-"
            phase = _phase_text(live, p.phase_reference_deg)
            tuning = p.tuning_rows[s.tuning_index][0] if s.tuning_index < len(p.tuning_rows) else ""
            cur = Text(
                f"{tuning}  T = {s.point.period_s:g} s ({s.point.omega_rad_s:.3g} rad/s)  "
                f"[{s.state}]  periods {s.periods_collected}  gain {gain}  phase {phase}"
            )
        table = Table(box=None, pad_edge=False)
        for col in ("tuning", "points", "gain margin", "phase margin", "vs thresholds"):
            table.add_column(col)
        for row in p.tuning_rows:
            style = "bold red" if row[4].startswith("BELOW") else None
            table.add_row(*row, style=style)
        return Group(head, bar, cur, table)


class PlainDisplay(SweepObserver):
    """One log line per event, for a log file or CI (no terminal)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.p = _Progress()
        self._state: tuple | None = None

    def _say(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def sweep_started(self, plan, n_tunings, n_points) -> None:
        self.p.start(plan, n_tunings, n_points)
        self._say(f"sweep {plan.name}: {n_tunings} tunings x {n_points} frequencies; "
                  f"stop if {self.p.thresholds}")

    def tuning_started(self, index, tuning) -> None:
        self.p.tuning()
        self._say(f"tuning {index + 1}/{self.p.n_tunings} {tuning.name}: "
                  + ", ".join(f"{k} = {v:g}" for k, v in tuning.calibration.items()))

    def point_update(self, status) -> None:
        self.p.update(status)
        key = (status.tuning_index, status.point_index, status.state)
        if key != self._state:
            self._state = key
            self._say(f"  T = {status.point.period_s:g} s: {status.state}")

    def point_done(self, tuning_index, point_index, point, margins) -> None:
        self.p.done += 1
        phase = self.p.point_finished(point)
        gm, pm = _margin_texts(margins)
        flag = "settled" if point.settled else f"NOT settled ({point.reason})"
        self._say(
            f"  T = {point.period_s:g} s done: gain {_fmt_ci(point.gain_db, point.gain_db_ci, 'dB')}, "
            f"phase {phase}, "
            f"{point.periods_used} periods, {flag}; margins so far: GM {gm}, PM {pm}"
        )

    def note(self, text: str) -> None:
        self._say(f"note: {text}")

    def sweep_finished(self, status, reason) -> None:
        self._say(f"sweep {status}" + (f": {reason}" if reason else ""))
