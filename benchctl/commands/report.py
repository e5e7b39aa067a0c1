"""``benchctl report DIR [DIR ...]``: one self-contained HTML page of a sweep, or sweeps compared.

One directory: ``DIR/report.html`` unless ``--out``. Several (the same tunings): the
margins side by side with their differences, written to ``comparison.html`` in the
current directory unless ``--out``. ``--csv FILE`` also writes the margins table as CSV.
A directory without ``results.json``, a damaged one, or sweeps that cannot be compared:
one line, exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from benchctl.errors import EXIT_OK
from benchctl.report.html import default_output, render_report
from benchctl.report.margins_csv import margins_csv
from benchctl.report.results import atomic_write_bytes
from benchctl.report.sweep_dir import load_sweep_dirs

NAME = "report"
HELP = ("write one self-contained HTML report (margins, Bode and Nyquist plots, points, "
        "time traces, events) of results directories; several are compared")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``DIR...``, ``--out FILE``, ``--csv FILE``."""
    parser.add_argument("dirs", metavar="DIR", nargs="+", type=Path,
                        help="results directory (results.json, recording.mf4); several of the "
                             "same tunings are compared with the first")
    parser.add_argument("--out", metavar="FILE", type=Path,
                        help="the HTML file (default: DIR/report.html for one directory, "
                             "comparison.html here for several)")
    parser.add_argument("--csv", metavar="FILE", type=Path, dest="csv_out",
                        help="also write the margins table as CSV")


def run(args: argparse.Namespace) -> int:
    """Write the report (and the CSV); return 0. Bad directories raise ReportError (exit 2)."""
    sweeps = load_sweep_dirs(args.dirs)
    page = render_report(sweeps)  # checks that several sweeps can be compared
    out = args.out or default_output(args.dirs)
    atomic_write_bytes(out, page.encode("utf-8"))
    for sweep in sweeps:
        if not sweep.finished:
            print(f"benchctl: note: {sweep.path}: the sweep is still running or was cut short; "
                  "the report shows what is there", file=sys.stderr)
    print(f"report: {out}")
    if args.csv_out:
        atomic_write_bytes(args.csv_out, margins_csv(sweeps).encode("utf-8"))
        print(f"margins CSV: {args.csv_out}")
    return EXIT_OK
