"""Tests of sim.truth: the exact loop response against time-domain runs, python-control, invariants."""

from __future__ import annotations

import dataclasses
import math
import struct

import control
import numpy as np
import pytest

from sim.config import SimConfig
from sim.ecu import CH, HW, OSC_AMPLITUDE_CAL, OSC_ENABLE_CAL, OSC_PERIOD_CAL, SimulatedEcu
from sim.truth import DiscreteLoop, truth_from_loop

TABLE4 = {
    "cVcAesCt_B_ThrCtrlFbSel": 1.0,
    "cVcAesCt_tc_ImcCorrnCyl": 0.05,
    "cVcAesMo_t_CylPresPredAdj": 0.03,
    "tVcAesCt_Z_ThrCtrlDEst": 0.0,
    "tVcAesMo_rt_MafCorrnDynLvl": 1.0,
}
P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"


def _linear_config(mapping: dict) -> SimConfig:
    cfg = SimConfig.from_mapping(mapping)
    return cfg.replace(
        noise=dataclasses.replace(cfg.noise, scale=0.0),
        nonlinear=dataclasses.replace(cfg.nonlinear, enabled=False),
    )


def _settle_s(ecu: SimulatedEcu) -> float:
    """Time for the closed loop's slowest mode to decay by e^-12."""
    radius = ecu.truth().spectral_radius
    return 12.0 * ecu.config.task_period_s / -math.log(radius)


def _measure(ecu: SimulatedEcu, period_s: float, amplitude: float, periods: int) -> complex:
    """Run the ECU with the oscillator on, let it settle, return -Ch/Hw from whole periods."""
    settle_s = _settle_s(ecu)
    mem = ecu.memory
    mem.write(mem.symbol(OSC_AMPLITUDE_CAL).address, struct.pack("<f", amplitude))
    mem.write(mem.symbol(OSC_PERIOD_CAL).address, struct.pack("<f", period_s))
    mem.write(mem.symbol(OSC_ENABLE_CAL).address, b"\x01")
    ecu.run(settle_s)
    n = int(round(periods * period_s / ecu.config.task_period_s))
    hw, ch = np.empty(n), np.empty(n)
    i = 0
    while i < n:
        if 0 in ecu.step():
            hw[i], ch[i] = mem.get(HW), mem.get(CH)
            i += 1
    omega = 2.0 * math.pi / period_s
    t = np.arange(n) * ecu.config.task_period_s
    basis = np.exp(-1j * omega * t)
    return -(np.sum((ch - ch.mean()) * basis)) / np.sum((hw - hw.mean()) * basis)


def _compare(measured: complex, expected: complex) -> tuple[float, float]:
    gain_err_db = 20.0 * math.log10(abs(measured) / abs(expected))
    phase_err_deg = math.degrees(math.remainder(np.angle(measured) - np.angle(expected), 2 * math.pi))
    return gain_err_db, phase_err_deg


@pytest.mark.parametrize(
    ("p_gain", "period_s"),
    [(0.2, 5.0), (0.2, 1.0), (0.2, 0.3), (1.0, 4.0), (1.0, 0.5), (1.0, 0.23), (2.0, 5.0), (2.0, 0.3), (2.0, 0.2)],
)
def test_throttle_truth_matches_time_domain(p_gain, period_s):
    ecu = SimulatedEcu(_linear_config({"calibration": {**TABLE4, P_GAIN: p_gain}}))
    truth = ecu.truth()
    measured = _measure(ecu, period_s, 1.0, periods=1 if period_s > 2 else 3)
    gain_err_db, phase_err_deg = _compare(measured, truth.at(2 * math.pi / period_s)[0])
    assert abs(gain_err_db) < 0.05
    assert abs(phase_err_deg) < 0.5


LOOPS = [
    {"num": [1.0, 1.5], "den": [0.0024, 0.11, 1.0, 0.0], "delay_s": 0.04},
    {"num": [1.0, 1.5], "den": [0.0024, 0.11, 1.0, 0.0], "delay_s": 0.0437},  # fractional delay
    {"num": [4.0], "den": [0.5, 1.0], "delay_s": 0.1},
    {"num": [20.0], "den": [0.02, 0.3, 1.0], "delay_s": 0.0},
]


