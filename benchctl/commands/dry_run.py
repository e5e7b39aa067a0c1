"""``benchctl dry-run PLAN``: the plan's sweep against the simulated bench, through pyxcp."""

from __future__ import annotations

import argparse

from benchctl.sweep.wiring import dry_run

from ._sweep_cli import add_common_arguments, positive_speed, prepare, report

NAME = "dry-run"
HELP = ("run the plan's sweep against the simulated ECU and plant on a virtual CAN bus, "
        "with the simulator's truth in the results")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """PLAN, --out, --speed."""
    add_common_arguments(parser)
    parser.add_argument("--speed", type=positive_speed, metavar="X",
                        help="at most this many simulated seconds per wall second (default: the plan's "
                             "sim.speed, 20); the simulator runs in lockstep with the sweep, "
                             "as fast as the host allows up to it (sim.pacing)")


def run(args: argparse.Namespace) -> int:
    """Dry-run the plan; exit 0 completed, 3 stopped early, 1 failure, 2 bad input."""
    plan, out_dir, display = prepare(args)
    return report(dry_run(plan, out_dir, speed=args.speed, observer=display))
