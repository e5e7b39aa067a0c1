"""``benchctl report``: the page's numbers against results.json, partial sweeps, comparisons, CSV.

The sweep is a real short dry run (``short_sweep_dir``, once per session); variants are
copies with results.json edited.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from report_support import combined, copy_sweep, display_tolerance, parse_numbers, short_plan

from benchctl.cli import main
from benchctl.errors import ReportError
from benchctl.report.cells import lookup
from benchctl.report.compare import combined_half_width
from benchctl.report.html import write_report
from benchctl.report.margins_csv import COLUMNS, read_rows, write_margins_csv
from benchctl.report.traces import decimation_index, event_kind

REPO = Path(__file__).resolve().parents[1]


def documents(*dirs: Path) -> list[dict]:
    return [json.loads((d / "results.json").read_text()) for d in dirs]


def resolve(key: str, docs: list[dict]):
    sweep, path = key.split(":", 1)
    return lookup(docs[int(sweep)], path)


def check_every_number(page: str, docs: list[dict]) -> list[dict[str, str]]:
    """Every number of the page is the value in results.json (or derived from such), shown
    rounded to what it prints. Returns the numbers."""
    numbers = parse_numbers(page)
    for num in numbers:
        value = float(num["data-value"])
        if "data-key" in num:
            source = resolve(num["data-key"], docs)
            assert source is not None, f"{num['data-key']} is not in results.json"
            assert value == source, f"{num['data-key']}: page {value!r} != results {source!r}"
        else:
            args = num["data-args"].split("|")
            if num["data-op"] == "sub":
                expected = resolve(args[0], docs) - resolve(args[1], docs)
            else:
                assert num["data-op"] == "hyp_half", num
                expected = combined(resolve(args[0], docs), resolve(args[1], docs))
            assert math.isclose(value, expected, rel_tol=1e-12, abs_tol=1e-12), num
        assert abs(float(num["text"]) - value) <= display_tolerance(num["text"]), num
    return numbers


# ----------------------------------------------------------------------------- one sweep


@pytest.fixture(scope="module")
def report(short_sweep_dir, tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("report") / "report.html"
    assert write_report([short_sweep_dir], out) == out
    return out, out.read_text(encoding="utf-8")


def test_every_number_equals_results_json(short_sweep_dir, report):
    _, page = report
    (doc,) = documents(short_sweep_dir)
    keys = {n.get("data-key") for n in check_every_number(page, [doc])}
    # and every margin and every point of results.json is on the page (where not null)
    expected = []
    for i, tuning in enumerate(doc["tunings"]):
        expected += [f"tunings[{i}].margins.{name}" for name in (
            "gm_db", "gm", "pm_deg", "omega_pc_rad_s", "omega_gc_rad_s", "modulus_margin",
            "gm_db_ci[0]", "gm_db_ci[1]", "pm_deg_ci[0]", "pm_deg_ci[1]")]
        expected += [f"tunings[{i}].truth.margins.{name}" for name in ("gm_db", "pm_deg")]
        for j, _ in enumerate(tuning["points"]):
            expected += [f"tunings[{i}].points[{j}].{name}" for name in (
                "period_s", "omega_rad_s", "gain", "gain_db", "phase_deg", "gain_db_ci[0]",
                "gain_db_ci[1]", "phase_deg_ci[0]", "phase_deg_ci[1]", "periods_used",
                "snr_hw_db", "snr_ch_db")]
    present = [path for path in expected if lookup(doc, path) is not None]
    assert len(present) > 0.9 * len(expected)
    missing = [path for path in present if f"0:{path}" not in keys]
    assert not missing
    # a margin results.json does not have is n/a, never a number
    assert doc["tunings"][0]["margins"]["pm_deg"] is None  # the short sweep's K=1: not bracketed
    assert "0:tunings[0].margins.pm_deg" not in keys
    assert "0:bench_time_s" in keys


def test_plots_carry_the_points_and_open_offline(short_sweep_dir, report):
    _, page = report
    (doc,) = documents(short_sweep_dir)
    start = page.index('<script type="application/json" id="fig-bode">') + 46
    bode = json.loads(page[start:page.index("</script>", start)])
    measured = [t for t in bode["data"] if t.get("mode") == "lines+markers"]
    assert len(measured) == 2 * len(doc["tunings"])  # gain and phase per tuning
    for tuning, gain in zip(doc["tunings"], measured[::2]):
        assert gain["x"] == [p["omega_rad_s"] for p in tuning["points"]]
        assert gain["y"] == [p["gain_db"] for p in tuning["points"]]
    assert '<img class="fallback"' in page and "data:image/png;base64," in page
    # self-contained: the markup outside the scripts fetches nothing (the browser test
    # watches every request the page makes, plotly.js included)
    markup = re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S)
    assert re.findall(r'(?:src|href)="(?!#|data:)', markup) == []
    assert "Plotly.newPlot" in page and "plotly.js v" in page.lower()


def test_points_traces_and_events(short_sweep_dir, report):
    _, page = report
    (doc,) = documents(short_sweep_dir)
    n_points = sum(len(t["points"]) for t in doc["tunings"])
    assert page.count('<figure class="trace"') == n_points
    assert page.count('data-role="hw"') == page.count('data-role="ch"') == n_points
    assert page.count('data-role="osc"') == n_points
    assert f'<table class="margins" data-rows="{len(doc["tunings"])}"' in page
    assert page.count('<table class="points"') == len(doc["tunings"])
    # the events log: every write of the oscillator, with its read-back
    assert "cVcAesCo_X_OscrAmp = 1 (raw 1)" in page and "loop_gain = 2" in page
    assert '<td class="kind-write">write</td>' in page and "<td>equal</td>" in page
    assert "next: tuning K=2" in page
    assert "GM ≥ 1 dB, PM ≥ 20 deg" in page  # thresholds, from the plan the recording names


def test_decimation_keeps_peaks_and_ends():
    t = np.arange(20000)
    values = np.sin(2 * np.pi * t / 250.0)
    values[12345] = 5.0
    keep = decimation_index({"x": values}, 100, 19000, 400)
    assert keep[0] == 100 and keep[-1] == 18999 and keep.size <= 402
    assert 12345 in keep
    assert np.all(np.diff(keep) > 0)


# ----------------------------------------------------------------------------- new fields


def test_fields_other_issues_add_are_shown_when_present(short_sweep_dir, tmp_path):
    (doc,) = documents(short_sweep_dir)
    doc["link"] = {"timeouts": 2, "repeats": 5, "resyncs": 1, "reconnects": 0}
    doc["ecu_identity"] = {"id": "SIM-ECU 1.0", "epk": "EPK_2026_12"}
    doc["critical"] = {"calibration": "loop_gain", "value": 3.16, "lo": 3.0, "hi": 3.3,
                       "tunings_used": 2}
    quiet = {"passed": True, "duration_s": 2.5, "ch_pp": 0.013, "ratio": 1.1,
             "omega_rad_s": None, "reason": "no unexplained oscillation"}
    doc["quiet_check_initial"] = quiet
    predicted_gm = {"value": 2.5, "margin": 2.1, "lo": 1.2, "hi": 3.0, "tunings_used": 2}
    doc["forecast_next"] = {"tuning": "K=2.5", "gain_margin_db": predicted_gm,
                            "phase_margin_deg": None, "stop_reason": "GM would be below 3 dB"}
    doc["resumed"] = ["from point 3 of K=2"]
    doc["restored"] = {"loop_gain": 1.0}
    first = doc["tunings"][0]
    first["quiet_check"] = {**quiet, "reason": None}
    first["prediction"] = {"gain_margin_db": 9.5, "lo": 8.9, "hi": 10.1}  # flat, as in the brief
    doc["tunings"][1]["prediction"] = {  # as the sweep writes it
        "gain_margin_db": {"value": 2.0, "margin": 4.2, "lo": 3.1, "hi": 5.3, "tunings_used": 1},
        "phase_margin_deg": {"value": 2.0, "margin": 47.0, "lo": 40.0, "hi": 54.0,
                             "tunings_used": 1}, "stop_reason": None}
    first["truth"]["describing_function"] = {k: v for k, v in first["truth"].items() if k != "describing_function"}
    first["points"][0].update(role="coarse", added=False, amplitude=1.0)
    first["margins"]["gm_db_interpolated"] = first["margins"]["gm_db"]
    first["margins"]["gm_db"] = None
    directory = copy_sweep(short_sweep_dir, tmp_path / "new-fields")
    (directory / "results.json").write_text(json.dumps(doc))
    page = write_report([directory], tmp_path / "r.html").read_text()
    keys = {n.get("data-key") for n in check_every_number(page, [doc])}
    assert {"0:link.timeouts", "0:link.repeats", "0:critical.value", "0:critical.lo",
            "0:tunings[0].prediction.gain_margin_db", "0:tunings[0].quiet_check.ch_pp",
            "0:tunings[0].truth.describing_function.margins.gm_db", "0:tunings[0].margins.gm_db_interpolated",
            "0:tunings[0].points[0].amplitude", "0:tunings[1].prediction.gain_margin_db.margin",
            "0:tunings[1].prediction.phase_margin_deg.hi", "0:quiet_check_initial.ch_pp",
            "0:forecast_next.gain_margin_db.margin", "0:forecast_next.gain_margin_db.lo"} <= keys
    assert "0:tunings[0].margins.gm_db" not in keys
    assert "GET_ID SIM-ECU 1.0; EPK EPK_2026_12" in page
    assert "n/a (interpolated " in page and "quiet check passed" in page
    assert "from point 3 of K=2" in page and "<td>coarse</td>" in page
    assert "K=2.5: GM " in page and "not written: GM would be below 3 dB" in page
    rows = read_rows(write_margins_csv([directory], tmp_path / "m.csv").read_text())
    assert [number(r["predicted_gm_db"]) for r in rows] == [9.5, 4.2]
    assert [number(r["predicted_pm_deg_lo"]) for r in rows] == [None, 40.0]


def test_absent_fields_show_na(short_sweep_dir, tmp_path):
    # an older sweep's results.json: no link counters, no ECU identity, no critical value
    old = tmp_path / "old"
    shutil.copytree(short_sweep_dir, old)
    doc = json.loads((old / "results.json").read_text())
    for key in ("link", "ecu_identity", "critical"):
        doc.pop(key, None)
    (old / "results.json").write_text(json.dumps(doc))
    page = write_report([old], tmp_path / "old.html").read_text(encoding="utf-8")
    assert "n/a (not recorded)" in page  # link counters
    assert "GET_ID n/a; EPK n/a" in page
    assert "critical value: n/a" in page  # a one-calibration sweep without `critical`


# ----------------------------------------------------------------------------- partial, bad


def test_sweep_killed_mid_run_is_reported_as_cut_short(tmp_path):
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    plan = short_plan(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "benchctl", "dry-run", str(plan), "--out",
                             str(out), "--plain", "--speed", "1000"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True, env=env, cwd=REPO)
    deadline = time.monotonic() + 120
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if "T = 0.5 s done" in line or not line:  # the first point is in results.json
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert main(["report", str(out)]) == 0
    page = (out / "report.html").read_text()
    (doc,) = documents(out)
    assert doc["status"] == "running"
    assert "this sweep is still running or was cut short" in page
    check_every_number(page, [doc])
    assert page.count('<figure class="trace"') == sum(len(t["points"]) for t in doc["tunings"]) >= 1


def test_bad_directories_get_one_line_and_exit_2(short_sweep_dir, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    damaged = copy_sweep(short_sweep_dir, tmp_path / "damaged")
    text = (damaged / "results.json").read_text()
    (damaged / "results.json").write_text(text[: len(text) // 2])
    wrong = copy_sweep(short_sweep_dir, tmp_path / "wrong", status="paused")
    cases = [(empty, "no results.json"), (damaged, "results are not valid JSON"),
             (wrong, "status: must be one of"), (tmp_path / "missing", "does not exist")]
    for directory, message in cases:
        assert main(["report", str(directory), "--out", str(tmp_path / "x.html")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
        assert "Traceback" not in err
    assert not (tmp_path / "x.html").exists()


# ----------------------------------------------------------------------------- comparison


def shifted(short_sweep_dir: Path, target: Path, tuning: int, gm_shift_db: float) -> Path:
    (doc,) = documents(short_sweep_dir)
    margins = doc["tunings"][tuning]["margins"]
    margins["gm_db"] += gm_shift_db
    margins["gm_db_ci"] = [v + gm_shift_db for v in margins["gm_db_ci"]]
    directory = copy_sweep(short_sweep_dir, target)
    (directory / "results.json").write_text(json.dumps(doc))
    return directory


def test_comparison_judges_differences_by_the_intervals(short_sweep_dir, tmp_path, capsys):
    (doc,) = documents(short_sweep_dir)
    ci = doc["tunings"][0]["margins"]["gm_db_ci"]
    limit = combined(ci, ci)
    assert combined_half_width(tuple(ci), tuple(ci)) == pytest.approx(limit)
    big = shifted(short_sweep_dir, tmp_path / "big", 0, 3.0 * limit)
    small = shifted(short_sweep_dir, tmp_path / "small", 0, 0.5 * limit)
    out = tmp_path / "cmp.html"
    assert main(["report", str(short_sweep_dir), str(big), str(small), "--out", str(out)]) == 0
    page = out.read_text()
    docs = documents(short_sweep_dir, big, small)
    check_every_number(page, docs)
    assert '<table class="comparison" data-rows="10"' in page  # 2 tunings x 5 margins
    rows = page[page.index('<table class="comparison"'):].split("</table>")[0].split("<tr>")
    gm_row = next(r for r in rows if "K=1" in r and "GM [dB]" in r)
    verdicts = [c for c in gm_row.split("<td") if "intervals" in c]
    assert "yes: larger than the intervals explain" in verdicts[0]  # big vs reference
    assert "no: within the intervals" in verdicts[1]                # small vs reference
    assert "1.96·√(s₁² + s₂²)" in page


def test_sweeps_with_other_tunings_cannot_be_compared(short_sweep_dir, tmp_path, capsys):
    (doc,) = documents(short_sweep_dir)
    doc["tunings"][1]["calibration"] = {"loop_gain": 3.0}
    other = copy_sweep(short_sweep_dir, tmp_path / "other")
    (other / "results.json").write_text(json.dumps(doc))
    assert main(["report", str(short_sweep_dir), str(other), "--out", str(tmp_path / "c.html")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot compare: tuning 'K=2' sets loop_gain=3" in err
    renamed = copy_sweep(short_sweep_dir, tmp_path / "renamed", tunings=[{"name": "K=9", "points": []}])
    with pytest.raises(ReportError, match=r"tunings \[K=9\] differ from run.s \[K=1, K=2\]"):
        write_report([short_sweep_dir, renamed], tmp_path / "c.html")
    started = copy_sweep(short_sweep_dir, tmp_path / "started", tunings=[], status="running")
    with pytest.raises(ReportError, match="no tuning in common"):
        write_report([short_sweep_dir, started], tmp_path / "c.html")


# ----------------------------------------------------------------------------- CSV


def number(field: str) -> float | None:
    return None if field == "" else float(field)


def test_csv_holds_the_margins_bit_for_bit(short_sweep_dir, tmp_path):
    out = write_margins_csv([short_sweep_dir], tmp_path / "m.csv")
    rows = read_rows(out.read_text())
    (doc,) = documents(short_sweep_dir)
    assert list(rows[0]) == list(COLUMNS) and len(rows) == len(doc["tunings"])
    for row, tuning in zip(rows, doc["tunings"]):
        margins, truth = tuning["margins"], tuning["truth"]["margins"]
        assert row["tuning"] == tuning["name"] and row["varied_calibration"] == "loop_gain"
        assert number(row["gm_db"]) == margins["gm_db"]
        assert number(row["pm_deg"]) == margins["pm_deg"]  # K=1: null, an empty field
        assert number(row["pm_deg_hi"]) == margins["pm_deg_ci"][1]
        assert number(row["modulus_margin"]) == margins["modulus_margin"]
        assert number(row["gm_db_minus_truth"]) == margins["gm_db"] - truth["gm_db"]
        predicted = ((tuning.get("prediction") or {}).get("gain_margin_db") or {}).get("margin")
        assert number(row["predicted_gm_db"]) == predicted  # the first tuning has none: empty


def test_cli_writes_report_and_csv(short_sweep_dir, tmp_path, capsys):
    copy = copy_sweep(short_sweep_dir, tmp_path / "copy")
    assert main(["report", str(copy), "--csv", str(tmp_path / "m.csv")]) == 0
    out = capsys.readouterr().out
    assert f"report: {copy / 'report.html'}" in out and "margins CSV:" in out
    assert (copy / "report.html").stat().st_size < 10_000_000
    assert len(read_rows((tmp_path / "m.csv").read_text())) == 2


def test_sweep_killed_before_its_first_point(short_sweep_dir, tmp_path, capsys):
    """results.json with no tuning yet and a recording cut in its first block: a report all
    the same, saying what is missing; asammdf's noise stays off stderr."""
    directory = tmp_path / "early"
    directory.mkdir()
    (directory / "results.json").write_text(json.dumps(
        {"plan": "loop-short", "status": "running", "tunings": []}))
    head = (short_sweep_dir / "recording.mf4").read_bytes()[:3000]
    (directory / "recording.mf4").write_bytes(head)
    assert main(["report", str(directory)]) == 0
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "still running or was cut short" in captured.err
    page = (directory / "report.html").read_text()
    assert "recording not readable: MdfException" in page
    assert "No tuning measured yet" in page
    assert parse_numbers(page) == []


@pytest.mark.parametrize("text, kind", [
    ("watchdog: sVcAesHw_X_ThrTar = 2.1 above 2", "watchdog"),
    ("link: timeout on SHORT_UPLOAD, repeated", "link"),
    ("reconnect 1 of 3", "link"),
    ("sweep stopped_early: gain margin 1.2 dB < 3 dB", "stop"),
    ("sweep failed: SafeStateError", "stop"),
    ("sweep completed", "sweep"),
    ("next: tuning K=2", "sweep"),
    ("period 0.5 s in effect", "sweep"),
])
def test_event_kinds(text, kind):
    assert event_kind(text) == kind