@pytest.mark.parametrize("loop", LOOPS)
@pytest.mark.parametrize("period_s", [5.0, 0.5, 0.1])
def test_loop_truth_matches_time_domain(loop, period_s):
    ecu = SimulatedEcu(_linear_config({"model": "loop", "loop": loop, "calibration": {"loop_gain": 0.7}}))
    truth = ecu.truth()
    measured = _measure(ecu, period_s, 1.0, periods=1 if period_s > 2 else 3)
    gain_err_db, phase_err_deg = _compare(measured, truth.at(2 * math.pi / period_s)[0])
    assert abs(gain_err_db) < 0.05
    assert abs(phase_err_deg) < 0.5


@pytest.mark.parametrize("loop", LOOPS)
def test_loop_truth_close_to_continuous_at_low_frequency(loop):
    ecu = SimulatedEcu(_linear_config({"model": "loop", "loop": loop}))
    omega = np.array([0.05, 0.2, 0.5, 1.0, 2.0])
    truth = ecu.truth(omega)
    continuous = control.tf(loop["num"], loop["den"])(1j * omega) * np.exp(-1j * omega * loop["delay_s"])
    zoh = np.exp(-1j * omega * ecu.config.task_period_s / 2.0)  # the hold's half-sample lag
    ratio = truth.at(omega) / (continuous * zoh)
    assert np.max(np.abs(20 * np.log10(np.abs(ratio)))) < 0.02
    assert np.max(np.abs(np.degrees(np.angle(ratio)))) < 0.2


@pytest.mark.filterwarnings("ignore:stability_margins")
@pytest.mark.parametrize(
    ("num", "den", "delay_samples", "gain"),
    [
        ([1.0, 1.5], [0.0024, 0.11, 1.0, 0.0], 4, 1.0),
        ([1.0, 1.5], [0.0024, 0.11, 1.0, 0.0], 4, 3.0),
        ([4.0], [0.5, 1.0], 10, 1.0),
        ([1.0], [1.0, 0.0], 7, 2.0),
    ],
)
def test_loop_margins_match_python_control(num, den, delay_samples, gain):
    period_s = 0.01
    ecu = SimulatedEcu(
        _linear_config({"model": "loop", "loop": {"num": num, "den": den, "delay_s": delay_samples * period_s},
                        "calibration": {"loop_gain": gain}})
    )
    truth = ecu.truth()
    z = control.tf([1.0, 0.0], [1.0], period_s)
    reference = gain * control.c2d(control.tf(num, den), period_s, "zoh") * (1 / z) ** delay_samples
    gm, pm, _sm, wpc, wgc, _wms = control.stability_margins(reference, returnall=True)
    gm, wpc = np.atleast_1d(gm), np.atleast_1d(wpc)
    gm, wpc = gm[wpc > 1e-9], wpc[wpc > 1e-9]  # python-control reports the integrator's w = 0
    if gm.size:
        i = int(np.argmin(gm))
        assert truth.gm == pytest.approx(gm[i], rel=1e-4)
        assert truth.omega_pc_rad_s == pytest.approx(wpc[i], rel=1e-4)
    pm, wgc = np.atleast_1d(pm), np.atleast_1d(wgc)
    j = int(np.argmin(pm))
    assert truth.pm_deg == pytest.approx(pm[j], abs=1e-3)
    assert truth.omega_gc_rad_s == pytest.approx(wgc[j], rel=1e-4)
    closed = control.feedback(reference, 1)
    assert truth.stable == bool(np.all(np.abs(control.poles(closed)) < 1.0))


