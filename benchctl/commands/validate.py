"""``benchctl validate PLAN...``: check test plans and show what each will do.

Valid: a summary (tunings x frequencies, estimated bench time, every calibration it
writes, the stop thresholds) and exit status 0. Invalid: every problem as
``file:line: key.path: message``, one per line on stderr, and exit status 2.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from rich.console import Console
from rich.table import Table
from rich.text import Text

from benchctl.errors import EXIT_BAD_INPUT, EXIT_OK
from benchctl.estimation.margins import frequency_gap_notes
from benchctl.plan import PlanErrors, PlanSummary, load_plan, summarize
from benchctl.plan.model import SettleConfig, StopConfig
from benchctl.plan.summary import DurationRange

NAME = "validate"
HELP = "check test plans and show what each will do (exit status 2 if one is invalid)"

MAX_VALUES_SHOWN = 10


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``PLAN...`` to the sub-command's parser."""
    parser.add_argument("plans", nargs="+", metavar="PLAN", help="YAML test plan(s)")


def run(args: argparse.Namespace) -> int:
    """Validate every plan in ``args.plans``; return 0 if all are valid, else 2."""
    out = Console(highlight=False)
    err = Console(stderr=True, highlight=False, soft_wrap=True)
    status = EXIT_OK
    for index, path in enumerate(args.plans):
        if index:
            out.print()
        try:
            plan = load_plan(path)
        except PlanErrors as exc:
            status = EXIT_BAD_INPUT
            count = len(exc.problems)
            err.print(f"{path}: invalid plan, {count} problem{'s' if count != 1 else ''}:",
                      style="bold red", markup=False)
            for problem in exc.problems:
                err.print(str(problem), markup=False)
            continue
        _print_summary(out, summarize(plan), path)
    return status


