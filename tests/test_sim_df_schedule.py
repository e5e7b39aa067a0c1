"""The describing-function truth at the measured points' own amplitudes: the amplitude schedule,
the evaluator along it, and what the truth service reports (and computes in its worker)."""

from __future__ import annotations

import math

import pytest

from sim.config import SimConfig
from sim.describing_function import DescribingFunction
from sim.df_schedule import AmplitudeSchedule, ScheduledDescribingFunction
from sim.ecu import SimulatedEcu
from sim.truth import DiscreteLoop
from sim.truth_service import (
    AMPLITUDE_FROM_PLAN,
    AMPLITUDE_FROM_POINTS,
    TruthService,
    compute_measured_df,
    compute_truths,
    expected_calibrations,
)

SETUP = {"cVcAesCt_B_ThrCtrlFbSel": 1, "cVcAesCt_tc_ImcCorrnCyl": 0.05, "cVcAesMo_t_CylPresPredAdj": 0.03,
         "tVcAesCt_Z_ThrCtrlDEst": 0, "tVcAesMo_rt_MafCorrnDynLvl": 1}
P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"
# P = 2.1 on the throttle model: the -180 deg crossing near 20.3 rad/s, the 0 dB one near 1.4
OMEGAS = (1.3, 1.5, 18.9, 20.2, 21.7)


def _calibration(p_gain: float) -> dict[str, float]:
    (calibration,) = expected_calibrations(SimConfig.default(), [{**SETUP, P_GAIN: p_gain}])
    return calibration


@pytest.mark.parametrize(("omega", "expected"), [
    (0.5, 2.0),                        # below the lowest point: its amplitude
    (1.0, 2.0),
    (2.0, 1.5),                        # the geometric midpoint of 1 and 4: halfway
    (4.0, 1.0),
    (100.0, 1.0),                      # above the highest: its amplitude
])
def test_the_schedule_interpolates_in_log_frequency_and_holds_outside(omega: float, expected: float) -> None:
    schedule = AmplitudeSchedule.from_points([4.0, 1.0], [1.0, 2.0])
    assert schedule.at(omega) == pytest.approx(expected)


def test_points_at_one_frequency_count_once_with_their_mean_amplitude() -> None:
    schedule = AmplitudeSchedule.from_points([3.0, 1.0, 3.0], [0.5, 1.0, 1.5])
    assert schedule.omega_rad_s == (1.0, 3.0) and schedule.amplitude == (1.0, 1.0)
    assert schedule.constant == 1.0
    assert AmplitudeSchedule.from_points([1.0, 2.0], [1.0, 0.5]).constant is None


@pytest.mark.parametrize(("omegas", "amplitudes"), [
    ([], []), ([1.0], [1.0, 2.0]), ([0.0], [1.0]), ([1.0], [-1.0]), ([math.nan], [1.0]), ([1.0], [math.inf]),
])
def test_the_schedule_refuses(omegas: list[float], amplitudes: list[float]) -> None:
    with pytest.raises(ValueError):
        AmplitudeSchedule.from_points(omegas, amplitudes)


def test_each_point_is_the_describing_function_at_its_own_amplitude() -> None:
    config = SimConfig.default()
    calibration = _calibration(2.1)
    omegas, amplitudes = (1.3, 18.9), (2.0, 0.3)
    scheduled = ScheduledDescribingFunction(config, calibration, AmplitudeSchedule.from_points(omegas, amplitudes),
                                            loop=_loop(config, calibration))
    for omega, amplitude in zip(omegas, amplitudes):
        alone = DescribingFunction(config, calibration, amplitude).response(omega).response
        assert scheduled.response(omega).response == alone
        other = DescribingFunction(config, calibration, 1.0).response(omega).response
        assert abs(other / alone - 1.0) > 1e-3  # the amplitude matters here: the test could fail


def _loop(config: SimConfig, calibration: dict[str, float]) -> DiscreteLoop:
    ecu = SimulatedEcu(config)
    for name, value in calibration.items():
        ecu.memory.set(name, value)
    return ecu.linear_loop()


def test_the_measured_truth_names_each_points_amplitude_and_each_crossings() -> None:
    config = SimConfig.default()
    calibration = _calibration(2.1)
    amplitudes = (2.0, 1.0, 0.6, 0.45, 0.3)
    with TruthService(config, None, (), workers=1) as service:
        future = service.submit_measured(calibration, OMEGAS, amplitudes)
        served = service.measured(future, calibration, OMEGAS, amplitudes)
    here = compute_measured_df(config, calibration, OMEGAS, amplitudes)
    assert served == here  # the worker computes what this thread would
    assert here["amplitude"] is None and here["amplitude_source"] == AMPLITUDE_FROM_POINTS
    assert [(p["omega_rad_s"], p["amplitude"]) for p in here["points"]] == list(zip(OMEGAS, amplitudes))
    margins = here["margins"]
    assert 20.2 < margins["omega_pc_rad_s"] < 21.7 and 0.3 < margins["gm_amplitude"] < 0.45
    assert 1.3 < margins["omega_gc_rad_s"] < 1.5 and 1.0 < margins["pm_amplitude"] < 2.0


def test_at_one_amplitude_it_is_the_plans_describing_function_truth() -> None:
    config = SimConfig.default()
    calibration = _calibration(2.1)
    measured = compute_measured_df(config, calibration, OMEGAS, (1.0,) * len(OMEGAS))
    planned = compute_truths(config, calibration, 1.0, OMEGAS).describing_function
    assert planned is not None and planned["amplitude_source"] == AMPLITUDE_FROM_PLAN
    assert measured["amplitude"] == planned["amplitude"] == 1.0
    assert measured["points"] == planned["points"]
    assert measured["margins"] == planned["margins"]
