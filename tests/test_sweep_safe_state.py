"""Every branch of the sweep's end against a fake ECU port, in milliseconds.

A completed sweep, a period that never shows, a restore that fails and then works, a
restore that never works, an ECU whose oscillator was on before the sweep, a recording
and a results.json that fail mid-sweep (a full disk): each ends with the oscillator off
and every calibration restored and verified, or says loudly that it is not.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchctl.errors import EXIT_FAILURE, EXIT_OK
from benchctl.plan import load_plan
from benchctl.report.results import load_results
from benchctl.sweep import safe_state
from benchctl.sweep.engine import Sweep
from benchctl.sweep.safe_state import OscillatorNames, SafeState
from benchctl.sweep.sinks import RecordingSink, ResultsSink, SweepSink
from tests.fake_ecu import AMP, ENA, FAKE_PLAN, GAIN, PERIOD, FakeEcu


@pytest.fixture(autouse=True)
def fast_retries(monkeypatch):
    monkeypatch.setattr(safe_state, "RETRY_INTERVAL_S", 0.001)


@pytest.fixture()
def plan(tmp_path):
    path = tmp_path / "plan.yaml"
    path.write_text(FAKE_PLAN)
    return load_plan(path)


def run(plan, ecu, tmp_path, **options):
    sweep = Sweep(plan, ecu, out_dir=tmp_path / "out", safe_state_timeout_s=options.pop("timeout_s", 0.2),
                  **options)
    return sweep, sweep.run()


ORIGINAL = {PERIOD: 1.0, AMP: 0.0, ENA: 0.0, GAIN: 0.5}


def test_completed_sweep_restores_everything(plan, tmp_path):
    ecu = FakeEcu()
    _, outcome = run(plan, ecu, tmp_path)
    assert (outcome.status, outcome.exit_status, outcome.safe_state_ok) == ("completed", EXIT_OK, True)
    assert ecu.values == ORIGINAL
    doc = load_results(outcome.results_path)
    assert doc["status"] == "completed"
    assert doc["calibration_final"] == ORIGINAL
    assert [len(t["points"]) for t in doc["tunings"]] == [2, 2]
    # the fake's loop is known in closed form: the measured gain agrees
    point = doc["tunings"][1]["points"][0]
    ecu.values[GAIN] = 1.0  # the tuning's P
    assert point["gain_db"] == pytest.approx(20 * math.log10(abs(ecu.loop(point["omega_rad_s"]))), abs=0.1)


def test_period_never_shown_fails_into_the_safe_state(plan, tmp_path):
    ecu = FakeEcu(ignore_period=True)
    _, outcome = run(plan, ecu, tmp_path)
    assert outcome.status == "failed" and outcome.exit_status == EXIT_FAILURE
    assert "did not show the new period 1 s" not in outcome.stop_reason  # 1 s is the boot period
    assert "did not show the new period" in outcome.stop_reason
    assert outcome.safe_state_ok and ecu.values == ORIGINAL
    assert load_results(outcome.results_path)["status"] == "failed"


def test_restore_failing_twice_is_retried_until_verified(plan, tmp_path):
    ecu = FakeEcu(restore_failures=2)
    _, outcome = run(plan, ecu, tmp_path, timeout_s=5.0)
    assert outcome.status == "completed" and outcome.safe_state_ok
    assert ecu.restores == 3 and ecu.values == ORIGINAL


def test_restore_that_never_works_is_reported_not_verified(plan, tmp_path):
    ecu = FakeEcu(restore_failures=10**6)
    _, outcome = run(plan, ecu, tmp_path, timeout_s=0.05)
    assert outcome.status == "failed" and not outcome.safe_state_ok
    assert "restore: could not restore" in outcome.stop_reason
    assert ecu.values[AMP] == 0.0 and ecu.values[ENA] == 0.0  # the oscillator is off all the same
    doc = load_results(outcome.results_path)
    assert doc["status"] == "failed" and "could not restore" in doc["stop_reason"]


def test_oscillator_on_before_the_sweep_is_left_off(plan, tmp_path):
    ecu = FakeEcu(values={PERIOD: 1.0, AMP: 0.5, ENA: 1.0, GAIN: 0.5})
    _, outcome = run(plan, ecu, tmp_path)
    assert outcome.safe_state_ok
    assert ecu.values[AMP] == 0.0 and ecu.values[ENA] == 0.0 and ecu.values[GAIN] == 0.5
    assert load_results(outcome.results_path)["calibration_final"][AMP] == 0.0


def test_ecu_that_stops_answering_mid_sweep(plan, tmp_path):
    ecu = FakeEcu(write_fails_after=5)
    _, outcome = run(plan, ecu, tmp_path)
    assert outcome.status == "failed" and "no answer writing" in outcome.stop_reason
    assert outcome.safe_state_ok and ecu.values == ORIGINAL  # restore writes still go through


class FailingSink(SweepSink):
    """Raises OSError (a full disk) on the n-th call of ``call``."""

    def __init__(self, inner: SweepSink, call: str, nth: int) -> None:
        self.inner, self.call, self.nth = inner, call, nth
        self.name, self.critical = inner.name, True

    def __getattribute__(self, attr):
        if attr in ("inner", "call", "nth", "name", "critical") or attr.startswith("__"):
            return object.__getattribute__(self, attr)
        method = getattr(self.inner, attr)
        if attr != self.call:
            return method

        def failing(*args):
            self.nth -= 1
            if self.nth <= 0:
                raise OSError(28, "No space left on device")
            return method(*args)

        return failing


@pytest.mark.parametrize("which", ["recording", "results"])
def test_full_disk_stops_measuring_and_still_restores(plan, tmp_path, which):
    ecu = FakeEcu()
    sweep = Sweep(plan, ecu, out_dir=tmp_path / "out", safe_state_timeout_s=0.2)
    recording = RecordingSink(sweep.recording_path, [("Hw", ""), ("Ch", ""), ("Osc", ""), ("PerNow", "")], {})
    results = ResultsSink(sweep.results)
    if which == "recording":
        recording = FailingSink(recording, "samples", 30)
    else:
        results = FailingSink(results, "points", 2)
    sweep = Sweep(plan, ecu, out_dir=tmp_path / "out", safe_state_timeout_s=0.2, sinks=[recording, results])
    outcome = sweep.run()
    assert outcome.status == "failed" and "No space left on device" in outcome.stop_reason
    assert outcome.safe_state_ok and ecu.values == ORIGINAL
    assert any("No space left" in p for p in outcome.output_problems)
    doc = load_results(outcome.results_path)
    if which == "recording":
        assert doc["status"] == "failed" and doc["calibration_final"] == ORIGINAL
    else:  # results.json keeps its last good state: one point, still running; the CLI says so
        assert doc["status"] == "running" and len(doc["tunings"][0]["points"]) == 1


def test_safe_state_alone_reconnects_until_the_link_is_back():
    class Flaky(FakeEcu):
        down = 3

        def write(self, name, value, *, restore=False):
            if self.down > 0:
                raise OSError("link down")
            return super().write(name, value, restore=restore)

        def reconnect(self, timeout_s):
            self.down -= 1
            self.reconnects = getattr(self, "reconnects", 0) + 1

    ecu = Flaky()
    ecu.down = 0
    ecu.write(GAIN, 3.0)
    ecu.down = 3
    now = [0.0]
    report = SafeState(ecu, OscillatorNames(AMP, ENA), [GAIN, AMP, ENA], timeout_s=10.0,
                       clock=lambda: now[0], sleep=lambda s: now.__setitem__(0, now[0] + s)).reach(
        wrote_any=True, stream=None)
    assert report.ok and report.reconnects == 3 and report.rounds == 4
    assert report.calibration_final == {GAIN: 0.5, AMP: 0.0, ENA: 0.0}


def plan_with(tmp_path, text):
    path = tmp_path / "plan2.yaml"
    path.write_text(text)
    return load_plan(path)


def test_point_off_the_operating_point_is_measured_again(tmp_path):
    text = FAKE_PLAN.replace("    - {name: Osc,", "    - {name: nEng, address: 0x2010, dtype: F32, kind: measurement}\n    - {name: Osc,")
    text = text.replace("period: PerNow, event: 10ms}", "period: PerNow, extra: [nEng], event: 10ms}")
    text = text.replace("  min_phase_margin_deg: null\n",
                        "  min_phase_margin_deg: null\n  operating_point: [{signal: nEng, tolerance: 50}]\n")
    plan = plan_with(tmp_path, text)
    # engine speed is 200 rpm low while the first point is measured the first time: it is measured again
    ecu = FakeEcu(extra={"nEng": lambda t, e: np.full(t.shape, 1800.0 if e.period_writes() == 1 else 2000.0)})
    _, outcome = run(plan, ecu, tmp_path)
    assert outcome.status == "completed" and outcome.safe_state_ok
    doc = load_results(outcome.results_path)
    drift = doc["tunings"][0]["operating_point_drift"]
    assert [(d["signal"], d["value"], d["reference"]) for d in drift] == [("nEng", 1800.0, 2000.0)]
    assert "operating_point_drift" not in doc["tunings"][1]
    points = sum(len(t["points"]) for t in doc["tunings"])
    kicks = sum(1 for t in doc["tunings"] if t.get("kick"))
    assert kicks == 1  # before the second tuning's write
    assert ecu.period_writes() == points + 1 + kicks + 1  # one point measured twice, the kick, and the restore
    # a point that never holds the operating point stops the sweep after stop.remeasure + 1 tries
    ecu = FakeEcu(extra={"nEng": lambda t, e: np.full(t.shape, 1800.0 if e.period_writes() else 2000.0)})
    _, outcome = run(plan, ecu, tmp_path / "2")
    assert outcome.status == "stopped_early" and "never on the operating point" in outcome.stop_reason
    assert outcome.safe_state_ok and ecu.values == ORIGINAL


def test_tuning_predicted_below_the_threshold_is_never_written(tmp_path):
    # the fake loop with a 0.3 s delay: GM 18.6, 12.6, 6.6 and 0.6 dB at P = 0.5, 1, 2, 4
    text = FAKE_PLAN.replace("  - {name: P=1, calibration: {P: 1.0}}\n",
                             "  - {name: P=1, calibration: {P: 1.0}}\n  - {name: P=2, calibration: {P: 2.0}}\n"
                             "  - {name: P=4, calibration: {P: 4.0}}\n")
    text = text.replace("periods_s: [1.0, 0.5]", "periods_s: [3.0, 2.0, 1.7, 1.5, 1.2]")  # crossing at 1.58 s
    text = text.replace("min_gain_margin_db: null", "min_gain_margin_db: 3.0")
    plan = plan_with(tmp_path, text)
    ecu = FakeEcu(delay_s=0.3)
    _, outcome = run(plan, ecu, tmp_path)
    assert outcome.status == "stopped_early", outcome.stop_reason
    assert "not written: its gain margin is predicted" in outcome.stop_reason
    written = {v for n, v in ecu.writes if n == GAIN}
    doc = load_results(outcome.results_path)
    assert outcome.stop_reason.startswith("tuning P=4 not written") and 4.0 not in written
    assert [t["name"] for t in doc["tunings"]] == ["P=0.5", "P=1", "P=2"]
    crit = doc["critical"]  # truth: GM 0 dB at P = 4.28
    assert crit["calibration"] == "P" and crit["lo"] < 4.28 < crit["hi"] and abs(crit["value"] - 4.28) < 0.25
    assert outcome.safe_state_ok and ecu.values == ORIGINAL


def test_detector_learns_each_excitation_when_the_period_is_in_effect(plan, tmp_path):
    # every write's stamp 0.5 s after it landed (a read-back slow in ECU time): the detector
    # must model the new sine from the first sample showing its period, not from the stamp
    doc = FAKE_PLAN.replace("periods_s: [1.0, 0.5]", "periods_s: [0.5, 0.25]")
    path = tmp_path / "lag.yaml"
    path.write_text(doc)
    ecu = FakeEcu(stamp_lag_s=0.5, period_zero_when_off=True)
    sweep = Sweep(load_plan(path), ecu, out_dir=tmp_path / "out", safe_state_timeout_s=0.2)
    starts: list[tuple[float, float]] = []
    original = sweep._instability.set_excitation

    def spy(omega, amplitude, t_s=None, **options):
        if omega is not None:
            starts.append((omega, t_s))
        original(omega, amplitude, t_s, **options)

    sweep._instability.set_excitation = spy
    outcome = sweep.run()
    assert outcome.status == "completed", outcome.stop_reason
    # the oscillator starts with its period write (a new period) or its amplitude write (from rest)
    starting = [(name, v, t) for name, v, t in ecu.landed if name in (PERIOD, AMP)]
    assert len(starts) >= 5  # two points per tuning (and any the planner adds), the kick before the second
    for omega, t_s in starts:
        landed = max(t for _, _, t in starting if t <= t_s)  # the last of its writes that landed before
        assert t_s - landed <= 0.0105, (omega, t_s, landed)  # the next 10 ms sample, not the stamp 0.5 s later
