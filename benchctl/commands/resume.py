"""``benchctl resume DIR``: continue a sweep that a watchdog, a fault or a signal stopped."""

from __future__ import annotations

import argparse

from benchctl.sweep.resume import prepare_resume, run_resume

from ._sweep_cli import display_for, positive_speed, report

NAME = "resume"
HELP = ("continue a sweep a watchdog, a fault or a signal stopped: measured points kept, "
        "the rest measured, the same results.json, a new recording segment")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """DIR, --plan, --speed, --plain."""
    parser.add_argument("directory", metavar="DIR", help="the stopped sweep's results directory")
    parser.add_argument("--plan", metavar="PLAN",
                        help="the plan to use instead of DIR/plan.yaml (its tunings, frequencies "
                             "and ECU must be unchanged)")
    parser.add_argument("--speed", type=positive_speed, metavar="X",
                        help="a dry run's simulated seconds per wall second, at most (sim.pacing)")
    parser.add_argument("--plain", action="store_true", help="log lines instead of the live display")


def run(args: argparse.Namespace) -> int:
    """Resume; exit 0 completed, 3 stopped early, 1 failure, 2 refused or bad input."""
    request = prepare_resume(args.directory, plan_path=args.plan)
    return report(run_resume(request, speed=args.speed, observer=display_for(args.plain)))
