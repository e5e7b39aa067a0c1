"""Benchmark: the static-waves-2 dry run, adaptive settling vs the thesis's fixed protocol.

Runs, in one process and one after the other, ``configs/static-waves-2.yaml`` (default
estimator, adaptive settle targets) and ``configs/static-waves-2-fixed.yaml`` (thesis
estimator, 3 settling + 20 measured periods), against the same simulated bench, and
prints for each: bench time (simulated s, ECU clock), wall time, and the gain- and
phase-margin errors against the simulator's truth, per tuning and worst case.

    python benchmarks/sweep.py                 # default (nonlinear) throttle model
    python benchmarks/sweep.py --model linear  # nonlinearities off, noise 5 % of amplitude

Errors are counted where both the estimate and the truth exist. A crossing the plan's
frequencies do not resolve (a true -180 deg crossing between two measured points that
interpolation cannot see) shows up as a large error: that is the plan, not the
estimator, and is printed as such.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchctl.plan import load_plan  # noqa: E402
from benchctl.sweep.wiring import dry_run  # noqa: E402

PLANS = {
    "adaptive": REPO / "configs" / "static-waves-2.yaml",
    "fixed": REPO / "configs" / "static-waves-2-fixed.yaml",
}

MODELS = {
    "default": None,  # the plan's own sim: section (nonlinear throttle, default noise)
    "linear": {
        "model": "throttle",
        "nonlinear": {"enabled": False},
        "noise": {"hw": 0.05, "ch": 0.05, "air_charge": 0.0},  # 5 % of a 1 % amplitude
    },
}


def run_one(name: str, model: str, speed: float | None) -> dict:
    plan = load_plan(PLANS[name])
    if MODELS[model] is not None:
        plan = dataclasses.replace(plan, sim=MODELS[model])
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        outcome = dry_run(plan, Path(tmp) / "out", speed=speed)
        wall_s = time.monotonic() - t0
        doc = json.loads(outcome.results_path.read_text())
    rows = []
    for tuning in doc["tunings"]:
        est, truth = tuning["margins"] or {}, tuning.get("truth", {}).get("margins", {})
        gm_err = (None if est.get("gm_db") is None or truth.get("gm_db") is None
                  else est["gm_db"] - truth["gm_db"])
        pm_err = (None if est.get("pm_deg") is None or truth.get("pm_deg") is None
                  else est["pm_deg"] - truth["pm_deg"])
        unsettled = sum(not p["settled"] for p in tuning["points"])
        rows.append((tuning["name"], est.get("gm_db"), truth.get("gm_db"), gm_err,
                     est.get("pm_deg"), truth.get("pm_deg"), pm_err, unsettled))
    return {"name": name, "status": doc["status"], "reason": doc["stop_reason"],
            "bench_time_s": doc["bench_time_s"], "wall_s": wall_s, "rows": rows}


def fmt(x, digits=2):
    return "   -  " if x is None else f"{x:6.{digits}f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", choices=sorted(MODELS), default="default")
    parser.add_argument("--speed", type=float, default=None,
                        help="simulator speed (default: the plan's, capped to what pyxcp ingests)")
    parser.add_argument("--only", choices=sorted(PLANS), default=None)
    args = parser.parse_args()
    names = [args.only] if args.only else ["adaptive", "fixed"]
    results = [run_one(n, args.model, args.speed) for n in names]
    for r in results:
        print(f"\n== {r['name']} ({PLANS[r['name']].name}, model {args.model}): {r['status']}"
              + (f" ({r['reason']})" if r["reason"] else ""))
        print(f"bench time {r['bench_time_s']:.0f} s simulated, wall time {r['wall_s']:.1f} s")
        print("tuning     GM est  GM true  GM err   PM est  PM true  PM err  unsettled")
        for name, gm, gmt, gme, pm, pmt, pme, uns in r["rows"]:
            print(f"{name:8s} {fmt(gm)}  {fmt(gmt)}  {fmt(gme)}  {fmt(pm, 1)}  {fmt(pmt, 1)}"
                  f"  {fmt(pme, 1)}  {uns:5d}")
        gm_errs = [abs(row[3]) for row in r["rows"] if row[3] is not None]
        pm_errs = [abs(row[6]) for row in r["rows"] if row[6] is not None]
        r["gm_max"] = max(gm_errs) if gm_errs else None
        r["pm_max"] = max(pm_errs) if pm_errs else None
        r["gm_median"] = sorted(gm_errs)[len(gm_errs) // 2] if gm_errs else None
        print(f"worst |GM err| {fmt(r['gm_max'])} dB (median {fmt(r['gm_median'])}), "
              f"worst |PM err| {fmt(r['pm_max'], 1)} deg")
    if len(results) == 2:
        a, f = results
        print(f"\nbench time fixed / adaptive = {f['bench_time_s'] / a['bench_time_s']:.2f}x; "
              f"wall {f['wall_s']:.0f} s vs {a['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
