"""benchctl validate: a summary and exit 0, or every problem one per line and exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchctl.cli import main
from benchctl.commands.validate import format_duration
from plan_fixtures import BASE_PLAN, edit, line_of, write

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.fixture(autouse=True)
def wide_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")


def test_valid_plan_prints_the_summary(capsys):
    status = main(["validate", str(CONFIGS / "static-waves-2.yaml")])
    out, err = capsys.readouterr()
    assert status == 0 and err == ""
    assert "valid plan 'static-waves-2'" in out
    assert "9 tunings x 8 frequencies = 72 points" in out
    # refine (the default in adaptive mode) adds a point in the 3-octave gap: 1.41 s
    assert "Refined: up to 10 points per tuning may be added" in out and "1.414 s" in out
    # 12m55s of points, plus 10 quiet checks of 2 s and 8 kicks of at least 0.2 s (one period
    # at the plan's shortest) before the later tunings' writes
    assert "Bench time in total:   min 13m16s" in out
    assert "8 kicks before a tuning's write, min 0.2s, typical 0.4s, max 5.0s each" in out
    assert "10 quiet checks of 2 s" in out and "8 kicks before a tuning's write" in out
    for name in ("cVcAesCt_B_ThrCtrlFbSel", "tVcAesCt_fac_ThrCtrlPCmp", "cVcAesCo_t_OscrPerd"):
        assert name in out
    assert "0.2, 0.4, 0.6, 0.8, 1, 1.2, 1.4, 2, 2.1" in out
    assert "gain margin: lower 95 % bound below 1 dB" in out
    assert "Scm_EfThrAngl outside [5, 60]" in out
    assert "Dry run only" in out


def test_invalid_plan_prints_every_problem_and_exits_2(tmp_path, capsys):
    text = edit(edit(BASE_PLAN, "timeout_s: 0.5", "timeout_s: soon"), "[2, 0.5]", "[2, 0.5, -1]")
    path = write(tmp_path, text)
    status = main(["validate", str(path)])
    out, err = capsys.readouterr()
    assert status == 2 and out == ""
    lines = err.splitlines()
    assert lines[0] == f"{path}: invalid plan, 2 problems:"
    assert lines[1] == f"{path}:{line_of(text, 'timeout_s')}: ecu.timeout_s: expected a number, got the string 'soon'"
    assert lines[2] == f"{path}:{line_of(text, 'periods_s')}: frequencies.periods_s[2]: must be > 0, got -1"
    assert "Traceback" not in err


def test_several_plans_exit_2_if_any_is_invalid(tmp_path, capsys):
    bad = write(tmp_path, "- not a plan\n", "bad.yaml")
    status = main(["validate", str(CONFIGS / "example-plan.yaml"), str(bad)])
    out, err = capsys.readouterr()
    assert status == 2
    assert "valid plan 'example-throttle-p-sweep'" in out
    assert f"{bad}:1: a plan is a mapping of sections" in err


@pytest.mark.parametrize(
    "content",
    [b"", b"\x00\xff\xfe garbage", b"a:\n\tb: 1\n", b"name: x\nname: y\n", b"[" * 5000, b"name: [unclosed\n"],
    ids=["empty", "binary", "tab", "duplicate", "deep", "unclosed"],
)
def test_broken_files_never_give_a_traceback(tmp_path, capsys, content):
    path = write(tmp_path, content)
    assert main(["validate", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err
    assert all(line.startswith(str(path)) for line in err.splitlines())


def test_missing_file(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml: no such plan file" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("seconds", "text"), [(4.56, "4.6s"), (45, "45s"), (750, "12m30s"), (3900, "1h05m")],
)
def test_format_duration(seconds, text):
    assert format_duration(seconds) == text


def test_names_with_brackets_are_shown_literally(tmp_path, capsys):
    text = edit(BASE_PLAN, "  Sel: 1", "  Arr[red]: 1")
    text = edit(text, "{name: Sel,", "{name: 'Arr[red]',")
    assert main(["validate", str(write(tmp_path, text))]) == 0
    assert "Arr[red]" in capsys.readouterr().out


def test_validate_warns_about_wide_frequency_gaps(capsys):
    from pathlib import Path

    from benchctl.cli import main

    plan = Path(__file__).resolve().parents[1] / "configs" / "static-waves-2.yaml"
    assert main(["validate", str(plan)]) == 0
    out = capsys.readouterr().out
    assert "warning: 1.57 and 12.6 rad/s are 3.0 octaves apart" in " ".join(out.split())


def test_auto_plan_shows_the_band_the_coarse_pass_and_the_amplitude_range(capsys):
    status = main(["validate", str(CONFIGS / "static-waves-2-auto.yaml")])
    out, err = capsys.readouterr()
    assert status == 0 and err == ""
    assert "9 tunings x frequencies chosen by the sweep" in out
    assert "Frequencies chosen by the sweep in 1-35 rad/s" in out
    assert "First tuning's coarse pass, periods s: 0.17952" in out and "6.28319" in out
    assert "the last is replaced by a point just beyond the 0 dB crossing" in " ".join(out.split())
    assert "Amplitude chosen per point in [0.25, 2] (first 1)" in out and "below 3" in out
