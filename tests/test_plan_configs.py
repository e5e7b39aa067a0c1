"""Every plan in configs/ is valid; the thesis plans say what the thesis did."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from benchctl.plan import load_plan

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
PLAN_KEYS = {"tunings", "frequencies", "signals", "oscillator"}


def _plan_files() -> list[Path]:
    """The YAML files in configs/ that are plans (simulator configs live there too)."""
    files = []
    for path in sorted(CONFIGS.glob("*.yaml")):
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
        if isinstance(data, dict) and PLAN_KEYS & set(data):
            files.append(path)
    return files


def test_the_three_example_plans_are_found():
    names = {path.name for path in _plan_files()}
    assert {"example-plan.yaml", "static-waves-2.yaml", "static-waves-2-fixed.yaml",
            "static-waves-2-auto.yaml"} <= names


@pytest.mark.parametrize("path", _plan_files(), ids=lambda p: p.name)
def test_every_plan_in_configs_is_valid(path):
    plan = load_plan(path)
    assert plan.tunings and (plan.frequencies.points or plan.frequencies.auto is not None)


THESIS_TABLE_4 = {
    "cVcAesCt_B_ThrCtrlFbSel": 1.0,
    "cVcAesCt_tc_ImcCorrnCyl": 0.05,
    "cVcAesMo_t_CylPresPredAdj": 0.03,
    "tVcAesCt_Z_ThrCtrlDEst": 0.0,
    "tVcAesMo_rt_MafCorrnDynLvl": 1.0,
}
THESIS_P = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 2.0, 2.1)
THESIS_PERIODS_S = (5.0, 4.0, 0.5, 0.4, 0.3, 0.25, 0.23, 0.2)


@pytest.mark.parametrize(
    ("name", "mode", "estimator"),
    [("static-waves-2.yaml", "adaptive", "default"), ("static-waves-2-fixed.yaml", "fixed", "thesis")],
)
def test_static_waves_2_is_the_thesis_experiment(name, mode, estimator):
    plan = load_plan(CONFIGS / name)
    assert plan.setup == THESIS_TABLE_4
    assert tuple(t.calibration["tVcAesCt_fac_ThrCtrlPCmp"] for t in plan.tunings) == THESIS_P
    assert all(set(t.calibration) == {"tVcAesCt_fac_ThrCtrlPCmp"} for t in plan.tunings)
    assert plan.frequencies.periods_s == THESIS_PERIODS_S
    assert set(plan.frequencies.amplitudes) == {1.0}
    assert (plan.settle.mode, plan.frequencies.estimator) == (mode, estimator)
    assert (plan.stop.min_gain_margin_db, plan.stop.min_phase_margin_deg) == (1.0, 30.0)
    assert plan.sim["model"] == "throttle" and plan.ecu is None and plan.dry_run_only
    assert plan.signals.recorded() == ("sVcAesHw_X_ThrTar", "sVcAesCh_X_ThrPosnTar", "sVcAesCo_Z_Oscr",
                                       "rVcAesCo_t_OscrPerd", "Scm_EfThrAngl", "nEng")
    if mode == "fixed":
        assert (plan.settle.settle_periods, plan.settle.measure_periods) == (3, 20)


def test_static_waves_2_auto_is_the_thesis_experiment_given_only_a_band():
    auto, static = load_plan(CONFIGS / "static-waves-2-auto.yaml"), load_plan(CONFIGS / "static-waves-2.yaml")
    assert auto.frequencies.periods_s == () and auto.frequencies.auto is not None
    band = auto.frequencies.auto
    assert band.lo_rad_s <= 2 * 3.14159265 / max(THESIS_PERIODS_S)
    assert band.hi_rad_s >= 2 * 3.14159265 / min(THESIS_PERIODS_S)
    for field in ("setup", "tunings", "stop", "signals", "oscillator"):
        assert getattr(auto, field) == getattr(static, field), field
    # the same settle rules, except that auto's points of 2 s and longer (measured from the
    # switch, the transient modelled) may stop after 2 periods
    assert dataclasses.replace(auto.settle, min_periods=static.settle.min_periods) == static.settle
    assert auto.settle.min_periods == 2 < static.settle.min_periods
    assert auto.frequencies.amplitude_range is not None and auto.frequencies.response.signal == "hw"


def test_example_plan_uses_every_section_and_validates_without_a2l():
    path = CONFIGS / "example-plan.yaml"
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert {"name", "description", "ecu", "signals", "oscillator", "setup", "tunings", "frequencies",
            "stop", "output"} <= set(data)
    plan = load_plan(path)
    assert plan.ecu.transport.interface == "vector" and plan.ecu.a2l is None
    names = {symbol.name for symbol in plan.ecu.symbols}
    assert set(plan.calibrations_written()) | set(plan.signals.recorded()) <= names
    assert not plan.dry_run_only
