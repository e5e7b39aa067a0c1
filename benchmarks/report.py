"""Time and size of ``report.html`` for the static-waves-2 dry run (9 tunings).

Targets: written in under 3 s, under 10 MB. Measured side by side, each in a fresh
process (so the imports a sweep has already paid are counted too) and again warm in
this process:

Columns: the imports (asammdf, matplotlib, plotly), the write itself (wall and CPU
seconds), the write again in the same process (warm), the file's size.

1. ``write_report`` with the sweep's ``bode.png`` reused (what the sweep's end does);
2. ``write_report`` with both static images drawn (a copy whose results.json is newer
   than its bode.png; what ``benchctl report`` does on edited results);
3. the comparison of the run with itself (2 x 9 tunings overlaid, images drawn);
4. the margins CSV.

Run: ``python benchmarks/report.py [DIR]``; without DIR the dry run is made first into a
temporary directory (about 1.5 min).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PLAN = REPO / "configs" / "static-waves-2.yaml"

_CHILD = """
import sys, time
from pathlib import Path
t0 = time.perf_counter()
from benchctl.report.html import write_report
from benchctl.report.margins_csv import write_margins_csv
t1, c1 = time.perf_counter(), time.process_time()
dirs, out = [Path(p) for p in sys.argv[2:]], Path(sys.argv[1])
if out.suffix == ".csv":
    write_margins_csv(dirs, out)
else:
    write_report(dirs, out)
t2, c2 = time.perf_counter(), time.process_time()
print(f"{t1 - t0:.3f} {t2 - t1:.3f} {c2 - c1:.3f}")
"""


def _run_child(out: Path, dirs: list[Path]) -> tuple[float, float, float]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    answer = subprocess.run([sys.executable, "-c", _CHILD, str(out), *map(str, dirs)],
                            check=True, capture_output=True, text=True, env=env).stdout.split()
    return float(answer[0]), float(answer[1]), float(answer[2])


def _warm(out: Path, dirs: list[Path]) -> float:
    from benchctl.report.html import write_report
    from benchctl.report.margins_csv import write_margins_csv

    start = time.perf_counter()
    if out.suffix == ".csv":
        write_margins_csv(dirs, out)
    else:
        write_report(dirs, out)
    return time.perf_counter() - start


def _dry_run(directory: Path) -> Path:
    out = directory / "static-waves-2"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    print(f"dry run of {PLAN.name} into {out} (about 1.5 min) ...", flush=True)
    subprocess.run([sys.executable, "-m", "benchctl", "dry-run", str(PLAN), "--out", str(out),
                    "--plain"], check=True, stdout=subprocess.DEVNULL, env=env, cwd=REPO)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir", nargs="?", type=Path, help="static-waves-2 dry-run results")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="benchctl-report-bench-") as tmp:
        work = Path(tmp)
        run_dir = args.dir or _dry_run(work)
        edited = work / "edited"
        shutil.copytree(run_dir, edited, ignore=shutil.ignore_patterns("report.html"))
        (edited / "results.json").touch()  # newer than bode.png: both images are drawn
        cases = [
            ("sweep end (bode.png reused)", [run_dir], work / "a.html"),
            ("images drawn", [edited], work / "b.html"),
            ("comparison, run vs itself", [run_dir, edited], work / "c.html"),
            ("margins CSV", [run_dir], work / "m.csv"),
        ]
        print(f"results: {run_dir} ({(run_dir / 'results.json').stat().st_size / 1e6:.2f} MB "
              f"results.json, {(run_dir / 'recording.mf4').stat().st_size / 1e6:.1f} MB "
              f"recording); {os.cpu_count()} CPUs")
        print(f"{'case':30s} {'imports s':>9s} {'write s':>8s} {'write CPU s':>11s} "
              f"{'warm s':>7s} {'size MB':>8s}")
        for name, dirs, out in cases:
            imports_s, write_s, cpu_s = _run_child(out, dirs)
            warm_s = _warm(out, dirs)
            size_mb = out.stat().st_size / 1e6
            print(f"{name:30s} {imports_s:9.2f} {write_s:8.2f} {cpu_s:11.2f} "
                  f"{warm_s:7.2f} {size_mb:8.2f}")
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        print(f"targets: under 3 s, under 10 MB (load average now {load:.1f}: on a shared "
              "machine the CPU seconds are the steadier figure)")


if __name__ == "__main__":
    main()
