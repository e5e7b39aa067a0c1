"""``benchctl resume`` against the fake port: a fault or a watchdog stops a sweep, a resume completes it.

The margins of the resumed sweep agree with an uninterrupted sweep's within their
intervals, the points measured before the stop are kept byte for byte, and every refusal
is one line, exit 2, with the directory unchanged.
"""

from __future__ import annotations

import hashlib
import json
import math

import pytest

from benchctl.cli import main
from benchctl.errors import RefusedError
from benchctl.plan import load_plan
from benchctl.report.results import load_results
from benchctl.report.serialize import point_to_dict
from benchctl.sweep import safe_state
from benchctl.sweep.engine import Sweep
from benchctl.sweep.resume import plan_fingerprint, point_from_dict, prepare_resume
from tests.fake_ecu import AMP, ENA, FAKE_PLAN, GAIN, PERIOD, FakeEcu

ORIGINAL = {PERIOD: 1.0, AMP: 0.0, ENA: 0.0, GAIN: 0.5}
# the static planner (refine off): the resumed sweep measures exactly the plan points still missing
PLAN5 = FAKE_PLAN.replace("periods_s: [1.0, 0.5]", "periods_s: [1.0, 0.6, 0.5, 0.4, 0.3]\n  refine: false")
WRITES_PER_TUNING = 1 + 3 + 2 * 4 + 1  # P; Per, Amp, Ena; Per, Amp x 4; Amp off


@pytest.fixture(autouse=True)
def fast_retries(monkeypatch):
    monkeypatch.setattr(safe_state, "RETRY_INTERVAL_S", 0.001)


@pytest.fixture()
def plan(tmp_path):
    path = tmp_path / "plan.yaml"
    path.write_text(PLAN5)
    return load_plan(path)


def sweep(plan, ecu, out, resume=None):
    return Sweep(plan, ecu, out_dir=out, safe_state_timeout_s=0.2, resume=resume).run()


def resume(out, ecu):
    request = prepare_resume(out)
    return sweep(request.plan, ecu, out, resume=request.verify(ecu))


def dir_hashes(directory):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.iterdir())}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole")
    (out / "plan.yaml").write_text(PLAN5)
    outcome = Sweep(load_plan(out / "plan.yaml"), FakeEcu(), out_dir=out / "out",
                    safe_state_timeout_s=0.2).run()
    assert outcome.status == "completed"
    return load_results(outcome.results_path)


def assert_margins_agree(doc, whole):
    for got, want in zip(doc["tunings"], whole["tunings"], strict=True):
        g, w = got["margins"], want["margins"]
        assert g["gm_db"] is not None and w["gm_db"] is not None
        # two independent estimates agree within 3 standard errors of their difference (from
        # their 95 % intervals; asking each to lie inside the other's interval fails ~17 % of the
        # time by chance, and the difference's own 95 % interval 5 %: the margins' intervals
        # are 95 % ones, not bounds)
        half = [(m["gm_db_ci"][1] - m["gm_db_ci"][0]) / 2 for m in (g, w)]
        assert abs(g["gm_db"] - w["gm_db"]) <= 3.0 / 1.96 * math.hypot(*half)


def test_new_sweep_records_its_plan(plan, tmp_path):
    out = tmp_path / "out"
    sweep(plan, FakeEcu(), out)
    doc = load_results(out / "results.json")
    assert doc["plan_file"] == "plan.yaml" and (out / "plan.yaml").read_text() == PLAN5
    assert doc["plan_fingerprint"] == plan_fingerprint(plan) and doc["plan_fingerprint"].startswith("sha256:")
    assert doc["mode"] == "run"
    assert doc["status"] == "completed" and doc["stop_kind"] is None


