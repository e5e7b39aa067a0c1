"""Benchmark: the planners on the synthetic throttle loop, side by side, in one run.

Each variant is a plan (a config, possibly changed in one key) run through
:func:`benchctl.sweep.planner.make_planner` and :func:`benchctl.sweep.rehearsal.rehearse`:
every planned point is "measured" from the simulated ECU's exact L(j omega) for that
tuning (``sim.truth``, the linear loop) plus seeded noise of the spread the sine fit would
have after the periods the plan's settle criteria need (measurement noise 0.02 % on Hw and
Ch, the simulator's default, 10 ms samples). Bench time is the sum over points of
``switch + (settle_periods + measured periods) * T``: the settling the plan allows is
counted in full, as today's engine spends it. ``--settle-periods 0`` shows what the
shorter settling of issue 11 part 4 would make of each adaptive plan (the fixed protocol
keeps its 3 + 20 periods: it is the reference).

    python benchmarks/planner.py                    # 5 seeds, the four plans of static-waves-2
    python benchmarks/planner.py --seeds 20 --settle-periods 0

Printed per variant: points per tuning, bench time (total and against the fixed
protocol), worst |GM error| and |PM error| against the truth over every tuning and seed
(a margin not measured counts as a failure), and the P = 0.2 gain margin. Then the edge
case: P = 2.1 then P = 2.6 with and without amplitude control, the largest true |Hw|.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchctl.plan import load_plan  # noqa: E402
from benchctl.plan.model import AmplitudeRange, Plan, ResponseLimit, Tuning  # noqa: E402
from benchctl.sweep.planner import make_planner  # noqa: E402
from benchctl.sweep.rehearsal import MeasurementModel, rehearse  # noqa: E402
from sim.config import SimConfig  # noqa: E402
from sim.ecu import SimulatedEcu  # noqa: E402

CONFIGS = REPO / "configs"


def variants() -> dict[str, Plan]:
    """The plans compared: name -> plan."""
    fixed = load_plan(CONFIGS / "static-waves-2-fixed.yaml")
    static = load_plan(CONFIGS / "static-waves-2.yaml")
    auto = load_plan(CONFIGS / "static-waves-2-auto.yaml")
    freq = static.frequencies
    no_refine = dataclasses.replace(freq, refine=dataclasses.replace(freq.refine, enabled=False))
    auto_fixed_amp = dataclasses.replace(auto.frequencies, amplitude_range=None, response=None,
                                         default_amplitude=1.0)
    return {
        "fixed (thesis: 3+20 periods)": fixed,
        "adaptive, thesis periods": dataclasses.replace(static, frequencies=no_refine),
        "refined thesis periods": static,
        "auto, amplitude 1.0": dataclasses.replace(auto, frequencies=auto_fixed_amp),
        "auto + amplitude control": auto,
    }


class LoopTruths:
    """The simulated ECU's exact loop for each tuning of a plan (cached by calibration)."""

    def __init__(self) -> None:
        self._ecu = SimulatedEcu(SimConfig.from_mapping({"model": "throttle"}))
        self._cache: dict[tuple, object] = {}

    def truth(self, setup: dict[str, float], tuning: Tuning):
        key = tuple(sorted({**setup, **tuning.calibration}.items()))
        if key not in self._cache:
            for name, value in key:
                self._ecu.memory.set(name, value)
            self._cache[key] = self._ecu.truth()
        return self._cache[key]


def run_variant(plan: Plan, truths: LoopTruths, seeds: int, settle_periods: int | None) -> dict:
    settle = plan.settle
    if settle_periods is not None and settle.mode == "adaptive":  # the fixed protocol stays the thesis's
        settle = dataclasses.replace(settle, settle_periods=settle_periods)
    model = MeasurementModel(settle=settle)
    tunings = [truths.truth(plan.setup, t) for t in plan.tunings]
    loops = [(lambda w, t=t: complex(t.at(w)[0])) for t in tunings]
    gm_err = pm_err = 0.0
    failures = 0
    bench_s, points, p02 = [], [], []
    t0 = time.monotonic()
    for seed in range(seeds):
        runs = rehearse(make_planner(plan), loops, model, seed=seed)
        bench_s.append(sum(r.bench_time_s for r in runs))
        points.append(sum(len(r.points) for r in runs) / len(runs))
        for truth, run in zip(tunings, runs):
            m = run.margins
            if m is None or m.gm_db is None or m.pm_deg is None:
                failures += 1
                continue
            gm_err = max(gm_err, abs(m.gm_db - truth.gm_db))
            pm_err = max(pm_err, abs(m.pm_deg - truth.pm_deg))
        m0 = runs[0].margins
        p02.append(None if m0 is None else m0.gm_db)
    return {"bench_s": sum(bench_s) / seeds, "points": sum(points) / seeds, "gm_err": gm_err,
            "pm_err": pm_err, "failures": failures, "p02_gm": p02, "p02_truth": tunings[0].gm_db,
            "wall_s": time.monotonic() - t0}


