"""A dry run stopped by SIGTERM in its second tuning, resumed by ``benchctl resume`` (subprocesses).

The resumed sweep's margins agree with an uninterrupted dry run's within their
intervals, the points measured before the stop are kept, the recording is continued as
``recording-2.mf4`` and ``benchctl analyze DIR`` reads both segments.
"""

from __future__ import annotations

import json
import math
import signal

from asammdf import MDF
from test_sweep_interrupt import PLAN, REPO, start_dry_run, wait_for_line

from benchctl.cli import main
from benchctl.plan import load_plan
from benchctl.report.results import load_results
from benchctl.sweep.wiring import dry_run


def run_cli(*args):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "benchctl", *args], capture_output=True, text=True,
                          env=env, cwd=REPO, timeout=300)


def test_resume_after_sigterm_matches_an_uninterrupted_run(tmp_path, capsys):
    out = tmp_path / "out"
    proc = start_dry_run(out)
    wait_for_line(proc, "tuning 2/2")
    wait_for_line(proc, "T = 0.5 s done")
    wait_for_line(proc, "integrating")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    before = load_results(out / "results.json")
    assert before["status"] == "stopped_early" and before["stop_kind"] == "signal"
    assert len(before["tunings"]) == 2 and 2 <= len(before["tunings"][1]["points"]) < 5

    resumed = run_cli("resume", str(out), "--plain")
    assert resumed.returncode == 0, resumed.stderr
    assert "recording-2.mf4" in resumed.stdout
    doc = load_results(out / "results.json")
    assert doc["status"] == "completed" and doc["stop_kind"] is None
    assert doc["tunings"][0] == before["tunings"][0]  # the completed tuning, byte for byte
    for point in before["tunings"][1]["points"]:
        assert point in doc["tunings"][1]["points"]
    (entry,) = doc["resumed"]
    assert entry["reason_before"] == "interrupted by SIGTERM" and entry["tunings_skipped"] == ["K=1"]
    assert doc["calibration_final"] == doc["calibration_initial"]
    events = MDF(out / "recording-2.mf4").get("event_text")
    texts = [bytes(t).rstrip(b"\0").decode() for t in events.samples]
    assert texts[0].startswith("resumed: segment recording-2.mf4")
    assert "next: tuning K=1" not in texts and "next: tuning K=2" in texts

    whole = dry_run(load_plan(PLAN), tmp_path / "whole")
    assert whole.status == "completed"
    reference = load_results(whole.results_path)
    # the plan's five points in every tuning (refine may add others where the noise leaves a
    # crossing loosely bracketed: their number varies from run to run)
    assert all(sum(not p["added"] for p in t["points"]) == 5 for t in doc["tunings"])
    for got, want in zip(doc["tunings"], reference["tunings"], strict=True):
        for key, ci in (("gm_db", "gm_db_ci"), ("pm_deg", "pm_deg_ci")):
            g, w = got["margins"][key], want["margins"][key]
            if w is None:
                assert g is None
                continue
            lo, hi = got["margins"][ci]
            wlo, whi = want["margins"][ci]
            # two runs' independent estimates: their difference within 1.5 times its own 95 %
            # interval (from each interval's side facing the other; a false alarm 0.3 % of the
            # time). "Each inside the other's interval" asks the difference to be within one
            # half-width: it failed once in a full suite run (pm 44.17 against 44.96,
            # half-widths 0.66 and 0.68), which two agreeing runs give a few % of the time
            half = math.hypot(hi - g, w - wlo) if g <= w else math.hypot(g - lo, whi - w)
            assert abs(g - w) <= 1.5 * half, (key, g, w, (lo, hi), (wlo, whi))

    # analyze reads both segments of the resumed tuning
    assert main(["analyze", str(out), "--tuning", "K=2", "--skip-short", "--json", str(tmp_path / "a.json")]) == 0
    capsys.readouterr()
    analysis = json.loads((tmp_path / "a.json").read_text())
    periods = {round(p["period_s"], 3) for p in analysis["points"]}
    assert periods == {round(p["period_s"], 3) for p in doc["tunings"][1]["points"]}
    assert {1.0, 0.5, 0.3, 0.25, 0.2} <= periods
    assert abs(analysis["margins"]["gm_db"] - doc["tunings"][1]["margins"]["gm_db"]) < 0.5
