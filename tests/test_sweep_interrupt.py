"""A sweep interrupted from outside: Ctrl-C, SIGTERM, kill -9 (in a subprocess)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from asammdf import MDF

from benchctl.report.results import load_results

PLAN = Path(__file__).parent / "data" / "plans" / "loop-short.yaml"
REPO = Path(__file__).resolve().parents[1]


def start_dry_run(out: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, "-m", "benchctl", "dry-run", str(PLAN), "--out", str(out), "--plain"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO,
    )


def wait_for_line(proc: subprocess.Popen, fragment: str, timeout_s: float = 120.0) -> list[str]:
    lines, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if fragment in line:
            return lines
    proc.kill()
    raise AssertionError(f"never saw {fragment!r}; got {lines[-5:]}")


@pytest.mark.parametrize("signum, name", [(signal.SIGINT, "SIGINT"), (signal.SIGTERM, "SIGTERM")])
def test_interrupt_mid_point_leaves_ecu_restored(tmp_path, signum, name):
    out = tmp_path / "out"
    proc = start_dry_run(out)
    # the second tuning's calibration has been written and a point is integrating
    wait_for_line(proc, "tuning 2/2")
    wait_for_line(proc, "integrating")
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    doc = load_results(out / "results.json")
    assert doc["status"] == "stopped_early"
    assert doc["stop_reason"] == f"interrupted by {name}"
    assert doc["calibration_final"] == doc["calibration_initial"]
    assert doc["calibration_final"]["loop_gain"] == 1.0
    assert doc["calibration_final"]["cVcAesCo_X_OscrAmp"] == 0.0
    assert "every calibration restored and verified" in err
    assert "Traceback" not in err
    MDF(out / "recording.mf4")  # closed, valid


def test_results_and_recording_valid_after_kill_9(tmp_path):
    out = tmp_path / "out"
    proc = start_dry_run(out)
    wait_for_line(proc, "T = 0.5 s done")
    proc.kill()  # SIGKILL: no safe state, no finish
    proc.communicate(timeout=30)
    doc = json.loads((out / "results.json").read_text())  # valid JSON
    assert doc["status"] == "running"
    assert len(doc["tunings"][0]["points"]) >= 2
    hw = MDF(out / "recording.mf4").get("sVcAesHw_X_ThrTar")
    # every sample behind a point in results.json is in the recording
    last_point_end_s = max(p["t_end_s"] for t in doc["tunings"] for p in t["points"])
    assert hw.timestamps[-1] >= last_point_end_s - 1e-6
