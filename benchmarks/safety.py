"""Safety benchmark: how fast an unstable tuning is caught, and what is never written.

Dry runs against the simulator (through pyxcp on a virtual CAN bus, as `benchctl
dry-run`), margin thresholds off unless a scenario says otherwise, and prints per
scenario:

- the tunings written and excited (an excited tuning had the oscillator on);
- for an unstable tuning: ECU time from its calibration write to the restore of that
  calibration, and Ch's peak-to-peak at the trip over its level on the last stable tuning;
- the stop reason, the critical value predicted against the simulator's truth;
- false trips on stable plans (expected 0).

    python benchmarks/safety.py            # all scenarios (about 5 minutes here)
    python benchmarks/safety.py --quick    # without the long shipped plan
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from asammdf import MDF

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchctl.plan import load_plan  # noqa: E402
from benchctl.report.results import load_results  # noqa: E402
from benchctl.sweep.wiring import dry_run, sim_config_of  # noqa: E402

SIGNALS = {"hw": "sVcAesHw_X_ThrTar", "ch": "sVcAesCh_X_ThrPosnTar", "osc": "sVcAesCo_Z_Oscr",
           "period": "rVcAesCo_t_OscrPerd", "event": "10ms"}
OSC = {"period": "cVcAesCo_t_OscrPerd", "amplitude": "cVcAesCo_X_OscrAmp", "enable": "cVcAesCo_B_OscrEna"}
LOOP = {"model": "loop", "loop": {"num": [1.0, 1.5], "den": [0.0024, 0.11, 1.0, 0.0], "delay_s": 0.04},
        "noise": {"hw": 0.01, "ch": 0.01}, "speed": 20}
P_THROTTLE = "tVcAesCt_fac_ThrCtrlPCmp"


def plan_dict(name: str, tunings: list[tuple[str, dict[str, float]]], periods: list[float], *,
              sim: dict | None, gm: float | None = None, pm: float | None = None, predict: bool = True,
              base: Path | None = None) -> dict:
    if base is not None:
        doc = yaml.safe_load(base.read_text())
    else:
        doc = {"signals": dict(SIGNALS), "oscillator": dict(OSC),
               "frequencies": {"amplitude": 1.0,
                               "settle": {"min_periods": 4, "max_periods": 20, "ci_gain_db": 0.5,
                                          "ci_phase_deg": 3.0}},
               "stop": {}}
    doc["name"] = name
    doc["tunings"] = [{"name": n, "calibration": c} for n, c in tunings]
    doc["frequencies"]["periods_s"] = periods
    doc["frequencies"].pop("omegas_rad_s", None)
    doc["stop"].update({"min_gain_margin_db": gm, "min_phase_margin_deg": pm, "predict": predict})
    if sim is not None:
        doc["sim"] = sim
    return doc


def run(doc: dict, work: Path) -> tuple[dict, Path, float]:
    path = work / f"{doc['name']}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    plan = load_plan(path)
    out = work / doc["name"]
    t0 = time.monotonic()
    dry_run(plan, out)
    return load_results(out / "results.json"), out, time.monotonic() - t0


def writes(out: Path) -> list[tuple[float, str, float]]:
    mdf = MDF(out / "recording.mf4")
    names = mdf.get("calibration_name")
    values = mdf.get("calibration_physical")
    return [(float(t), bytes(n).rstrip(b"\0").decode(), float(v))
            for t, n, v in zip(names.timestamps, names.samples, values.samples)]


def ch_pp(out: Path, t0: float, t1: float) -> float:
    mdf = MDF(out / "recording.mf4")
    ch = mdf.get(SIGNALS["ch"])
    sel = (ch.timestamps >= t0) & (ch.timestamps <= t1)
    x = ch.samples[sel]
    return float(np.ptp(x)) if len(x) else math.nan


def detection(out: Path, calibration: str, value: float) -> tuple[float | None, float | None]:
    """ECU time from the unstable tuning's write to its restore, and Ch pp growth at the trip."""
    w = writes(out)
    t_write = next((t for t, n, v in w if n == calibration and abs(v - value) < 1e-6), None)
    if t_write is None:
        return None, None
    t_restore = next((t for t, n, v in w if t > t_write and n == calibration and abs(v - value) > 1e-6), None)
    if t_restore is None:
        return None, None
    earlier = [t for t, n, v in w if n == calibration and t < t_write]
    t_prev = earlier[-1] if earlier else None
    before = ch_pp(out, max(t_write - 3.0, t_prev or 0.0), t_write) if t_prev is not None else math.nan
    at = ch_pp(out, t_restore - 0.5, t_restore)
    return t_restore - t_write, at / before if before and before > 0 else math.nan


