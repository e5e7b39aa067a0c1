"""Benchmark: the static-waves-2 dry run, adaptive settling vs the thesis's fixed protocol.

Runs, in one process and one after the other, ``configs/static-waves-2.yaml`` (default
estimator, adaptive settle targets) and ``configs/static-waves-2-fixed.yaml`` (thesis
estimator, 3 settling + 20 measured periods), against the same simulated bench, and
prints for each: bench time (simulated s, ECU clock), wall time, lost DAQ samples, and
the gain- and phase-margin errors per tuning and worst case, against both truths: the
linearised loop (``lin``) and the describing function at the plan's amplitude (``df``,
what a sweep at that amplitude should measure on the nonlinear plant).

    python benchmarks/sweep.py                     # default (nonlinear) throttle model
    python benchmarks/sweep.py --model linear      # nonlinearities off, noise 5 % of amplitude
    python benchmarks/sweep.py --only adaptive --transport both   # classic CAN vs CAN FD
    python benchmarks/sweep.py --only adaptive --extra-p 2.6      # add a tuning P = 2.6
    python benchmarks/sweep.py --only fixed auto --times          # where the bench time goes
    python benchmarks/sweep.py --quick-start --pacing both        # the shipped plan: lockstep vs free-running
    python benchmarks/sweep.py --only auto --min-periods 4 2      # settle.min_periods side by side

``--quick-start`` runs ``configs/static-waves-2.yaml`` exactly as shipped (its own
``sim:`` section and speed) and prints wall time, this process's CPU time (the truth
service's process not included), bench time and DAQ samples lost (from the recording's
timestamps); ``--pacing`` picks the simulator's clock (``sim.pacing``: ``lockstep``, the
default, or ``free_running``; ``both`` side by side).

Errors are counted where both the estimate and the truth exist. A crossing the plan's
frequencies do not resolve (a true -180 deg crossing between two measured points that
interpolation cannot see) shows up as a large error: that is the plan, not the
estimator, and is printed as such.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from auto_time import breakdown  # noqa: E402
from auto_time import report as time_report  # noqa: E402

from benchctl.plan import load_plan  # noqa: E402
from benchctl.sweep.wiring import dry_run  # noqa: E402

PLANS = {
    "adaptive": REPO / "configs" / "static-waves-2.yaml",
    "fixed": REPO / "configs" / "static-waves-2-fixed.yaml",
    "refined": REPO / "configs" / "static-waves-2.yaml",
    "auto": REPO / "configs" / "static-waves-2-auto.yaml",
}
"""``adaptive`` is static-waves-2 with ``refine: false`` (the thesis's periods only); ``refined``
the same plan as shipped (points added where a crossing is not bracketed); ``auto`` a band."""


def load_variant(name: str):
    """The plan of a variant (``adaptive``: the shipped plan with ``refine: false``)."""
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


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _samples_lost(recording: Path) -> int:
    """DAQ samples missing from the recording's Hw channel (10 ms steps expected)."""
    import numpy as np
    from asammdf import MDF

    with MDF(recording) as mdf:
        stamps = mdf.get("sVcAesHw_X_ThrTar").timestamps
    steps = np.rint(np.diff(stamps) / 0.01).astype(int)
    return int(np.sum(np.maximum(steps - 1, 0)))


def run_one(name: str, model: str, speed: float | None, transport: str = "fd",
            extra_p: float | None = None, pacing: str | None = None, as_shipped: bool = False,
            min_periods: int | None = None) -> dict:
    plan = load_plan(PLANS["refined"]) if as_shipped else load_variant(name)
    if min_periods is not None:
        plan = dataclasses.replace(plan, settle=dataclasses.replace(plan.settle, min_periods=min_periods))
    sim = dict(plan.sim or {}) if MODELS[model] is None else dict(MODELS[model])
    if not as_shipped:
        sim["can_fd"] = transport == "fd"
        if speed is None and transport == "fd":
            sim["speed"] = 1000.0  # as fast as the cap allows
    if pacing is not None:
        sim["pacing"] = pacing
    plan = dataclasses.replace(plan, sim=sim)
    if extra_p is not None:
        last = plan.tunings[-1]
        extra = dataclasses.replace(last, name=f"P={extra_p:g}",
                                    calibration={**last.calibration, "tVcAesCt_fac_ThrCtrlPCmp": extra_p})
        plan = dataclasses.replace(plan, tunings=[*plan.tunings, extra],
                                   stop=dataclasses.replace(plan.stop, min_gain_margin_db=0.0))
    with tempfile.TemporaryDirectory() as tmp:
        t0, cpu0 = time.monotonic(), _cpu_s()
        outcome = dry_run(plan, Path(tmp) / "out", speed=speed)
        wall_s, cpu_s = time.monotonic() - t0, _cpu_s() - cpu0
        doc = json.loads(outcome.results_path.read_text())
        try:
            times = time_report(breakdown(outcome.results_path.parent), doc["bench_time_s"])
        except Exception as exc:  # noqa: BLE001 - a figure missing, not a failed benchmark
            times = f"(no breakdown: {exc})"
        lost = _samples_lost(outcome.recording_path) if outcome.recording_path else None
    rows = []

    def err(est: dict, truth: dict, key: str) -> float | None:
        return None if est.get(key) is None or truth.get(key) is None else est[key] - truth[key]

    for tuning in doc["tunings"]:
        est, truth = tuning["margins"] or {}, tuning.get("truth", {}).get("margins", {})
        df = (tuning.get("truth", {}).get("describing_function") or {}).get("margins", {})
        unsettled = sum(not p["settled"] for p in tuning["points"])
        rows.append((tuning["name"], est.get("gm_db"), truth.get("gm_db"), err(est, truth, "gm_db"),
                     est.get("pm_deg"), truth.get("pm_deg"), err(est, truth, "pm_deg"), unsettled,
                     df.get("gm_db"), err(est, df, "gm_db"), err(est, df, "pm_deg")))
    points = sum(len(t["points"]) for t in doc["tunings"])
    added = sum(bool(p.get("added")) for t in doc["tunings"] for p in t["points"])
    label = (f"{name}/{transport}" + (f"/{pacing}" if pacing else "")
             + (f"/min_periods={min_periods}" if min_periods is not None else ""))
    return {"name": label, "plan": name, "status": doc["status"], "reason": doc["stop_reason"],
            "bench_time_s": doc["bench_time_s"], "wall_s": wall_s, "cpu_s": cpu_s, "lost": lost,
            "rows": rows, "points": points, "added": added, "pacing": pacing or "lockstep",
            "times": times}


def fmt(x, digits=2):
    return "   -  " if x is None else f"{x:6.{digits}f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", choices=sorted(MODELS), default="default")
    parser.add_argument("--speed", type=float, default=None,
                        help="simulator speed (default: the plan's, capped to what pyxcp ingests)")
    parser.add_argument("--only", choices=sorted(PLANS), nargs="+", default=None)
    parser.add_argument("--transport", choices=("fd", "classic", "both"), default="fd",
                        help="the dry run's XCP transport (both: classic CAN and CAN FD side by side)")
    parser.add_argument("--extra-p", type=float, default=None, help="append a tuning with this P (GM threshold off)")
    parser.add_argument("--min-periods", type=int, nargs="+", default=None,
                        help="run each plan with these settle.min_periods (side by side)")
    parser.add_argument("--times", action="store_true",
                        help="print where the bench time went for every plan (always for auto)")
    parser.add_argument("--pacing", choices=("lockstep", "free_running", "both"), default=None,
                        help="the simulator's clock (sim.pacing; default: the plan's, lockstep)")
    parser.add_argument("--quick-start", action="store_true",
                        help="configs/static-waves-2.yaml as shipped (its sim: section, speed and refinement)")
    parser.add_argument("--daq-block-s", type=float, default=None,
                        help="a lockstep dry run's DAQ block, ECU s (default wiring.LOCKSTEP_DAQ_BLOCK_S, 0.03)")
    parser.add_argument("--lead-s", type=float, default=None,
                        help="a lockstep dry run's lead, ECU s (default wiring.LOCKSTEP_LEAD_BLOCKS blocks, 0.09)")
    parser.add_argument("--switch-interval", type=float, default=None,
                        help="the dry run's GIL switch interval, s (default wiring.DRY_RUN_SWITCH_INTERVAL_S)")
    args = parser.parse_args()
    from benchctl.sweep import wiring

    if args.daq_block_s is not None:
        wiring.LOCKSTEP_DAQ_BLOCK_S = args.daq_block_s
    if args.lead_s is not None:
        wiring.LOCKSTEP_LEAD_S = args.lead_s
    if args.switch_interval is not None:
        wiring.DRY_RUN_SWITCH_INTERVAL_S = args.switch_interval
    names = args.only if args.only else ["adaptive", "fixed"]
    if args.quick_start:
        names = ["refined"]
    transports = ["classic", "fd"] if args.transport == "both" else [args.transport]
    pacings: list[str | None] = ["free_running", "lockstep"] if args.pacing == "both" else [args.pacing]
    results = [run_one(n, args.model, args.speed, t, args.extra_p, p, as_shipped=args.quick_start, min_periods=m)
               for n in names for t in transports for p in pacings for m in args.min_periods or [None]]
    for r in results:
        print(f"\n== {r['name']} ({PLANS[r['plan']].name}, model {args.model}): {r['status']}"
              + (f" ({r['reason']})" if r["reason"] else ""))
        print(f"bench time {r['bench_time_s']:.0f} s simulated, wall time {r['wall_s']:.1f} s, "
              f"CPU {r['cpu_s']:.1f} s (this process), {r['lost']} DAQ samples lost, "
              f"{r['points']} points ({r['added']} added by the planner)")
        print("tuning     GM est  GM lin  err lin   PM est  PM lin  err lin  unsettled   GM df  err df  PM err df")
        for name, gm, gmt, gme, pm, pmt, pme, uns, gmdf, gmedf, pmedf in r["rows"]:
            print(f"{name:8s} {fmt(gm)}  {fmt(gmt)}  {fmt(gme)}  {fmt(pm, 1)}  {fmt(pmt, 1)}"
                  f"  {fmt(pme, 1)}  {uns:5d}     {fmt(gmdf)}  {fmt(gmedf)}  {fmt(pmedf, 1)}")
        df_errs = [abs(row[9]) for row in r["rows"] if row[9] is not None]
        if df_errs:
            print(f"worst |GM err| against the describing function {max(df_errs):.2f} dB")
        gm_errs = [abs(row[3]) for row in r["rows"] if row[3] is not None]
        pm_errs = [abs(row[6]) for row in r["rows"] if row[6] is not None]
        r["gm_max"] = max(gm_errs) if gm_errs else None
        r["pm_max"] = max(pm_errs) if pm_errs else None
        r["gm_median"] = sorted(gm_errs)[len(gm_errs) // 2] if gm_errs else None
        print(f"worst |GM err| {fmt(r['gm_max'])} dB (median {fmt(r['gm_median'])}), "
              f"worst |PM err| {fmt(r['pm_max'], 1)} deg")
        if args.times or r["plan"] == "auto":
            print("where the bench time went (s; benchmarks/auto_time.py):")
            print(r["times"])
    if len(pacings) == 2:
        print("\npacing         wall s   CPU s  bench s  lost  status")
        for r in results:
            print(f"{r['pacing']:13s} {r['wall_s']:7.1f} {r['cpu_s']:7.1f} {r['bench_time_s']:8.0f} "
                  f"{r['lost']!s:>5s}  {r['status']}")
    elif len(results) == 2 and len(transports) == 2:
        c, f = results
        print(f"\nclassic CAN vs CAN FD: wall {c['wall_s']:.1f} s vs {f['wall_s']:.1f} s, "
              f"bench {c['bench_time_s']:.0f} s vs {f['bench_time_s']:.0f} s")
    else:
        fixed = next((r for r in results if r["plan"] == "fixed"), None)
        if fixed is not None:
            for r in results:
                if r is not fixed:
                    print(f"\n{r['name']}: bench time {r['bench_time_s'] / fixed['bench_time_s']:.2f}x the fixed "
                          f"protocol's; wall {r['wall_s']:.0f} s vs {fixed['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
