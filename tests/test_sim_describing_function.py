"""The describing-function truth: equals the linear truth on a linear plant, reproduces the ECU's own
noise-free run on the nonlinear one, and is served ahead of time by the truth service."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.config import SimConfig
from sim.describing_function import DescribingFunction, describing_function_truth
from sim.ecu import CH, HW, OSC_AMPLITUDE_CAL, OSC_ENABLE_CAL, OSC_PERIOD_CAL, SimulatedEcu
from sim.truth_service import TruthService, calibration_key, compute_truths, expected_calibrations

SETUP = {"cVcAesCt_B_ThrCtrlFbSel": 1, "cVcAesCt_tc_ImcCorrnCyl": 0.05, "cVcAesMo_t_CylPresPredAdj": 0.03,
         "tVcAesCt_Z_ThrCtrlDEst": 0, "tVcAesMo_rt_MafCorrnDynLvl": 1}
P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"
OMEGAS = 2 * math.pi / np.array([5.0, 4.0, 0.5, 0.3, 0.25, 0.2])


def _ecu(config: SimConfig, p_gain: float) -> SimulatedEcu:
    ecu = SimulatedEcu(config)
    for name, value in {**SETUP, P_GAIN: p_gain}.items():
        ecu.memory.set(name, value)
    return ecu


def test_on_the_linear_plant_it_is_the_linear_truth() -> None:
    config = SimConfig.from_mapping({"nonlinear": {"enabled": False}, "noise": {"scale": 0.0}})
    ecu = _ecu(config, 1.4)
    linear = ecu.truth(OMEGAS)
    df = describing_function_truth(config, ecu.calibration_values(), 1.0, OMEGAS, linear=linear)
    np.testing.assert_allclose(df.gain_db, linear.gain_db, atol=0.01)
    np.testing.assert_allclose(df.phase_deg, linear.phase_deg, atol=0.1)
    assert df.gm_db == pytest.approx(linear.gm_db, abs=0.02)
    assert df.omega_pc_rad_s == pytest.approx(linear.omega_pc_rad_s, rel=1e-3)
    assert df.pm_deg == pytest.approx(linear.pm_deg, abs=0.1)


def test_it_is_what_the_noise_free_ecu_does_at_that_amplitude() -> None:
    config = SimConfig.from_mapping({"noise": {"scale": 0.0}})
    period_s, amplitude = 0.3, 1.0
    ecu = _ecu(config, 2.1)
    df = DescribingFunction(config, ecu.calibration_values(), amplitude)
    expected = df.response(2 * math.pi / period_s)
    assert expected.converged
    for name, value in ((OSC_PERIOD_CAL, period_s), (OSC_AMPLITUDE_CAL, amplitude), (OSC_ENABLE_CAL, 1.0)):
        ecu.memory.set(name, value)
    ecu.run(30.0)  # the transient passes
    hw, ch = [], []
    for _ in range(round(20 * period_s / 0.01)):  # 20 whole periods of loop tasks
        ecu.run(0.01)
        hw.append(ecu.memory.get(HW))
        ch.append(ecu.memory.get(CH))
    t = np.arange(len(hw)) * 0.01
    basis = np.exp(-1j * 2 * math.pi / period_s * t)
    measured = -np.dot(ch, basis) / np.dot(hw, basis)  # whole periods: the DFT bin is the LS fit
    assert abs(measured / expected.response - 1.0) < 2e-3  # 0.02 dB, 0.1 deg (F32 rounding of Hw, Ch)


def test_nonlinear_response_differs_from_linear_near_the_phase_crossover() -> None:
    config = SimConfig.default()
    ecu = _ecu(config, 2.1)
    linear = ecu.truth(OMEGAS)
    df = describing_function_truth(config, ecu.calibration_values(), 1.0, OMEGAS, linear=linear)
    assert math.isfinite(df.gm_db) and 19.0 < df.omega_pc_rad_s < 22.0
    assert df.phase_crossings_rad_s == pytest.approx(linear.phase_crossings_rad_s[:1], rel=0.02)
    assert abs(df.gm_db - linear.gm_db) > 0.05  # friction and preload move it at 1 % amplitude
    assert set(df.to_dict()) == {"points", "margins", "stable"}


@pytest.mark.parametrize("amplitude", [0.0, -1.0])
def test_amplitude_must_be_positive(amplitude: float) -> None:
    with pytest.raises(ValueError, match="amplitude"):
        DescribingFunction(SimConfig.default(), SimulatedEcu().calibration_values(), amplitude)


def test_frequency_beyond_nyquist_is_refused() -> None:
    df = DescribingFunction(SimConfig.default(), SimulatedEcu().calibration_values(), 1.0)
    with pytest.raises(ValueError, match="omega"):
        df.response(math.pi / 0.01)


def test_expected_calibrations_match_what_the_ecu_holds_after_the_writes() -> None:
    config = SimConfig.default()
    steps = [dict(SETUP), {P_GAIN: 0.2}, {P_GAIN: 2.1}]
    expected = expected_calibrations(config, steps)
    ecu = SimulatedEcu(config)
    for step, want in zip(steps, expected):
        for name, value in step.items():
            ecu.memory.set(name, value)
        ecu.memory.set(OSC_AMPLITUDE_CAL, 0.5)  # the oscillator's calibrations are not part of the key
        assert calibration_key(ecu.calibration_values()) == calibration_key(want)


def test_the_service_serves_from_its_worker_what_the_thread_would_compute() -> None:
    config = SimConfig.default()
    omegas = OMEGAS[3:5]
    (calibration,) = expected_calibrations(config, [{**SETUP, P_GAIN: 1.0}])
    with TruthService(config, 1.0, omegas, workers=1) as service:
        service.prefetch([calibration])
        served = service.get(calibration)
        assert service.get(calibration) is served  # cached
    here = compute_truths(config, calibration, 1.0, omegas)
    assert served == here
    assert served.describing_function is not None and served.describing_function["amplitude"] == 1.0


def test_the_service_computes_here_when_its_worker_is_gone() -> None:
    config = SimConfig.default()
    (calibration,) = expected_calibrations(config, [{**SETUP, P_GAIN: 0.6}])
    with TruthService(config, None, (), workers=1) as service:
        service._worker._process.kill()  # type: ignore[union-attr]
        service._worker._process.wait()  # type: ignore[union-attr]
        service.prefetch([calibration])
        pair = service.get(calibration)
    assert pair.describing_function is None  # no amplitude: linear only
    assert pair.linear == compute_truths(config, calibration, None, ()).linear