@pytest.mark.parametrize("fail_after", [WRITES_PER_TUNING + 6, WRITES_PER_TUNING - 3, 2])
def test_resume_after_a_fault_completes_and_keeps_points(plan, tmp_path, uninterrupted, fail_after):
    out = tmp_path / "out"
    ecu = FakeEcu(write_fails_after=fail_after)
    first = sweep(plan, ecu, out)
    assert first.status == "failed" and first.safe_state_ok and ecu.values == ORIGINAL
    before = load_results(out / "results.json")
    assert before["stop_kind"] == "fault"
    kept = [json.dumps(t["points"], sort_keys=True) for t in before["tunings"]]

    ecu.write_fails_after = None
    n_before = len(ecu.writes)
    second = resume(out, ecu)
    assert second.status == "completed" and second.safe_state_ok and ecu.values == ORIGINAL
    assert second.recording_path == out / "recording-2.mf4"
    doc = load_results(out / "results.json")
    assert doc["status"] == "completed" and doc["stop_kind"] is None
    assert [len(t["points"]) for t in doc["tunings"]] == [5, 5]
    # every point measured before the stop is in the results unchanged
    for old, tuning in zip(before["tunings"], doc["tunings"]):
        for point in old["points"]:
            assert point in tuning["points"]
    if before["tunings"] and len(before["tunings"][0]["points"]) == 5:
        assert json.dumps(doc["tunings"][0]["points"], sort_keys=True) == kept[0]
    (entry,) = doc["resumed"]
    assert entry["reason_before"] == before["stop_reason"] and entry["stop_kind_before"] == "fault"
    assert entry["recording"] == "recording-2.mf4" and entry["at"]
    assert_margins_agree(doc, uninterrupted)
    # only the remaining frequencies were measured: one period write each, then the restore's;
    # and the kick before the second tuning's write when this run measured points of the first
    # (the amplitudes of the points measured before are not known: no kick from them)
    resumed_periods = [v for n, v in ecu.writes[n_before:] if n == PERIOD]
    expected = remaining_periods(before)
    first_left = len(remaining_periods(before, tunings=1))
    if first_left:
        expected = [*expected[:first_left], doc["tunings"][1]["kick"]["period_s"], *expected[first_left:]]
    assert resumed_periods[:-1] == pytest.approx(expected) and resumed_periods[-1] == ORIGINAL[PERIOD]


PERIODS = [1.0, 0.6, 0.5, 0.4, 0.3]


def remaining_periods(before, tunings=2):
    left = []
    for ti in range(tunings):
        points = before["tunings"][ti]["points"] if ti < len(before["tunings"]) else []
        measured = [p["period_s"] for p in points]
        left += [T for T in PERIODS if not any(abs(T - m) < 1e-6 for m in measured)]
    return left


def test_resume_after_a_watchdog_stop(tmp_path, uninterrupted):
    path = tmp_path / "plan.yaml"
    path.write_text(PLAN5.replace("  min_phase_margin_deg: null\n",
                                  "  min_phase_margin_deg: null\n  watchdogs:\n    - {signal: Osc, max: 5}\n"))
    plan = load_plan(path)
    out = tmp_path / "out"
    ecu = FakeEcu()
    real, calls = ecu.next_block, [0]

    def spiking(*args, **kwargs):  # one wild Osc sample mid-sweep: the limit watchdog trips
        block = real(*args, **kwargs)
        calls[0] += 1
        if calls[0] == 400:
            block.values["Osc"][0] = 50.0
        return block

    ecu.next_block = spiking
    first = sweep(plan, ecu, out)
    doc = load_results(out / "results.json")
    assert first.status == "stopped_early" and doc["stop_kind"] == "watchdog", first.stop_reason
    assert 0 < sum(len(t["points"]) for t in doc["tunings"]) < 10
    ecu.next_block = real
    second = resume(out, ecu)
    assert second.status == "completed" and ecu.values == ORIGINAL
    assert_margins_agree(load_results(out / "results.json"), uninterrupted)


def test_point_dict_round_trip(uninterrupted):
    # the estimate round-trips; the planner's fields (role, added, ...) are kept from the entry itself
    planner_fields = ("amplitude", "role", "added", "plan_reason")
    for tuning in uninterrupted["tunings"]:
        for point in tuning["points"]:
            assert point_to_dict(point_from_dict(point)) == {k: v for k, v in point.items() if k not in planner_fields}


# ----------------------------------------------------------------------------- refusals


