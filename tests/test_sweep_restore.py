"""``benchctl restore`` after the host died mid-sweep, against the simulated ECU over XCP.

In process, on a virtual CAN bus: a sweep is abandoned the way a ``kill -9`` abandons it
(no safe state, no finish: results.json stays ``running``, the ECU keeps the tuning and
the oscillator on), then ``benchctl restore DIR`` writes calibration_initial back, and
a fresh session reads every calibration back over XCP.
"""

from __future__ import annotations

import hashlib

import pytest
import yaml

from benchctl.cli import main
from benchctl.ecu.session import EcuSession
from benchctl.plan import load_plan
from benchctl.report.results import load_results
from benchctl.sweep import engine, safe_state
from benchctl.sweep.restore import STOP_REASON
from benchctl.sweep.sinks import SweepSink
from sim.bench import SimulatedBench
from sim.config import SimConfig

LOOP_PLAN = """\
name: restore-me
ecu:
  transport: {{type: can, interface: virtual, channel: {channel}}}
  a2l: sim.a2l
  timeout_s: 1.0
signals:
  hw: sVcAesHw_X_ThrTar
  ch: sVcAesCh_X_ThrPosnTar
  osc: sVcAesCo_Z_Oscr
  period: rVcAesCo_t_OscrPerd
  event: 10ms
oscillator: {{period: cVcAesCo_t_OscrPerd, amplitude: cVcAesCo_X_OscrAmp, enable: cVcAesCo_B_OscrEna}}
tunings:
  - {{name: "K=1", calibration: {{loop_gain: 1.0}}}}
  - {{name: "K=2", calibration: {{loop_gain: 2.0}}}}
frequencies:
  periods_s: [1.0, 0.5, 0.3]
  amplitude: 1.0
  settle: {{min_periods: 4, max_periods: 10}}
stop:
  min_gain_margin_db: null
  min_phase_margin_deg: null
sim:
  model: loop
  loop: {{num: [1.0, 1.5], den: [0.0024, 0.11, 1.0, 0.0], delay_s: 0.04}}
  noise: {{hw: 0.02, ch: 0.02}}
  speed: 10
"""

AMP, ENA, GAIN = "cVcAesCo_X_OscrAmp", "cVcAesCo_B_OscrEna", "loop_gain"


class HostDied(BaseException):
    """Stands for kill -9: nothing of benchctl runs after it."""


class DieAfterPoints(SweepSink):
    name = "die"
    critical = False

    def __init__(self, n_points: int) -> None:
        self.left = n_points

    def points(self, index, points, margins):
        self.left -= 1
        if self.left <= 0:
            raise HostDied()


@pytest.fixture(autouse=True)
def fast_retries(monkeypatch):
    monkeypatch.setattr(safe_state, "RETRY_INTERVAL_S", 0.01)


@pytest.fixture()
def dead_sweep(tmp_path, can_channel, monkeypatch):
    """A plan, a running simulator, and a results dir whose host 'died' after 2 points."""
    plan_path = tmp_path / "plan.yaml"
    plan_path.write_text(LOOP_PLAN.format(channel=can_channel))
    config = SimConfig.from_mapping(yaml.safe_load(LOOP_PLAN.format(channel="x"))["sim"])
    bench = SimulatedBench(config, channel=can_channel, speed=10.0)
    bench.write_a2l(tmp_path / "sim.a2l")  # the plan's ecu.a2l
    plan = load_plan(plan_path)
    bench.start()
    out = tmp_path / "out"

    def no_safe_state(self):
        raise HostDied()

    monkeypatch.setattr(engine.Sweep, "_safe_state", no_safe_state)
    session = EcuSession(plan.ecu)
    session.open()
    sweep = engine.Sweep(plan, session, out_dir=out)
    sweep.sinks._sinks.append(DieAfterPoints(4))  # mid-second tuning
    with pytest.raises(HostDied):
        sweep.run()
    session.close()  # the link drops with the process; nothing is restored
    monkeypatch.undo()
    monkeypatch.setattr(safe_state, "RETRY_INTERVAL_S", 0.01)
    try:
        yield plan, bench, out
    finally:
        bench.stop()


def read_back(plan, names):
    with EcuSession(plan.ecu) as ecu:
        return {name: ecu.read(name) for name in names}


def test_restore_after_host_died(dead_sweep, capsys):
    plan, bench, out = dead_sweep
    before = load_results(out / "results.json")
    initial = before["calibration_initial"]
    assert before["status"] == "running" and initial[GAIN] == 1.0 and initial[AMP] == 0.0
    left = read_back(plan, initial)
    assert left[GAIN] == 2.0 and left[AMP] == 1.0 and left[ENA] == 1.0  # what the dead host left

    assert main(["restore", str(out)]) == 0
    assert read_back(plan, initial) == initial  # exactly calibration_initial, oscillator off
    doc = load_results(out / "results.json")
    assert doc["status"] == "stopped_early" and doc["stop_reason"] == STOP_REASON
    assert doc["stop_kind"] == "host_died"
    assert doc["restored"]["ok"] is True and doc["restored"]["calibration_final"] == initial
    assert doc["calibration_final"] == initial
    assert doc["tunings"] == before["tunings"]  # the points are untouched
    assert "ECU restored" in capsys.readouterr().out

    # restored once: a second restore is refused, one line, exit 2, nothing touched
    hashes = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.iterdir()}
    assert main(["restore", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nothing to restore" in err[0]
    assert {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.iterdir()} == hashes


def test_run_refuses_beside_an_unrestored_sweep(dead_sweep, tmp_path, capsys):
    plan, bench, out = dead_sweep
    hashes = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.iterdir()}
    for command in (["run", str(plan.source), "--out", str(out), "--plain"],
                    ["dry-run", str(plan.source), "--out", str(out), "--plain"],
                    ["resume", str(out)]):
        assert main(command) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"benchctl restore {out}" in err[0], err
    # a sibling DIR-N that never finished counts too
    (out.parent / "out-3").mkdir()
    (out.parent / "out-3" / "results.json").write_bytes((out / "results.json").read_bytes())
    (out / "results.json").write_text('{"status": "completed", "tunings": []}')
    assert main(["dry-run", str(plan.source), "--out", str(out), "--plain"]) == 2
    assert "out-3" in capsys.readouterr().err
    (out / "results.json").write_bytes((out.parent / "out-3" / "results.json").read_bytes())
    assert {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.iterdir()} == hashes