def format_duration(seconds: float) -> str:
    """Compact duration: ``4.6s``, ``45s``, ``12m30s``, ``1h05m``."""
    if seconds < 10:
        return f"{seconds:.1f}s"
    total = int(round(seconds))
    hours, rest = divmod(total, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    if minutes:
        return f"{minutes}m{secs:02d}s"
    return f"{secs}s"


def _format_values(values: Sequence[float]) -> str:
    shown = ", ".join(f"{v:g}" for v in values[:MAX_VALUES_SHOWN])
    more = len(values) - MAX_VALUES_SHOWN
    return shown + (f", ... ({more} more)" if more > 0 else "")


def _range_text(span: DurationRange) -> str:
    return (f"min {format_duration(span.min_s)}, typical {format_duration(span.typical_s)}, "
            f"max {format_duration(span.max_s)}")


def _settle_text(settle: SettleConfig, estimator: str) -> str:
    if settle.mode == "fixed":
        how = (f"fixed: {settle.settle_periods} settling + {settle.measure_periods} measured periods")
    else:
        how = (f"adaptive: {settle.settle_periods} settling, then {settle.min_periods}..{settle.max_periods} "
               f"periods until the 95 % CI is within +/-{settle.ci_gain_db:g} dB and "
               f"+/-{settle.ci_phase_deg:g} deg (at most {settle.max_time_s:g} s per frequency)")
    return f"{how}; estimator {estimator}"


def _excitation_lines(summary: PlanSummary) -> list[str]:
    """What the sweep may choose: added points, the auto band, the amplitude range."""
    ex = summary.excitation
    lines = []
    if ex.mode == "auto" and ex.band_rad_s is not None:
        lo, hi = ex.band_rad_s
        lines.append(f"Frequencies chosen by the sweep in {lo:.3g}-{hi:.3g} rad/s "
                     f"({2 * 3.141592653589793 / hi:.3g}-{2 * 3.141592653589793 / lo:.3g} s), "
                     f"at most {ex.max_points_per_tuning} points per tuning")
        lines.append("First tuning's coarse pass, periods s: " + _format_values(ex.coarse_periods_s)
                     + f" ({_range_text(ex.first_tuning)}; the last is replaced by a point just beyond "
                     "the 0 dB crossing the others approach, where that brackets it)")
        lines.append("Later tunings start from the previous tuning's crossings: "
                     f"{_range_text(ex.added_per_tuning)} each")
    elif ex.mode == "refined":
        added = summary.excitation.max_points_per_tuning - len(summary.points)
        certain = ("; certain, for the gaps: " + _format_values([round(p, 3) for p in ex.certain_added_periods_s])
                   + " s") if ex.certain_added_periods_s else ""
        lines.append(f"Refined: up to {added} points per tuning may be added where a crossing is not "
                     f"bracketed within {ex.max_bracket_octaves:g} octave or a gap over {ex.max_gap_octaves:g} "
                     f"octaves is left{certain}; they may cost "
                     f"{_range_text(ex.added_per_tuning)} per tuning (included below)")
    if ex.amplitude_range is not None and ex.response is not None:
        r, limit = ex.amplitude_range, ex.response
        floor = f", above {limit.min:g} where the range allows" if limit.min is not None else ""
        lines.append(f"Amplitude chosen per point in [{r.min:g}, {r.max:g}] (first {r.start:g}) so that "
                     f"the {limit.signal} amplitude stays below {limit.max:g} (aiming at "
                     f"{limit.target_fraction * limit.max:g}){floor}")
    return lines


def _counted_lines(summary: PlanSummary) -> list[str]:
    """What the bench-time estimate counts, one item a line."""
    lines = ["settling and measuring every point, and each period switch"]
    if summary.excitation.mode != "static":
        lines.append("the points the sweep may add or choose (above)")
    o = summary.overhead
    if o.quiet_checks:
        lines.append(f"{o.quiet_checks} quiet checks of {o.quiet_s:g} s (after the setup's write, if any, "
                     "and after each tuning's write)")
    if o.rests:
        lines.append(f"{o.rests} rests of {o.rest_s:g} s between tunings (oscillator off before the write)")
    if o.kicks:
        lines.append(f"{o.kicks} kicks before a tuning's write, {_range_text(o.kick)} each")
    ramps = o.ramps_per_tuning
    if ramps.max_s > 0:
        span = format_duration(ramps.max_s) if ramps.min_s == ramps.max_s else _range_text(ramps)
        lines.append(f"amplitude ramps over 3/4 of a period: {span} per tuning")
    lines.append(f"together {format_duration(o.total.typical_s)} of the total outside the points")
    lines.append("not counted: points measured again off the operating point, link faults, the host's "
                 "own delays (a dry run's grow with its speed), the start of DAQ, the safe state")
    return lines


def _stop_lines(stop: StopConfig) -> list[str]:
    lines = []
    for value, what, unit in ((stop.min_gain_margin_db, "gain margin", "dB"),
                              (stop.min_phase_margin_deg, "phase margin", "deg")):
        lines.append(f"{what}: lower 95 % bound below {value:g} {unit}" if value is not None
                     else f"{what}: never (threshold disabled)")
    for watchdog in stop.watchdogs:
        lower = "-inf" if watchdog.lower is None else f"{watchdog.lower:g}"
        upper = "inf" if watchdog.upper is None else f"{watchdog.upper:g}"
        lines.append(f"{watchdog.signal} outside [{lower}, {upper}]")
    lines.append(f"Ch amplitude grows x{stop.growth_factor:g} within {stop.growth_periods} periods")
    lines.append(f"no DAQ sample for {stop.daq_timeout_s:g} s")
    lines.append("an oscillation the oscillator does not explain (instability detector)")
    if stop.quiet_s > 0:
        lines.append(f"quiet check: oscillator at 0 for {stop.quiet_s:g} s after each tuning's write; "
                     "a tuning that oscillates by itself is never excited")
        if stop.kick_periods > 0:
            lines.append(f"kick: before each later tuning's write, {stop.kick_periods:g} oscillator period(s) at the "
                         "last tuning's point closest to -1, stopped as the tuning lands")
    else:
        lines.append("quiet check: off (stop.quiet_s: 0)")
    if stop.predict:
        lines.append("a tuning whose predicted margin (from the tunings before it) is below a "
                     "threshold is never written")
    for rule in stop.operating_point:
        lines.append(f"operating point: {rule.signal} within +/-{rule.tolerance:g} of its start value "
                     f"(a point measured off it is measured again, at most {stop.remeasure} times)")
    return lines


def _print_summary(out: Console, summary: PlanSummary, path: str) -> None:
    out.print(f"{path}: valid plan '{summary.name}'", style="bold green", markup=False)
    if summary.description:
        out.print(summary.description, markup=False)
    out.print(f"Target: {summary.target}", markup=False)
    if summary.excitation.mode == "auto":
        sweep = f"{len(summary.tunings)} tunings x frequencies chosen by the sweep"
    else:
        sweep = (f"{len(summary.tunings)} tunings x {len(summary.points)} frequencies = "
                 f"{summary.measurements} points")
    out.print(f"Sweep: {sweep}; {_settle_text(summary.settle, summary.estimator)}", markup=False)
    out.print("Tunings, in order: " + ", ".join(summary.tunings), markup=False)

    points = Table(title="Frequencies, in order (time per tuning)", title_justify="left")
    for column in ("#", "period s", "rad/s", "Hz", "amplitude", "min", "typical", "max"):
        points.add_column(column, justify="right", no_wrap=True)
    for number, point in enumerate(summary.points, start=1):
        total = point.total
        points.add_row(str(number), f"{point.period_s:g}", f"{point.omega_rad_s:.3g}",
                       f"{point.frequency_hz:.3g}", f"{point.amplitude:g}",
                       format_duration(total.min_s), format_duration(total.typical_s),
                       format_duration(total.max_s))
    if summary.points:
        out.print(points)
    for note in frequency_gap_notes([p.omega_rad_s for p in summary.points]):
        out.print(f"warning: {note}", style="yellow", markup=False)
    for line in _excitation_lines(summary):
        out.print(line, markup=False)
    out.print(f"Bench time per tuning: {_range_text(summary.per_tuning)}", markup=False)
    out.print(f"Bench time in total:   {_range_text(summary.total)}", style="bold", markup=False)
    out.print("Counted in the bench time:", markup=False)
    for line in _counted_lines(summary):
        out.print(f"  - {line}", markup=False)

    writes = Table(title="Calibrations written (each restored to its value from before the sweep)",
                   title_justify="left")
    writes.add_column("calibration", no_wrap=True)
    writes.add_column("role", no_wrap=True)
    writes.add_column("values")
    writes.add_column("restored", no_wrap=True)
    for row in summary.calibrations:
        writes.add_row(Text(row.name), row.role, _format_values(row.values), "yes" if row.restored else "NO")
    out.print(writes)

    out.print("Stops early (safe state, exit status 3) when:", markup=False)
    for line in _stop_lines(summary.stop):
        out.print(f"  - {line}", markup=False)
    out.print(f"Records: {', '.join(summary.signals)} on DAQ event {summary.event}", markup=False)
    out.print(f"Output: {summary.output_dir}", markup=False)
    if summary.dry_run_only:
        out.print("Dry run only: `benchctl run` needs an ecu: section with a real A2L or symbols.",
                  style="yellow", markup=False)
