"""Tests of sim.ecu and sim.oscillator: tasks, time, calibration semantics, oscillator, noise."""

from __future__ import annotations

import dataclasses
import math
import struct

import numpy as np
import pytest

from sim.config import SimConfig, SimConfigError
from sim.ecu import (
    CH,
    COUNTER_FAST,
    COUNTER_LOOP,
    HW,
    OSC,
    OSC_AMPLITUDE_CAL,
    OSC_ENABLE_CAL,
    OSC_PERIOD,
    OSC_PERIOD_CAL,
    SimulatedEcu,
)
from sim.memory import MemoryAccessError
from sim.oscillator import Oscillator

P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"


def _quiet(model: str = "throttle", **changes) -> SimConfig:
    base = SimConfig.from_mapping({"model": model})
    return base.replace(noise=dataclasses.replace(base.noise, scale=0.0), **changes)


def _write_f32(ecu: SimulatedEcu, name: str, value: float) -> None:
    ecu.memory.write(ecu.memory.symbol(name).address, struct.pack("<f", value))


def _start_oscillator(ecu: SimulatedEcu, amplitude: float, period_s: float) -> None:
    _write_f32(ecu, OSC_AMPLITUDE_CAL, amplitude)
    _write_f32(ecu, OSC_PERIOD_CAL, period_s)
    ecu.memory.write(ecu.memory.symbol(OSC_ENABLE_CAL).address, b"\x01")


@pytest.mark.parametrize("model", ["throttle", "loop"])
def test_events_and_time(model):
    ecu = SimulatedEcu(_quiet(model))
    assert [(e.channel, e.name, e.period_s) for e in ecu.events] == [(0, "10ms", 0.01), (1, "1ms", 0.001)]
    fired = [ecu.step() for _ in range(30)]
    assert fired[8] == (1,) and fired[9] == (0, 1) and fired[19] == (0, 1)
    assert sum(1 for f in fired if 0 in f) == 3
    assert ecu.timestamp_us == 30_000 and ecu.time_s == pytest.approx(0.03)
    assert ecu.memory.get(COUNTER_FAST) == 30 and ecu.memory.get(COUNTER_LOOP) == 3


def test_time_does_not_drift():
    ecu = SimulatedEcu(_quiet("loop"))
    ecu.run(100.0)
    assert ecu.timestamp_us == 100_000_000
    assert ecu.time_s == 100.0


def test_other_task_period():
    ecu = SimulatedEcu(_quiet("loop", task_period_s=0.02))
    assert ecu.events[0].name == "20ms"
    fired = [ecu.step() for _ in range(40)]
    assert [i + 1 for i, f in enumerate(fired) if 0 in f] == [20, 40]


def test_boot_state_is_an_equilibrium():
    ecu = SimulatedEcu(_quiet())
    ecu.run(5.0)
    assert ecu.memory.get(HW) == pytest.approx(19.0, abs=1e-3)
    assert ecu.memory.get(CH) == pytest.approx(19.0, abs=1e-3)
    assert ecu.memory.get("Scm_EfThrAngl") == pytest.approx(19.0, abs=1e-3)
    assert ecu.memory.get("Scm_ThrAnglSnsrRaw") == pytest.approx(19.0, abs=0.0125)
    assert ecu.memory.get("nEng") == 1750.0
    assert ecu.memory.get(OSC_PERIOD) == 0.0 and ecu.memory.get(OSC) == 0.0


def test_measurement_ram_is_read_only():
    ecu = SimulatedEcu(_quiet())
    with pytest.raises(MemoryAccessError) as info:
        ecu.memory.write(ecu.memory.symbol(HW).address, b"\0\0\0\0")
    assert info.value.reason == "read_only"


def test_calibration_lands_at_next_loop_task():
    ecu = SimulatedEcu(_quiet("loop"))
    _start_oscillator(ecu, 1.0, 1.0)
    ecu.run(0.005)
    assert ecu.memory.get(OSC_PERIOD) == 0.0  # written, not yet used
    ecu.run(0.004)
    assert ecu.memory.get(OSC_PERIOD) == 0.0
    ecu.step()  # t = 10 ms: the loop task reads the calibration
    assert ecu.memory.get(OSC_PERIOD) == pytest.approx(1.0)
    _write_f32(ecu, OSC_PERIOD_CAL, 2.0)
    ecu.run(0.009)
    assert ecu.memory.get(OSC_PERIOD) == pytest.approx(1.0)
    ecu.step()
    assert ecu.memory.get(OSC_PERIOD) == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("written", "used"),
    [(math.nan, 1.0), (math.inf, 1.0), (-math.inf, 1.0), (7.0, 5.0), (-1.0, 0.0), (2.5, 2.5)],
)
def test_garbage_calibration_is_held_or_clamped(written, used):
    ecu = SimulatedEcu(_quiet())
    _write_f32(ecu, P_GAIN, written)
    ecu.run(0.05)
    assert ecu.calibration_values()[P_GAIN] == used
    assert ecu.memory.get(P_GAIN) == pytest.approx(written) or math.isnan(written)
    assert math.isfinite(ecu.memory.get(CH))