def refused(capsys, directory, *extra):
    hashes = dir_hashes(directory) if directory.is_dir() else None
    assert main(["resume", str(directory), *extra]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("benchctl: error: "), captured.err
    assert captured.out == ""
    if hashes is not None:
        assert dir_hashes(directory) == hashes
    return lines[0]


def test_refusals_are_one_line_exit_2_and_touch_nothing(plan, tmp_path, capsys):
    # no sweep
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "holds no sweep" in refused(capsys, empty)
    assert "no such directory" in refused(capsys, tmp_path / "nowhere")
    # completed
    done = tmp_path / "done"
    sweep(plan, FakeEcu(), done)
    assert "completed" in refused(capsys, done)
    # stopped by a threshold
    path = tmp_path / "strict.yaml"
    path.write_text(PLAN5.replace("min_gain_margin_db: null", "min_gain_margin_db: 40"))
    strict = tmp_path / "strict"
    outcome = sweep(load_plan(path), FakeEcu(), strict)
    assert outcome.status == "stopped_early" and load_results(strict / "results.json")["stop_kind"] == "threshold"
    assert "threshold" in refused(capsys, strict)
    # a fault-stopped sweep whose plan changed since (the copy, or a --plan given)
    faulted = tmp_path / "faulted"
    sweep(plan, FakeEcu(write_fails_after=WRITES_PER_TUNING + 4), faulted)
    other = tmp_path / "other.yaml"
    other.write_text(PLAN5.replace("periods_s: [1.0, 0.6", "periods_s: [1.0, 0.7"))
    assert "plan changed" in refused(capsys, faulted, "--plan", str(other))
    other.write_text(PLAN5.replace("{P: 1.0}", "{P: 1.5}"))
    assert "plan changed" in refused(capsys, faulted, "--plan", str(other))
    # thresholds are not part of the fingerprint: that plan resumes (checked below)
    original = (faulted / "plan.yaml").read_bytes()
    (faulted / "plan.yaml").write_text(PLAN5.replace("{P: 0.5}", "{P: 0.7}"))
    assert "plan changed" in refused(capsys, faulted)
    (faulted / "plan.yaml").write_bytes(original)
    # still running (the host died)
    text = (faulted / "results.json").read_text()
    (faulted / "results.json").write_text(text.replace('"status": "failed"', '"status": "running"'))
    assert "benchctl restore" in refused(capsys, faulted)
    (faulted / "results.json").write_text(text)
    # stopped because the loop went unstable
    (faulted / "results.json").write_text(text.replace('"stop_kind": "fault"', '"stop_kind": "instability"'))
    assert "unstable" in refused(capsys, faulted)
    (faulted / "results.json").write_text(text)
    # the ECU not in the initial state: refused before anything is written
    ecu = FakeEcu()
    ecu.values[GAIN] = 1.0
    with pytest.raises(RefusedError, match="benchctl restore"):
        prepare_resume(faulted).verify(ecu)
    assert ecu.writes == []
    # and with the ECU right, a changed threshold is no obstacle
    other.write_text(PLAN5.replace("min_phase_margin_deg: null", "min_phase_margin_deg: 1"))
    request = prepare_resume(faulted, plan_path=other)
    assert sweep(request.plan, FakeEcu(), faulted, resume=request.verify(FakeEcu())).status == "completed"


def test_stop_kinds():
    from benchctl.errors import EcuTimeoutError
    from benchctl.sweep.engine import OutputFailed
    from benchctl.sweep.signals import Interrupted
    from benchctl.sweep.stops import InstabilityStop, ThresholdStop, stop_kind
    from benchctl.sweep.watchers import StopSweep

    kinds = [stop_kind(e) for e in (ThresholdStop("gm"), InstabilityStop("growth"), StopSweep("watchdog: stall"),
                                    Interrupted("SIGTERM"), KeyboardInterrupt(), EcuTimeoutError("no answer"),
                                    OutputFailed("disk full"), ZeroDivisionError())]
    assert kinds == ["threshold", "instability", "watchdog", "signal", "signal", "fault", "output", "internal"]


def test_a_resume_that_stops_again_is_resumed_again(plan, tmp_path, uninterrupted):
    out = tmp_path / "out"
    ecu = FakeEcu(write_fails_after=5)
    assert sweep(plan, ecu, out).status == "failed"
    ecu.write_fails_after = len(ecu.writes) + 12  # the resume fails too, further on
    assert resume(out, ecu).status == "failed"
    ecu.write_fails_after = None
    assert resume(out, ecu).status == "completed" and ecu.values == ORIGINAL
    doc = load_results(out / "results.json")
    assert [e["recording"] for e in doc["resumed"]] == ["recording-2.mf4", "recording-3.mf4"]
    assert all((out / name).is_file() for name in ("recording.mf4", "recording-2.mf4", "recording-3.mf4"))
    assert [len(t["points"]) for t in doc["tunings"]] == [5, 5]
    assert_margins_agree(doc, uninterrupted)


class HostDied(BaseException):
    """Stands for kill -9: nothing of benchctl runs after it."""


def abandoned(plan, ecu, out, monkeypatch, n_points=3):
    """A sweep whose host 'dies' after ``n_points`` points: results.json stays running."""
    from contextlib import nullcontext

    from benchctl.sweep.sinks import SweepSink

    class Die(SweepSink):
        name, critical, left = "die", False, n_points

        def points(self, index, points, margins):
            self.left -= 1
            if self.left <= 0:
                raise HostDied()

    def no_safe_state(self):
        raise HostDied()

    with monkeypatch.context() as patch:
        patch.setattr(Sweep, "_safe_state", no_safe_state)
        s = Sweep(plan, ecu, out_dir=out)
        s.sinks._sinks.append(Die())
        with pytest.raises(HostDied):
            s.run()
    if s._stream is not None:  # the dead host's DAQ died with it (the fake's clock is one for all streams)
        s._stream.stop()
    return lambda _plan: nullcontext(ecu)


def test_restore_against_the_fake_port(plan, tmp_path, monkeypatch):
    from contextlib import nullcontext

    from benchctl.sweep.restore import restore_directory

    out = tmp_path / "out"
    ecu = FakeEcu()
    abandoned(plan, ecu, out, monkeypatch)
    assert ecu.values[AMP] == 1.0 and ecu.values[ENA] == 1.0 and ecu.values[GAIN] == 0.5  # tuning 1
    ecu.values[GAIN] = 3.0  # whatever the dead host left
    fresh = FakeEcu()  # a new session on the same ECU: it wrote nothing, its own restore knows nothing
    fresh.values = ecu.values
    outcome = restore_directory(out, connect=lambda _plan: nullcontext(fresh), timeout_s=1.0)
    assert outcome.ok and ecu.values == ORIGINAL and fresh.restores == 0
    assert outcome.calibration_final == ORIGINAL
    doc = load_results(out / "results.json")
    assert doc["restored"]["ok"] and doc["status"] == "stopped_early" and doc["stop_kind"] == "host_died"
    # now resumable: the rest is measured
    request = prepare_resume(out)
    resumed = sweep(request.plan, ecu, out, resume=request.verify(ecu))
    assert resumed.status == "completed", resumed.stop_reason


def test_restore_that_cannot_write_keeps_the_sweep_running(plan, tmp_path, monkeypatch):
    from benchctl.sweep.restore import restore_directory

    out = tmp_path / "out"
    ecu = FakeEcu()
    connect = abandoned(plan, ecu, out, monkeypatch)
    ecu.write_fails_after = 0  # every write times out
    outcome = restore_directory(out, connect=connect, timeout_s=0.05)
    assert not outcome.ok and outcome.problems
    doc = load_results(out / "results.json")
    assert doc["status"] == "running" and doc["restored"]["ok"] is False
    with pytest.raises(RefusedError, match="benchctl restore"):
        prepare_resume(out)
    ecu.write_fails_after = None  # the link is back: a second restore succeeds
    assert restore_directory(out, connect=connect, timeout_s=1.0).ok and ecu.values == ORIGINAL


def test_a_points_interval_widening_survives_results_json() -> None:
    """The factors an interval was widened by (stop rule, serial correlation) are written and read back."""
    from benchctl.estimation.types import Interval, PointEstimate

    point = PointEstimate(period_s=0.3, omega_rad_s=20.9, gain=0.8, gain_db=-1.94, phase_deg=-170.0,
                          gain_db_ci=Interval(-2.1, -1.8), phase_deg_ci=Interval(-171.0, -169.0),
                          periods_used=12, samples_used=360, settled=True, t_start_s=1.0, t_end_s=4.6,
                          ci_selection_factor=1.07, ci_serial_factor_gain=1.12, ci_serial_factor_phase=1.05,
                          ci_lag1_gain=0.06, ci_lag1_phase=0.025)
    entry = point_to_dict(point)
    assert (entry["ci_selection_factor"], entry["ci_serial_factor_gain"], entry["ci_lag1_phase"]) == (1.07, 1.12, 0.025)
    back = point_from_dict(json.loads(json.dumps(entry)))
    assert (back.ci_selection_factor, back.ci_serial_factor_gain, back.ci_serial_factor_phase) == (1.07, 1.12, 1.05)
    assert (back.ci_lag1_gain, back.ci_lag1_phase) == (0.06, 0.025)
    # a results.json written before the fields: not widened
    old = point_from_dict({k: v for k, v in entry.items() if not k.startswith("ci_") or k == "ci_method"})
    assert (old.ci_selection_factor, old.ci_serial_factor_gain, old.ci_lag1_gain) == (1.0, 1.0, None)
