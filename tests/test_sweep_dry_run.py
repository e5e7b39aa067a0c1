"""End-to-end dry runs: the sweep through pyxcp against the simulated bench.

Each test runs a real sweep (simulated ECU + XCP slave on a virtual CAN channel,
pyxcp master, DAQ, MDF4 recording, results.json, Bode plot) on the loop model, whose
truth is exact, with seeded noise.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml
from asammdf import MDF

from benchctl.cli import main
from benchctl.plan import load_plan
from benchctl.report.results import load_results
from benchctl.sweep.wiring import dry_run

PLANS = Path(__file__).parent / "data" / "plans"


def write_plan(tmp_path: Path, **changes) -> Path:
    """The loop-short plan with top-level sections replaced."""
    plan = yaml.safe_load((PLANS / "loop-short.yaml").read_text())
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(plan.get(key), dict):
            plan[key] = {**plan[key], **value}
        else:
            plan[key] = value
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(plan, sort_keys=False))
    return path


def test_short_plan_end_to_end(tmp_path, capsys):
    out = tmp_path / "out"
    status = main(["dry-run", str(PLANS / "loop-short.yaml"), "--out", str(out), "--plain"])
    assert status == 0
    doc = load_results(out / "results.json")
    assert doc["status"] == "completed" and doc["stop_reason"] is None
    assert doc["calibration_final"] == doc["calibration_initial"]
    assert doc["calibration_final"]["cVcAesCo_X_OscrAmp"] == 0.0
    assert doc["calibration_final"]["cVcAesCo_B_OscrEna"] == 0.0
    assert doc["bench_time_s"] > 0
    assert [t["name"] for t in doc["tunings"]] == ["K=1", "K=2"]
    for tuning in doc["tunings"]:
        est, truth = tuning["margins"], tuning["truth"]["margins"]
        assert len(tuning["points"]) == 5
        assert all(p["settled"] for p in tuning["points"])
        assert abs(est["gm_db"] - truth["gm_db"]) < 0.5
        lo, hi = est["gm_db_ci"]
        assert lo <= est["gm_db"] <= hi
    assert (out / "bode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    mdf = MDF(out / "recording.mf4")
    hw = mdf.get("sVcAesHw_X_ThrTar")
    assert len(hw.samples) > 1000
    steps = hw.timestamps[1:] - hw.timestamps[:-1]
    assert abs(steps.min() - 0.01) < 1e-6 and abs(steps.max() - 0.01) < 1e-6  # nothing lost
    names = {bytes(n).rstrip(b"\0").decode() for n in mdf.get("calibration_name").samples}
    assert {"loop_gain", "cVcAesCo_t_OscrPerd", "cVcAesCo_X_OscrAmp"} <= names
    assert "sweep completed" in capsys.readouterr().out
    # the recording analyses offline, one tuning at a time, to the same margins
    recording = str(out / "recording.mf4")
    assert main(["analyze", recording]) == 2
    assert "holds 2 tunings (K=1, K=2); choose one with --tuning" in capsys.readouterr().err
    assert main(["analyze", recording, "--tuning", "K=2", "--json", str(tmp_path / "k2.json")]) == 0
    offline = json.loads((tmp_path / "k2.json").read_text())["margins"]
    online = doc["tunings"][1]["margins"]
    # offline uses each whole segment (on a loaded machine the sweep may write the next period a few
    # periods after the point was done): the two agree within their intervals combined
    half = [(m["gm_db_ci"][1] - m["gm_db_ci"][0]) / 2 for m in (offline, online)]
    assert abs(offline["gm_db"] - online["gm_db"]) < max(0.3, math.hypot(*half))


@pytest.mark.parametrize("predict", [False, True])
def test_unstable_tuning_is_never_reached(tmp_path, predict):
    # GM is 10.0 dB at K=1, 4.0 dB at K=2, 2.0 dB at K=2.5; K=4 is unstable.
    plan_path = write_plan(
        tmp_path,
        tunings=[{"name": f"K={k}", "calibration": {"loop_gain": k}} for k in (1.0, 2.0, 2.5, 4.0)],
        stop={"min_gain_margin_db": 3.0, "min_phase_margin_deg": 20, "predict": predict},
    )
    outcome = dry_run(load_plan(plan_path), tmp_path / "out")
    assert outcome.status == "stopped_early" and outcome.exit_status == 3
    assert outcome.safe_state_ok
    doc = json.loads(outcome.results_path.read_text())
    if predict:  # K=2.5 is predicted at 2 dB from K=1 and K=2: never written
        assert [t["name"] for t in doc["tunings"]] == ["K=1.0", "K=2.0"]
        assert "tuning K=2.5 not written: its gain margin is predicted" in doc["stop_reason"]
        assert doc["forecast_next"]["gain_margin_db"]["margin"] == pytest.approx(2.0, abs=0.3)
    else:  # measured, and stopped by the threshold on its gain margin
        assert [t["name"] for t in doc["tunings"]] == ["K=1.0", "K=2.0", "K=2.5"]
        assert "gain margin" in doc["stop_reason"] and "K=2.5" in doc["stop_reason"]
    assert doc["calibration_final"] == doc["calibration_initial"]
    assert doc["calibration_final"]["loop_gain"] == 1.0


def test_first_tuning_below_threshold_stops_at_once(tmp_path):
    plan_path = write_plan(tmp_path, stop={"min_gain_margin_db": 12.0, "min_phase_margin_deg": 20})
    outcome = dry_run(load_plan(plan_path), tmp_path / "out")
    assert outcome.exit_status == 3
    doc = json.loads(outcome.results_path.read_text())
    assert len(doc["tunings"]) == 1
    assert "12 dB" in doc["stop_reason"]
    assert doc["calibration_final"] == doc["calibration_initial"]


def test_watchdog_trips_on_signal_limit(tmp_path):
    # Hw swings +/- 1 around 0: a limit of 0.5 trips as soon as the oscillator runs.
    plan_path = write_plan(
        tmp_path,
        stop={"min_gain_margin_db": 1.0, "min_phase_margin_deg": 20,
              "watchdogs": [{"signal": "sVcAesHw_X_ThrTar", "min": -0.5, "max": 0.5}]},
    )
    outcome = dry_run(load_plan(plan_path), tmp_path / "out")
    assert outcome.exit_status == 3 and outcome.safe_state_ok
    doc = json.loads(outcome.results_path.read_text())
    assert doc["stop_reason"].startswith("watchdog: sVcAesHw_X_ThrTar")
    assert doc["calibration_final"]["cVcAesCo_X_OscrAmp"] == 0.0
    assert doc["calibration_final"] == doc["calibration_initial"]


def test_bad_sim_section_is_bad_input(tmp_path, capsys):
    plan_path = write_plan(tmp_path, sim={"model": "loop", "noize": {"hw": 0.1}})
    assert main(["dry-run", str(plan_path), "--out", str(tmp_path / "out"), "--plain"]) == 2
    err = capsys.readouterr().err
    assert "plan.yaml" in err and "noize" in err and "Traceback" not in err
    assert not (tmp_path / "out" / "results.json").exists()


def test_run_refuses_a_dry_run_only_plan(tmp_path, capsys):
    assert main(["run", str(PLANS / "loop-short.yaml"), "--out", str(tmp_path)]) == 2
    assert "dry-run" in capsys.readouterr().err


def test_margin_errors_are_small_against_truth(tmp_path):
    """Phase margin where the 0 dB crossing is bracketed by close points."""
    plan_path = write_plan(
        tmp_path,
        tunings=[{"name": "K=2", "calibration": {"loop_gain": 2.0}}],
        frequencies={"periods_s": [0.5, 0.4, 0.35, 0.3, 0.25, 0.22, 0.2], "amplitude": 1.0,
                     "settle": {"min_periods": 5, "max_periods": 40,
                                "ci_gain_db": 0.3, "ci_phase_deg": 2.0}},
    )
    outcome = dry_run(load_plan(plan_path), tmp_path / "out")
    assert outcome.status == "completed"
    tuning = json.loads(outcome.results_path.read_text())["tunings"][0]
    est, truth = tuning["margins"], tuning["truth"]["margins"]
    assert math.isclose(est["gm_db"], truth["gm_db"], abs_tol=0.5)
    assert math.isclose(est["pm_deg"], truth["pm_deg"], abs_tol=2.0)
    assert math.isclose(est["omega_pc_rad_s"], truth["omega_pc_rad_s"], rel_tol=0.03)


class _StopBenchAfterFirstPoint:
    """Observer that kills the simulated ECU (it stops answering) after one point."""

    def __init__(self, benches):
        self.benches = benches

    def __getattr__(self, name):  # every other hook: nothing
        return lambda *args, **kwargs: None

    def point_done(self, tuning_index, point_index, point, margins):
        self.benches[0].stop()


def test_ecu_that_stops_answering_fails_loudly(tmp_path, monkeypatch):
    import sim.bench

    benches = []

    class RecordingBench(sim.bench.SimulatedBench):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            benches.append(self)

    monkeypatch.setattr(sim.bench, "SimulatedBench", RecordingBench)
    plan_path = write_plan(tmp_path, ecu={
        "transport": {"type": "can", "interface": "virtual", "channel": "unused"},
        "a2l": "sim", "timeout_s": 0.3, "connect_retries": 0})
    outcome = dry_run(load_plan(plan_path), tmp_path / "out",
                      observer=_StopBenchAfterFirstPoint(benches))
    assert outcome.status == "failed" and outcome.exit_status == 1
    assert not outcome.safe_state_ok  # nobody can verify a dead ECU: the operator is told
    doc = json.loads(outcome.results_path.read_text())
    assert doc["status"] == "failed"
    assert "no answer from the ECU" in doc["stop_reason"] or "no DAQ" in doc["stop_reason"]
    assert len(doc["tunings"][0]["points"]) == 1  # what was measured is kept
    MDF(outcome.recording_path)  # and the recording is closed and valid
