"""A dry run's describing-function truth where the sweep chooses the amplitudes: computed at each
measured point's frequency and amplitude, written into results.json after the sweep."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from report_support import short_plan

from benchctl.plan import load_plan
from benchctl.sweep.dry_run_truth import MODE_MEASURED, MODE_PLAN, describing_function_mode
from benchctl.sweep.wiring import dry_run

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize(("config", "mode"), [
    ("static-waves-2.yaml", MODE_PLAN), ("static-waves-2-auto.yaml", MODE_MEASURED),
])
def test_the_describing_function_is_taken_at_the_measured_points_when_the_sweep_chooses(
        config: str, mode: str) -> None:
    assert describing_function_mode(load_plan(CONFIGS / config)) == mode


def test_an_amplitude_controlled_dry_run_reports_the_truth_at_each_points_amplitude(tmp_path: Path) -> None:
    path = short_plan(tmp_path, periods_s=(0.5, 0.3, 0.2))
    plan = yaml.safe_load(path.read_text())
    # K = 0.5 and 1 (GM 16 and 10 dB): K = 2 rings near its -180 deg crossing and the instability
    # detector, not what this test is about, sometimes stops it
    plan["tunings"] = [{"name": "K=0.5", "calibration": {"loop_gain": 0.5}},
                       {"name": "K=1", "calibration": {"loop_gain": 1.0}}]
    plan["frequencies"]["amplitude"] = {"min": 0.3, "max": 2.0, "start": 1.0}
    plan["frequencies"]["response"] = {"signal": "hw", "max": 1.2}
    plan["frequencies"]["refine"] = False
    path.write_text(yaml.safe_dump(plan, sort_keys=False))
    outcome = dry_run(load_plan(path), tmp_path / "run", speed=1000.0)
    assert outcome.status == "completed", outcome.stop_reason
    document = json.loads((tmp_path / "run" / "results.json").read_text())
    used: set[float] = set()
    for tuning in document["tunings"]:
        truth = tuning["truth"]
        df = truth["describing_function"]
        assert df["amplitude_source"] == "measured points"
        measured = sorted((p["omega_rad_s"], p["amplitude"]) for p in tuning["points"])
        assert [(p["omega_rad_s"], p["amplitude"]) for p in df["points"]] == measured  # exact: the same numbers
        used |= {a for _, a in measured}
        # the loop model is linear: its describing function at any amplitude is the linear truth
        linear = {round(p["omega_rad_s"], 9): p for p in truth["points"]}
        for point in df["points"]:
            if round(point["omega_rad_s"], 9) in linear:
                assert point["gain_db"] == pytest.approx(linear[round(point["omega_rad_s"], 9)]["gain_db"], abs=0.02)
        assert df["margins"]["gm_db"] == pytest.approx(truth["margins"]["gm_db"], abs=0.05)
        assert df["margins"]["gm_amplitude"] is not None
    assert len(used) > 1  # the amplitudes did differ: the truth followed them
    # the plot and the report are drawn once, after the truth is in results.json: both show it
    report = (tmp_path / "run" / "report.html").read_text()
    assert "truth (DF)" in report
    assert (tmp_path / "run" / "bode.png").stat().st_mtime_ns >= (tmp_path / "run" / "results.json").stat().st_mtime_ns


def test_the_mode_is_the_simulators_amplitude_source() -> None:
    from sim.truth_service import AMPLITUDE_FROM_PLAN, AMPLITUDE_FROM_POINTS

    assert (MODE_PLAN, MODE_MEASURED) == (AMPLITUDE_FROM_PLAN, AMPLITUDE_FROM_POINTS)
