"""``benchctl restore DIR``: put the ECU back after the host died mid-sweep (kill -9, power cut)."""

from __future__ import annotations

import argparse
import sys

from benchctl.errors import EXIT_FAILURE, EXIT_OK
from benchctl.sweep.restore import restore_directory

NAME = "restore"
HELP = ("after the host died mid-sweep (results.json still 'running'): write calibration_initial "
        "back, oscillator off, verify, and record it in results.json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """DIR, --plan, --timeout."""
    parser.add_argument("directory", metavar="DIR", help="the dead sweep's results directory")
    parser.add_argument("--plan", metavar="PLAN",
                        help="the plan to connect with instead of DIR/plan.yaml (unchanged tunings, "
                             "frequencies and ECU)")
    parser.add_argument("--timeout", type=float, metavar="S", dest="timeout_s",
                        help="keep trying this long (default: ecu.safe_state_timeout_s, or 60 s)")


def run(args: argparse.Namespace) -> int:
    """Restore; exit 0 verified, 1 not verified, 2 refused (nothing touched)."""
    outcome = restore_directory(args.directory, plan_path=args.plan, timeout_s=args.timeout_s,
                                on_status=lambda text: print(text, file=sys.stderr))
    for note in outcome.notes:
        print(f"note: {note}")
    print(f"results: {outcome.results_path}")
    if outcome.ok:
        if outcome.calibration_final is not None:
            print("ECU restored: every calibration reads back as calibration_initial, oscillator off")
        print("sweep recorded as stopped_early (host died); `benchctl resume` can continue it")
        return EXIT_OK
    print(f"benchctl: RESTORE NOT VERIFIED: {'; '.join(outcome.problems)}", file=sys.stderr)
    print("benchctl: check the ECU by hand; results.json stays 'running'", file=sys.stderr)
    return EXIT_FAILURE
