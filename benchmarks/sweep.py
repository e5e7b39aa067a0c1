"""Benchmark: the static-waves-2 dry run, planner variants side by side.

Runs, in one process and one after the other, each variant (a plan: a config, possibly
changed in one key) against the same simulated bench, and prints for each: bench time
(simulated s, ECU clock), wall time, points per tuning (and how many the planner added),
and the gain- and phase-margin errors against the simulator's truth, per tuning and
worst case. The variants:

- ``fixed``: ``configs/static-waves-2-fixed.yaml`` (thesis estimator, 3 settling + 20
  measured periods, the reference);
- ``adaptive``: ``configs/static-waves-2.yaml`` with ``refine: false`` (the thesis's
  periods, adaptive settling);
- ``refined``: ``configs/static-waves-2.yaml`` as it is (``refine`` is on by default in
  adaptive mode: points added where a crossing is not bracketed);
- ``auto``: ``configs/static-waves-2-auto.yaml`` (a band, amplitude control).

``refined`` and ``auto`` need the sweep to ask ``benchctl.sweep.planner.make_planner(plan)``
for its points (the engine's planner wiring): until then the engine measures the plan's
own periods only, so ``refined`` runs as ``adaptive`` and ``auto`` measures nothing, and
the table says so in its ``added`` column (0) and ``points`` column.

    python benchmarks/sweep.py                          # fixed and adaptive, default model
    python benchmarks/sweep.py --only fixed adaptive refined auto
    python benchmarks/sweep.py --model linear           # nonlinearities off, noise 5 % of amplitude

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
    "refined": REPO / "configs" / "static-waves-2.yaml",
    "auto": REPO / "configs" / "static-waves-2-auto.yaml",
}


def load_variant(name: str):
    """The plan of a variant (``adaptive`` is the refined plan with ``refine: false``)."""
    plan = load_plan(PLANS[name])
    if name == "adaptive":
        freq = plan.frequencies
        plan = dataclasses.replace(plan, frequencies=dataclasses.replace(
            freq, refine=dataclasses.replace(freq.refine, enabled=False)))
    return plan

MODELS = {
    "default": None,  # the plan's own sim: section (nonlinear throttle, default noise)
    "linear": {
        "model": "throttle",
        "nonlinear": {"enabled": False},
        "noise": {"hw": 0.05, "ch": 0.05, "air_charge": 0.0},  # 5 % of a 1 % amplitude
    },
}


def run_one(name: str, model: str, speed: float | None) -> dict:
    plan = load_variant(name)
    if MODELS[model] is not None:
        plan = dataclasses.replace(plan, sim=MODELS[model])
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        outcome = dry_run(plan, Path(tmp) / "out", speed=speed)
        wall_s = time.monotonic() - t0
        doc = json.loads(outcome.results_path.read_text())
    rows = []
    added = points = 0
    for tuning in doc["tunings"]:
        est, truth = tuning["margins"] or {}, tuning.get("truth", {}).get("margins", {})
        gm_err = (None if est.get("gm_db") is None or truth.get("gm_db") is None
                  else est["gm_db"] - truth["gm_db"])
        pm_err = (None if est.get("pm_deg") is None or truth.get("pm_deg") is None
                  else est["pm_deg"] - truth["pm_deg"])
        unsettled = sum(not p["settled"] for p in tuning["points"])
        added += sum(bool(p.get("added")) for p in tuning["points"])
        points += len(tuning["points"])
        rows.append((tuning["name"], est.get("gm_db"), truth.get("gm_db"), gm_err,
                     est.get("pm_deg"), truth.get("pm_deg"), pm_err, unsettled))
    return {"name": name, "status": doc["status"], "reason": doc["stop_reason"],
            "bench_time_s": doc["bench_time_s"], "wall_s": wall_s, "rows": rows,
            "points": points, "added": added, "tunings": len(doc["tunings"])}


def fmt(x, digits=2):
    return "   -  " if x is None else f"{x:6.{digits}f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", choices=sorted(MODELS), default="default")
    parser.add_argument("--speed", type=float, default=None,
                        help="simulator speed (default: the plan's, capped to what pyxcp ingests)")
    parser.add_argument("--only", choices=sorted(PLANS), nargs="+", default=None,
                        help="variants to run, in this order (default: adaptive fixed)")
    args = parser.parse_args()
    names = args.only or ["adaptive", "fixed"]
    results = [run_one(n, args.model, args.speed) for n in names]
    for r in results:
        print(f"\n== {r['name']} ({PLANS[r['name']].name}, model {args.model}): {r['status']}"
              + (f" ({r['reason']})" if r["reason"] else ""))
        print(f"bench time {r['bench_time_s']:.0f} s simulated, wall time {r['wall_s']:.1f} s; "
              f"{r['points'] / max(r['tunings'], 1):.1f} points per tuning, {r['added']} added in all")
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
    fixed = next((r for r in results if r["name"] == "fixed"), None)
    if fixed is not None:
        print()
        for r in results:
            if r is not fixed and r["bench_time_s"]:
                print(f"bench time fixed / {r['name']} = {fixed['bench_time_s'] / r['bench_time_s']:.2f}x; "
                      f"wall {fixed['wall_s']:.0f} s vs {r['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
