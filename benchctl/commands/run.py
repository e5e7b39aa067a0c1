"""``benchctl run PLAN``: the plan's sweep against the ECU its ``ecu:`` section names."""

from __future__ import annotations

import argparse

from benchctl.sweep.wiring import run_on_bench

from ._sweep_cli import add_common_arguments, prepare, report

NAME = "run"
HELP = "run the plan's sweep on the engine bench (the ECU named in the plan's ecu: section)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """PLAN, --out."""
    add_common_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Run the plan; exit 0 completed, 3 stopped early, 1 failure, 2 bad input."""
    plan, out_dir, display = prepare(args)
    return report(run_on_bench(plan, out_dir, observer=display))
