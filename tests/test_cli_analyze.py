"""Tests of ``benchctl analyze`` through benchctl.cli.main."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from asammdf import MDF, Signal

from benchctl.cli import main
from benchctl.recording.readers import THESIS_SIGNALS, read_recording

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "recordings" / "closed_loop_pi.csv"
TRUTH = json.loads(EXAMPLE.with_suffix(".truth.json").read_text())
POINT_KEYS = {"period_s", "omega_rad_s", "gain", "gain_db", "phase_deg", "gain_db_ci",
              "phase_deg_ci", "periods_used", "samples_used", "settled", "t_start_s",
              "t_end_s"}
MARGIN_KEYS = {"gm", "gm_db", "omega_pc_rad_s", "pm_deg", "omega_gc_rad_s", "modulus_margin",
               "gm_db_ci", "pm_deg_ci"}


@pytest.fixture(scope="module")
def example_json(tmp_path_factory):
    out = tmp_path_factory.mktemp("analyze") / "out.json"
    assert main(["analyze", str(EXAMPLE), "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_analyze_prints_points_and_margins(capsys):
    assert main(["analyze", str(EXAMPLE)]) == 0
    out = capsys.readouterr().out
    assert "16 points, estimator default" in out
    assert "gain margin" in out and "phase margin" in out and "modulus margin" in out
    assert "95% interval" in out


def test_analyze_json_document(example_json):
    doc = example_json
    assert doc["estimator"] == "default"
    assert len(doc["points"]) == 16
    omegas = [p["omega_rad_s"] for p in doc["points"]]
    assert omegas == sorted(omegas)
    for p in doc["points"]:
        assert POINT_KEYS <= set(p)
        lo, hi = p["gain_db_ci"]
        assert lo <= p["gain_db"] <= hi
        assert p["gain"] == pytest.approx(10 ** (p["gain_db"] / 20))
    phases = [p["phase_deg"] for p in doc["points"]]
    assert -270 < phases[0] <= 90 and max(np.abs(np.diff(phases))) < 180   # unwrapped
    assert phases[-1] < -180
    margins = doc["margins"]
    assert MARGIN_KEYS <= set(margins)
    assert margins["gm_db"] == pytest.approx(TRUTH["margins"]["gm_db"], abs=0.3)
    assert margins["pm_deg"] == pytest.approx(TRUTH["margins"]["pm_deg"], abs=1.5)
    assert margins["gm"] == pytest.approx(10 ** (margins["gm_db"] / 20))
    assert margins["gm_bracketed"] and margins["pm_bracketed"]


def test_analyze_thesis_estimator_and_gzip(tmp_path):
    import gzip
    gz = tmp_path / "rec.csv.gz"
    gz.write_bytes(gzip.compress(EXAMPLE.read_bytes()))
    out = tmp_path / "thesis.json"
    assert main(["analyze", str(gz), "--estimator", "thesis", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["estimator"] == "thesis"
    assert all(p["estimator"] == "thesis" for p in doc["points"])
    assert doc["margins"]["gm_db"] == pytest.approx(TRUTH["margins"]["gm_db"], abs=0.5)


def test_analyze_mdf4_with_thesis_names(tmp_path, capsys):
    rec = read_recording(EXAMPLE)
    keep = rec.time_s < 60.0
    t = rec.time_s[keep]
    mdf = MDF(version="4.10")
    mdf.append([Signal(rec.hw[keep], t, name=THESIS_SIGNALS.hw + "\\ETKC:1"),
                Signal(rec.ch[keep], t, name=THESIS_SIGNALS.ch + "\\ETKC:1")])
    mdf.append([Signal(rec.period_s[keep].astype(np.float32), t, name=THESIS_SIGNALS.period
                       + "\\ETKC:1")])
    path = tmp_path / "inca.mf4"
    mdf.save(path, overwrite=True)
    mdf.close()
    assert main(["analyze", str(path)]) == 0
    assert "3 points" in capsys.readouterr().out


def _csv(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


HEADER = "time,hw,ch,period,osc\n"


def _rows(n, period="0.5", start=0):
    return "".join(f"{0.01 * (start + i):.2f},{math.sin(i / 5):.4f},{math.cos(i / 5):.4f},"
                   f"{period},0\n" for i in range(n))


@pytest.mark.parametrize("text, fragment", [
    ("time,hw,period\n0,1,0.5\n", ":1: missing column 'ch'"),
    (HEADER + _rows(3) + "0.01,1,1,0.5,0\n", ":5: time does not increase"),
    (HEADER + _rows(3) + "0.03,nan,1,0.5,0\n", ":5: hw: hw is empty or not a finite number"),
    (HEADER + _rows(300, "0") + _rows(30, "1", start=300), ":302: segment at t = 3 s "
                                                          "(period 1 s) lasts 0.3 s, shorter"),
    (HEADER + _rows(100, "0"), "no segment"),
    ("", "empty file"),
    (HEADER, ":2: no data rows"),
    (HEADER + "0,x,1,0.5,0\n", ":2: hw: 'x' is not a number"),
])
def test_bad_recordings_exit_2_with_one_line(tmp_path, capsys, text, fragment):
    path = _csv(tmp_path, text)
    assert main(["analyze", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"benchctl: error: {path}")
    assert fragment in err
    assert "\n" not in err and "Traceback" not in err


@pytest.mark.parametrize("args, fragment", [
    (["analyze", "/nonexistent/rec.csv"], "/nonexistent/rec.csv: cannot read"),
    (["analyze", str(EXAMPLE), "--signals", "hw"], "--signals: expected KEY=NAME"),
    (["analyze", str(EXAMPLE), "--signals", "ch=nope"], "missing column 'nope'"),
])
def test_bad_arguments_exit_2(capsys, args, fragment):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1


def test_unknown_mdf_signal_exit_2(tmp_path, capsys):
    t = np.arange(0, 1, 0.01)
    mdf = MDF(version="4.10")
    mdf.append([Signal(t, t, name="other")])
    path = tmp_path / "x.mf4"
    mdf.save(path, overwrite=True)
    mdf.close()
    assert main(["analyze", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: {THESIS_SIGNALS.hw}: signal not found" in err


def test_json_is_written_atomically(tmp_path):
    out = tmp_path / "out.json"
    out.write_text("old")
    assert main(["analyze", str(EXAMPLE), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["estimator"] == "default"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]   # no temp file left


def test_a_segment_without_response_is_reported_not_dropped(tmp_path, capsys):
    """Hw flat in one segment (the oscillator did not reach it): that point is written
    with nulls and left out of the margins; the other segments still count."""
    t = np.arange(0, 30, 0.01)
    period = np.where(t < 15, 0.5, 0.25)
    w = 2 * np.pi / period
    hw = np.where(t < 15, np.cos(w * t), 0.0) + 19.0
    ch = np.where(t < 15, 0.5 * np.cos(w * t + 2.0), 0.1 * np.sin(3 * t)) + 19.0
    text = "time,hw,ch,period\n" + "".join(f"{a:.2f},{b:.6f},{c:.6f},{d:g}\n"
                                          for a, b, c, d in zip(t, hw, ch, period))
    path = tmp_path / "rec.csv"
    path.write_text(text)
    out = tmp_path / "out.json"
    assert main(["analyze", str(path), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["points"]) == 2
    flat = doc["points"][1]
    assert flat["period_s"] == 0.25 and flat["gain_db"] is None and flat["phase_deg"] is None
    assert flat["gain_db_ci"] == [None, None]
    assert "no component" in flat["reason"]
    assert doc["points"][0]["gain_db"] == pytest.approx(20 * math.log10(0.5), abs=1e-4)
    assert "Hw has no component" in capsys.readouterr().out


def test_skip_short_leaves_out_a_cut_segment(tmp_path, capsys):
    # a whole 0.5 s segment, then a 1 s segment cut after 0.3 s (an early stop)
    text = HEADER + _rows(300, "0.5") + _rows(30, "1", start=300)
    path = _csv(tmp_path, text)
    assert main(["analyze", str(path)]) == 2
    assert "--skip-short" in capsys.readouterr().err
    assert main(["analyze", str(path), "--skip-short", "--json", str(tmp_path / "a.json")]) == 0
    doc = json.loads((tmp_path / "a.json").read_text())
    assert [p["period_s"] for p in doc["points"]] == [0.5]


def test_analyze_widens_the_intervals_next_to_a_lightly_damped_mode(tmp_path):
    """A recording of a loop with a 1.8 dB gain margin (its mode at 12.8 rad/s decays with
    a 2.4 s time constant) swept at 3, 11.5, 12.8 and 14.2 rad/s: the points next to the
    mode report intervals widened for its correlation of their periods, the time constant
    from the recording's own response; the one at 3 rad/s keeps its own."""
    from scipy import signal

    from benchctl.estimation.synthetic import DiscreteLoop

    ts = 0.01
    loop = DiscreteLoop.from_continuous([30.0], [1 / 200, 1 / 5 + 1 / 40, 1.0, 0.0], ts)
    omegas, seconds = [3.0, 11.5, 12.78, 14.2], [25.0, 25.0, 25.0, 25.0]
    omega = np.concatenate([np.full(int(s / ts), w) for w, s in zip(omegas, seconds)])
    n = omega.size
    t = np.arange(n) * ts
    osc = 0.8 * np.sin(np.concatenate(([0.0], np.cumsum(omega[:-1] * ts))))
    rng = np.random.default_rng(2)
    k = math.exp(-ts / 0.3)
    v = signal.lfilter([1 - k], [1, -k], rng.standard_normal(n) * math.sqrt((1 + k) / (1 - k)))
    num, den = loop.sensitivity_filter()
    hw = signal.lfilter(num, den, osc + 0.05 * v)
    ch = hw - osc
    path = tmp_path / "mode.csv"
    with path.open("w") as f:
        f.write("time,hw,ch,period,osc\n")
        for row in zip(t, hw, ch, 2 * np.pi / omega, osc):
            f.write(",".join(f"{x:.6f}" for x in row) + "\n")
    out = tmp_path / "mode.json"
    assert main(["analyze", str(path), "--json", str(out)]) == 0
    points = {round(p["omega_rad_s"], 1): p for p in json.loads(out.read_text())["points"]}
    assert set(points) == {3.0, 11.5, 12.8, 14.2}
    assert "time constant" not in points[3.0]["reason"]
    for w in (11.5, 12.8, 14.2):
        assert "time constant" in points[w]["reason"], points[w]["reason"]
        assert points[w]["ci_serial_factor_gain"] >= 1.5