@pytest.mark.parametrize("model", ["throttle", "loop"])
def test_truth_invariants(model):
    ecu = SimulatedEcu(SimConfig.from_mapping({"model": model, "calibration": TABLE4 if model == "throttle" else {}}))
    truth = ecu.truth()
    assert truth.omega_rad_s[-1] < math.pi / 0.01
    assert -270.0 < truth.phase_deg[0] <= 90.0
    fine = np.union1d(np.logspace(-3, math.log10(truth.omega_rad_s[-1]), 20000), truth.omega_rad_s)
    unwrapped = np.degrees(np.unwrap(np.angle(truth.at(fine))))
    unwrapped -= 360.0 * math.ceil((unwrapped[0] - 90.0) / 360.0)
    assert np.allclose(unwrapped[np.isin(fine, truth.omega_rad_s)], truth.phase_deg, atol=1e-6)
    assert abs(abs(truth.at(truth.omega_pc_rad_s)[0]) * truth.gm - 1.0) < 1e-6
    pc_phase = math.degrees(np.angle(truth.at(truth.omega_pc_rad_s)[0]))
    assert abs(abs(pc_phase) - 180.0) < 1e-4
    assert abs(abs(truth.at(truth.omega_gc_rad_s)[0]) - 1.0) < 1e-6
    assert truth.gm_db == pytest.approx(20 * math.log10(truth.gm))
    values = truth.at(truth.omega_rad_s)
    assert np.allclose(20 * np.log10(np.abs(values)), truth.gain_db)
    assert truth.modulus_margin <= np.min(np.abs(1 + values)) + 1e-12
    assert truth.omega_pc_rad_s in truth.phase_crossings_rad_s
    assert truth.omega_gc_rad_s in truth.gain_crossings_rad_s
    assert truth.stable and truth.spectral_radius < 1.0


def test_truth_to_dict_and_explicit_grid():
    ecu = SimulatedEcu()
    omega = [2 * math.pi / p for p in (5.0, 4.0, 0.5, 0.4, 0.3, 0.25, 0.23, 0.2)]
    data = ecu.truth(omega).to_dict()
    assert [round(p["omega_rad_s"], 9) for p in data["points"]] == [round(w, 9) for w in omega]
    assert set(data["points"][0]) == {"omega_rad_s", "gain_db", "phase_deg"}
    assert set(data["margins"]) == {"gm", "gm_db", "omega_pc_rad_s", "pm_deg", "omega_gc_rad_s", "modulus_margin"}
    assert all(isinstance(v, float) for v in data["margins"].values())


def test_truth_follows_current_calibration():
    ecu = SimulatedEcu(SimConfig.from_mapping({"calibration": TABLE4}))
    before = ecu.truth().gm_db
    ecu.memory.set(P_GAIN, 2.0)  # not yet used by a task: the truth already reflects it
    assert ecu.truth().gm_db < before - 3.0


def test_no_crossings_gives_infinite_margins():
    loop = DiscreteLoop(a=np.array([[0.5]]), b=np.array([[1.0]]), c=np.array([[0.1]]), d=np.zeros((1, 1)),
                        period_s=0.01)
    truth = truth_from_loop(loop)
    assert truth.gm == math.inf and math.isnan(truth.omega_pc_rad_s) or truth.gm > 1
    assert truth.pm_deg == math.inf and math.isnan(truth.omega_gc_rad_s)
    assert truth.to_dict()["margins"]["pm_deg"] is None
    assert truth.stable


@pytest.mark.parametrize("p_gain", [3.5, 5.0])
def test_unstable_truth_diverges_in_time(p_gain):
    ecu = SimulatedEcu(_linear_config({"calibration": {**TABLE4, P_GAIN: p_gain}}))
    assert not ecu.truth().stable
    mem = ecu.memory
    mem.set(OSC_AMPLITUDE_CAL, 0.1)
    mem.set(OSC_ENABLE_CAL, 1)
    ecu.run(0.2)
    mem.set(OSC_ENABLE_CAL, 0)
    ecu.run(1.0)
    early = abs(ecu.ch - 19.0)
    ecu.run(10.0)
    assert abs(ecu.ch - 19.0) > 20 * max(early, 1e-6)
