"""kill -9 of ``benchctl run`` at several moments, then ``benchctl restore``: the ECU is back, every time.

The ECU is ``python -m sim --eth udp:127.0.0.1:0`` in its own process, so it outlives
the killed master exactly as a bench ECU does: the tuning written and the oscillator on.
After ``benchctl restore DIR`` a fresh master reads every calibration back over XCP and
finds exactly ``calibration_initial``, the oscillator off. A raw XCP read (no pyxcp, no
benchctl) of ``loop_gain`` agrees. And a ``run`` that an ECU fault stops (a lost answer)
is completed by ``benchctl resume`` against the same simulator.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys

import pytest
import yaml

from benchctl.cli import main
from benchctl.ecu.session import EcuSession
from benchctl.plan import load_plan
from benchctl.report.results import load_results
from benchctl.sweep.restore import STOP_REASON
from sim.config import SimConfig
from sim.ecu import SimulatedEcu
from tests.sim_eth_support import CONNECT, ROOT, RawXcpEth, short_upload, sim_process

SIM = {"model": "loop", "loop": {"num": [1.0, 1.5], "den": [0.0024, 0.11, 1.0, 0.0], "delay_s": 0.04},
       "noise": {"hw": 0.02, "ch": 0.02}, "speed": 20}  # fmt: skip
LOOP_GAIN = SimulatedEcu(SimConfig.from_mapping(SIM)).memory.symbol("loop_gain")
AMP, ENA = "cVcAesCo_X_OscrAmp", "cVcAesCo_B_OscrEna"


def plan_text(port: int, a2l: str) -> str:
    plan = {
        "name": "kill-9",
        "ecu": {"transport": {"type": "eth", "protocol": "udp", "host": "127.0.0.1", "port": port},
                "timeout_s": 1.0, "a2l": a2l},
        "signals": {"hw": "sVcAesHw_X_ThrTar", "ch": "sVcAesCh_X_ThrPosnTar", "osc": "sVcAesCo_Z_Oscr",
                    "period": "rVcAesCo_t_OscrPerd", "event": "10ms"},
        "oscillator": {"period": "cVcAesCo_t_OscrPerd", "amplitude": "cVcAesCo_X_OscrAmp",
                       "enable": "cVcAesCo_B_OscrEna"},
        "tunings": [{"name": "K=1.5", "calibration": {"loop_gain": 1.5}},
                    {"name": "K=2.5", "calibration": {"loop_gain": 2.5}}],
        "frequencies": {"periods_s": [0.5, 0.25], "amplitude": 1.0, "refine": False,
                        "settle": {"min_periods": 4, "max_periods": 20, "ci_gain_db": 0.5, "ci_phase_deg": 3.0}},
        "stop": {"min_gain_margin_db": None, "min_phase_margin_deg": None},
    }  # fmt: skip
    return yaml.safe_dump(plan, sort_keys=False)


# (what the run has printed when it is killed, how many times it must have printed it)
MOMENTS = {
    "after the first tuning write": ("T = 0.5 s: waiting for period", 1),
    "mid-point": ("T = 0.25 s: settling", 1),
    "between tunings": ("T = 0.25 s done", 1),
    "second tuning, mid-point": ("T = 0.5 s: settling", 2),
}


def kill_run_when(plan, out, fragment: str, count: int) -> list[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "benchctl", "run", str(plan), "--out", str(out), "--plain"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    lines: list[str] = []
    try:
        while True:
            line = proc.stdout.readline()
            assert line, f"the run ended before {fragment!r}: {lines[-5:]} {proc.stderr.read()}"
            lines.append(line)
            if fragment in line:
                count -= 1
                if count == 0:
                    break
    finally:
        proc.kill()  # SIGKILL: no safe state, no finish
        proc.communicate(timeout=30)
    return lines


def raw_loop_gain(port: int) -> float:
    client = RawXcpEth("udp", port)
    try:
        client.command(CONNECT)
        answer = client.command(short_upload(LOOP_GAIN.address, 4))
    finally:
        client.close()
    return struct.unpack("<f", answer.data[1:])[0]


@pytest.mark.parametrize("moment", list(MOMENTS))
def test_restore_after_kill_9(tmp_path, capsys, moment):
    a2l = tmp_path / "sim.a2l"
    with sim_process(tmp_path, "udp", config=SIM, args=("--a2l", str(a2l))) as sim:
        plan = tmp_path / "plan.yaml"
        plan.write_text(plan_text(sim.port, a2l.name), encoding="utf-8")
        out = tmp_path / "out"
        kill_run_when(plan, out, *MOMENTS[moment])
        before = load_results(out / "results.json")
        initial = before["calibration_initial"]
        assert before["status"] == "running" and initial["loop_gain"] == 1.0 and initial[AMP] == 0.0
        names = list(initial)
        with EcuSession(load_plan(plan).ecu) as ecu:
            left = {name: ecu.read(name) for name in names}
        assert left[AMP] == 1.0 and left[ENA] == 1.0  # the oscillator on, as the dead host left it
        assert left["loop_gain"] in (1.5, 2.5)

        # after a kill -9, run refuses the directory until it is restored
        assert main(["run", str(plan), "--out", str(out), "--plain"]) == 2
        assert "benchctl restore" in capsys.readouterr().err

        assert main(["restore", str(out)]) == 0, capsys.readouterr()
        with EcuSession(load_plan(plan).ecu) as ecu:
            after = {name: ecu.read(name) for name in names}
        assert after == initial  # exactly calibration_initial, the oscillator off
        assert raw_loop_gain(sim.port) == initial["loop_gain"]
    doc = load_results(out / "results.json")
    assert doc["restored"]["ok"] is True and doc["restored"]["calibration_final"] == initial
    assert doc["status"] == "stopped_early" and doc["stop_reason"] == STOP_REASON
    assert doc["stop_kind"] == "host_died"
    assert doc["tunings"] == before["tunings"]


def test_run_stopped_by_a_fault_then_resumed_over_ethernet(tmp_path, capsys):
    # the 10th DOWNLOAD's answer is lost, and so are those of both repeats (ecu.retries: 2):
    # tuning 2's first point cannot be written (an ECU fault the link does not survive)
    config = dict(SIM, faults=[{"kind": "drop_answer", "command": "DOWNLOAD", "nth": n} for n in (10, 11, 12)])
    a2l = tmp_path / "sim.a2l"
    with sim_process(tmp_path, "udp", config=config, args=("--a2l", str(a2l))) as sim:
        plan = tmp_path / "plan.yaml"
        plan.write_text(plan_text(sim.port, a2l.name), encoding="utf-8")
        out = tmp_path / "out"
        assert main(["run", str(plan), "--out", str(out), "--plain"]) == 1
        capsys.readouterr()
        before = load_results(out / "results.json")
        assert before["status"] == "failed" and before["stop_kind"] == "fault", before["stop_reason"]
        assert before["calibration_final"] == before["calibration_initial"]
        assert [len(t["points"]) for t in before["tunings"]] == [2, 0]

        assert main(["resume", str(out), "--plain"]) == 0, capsys.readouterr()
        assert "recording-2.mf4" in capsys.readouterr().out
        with EcuSession(load_plan(plan).ecu) as ecu:
            after = {name: ecu.read(name) for name in before["calibration_initial"]}
    doc = load_results(out / "results.json")
    assert doc["status"] == "completed" and doc["stop_kind"] is None
    assert doc["tunings"][0] == before["tunings"][0]  # the completed tuning, byte for byte
    assert [len(t["points"]) for t in doc["tunings"]] == [2, 2]
    assert doc["resumed"][0]["tunings_skipped"] == ["K=1.5"] and doc["resumed"][0]["stop_kind_before"] == "fault"
    assert after == doc["calibration_initial"] == doc["calibration_final"]
    assert (out / "recording.mf4").is_file() and (out / "recording-2.mf4").is_file()
