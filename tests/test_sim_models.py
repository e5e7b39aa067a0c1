"""Tests of the plant models: the throttle loop's Table 6 shape, its nonlinearities, the loop model."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import linalg, signal

from sim.config import SimConfig
from sim.ecu import CH, SimulatedEcu
from sim.models import model_class
from sim.models.base import DelayLine
from sim.models.loop import discretise_zoh_delay
from sim.models.throttle import ThrottleModel

TABLE4 = {
    "cVcAesCt_B_ThrCtrlFbSel": 1.0,
    "cVcAesCt_tc_ImcCorrnCyl": 0.05,
    "cVcAesMo_t_CylPresPredAdj": 0.03,
    "tVcAesCt_Z_ThrCtrlDEst": 0.0,
    "tVcAesMo_rt_MafCorrnDynLvl": 1.0,
}
P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"
TABLE6_P = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 2.0, 2.1)
BAND_RAD_S = (2 * math.pi / 5.0, 2 * math.pi / 0.2)  # the thesis's periods 5 s ... 0.2 s


def _truth(p_gain: float, **calibration: float):
    ecu = SimulatedEcu(SimConfig.from_mapping({"calibration": {**TABLE4, P_GAIN: p_gain, **calibration}}))
    return ecu.truth()


@pytest.fixture(scope="module")
def table6():
    return {p: _truth(p) for p in TABLE6_P}


@pytest.mark.parametrize(
    ("p_gain", "low_db", "high_db"),
    [(0.2, 16.0, 26.0), (1.0, 6.0, 16.0), (2.0, 0.0, 4.0), (2.1, 0.0, 4.0)],
)
def test_table6_gain_margins(table6, p_gain, low_db, high_db):
    truth = table6[p_gain]
    assert low_db < truth.gm_db < high_db
    assert truth.stable


def test_gain_margin_falls_as_p_grows(table6):
    margins = [table6[p].gm_db for p in TABLE6_P]
    assert all(a > b for a, b in zip(margins, margins[1:])), margins


@pytest.mark.parametrize("p_gain", TABLE6_P)
def test_crossovers_inside_the_thesis_band_and_phase_margin(table6, p_gain):
    truth = table6[p_gain]
    low, high = BAND_RAD_S
    assert low < truth.omega_gc_rad_s < high
    assert low < truth.omega_pc_rad_s < high
    assert 45.0 <= truth.pm_deg <= 90.0


def test_unstable_for_some_p_between_2_1_and_3():
    low, high = 2.1, 3.0
    assert _truth(low).stable and not _truth(high).stable
    for _ in range(6):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if _truth(mid).stable else (low, mid)
    assert 2.1 < low < 3.0


def test_boot_calibration_is_stable_with_margins():
    truth = SimulatedEcu().truth()
    assert truth.stable
    assert truth.gm_db > 6.0 and truth.pm_deg > 45.0


@pytest.mark.parametrize(
    ("calibration", "effect"),
    [
        ({"cVcAesCt_B_ThrCtrlFbSel": 0.0}, "p_ignored"),
        ({"tVcAesMo_rt_MafCorrnDynLvl": 0.5}, "more_margin"),
        ({"cVcAesCt_tc_ImcCorrnCyl": 0.0, "cVcAesMo_t_CylPresPredAdj": 0.0}, "more_margin"),
        ({"tVcAesCt_Z_ThrCtrlDEst": 1.0}, "changed"),
    ],
)
@pytest.mark.parametrize("p_gain", [0.2, 1.0, 2.0])
def test_calibrations_act_on_the_loop(calibration, effect, p_gain):
    reference = _truth(p_gain)
    truth = _truth(p_gain, **calibration)
    if effect == "p_ignored":
        assert truth.gm_db == pytest.approx(_truth(2.0 * p_gain + 0.5, **calibration).gm_db)
    elif effect == "more_margin":  # the thesis: the Table 4 delays make the loop less robust
        assert truth.gm_db > reference.gm_db + 0.3
    else:
        omega = [1.0, 10.0, 20.0]
        assert np.max(np.abs(truth.at(omega) - reference.at(omega))) > 1e-2


@pytest.mark.parametrize("p_gain", [1.0, 2.0])
def test_reference_delay_moves_the_phase_crossover_down(p_gain):
    reference = _truth(p_gain)
    delayed = _truth(p_gain, cVcAesMo_t_CylPresPredAdj=0.1)
    assert delayed.omega_pc_rad_s < 0.85 * reference.omega_pc_rad_s
    above = reference.omega_rad_s > 5.0
    assert np.all(delayed.phase_deg[above] < reference.phase_deg[above])


def _quiet_config(**nonlinear) -> SimConfig:
    base = SimConfig.from_mapping({"calibration": TABLE4})
    return base.replace(
        noise=dataclasses.replace(base.noise, scale=0.0),
        nonlinear=dataclasses.replace(base.nonlinear, **nonlinear),
    )


def test_operating_point_and_control_signal_sum():
    ecu = SimulatedEcu(_quiet_config(enabled=False))
    ecu.run(2.0)
    mem = ecu.memory
    assert mem.get(CH) == pytest.approx(19.0, abs=1e-4)
    assert mem.get("rVcAesMo_m_CylMeas") == pytest.approx(255.0, abs=1e-3)
    thr_ctrl = mem.get("sVcAesCt_m_ThrCtrl")
    assert thr_ctrl == pytest.approx(mem.get("sVcAesCt_m_ThrTar") + mem.get("rVcAesCt_m_ImcCorrnCylSm"), abs=1e-3)
    assert mem.get(CH) == pytest.approx(thr_ctrl / 14.0 + 2.5, abs=1e-4)  # inverse throttle model
    assert mem.get("rVcAesCt_m_ImcCorrnCylSm") == pytest.approx(14.0 * 16.5 - 255.0, abs=1e-3)


def _servo_step(config: SimConfig, start_pct: float, target_pct: float) -> int:
    """Ticks until the servo covers half of a step (after settling at ``start_pct``)."""
    model = ThrottleModel(config)
    for _ in range(3000):
        model.fast_task(start_pct)
    for tick in range(1, 1000):
        model.fast_task(target_pct)
        if (model.fast_outputs()[0] - start_pct) / (target_pct - start_pct) >= 0.5:
            return tick
    raise AssertionError("servo did not move")


@pytest.mark.parametrize(("asymmetry", "opens_faster"), [(1.0, True), (0.0, False)])
def test_throttle_opens_faster_than_it_closes(asymmetry, opens_faster):
    config = _quiet_config(asymmetry=asymmetry, friction=0.0)
    opening = _servo_step(config, 19.0, 23.0)
    closing = _servo_step(config, 23.0, 19.0)
    if opens_faster:
        assert opening < closing
    else:
        assert abs(opening - closing) <= 1


@pytest.mark.parametrize(("limp_home", "target_pct"), [(0.0, 19.0), (1.0, 19.0), (2.0, 19.0), (1.0, 5.0)])
def test_limp_home_preload_sets_holding_voltage(limp_home, target_pct):
    config = _quiet_config(limp_home=limp_home)
    params = config.throttle
    model = ThrottleModel(config)
    for _ in range(5000):
        model.fast_task(target_pct)
    angle, _raw, voltage = model.fast_outputs()
    assert angle == pytest.approx(target_pct, abs=0.05)
    q = target_pct - params.limp_home_pct
    expected_v = (params.spring_rate_per_s2 * q + math.copysign(params.preload_pct_s2 * limp_home, q))
    assert voltage == pytest.approx(expected_v / params.motor_gain_pct_s2_per_v, abs=2e-3)


@pytest.mark.parametrize(("friction", "sticks"), [(1.0, True), (0.0, False)])
def test_friction_makes_the_valve_stick(friction, sticks):
    model = ThrottleModel(_quiet_config(friction=friction, asymmetry=0.0))
    angles = []
    for tick in range(3000):
        model.fast_task(19.0 + 0.01 * math.sin(2 * math.pi * tick / 1000.0))
        angles.append(model.fast_outputs()[0])
    repeats = sum(1 for a, b in zip(angles[1000:], angles[1001:]) if a == b)
    assert (repeats > 100) == sticks


def _measured_gain_phase(ecu: SimulatedEcu, period_s: float) -> complex:
    mem = ecu.memory
    mem.set("cVcAesCo_X_OscrAmp", 1.0)
    mem.set("cVcAesCo_t_OscrPerd", period_s)
    mem.set("cVcAesCo_B_OscrEna", 1)
    ecu.run(8.0)
    n = int(round(3 * period_s / 0.01))
    hw, ch = np.empty(n), np.empty(n)
    i = 0
    while i < n:
        if 0 in ecu.step():
            hw[i], ch[i] = ecu.hw, ecu.ch
            i += 1
    basis = np.exp(-2j * math.pi * np.arange(n) * 0.01 / period_s)
    return -np.sum((ch - ch.mean()) * basis) / np.sum((hw - hw.mean()) * basis)


@pytest.mark.parametrize("period_s", [4.0, 0.3])
def test_nonlinear_loop_stays_near_its_linearisation(period_s):
    ecu = SimulatedEcu(_quiet_config())
    expected = ecu.truth().at(2 * math.pi / period_s)[0]
    measured = _measured_gain_phase(ecu, period_s)
    gain_err_db = 20 * math.log10(abs(measured) / abs(expected))
    phase_err_deg = math.degrees(math.remainder(np.angle(measured) - np.angle(expected), 2 * math.pi))
    assert abs(gain_err_db) < 2.0 and abs(phase_err_deg) < 15.0
    assert abs(gain_err_db) > 1e-3 or abs(phase_err_deg) > 1e-2  # the nonlinearities are active


@pytest.mark.parametrize(("scale", "expected_std"), [(1.0, 0.5), (2.0, 1.0), (0.0, 0.0)])
def test_air_charge_noise_is_configured(scale, expected_std):
    base = SimConfig.from_mapping({"seed": 11, "noise": {"scale": scale}})
    ecu = SimulatedEcu(base.replace(nonlinear=dataclasses.replace(base.nonlinear, enabled=False)))
    samples = []
    for _ in range(4000):
        if 0 in ecu.step():
            samples.append(ecu.memory.get("rVcAesMo_m_CylMeas"))
    std = float(np.std(samples))
    assert std == pytest.approx(expected_std, rel=0.2, abs=2e-3)


@pytest.mark.parametrize(
    ("num", "den", "delay_s"),
    [([1.0, 1.5], [0.0024, 0.11, 1.0, 0.0], 0.0437), ([4.0], [0.5, 1.0], 0.015), ([3.0], [1.0, 2.0, 5.0], 0.0)],
)
def test_zoh_fractional_delay_is_exact(num, den, delay_s):
    period_s, fine = 0.01, 400
    system = discretise_zoh_delay(num, den, delay_s, period_s)
    rng = np.random.default_rng(3)
    u = rng.normal(size=60)
    # reference: ZOH on a fine grid with the delay as whole fine samples
    h = period_s / fine
    a, b, c, _ = signal.tf2ss(num, den)
    n = a.shape[0]
    block = np.zeros((n + 1, n + 1))
    block[:n, :n], block[:n, n] = a * h, b[:, 0] * h
    e = linalg.expm(block)
    phi, gamma = e[:n, :n], e[:n, n]
    lag = int(round(delay_s / h))
    u_fine = np.concatenate([np.zeros(lag), np.repeat(u, fine)])
    x = np.zeros(n)
    expected = []
    for k, value in enumerate(u_fine[: len(u) * fine]):
        if k % fine == 0:
            expected.append(float(c[0] @ x))
        x = phi @ x + gamma * value
    # the model's discretisation
    x_d = [0.0] * system.order
    u_prev = 0.0
    line = DelayLine(system.whole_delay_samples)
    line.delay = system.whole_delay_samples
    got = []
    for value in u:
        got.append(sum(ci * xi for ci, xi in zip(system.c, x_d)))
        u_k = line.push(value)
        x_d = [sum(p * xi for p, xi in zip(row, x_d)) + g0 * u_k + g1 * u_prev
               for row, g0, g1 in zip(system.phi, system.gamma0, system.gamma1)]
        u_prev = u_k
    assert np.allclose(got, expected, atol=1e-9 * max(1.0, np.max(np.abs(expected))))


def test_loop_gain_calibration_scales_the_loop():
    ecu = SimulatedEcu(SimConfig.from_mapping({"model": "loop"}))
    base = ecu.truth([1.0, 10.0]).at([1.0, 10.0])
    ecu.memory.set("loop_gain", 2.5)
    assert np.allclose(ecu.truth().at([1.0, 10.0]), 2.5 * base)


@pytest.mark.parametrize(("capacity", "delay", "pushes"), [(5, 0, [1, 2]), (5, 3, [1, 2, 3, 4, 5]), (2, 2, [7, 8, 9])])
def test_delay_line(capacity, delay, pushes):
    line = DelayLine(capacity, initial=-1.0)
    line.delay = delay
    out = [line.push(v) for v in pushes]
    expected = [-1.0] * delay + list(pushes)
    assert out == expected[: len(pushes)]
    state = line.get_state()
    assert len(state) == delay
    other = DelayLine(capacity)
    other.delay = delay
    other.set_state(state)
    assert [other.push(0.0) for _ in range(delay)] == [line.push(0.0) for _ in range(delay)]


def test_model_table():
    assert model_class("throttle") is ThrottleModel
    with pytest.raises(KeyError, match="throttle, loop"):
        model_class("pendulum")
