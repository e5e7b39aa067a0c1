"""What ``benchctl run`` and ``benchctl dry-run`` share: arguments, display, outcome."""

from __future__ import annotations

import argparse
import sys

from rich.console import Console

from benchctl.plan import load_plan
from benchctl.sweep.engine import SweepOutcome
from benchctl.sweep.wiring import with_output

from ._display import PlainDisplay, RichDisplay


def positive_speed(text: str) -> float:
    """``--speed X``: simulated seconds per wall second, > 0."""
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError("speed must be > 0")
    return value


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """``PLAN`` and ``--out DIR``."""
    parser.add_argument("plan", metavar="PLAN", help="YAML test plan")
    parser.add_argument("--out", metavar="DIR",
                        help="results directory (default: the plan's output.dir)")
    parser.add_argument("--plain", action="store_true",
                        help="log lines instead of the live display")


def prepare(args: argparse.Namespace):
    """Load the plan, pick the output directory and the display."""
    plan = load_plan(args.plan)
    out_dir = with_output(plan, args.out)
    return plan, out_dir, display_for(args.plain)


def display_for(plain: bool) -> PlainDisplay | RichDisplay:
    """Log lines when asked or when stdout is not a terminal, else the live display."""
    if plain or not sys.stdout.isatty():
        return PlainDisplay(sys.stdout)
    return RichDisplay(Console())


def report(outcome: SweepOutcome) -> int:
    """Print where the results are and how the sweep ended; return the exit status."""
    err = sys.stderr
    for problem in outcome.output_problems:
        print(f"benchctl: output failed: {problem}", file=err)
    if any(p.startswith("results.json") for p in outcome.output_problems):
        print(f"benchctl: {outcome.results_path} may not hold the end of the sweep; "
              f"the recording is {outcome.recording_path or 'not written'}", file=err)
    print(f"results: {outcome.results_path}", file=sys.stdout)
    if outcome.bode_path:
        print(f"Bode plot: {outcome.bode_path}", file=sys.stdout)
    report_path = outcome.results_path.with_name("report.html")
    if report_path.exists():
        print(f"report: {report_path}", file=sys.stdout)
    if outcome.recording_path:
        print(f"recording: {outcome.recording_path}", file=sys.stdout)
    if outcome.status == "completed":
        print("sweep completed; ECU restored and verified", file=sys.stdout)
    else:
        print(f"benchctl: sweep {outcome.status.replace('_', ' ')}: {outcome.stop_reason}",
              file=err)
        if outcome.safe_state_ok:
            print("benchctl: oscillator off, every calibration restored and verified", file=err)
        else:
            print("benchctl: SAFE STATE NOT VERIFIED: check the ECU by hand", file=err)
    return outcome.exit_status