def test_nan_period_keeps_oscillating():
    ecu = SimulatedEcu(_quiet("loop"))
    _start_oscillator(ecu, 1.0, 0.5)
    ecu.run(0.1)
    _write_f32(ecu, OSC_PERIOD_CAL, math.nan)
    ecu.run(0.1)
    assert ecu.memory.get(OSC_PERIOD) == pytest.approx(0.5)


@pytest.mark.parametrize("model", ["throttle", "loop"])
def test_hw_is_ch_plus_oscillator(model):
    ecu = SimulatedEcu(_quiet(model))
    _start_oscillator(ecu, 0.8, 0.3)
    for _ in range(200):
        if 0 in ecu.step():
            mem = ecu.memory
            assert mem.get(HW) == pytest.approx(mem.get(CH) + mem.get(OSC), abs=1e-5)
    assert max(abs(ecu.memory.get(OSC)), 1e-9) <= 0.8


def test_oscillator_phase_continuous_across_period_change():
    osc = Oscillator(0.01)
    values = [osc.step(True, 1.0, 1.0) for _ in range(25)]  # phase 2 pi 0.25 after 25 tasks
    assert values[0] == 0.0
    assert osc.phase_rad == pytest.approx(math.pi / 2)
    first_new = osc.step(True, 1.0, 0.1)  # new period: output continues from the old phase
    assert first_new == pytest.approx(1.0)
    assert osc.period_s == 0.1
    assert osc.step(True, 1.0, 0.1) == pytest.approx(math.sin(math.pi / 2 + 2 * math.pi * 0.1))


@pytest.mark.parametrize(
    ("enabled", "amplitude", "period_s"),
    [(False, 1.0, 1.0), (True, 0.0, 1.0), (True, 1.0, 0.0), (True, math.nan, 1.0)],
)
def test_oscillator_off(enabled, amplitude, period_s):
    osc = Oscillator(0.01)
    osc.step(True, 1.0, 1.0)
    osc.step(True, 1.0, 1.0)
    assert osc.step(enabled, amplitude, period_s) == 0.0
    assert osc.period_s == 0.0 and osc.phase_rad == 0.0
    assert osc.output().value == 0.0


def test_oscillator_frequency_is_exact():
    osc = Oscillator(0.01)
    samples = np.array([osc.step(True, 2.0, 0.5) for _ in range(500)])
    t = np.arange(500) * 0.01
    expected = 2.0 * np.sin(2 * np.pi * t / 0.5)
    assert np.max(np.abs(samples - expected)) < 1e-9
    assert 0.0 <= osc.phase_rad < 2 * math.pi


def test_noise_is_seeded_and_sized():
    def run(seed: int) -> np.ndarray:
        ecu = SimulatedEcu(SimConfig.from_mapping({"seed": seed}))
        out = []
        for _ in range(3000):
            if 0 in ecu.step():
                out.append(ecu.memory.get(HW) - ecu.hw)
        return np.array(out)

    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.std(a) == pytest.approx(SimConfig().noise.hw, rel=0.25)


def test_noise_scale_zero_gives_clean_signals():
    ecu = SimulatedEcu(_quiet())
    for _ in range(100):
        if 0 in ecu.step():
            assert ecu.memory.get(HW) == pytest.approx(ecu.hw, abs=1e-5)


def test_boot_overrides_apply():
    ecu = SimulatedEcu(SimConfig.from_mapping({"calibration": {P_GAIN: 0.4, OSC_PERIOD_CAL: 2.0}}))
    assert ecu.memory.get(P_GAIN) == pytest.approx(0.4)
    assert ecu.calibration_values()[OSC_PERIOD_CAL] == 2.0


@pytest.mark.parametrize(
    ("overrides", "key", "text"),
    [
        ({"tVcAesCt_fac_ThrCtrlPCmpp": 1.0}, "calibration.tVcAesCt_fac_ThrCtrlPCmpp", P_GAIN),
        ({HW: 1.0}, f"calibration.{HW}", "measurement"),
        ({P_GAIN: 9.0}, f"calibration.{P_GAIN}", "limits"),
    ],
)
def test_bad_boot_overrides(overrides, key, text):
    with pytest.raises(SimConfigError) as info:
        SimulatedEcu(SimConfig.from_mapping({"calibration": overrides}))
    assert info.value.key == key
    assert text in str(info.value)


def test_every_calibration_has_finite_limits_containing_boot_value():
    for model in ("throttle", "loop"):
        ecu = SimulatedEcu(_quiet(model))
        for sym in ecu.memory.symbols:
            assert math.isfinite(sym.lower) and math.isfinite(sym.upper)
            if sym.kind == "calibration":
                assert sym.upper < 1e6
                assert sym.lower <= ecu.memory.get(sym.name) <= sym.upper
            else:
                assert sym.event in ("10ms", "1ms"), sym.name


def test_loop_gain_calibration_name_from_config():
    ecu = SimulatedEcu(_quiet("loop", gain_calibration="K_test"))
    assert ecu.memory.symbol("K_test").kind == "calibration"
    assert ecu.memory.get("K_test") == 1.0