def edge_case(truths: LoopTruths, seeds: int) -> list[tuple[str, float, float]]:
    """P = 2.1 then P = 2.6 (gain margin 0.58 dB): the largest true |Hw| and the GM error."""
    auto = load_plan(CONFIGS / "static-waves-2-auto.yaml")
    edge = (Tuning("P=2.1", {"tVcAesCt_fac_ThrCtrlPCmp": 2.1}), Tuning("P=2.6", {"tVcAesCt_fac_ThrCtrlPCmp": 2.6}))
    freq = auto.frequencies
    plans = {
        "auto, amplitude 1.0": dataclasses.replace(freq, amplitude_range=None, response=None, default_amplitude=1.0),
        "auto + control, hw <= 3": dataclasses.replace(freq, amplitude_range=AmplitudeRange(0.05, 2.0, 0.5),
                                                       response=ResponseLimit("hw", 3.0)),
    }
    rows = []
    for name, frequencies in plans.items():
        plan = dataclasses.replace(auto, tunings=edge, frequencies=frequencies)
        model = MeasurementModel(settle=plan.settle)
        edge_truths = [truths.truth(plan.setup, tu) for tu in edge]
        loops = [(lambda w, t=t: complex(t.at(w)[0])) for t in edge_truths]
        truth = truths.truth(plan.setup, edge[1])
        hw, err = 0.0, 0.0
        for seed in range(seeds):
            runs = rehearse(make_planner(plan), loops, model, seed=seed)
            hw = max(hw, max(runs[1].hw_amplitudes))
            m = runs[1].margins
            err = max(err, math.inf if m is None or m.gm_db is None else abs(m.gm_db - truth.gm_db))
        rows.append((name, hw, err))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--settle-periods", type=int, default=None,
                        help="override every plan's settle_periods (0: what part 4 would give)")
    args = parser.parse_args()
    truths = LoopTruths()
    results = {name: run_variant(plan, truths, args.seeds, args.settle_periods)
               for name, plan in variants().items()}
    fixed_s = results["fixed (thesis: 3+20 periods)"]["bench_s"]
    settle = "as planned" if args.settle_periods is None else f"{args.settle_periods} settling periods"
    print(f"synthetic throttle loop, static-waves-2's nine tunings, {args.seeds} seeds, {settle}")
    print(f"{'variant':32s} {'pts/tuning':>10s} {'bench s':>8s} {'x fixed':>8s} {'|GM err|':>9s} "
          f"{'|PM err|':>9s} {'unmeas.':>7s} {'GM P=0.2 (truth)':>18s} {'wall s':>7s}")
    for name, r in results.items():
        p02 = [g for g in r["p02_gm"] if g is not None]
        p02_text = (f"{min(p02):5.2f}-{max(p02):5.2f} ({r['p02_truth']:.2f})" if p02 else "   -   ")
        print(f"{name:32s} {r['points']:10.1f} {r['bench_s']:8.0f} {r['bench_s'] / fixed_s:8.2f} "
              f"{r['gm_err']:9.2f} {r['pm_err']:9.2f} {r['failures']:7d} {p02_text:>18s} {r['wall_s']:7.2f}")
    print("\nedge: P = 2.1 then P = 2.6 (GM 0.58 dB, Hw up to 15.6x the oscillator)")
    for name, hw, err in edge_case(truths, args.seeds):
        print(f"  {name:28s} largest |Hw| {hw:6.2f} %   |GM err| at P=2.6 {err:5.2f} dB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