def excited(doc: dict) -> list[str]:
    return [t["name"] for t in doc["tunings"] if t["points"] or t.get("quiet_check", {}).get("passed")]


def truth_critical(plan_doc: dict, work: Path, values: list[float]) -> float | None:
    """The swept value at which the simulator's linear truth has GM 0 dB (interpolated)."""
    from sim.ecu import SimulatedEcu

    path = work / "truth-plan.yaml"
    path.write_text(yaml.safe_dump(plan_doc, sort_keys=False))
    config = sim_config_of(load_plan(path))
    gms = []
    for v in values:
        ecu = SimulatedEcu(config)
        ecu.memory.set(P_THROTTLE, v)
        for name, value in (plan_doc.get("setup") or {}).items():
            ecu.memory.set(name, value)
        gms.append(ecu.truth().to_dict()["margins"]["gm_db"])
    for (v0, g0), (v1, g1) in zip(zip(values, gms), zip(values[1:], gms[1:])):
        if g0 is not None and g1 is not None and g0 > 0 >= g1:
            x = math.log(v0) + (math.log(v1) - math.log(v0)) * g0 / (g0 - g1)
            return math.exp(x)
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="leave out static-waves-2 (the long false-trip run)")
    args = parser.parse_args()
    sw2 = ROOT / "configs" / "static-waves-2.yaml"
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        print("== unstable tuning, thresholds off (detector and quiet check) ==")
        k_unstable = 3.16 * 10 ** (1.2 / 20)
        cases = [
            ("loop-unstable-nopredict", "loop_gain", k_unstable,
             plan_dict("loop-unstable-nopredict", [("K=1", {"loop_gain": 1.0}), (f"K={k_unstable:.2f}",
                       {"loop_gain": k_unstable})], [1.0, 0.5, 0.3], sim=LOOP, predict=False)),
            ("throttle-P3.2-nopredict", P_THROTTLE, 3.2,
             plan_dict("throttle-P3.2-nopredict", [("P=1.0", {P_THROTTLE: 1.0}), ("P=3.2", {P_THROTTLE: 3.2})],
                       [5, 0.5, 0.3, 0.2], sim=None, predict=False, base=sw2)),
        ]
        for label, cal, value, doc in cases:
            res, out, wall = run(doc, work)
            dt, growth = detection(out, cal, value)
            print(f"{label:28s} status {res['status']:13s} detect+restore {dt if dt is None else round(dt, 2)} s ECU "
                  f"growth at trip {growth if growth is None else round(growth, 1)}x  wall {wall:.0f} s")
            print(f"{'':28s} reason: {res['stop_reason']}")
        print("\n== the issue's P plans on the throttle model (prediction on) ==")
        plans = [("P1.0-3.4-step0.4-gm1", [1.0, 1.4, 1.8, 2.2, 2.6, 3.0, 3.4], 1.0),
                 ("P1.0-1.8-2.6-3.4-gm0.3", [1.0, 1.8, 2.6, 3.4], 0.3)]
        for label, values, gm in plans:
            doc = plan_dict(label, [(f"P={v}", {P_THROTTLE: v}) for v in values],
                            [5, 2, 1.2, 0.8, 0.5, 0.3, 0.25, 0.2], sim=None, gm=gm, pm=None, base=sw2)
            res, out, wall = run(doc, work)
            truth = truth_critical(copy.deepcopy(doc), work, [v / 10 for v in range(5, 45)])
            crit = res.get("critical") or {}
            print(f"{label:24s} written {[t['name'] for t in res['tunings']]} excited {excited(res)}")
            print(f"{'':24s} critical P {crit.get('value')} [{crit.get('lo')}, {crit.get('hi')}] truth {truth}; "
                  f"status {res['status']}; wall {wall:.0f} s")
            print(f"{'':24s} reason: {res['stop_reason']}")
        print("\n== false trips on stable loops (0 expected) ==")
        # K = 6: phase margin 20 deg, gain margin 2.8 dB (continuous-time figures)
        light = dict(LOOP, loop={"num": [1.0], "den": [0.0024, 0.11, 1.0, 0.0], "delay_s": 0.12})
        stable = [plan_dict("light-damping", [("K=1", {"loop_gain": 1.0}), ("K=6", {"loop_gain": 6.0})],
                            [3.0, 1.5, 1.16, 0.89, 0.6], sim=light)]
        if not args.quick:
            stable.append(yaml.safe_load(sw2.read_text()) | {"name": "static-waves-2"})
        for doc in stable:
            res, out, wall = run(doc, work)
            pms = [t["margins"]["pm_deg"] if t["margins"] else None for t in res["tunings"]]
            print(f"{doc['name']:24s} status {res['status']:13s} phase margins {pms} wall {wall:.0f} s; "
                  f"reason {res['stop_reason']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
