"""How close is ``benchctl validate``'s bench-time estimate to what a dry run takes?

For each plan and simulator speed, side by side in one run: the estimate's min / typical /
max (``benchctl.plan.summarize``, quiet checks, rests and ramps included, and the overhead
alone) against the dry run's actual bench time (ECU time from the first write to the end,
``results.json`` ``bench_time_s``) and its wall time. The host's own delays (each point's
bookkeeping, XCP round trips) cost ECU time in proportion to the speed, so the actual time
grows with the speed while the estimate does not.

Plans: ``fixed`` (loop model, 2 tunings x 2 points, fixed settling: the estimate is exact
but for the switches), ``adaptive`` (tests' loop-short, 2 tunings x 4 points, refine on)
and, with ``--full``, ``configs/static-waves-2.yaml`` and ``configs/static-waves-2-auto.yaml``.

Run::

    python benchmarks/validate_estimate.py [--speeds 5 40] [--full]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchctl.plan import load_plan, summarize  # noqa: E402
from benchctl.sweep.wiring import dry_run  # noqa: E402

LOOP_SHORT = ROOT / "tests" / "data" / "plans" / "loop-short.yaml"


def _fixed_plan(directory: Path) -> Path:
    plan = yaml.safe_load(LOOP_SHORT.read_text())
    plan["tunings"] = [{"name": "K=0.5", "calibration": {"loop_gain": 0.5}},
                       {"name": "K=1", "calibration": {"loop_gain": 1.0}}]
    plan["frequencies"]["periods_s"] = [0.25, 0.2]
    del plan["frequencies"]["amplitude"]
    plan["frequencies"]["amplitudes"] = [1.0, 0.5]
    plan["frequencies"]["settle"] = {"mode": "fixed", "settle_periods": 2, "measure_periods": 4}
    path = directory / "fixed.yaml"
    path.write_text(yaml.safe_dump(plan, sort_keys=False))
    return path


def _adaptive_plan(directory: Path) -> Path:
    plan = yaml.safe_load(LOOP_SHORT.read_text())
    plan["frequencies"]["periods_s"] = [0.5, 0.3, 0.25, 0.2]
    plan["frequencies"]["settle"] = {"min_periods": 4, "max_periods": 12, "ci_gain_db": 0.5, "ci_phase_deg": 3.0}
    path = directory / "adaptive.yaml"
    path.write_text(yaml.safe_dump(plan, sort_keys=False))
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speeds", type=float, nargs="+", default=[5.0, 40.0])
    parser.add_argument("--full", action="store_true", help="also the two static-waves-2 configs (minutes)")
    args = parser.parse_args()
    directory = Path(tempfile.mkdtemp(prefix="validate-estimate-"))
    plans = [("fixed", _fixed_plan(directory)), ("adaptive", _adaptive_plan(directory))]
    if args.full:
        plans += [("static-waves-2", ROOT / "configs" / "static-waves-2.yaml"),
                  ("static-waves-2-auto", ROOT / "configs" / "static-waves-2-auto.yaml")]
    print(f"{'plan':<20} {'speed':>6} {'min s':>8} {'typ s':>8} {'max s':>9} {'overhead s':>10} "
          f"{'actual s':>9} {'actual/typ':>10} {'in [min,max]':>12} {'wall s':>7} status")
    for name, path in plans:
        plan = load_plan(path)
        est = summarize(plan)
        for speed in args.speeds:
            out = directory / f"{name}-{speed:g}"
            t0 = time.perf_counter()
            outcome = dry_run(plan, out, speed=speed)
            wall_s = time.perf_counter() - t0
            actual_s = json.loads((out / "results.json").read_text())["bench_time_s"]
            inside = est.total.min_s <= actual_s <= est.total.max_s
            print(f"{name:<20} {speed:>6g} {est.total.min_s:>8.1f} {est.total.typical_s:>8.1f} "
                  f"{est.total.max_s:>9.1f} {est.overhead.total.typical_s:>10.2f} {actual_s:>9.1f} "
                  f"{actual_s / est.total.typical_s:>10.2f} {str(inside):>12} {wall_s:>7.1f} {outcome.status}"
                  + (f" ({outcome.stop_reason[:90]})" if outcome.stop_reason else ""),
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
