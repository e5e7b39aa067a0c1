"""Tests of benchctl.recording.readers: CSV (plain, gzip) and MDF4 into Recording."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest
from asammdf import MDF, Signal

from benchctl.errors import RecordingError
from benchctl.recording.readers import (
    THESIS_SIGNALS,
    parse_signal_map,
    read_recording,
)

HEADER = "time,hw,ch,period,osc"


def rows(n: int = 6, period: str = "0.5") -> list[str]:
    return [f"{0.01 * i:.2f},{1 + 0.1 * i:.3f},{2 - 0.1 * i:.3f},{period},{0.5 * i:.2f}"
            for i in range(n)]


def write(tmp_path: Path, text: str, name: str = "rec.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_csv_is_read_into_arrays(tmp_path):
    path = write(tmp_path, "\n".join([HEADER] + rows()) + "\n")
    rec = read_recording(path)
    assert rec.source == str(path) and rec.n_samples == 6
    assert rec.time_s == pytest.approx(np.arange(6) * 0.01)
    assert rec.hw == pytest.approx(1 + 0.1 * np.arange(6))
    assert rec.ch == pytest.approx(2 - 0.1 * np.arange(6))
    assert rec.period_s == pytest.approx(np.full(6, 0.5))
    assert rec.osc == pytest.approx(0.5 * np.arange(6))
    assert rec.data_start_line == 2 and rec.line_of(3) == 5


def test_gzip_semicolons_extra_columns_and_any_order(tmp_path):
    lines = ["extra;period;ch;time;hw"] + [f"9;0.25;{i};{i * 0.1:.1f};{-i}" for i in range(4)]
    path = tmp_path / "rec.csv.gz"
    with gzip.open(path, "wt") as fh:
        fh.write("\n".join(lines) + "\n\n")   # a trailing blank line is fine
    rec = read_recording(path)
    assert rec.ch == pytest.approx([0, 1, 2, 3]) and rec.hw == pytest.approx([0, -1, -2, -3])
    assert rec.osc is None and rec.n_samples == 4


def test_empty_period_means_oscillator_off(tmp_path):
    text = "\n".join([HEADER, "0.00,1,2,,0", "0.01,1,2,0.5,0", "0.02,1,2,,0"])
    rec = read_recording(write(tmp_path, text))
    assert rec.period_s.tolist() == [0.0, 0.5, 0.0]


def test_signal_map_renames_csv_columns(tmp_path):
    text = "\n".join(["t,a,b,p,o"] + [f"{i},{i},{-i},1,0" for i in range(3)])
    rec = read_recording(write(tmp_path, text),
                         parse_signal_map("time=t,hw=a,ch=b,period=p,osc=o"))
    assert rec.hw.tolist() == [0, 1, 2] and rec.signals.hw == "a"
    assert rec.osc.tolist() == [0, 0, 0]


@pytest.mark.parametrize("text, message, line", [
    ("", "empty file", None),
    ("\n\n", r"empty file \(no header line\)", 1),
    (HEADER + "\n", "no data rows", 2),
    ("time,hw,period\n0,1,0.5\n", "missing column 'ch'", 1),
    ("\n".join([HEADER] + rows(2) + ["0.02,abc,1,0.5,0"]), "'abc' is not a number", 4),
    ("\n".join([HEADER] + rows(3) + ["0.03,nan,1,0.5,0"]), "hw is empty or not a finite", 5),
    ("\n".join([HEADER, rows()[0], "0.01,,1,0.5,0"]), "hw is empty", 3),
    ("\n".join([HEADER] + rows(4) + ["0.02,1,1,0.5,0"]), "time does not increase", 6),
    ("\n".join([HEADER] + rows(2) + ["0.02,1,1,0.5,0,7"]), "expected 5 fields, found 6", 4),
    ("\n".join([HEADER] + rows(2) + ["0.02,1,1,0.5"] + rows(4)[3:]), "found 4", 4),
    ("\n".join([HEADER] + rows(2) + [""] + rows(5)[3:]), "empty or not a finite", 4),
])
def test_bad_csv_names_file_and_line(tmp_path, text, message, line):
    path = write(tmp_path, text)
    with pytest.raises(RecordingError, match=message) as info:
        read_recording(path)
    assert info.value.file == str(path)
    assert info.value.line == line
    assert str(info.value).startswith(str(path))
    assert "\n" not in str(info.value)


def test_named_osc_must_exist(tmp_path):
    path = write(tmp_path, "\n".join(["time,hw,ch,period"] + ["0,1,2,0.5"]))
    assert read_recording(path).osc is None
    with pytest.raises(RecordingError, match="missing column 'osc'"):
        read_recording(path, {"osc": "osc"})


@pytest.mark.parametrize("make, message", [
    (lambda p: p.mkdir(), "cannot read"),
    (lambda p: None, "cannot read: No such file"),
    (lambda p: p.write_bytes(b"\x1f\x8b\x08garbage-not-gzip"), "cannot read"),
])
def test_unreadable_files(tmp_path, make, message):
    path = tmp_path / "rec.csv"
    make(path)
    with pytest.raises(RecordingError, match=message):
        read_recording(path)


@pytest.mark.parametrize("text, expected", [
    ("hw=A,ch=B,period=C", {"hw": "A", "ch": "B", "period": "C"}),
    (" hw = A\\ETKC:1 , osc=D ", {"hw": "A\\ETKC:1", "osc": "D"}),
    ("time=t", {"time": "t"}),
])
def test_parse_signal_map(text, expected):
    assert parse_signal_map(text) == expected


@pytest.mark.parametrize("text, message", [
    ("hw", "expected KEY=NAME"),
    ("hw=", "expected KEY=NAME"),
    ("speed=N", "unknown key 'speed'"),
    ("hw=a,hw=b", "given twice"),
    (",", "empty signal map"),
])
def test_parse_signal_map_errors(text, message):
    with pytest.raises(RecordingError, match=message) as info:
        parse_signal_map(text)
    assert info.value.key == "--signals"


# ----------------------------------------------------------------------------- MDF4

def write_mdf(path: Path, groups: list[list[Signal]]) -> Path:
    mdf = MDF(version="4.10")
    for signals in groups:
        mdf.append(signals)
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def inca_groups(suffix: str = "\\ETKC:1", with_osc: bool = True):
    t_fast = np.arange(0, 4, 0.01)          # Hw and Ch: 10 ms raster
    t_slow = np.arange(0.5, 3.0, 0.1)       # period: 100 ms raster, starts later
    t_osc = np.arange(0, 4, 0.005)          # osc: 5 ms raster
    period = np.where(t_slow < 1.55, 0.5, 0.25).astype(np.float32)
    groups = [[Signal(np.sin(t_fast), t_fast, name=THESIS_SIGNALS.hw + suffix),
               Signal(np.cos(t_fast), t_fast, name=THESIS_SIGNALS.ch + suffix)],
              [Signal(period, t_slow, name=THESIS_SIGNALS.period + suffix)]]
    if with_osc:
        groups.append([Signal(2 * t_osc, t_osc, name=THESIS_SIGNALS.osc + suffix)])
    return groups, t_fast


@pytest.mark.parametrize("suffix", ["\\ETKC:1", ".ETKC.1", ""])
def test_mdf_with_thesis_names_and_device_suffixes(tmp_path, suffix):
    groups, t_fast = inca_groups(suffix)
    rec = read_recording(write_mdf(tmp_path / "rec.mf4", groups))
    t_slow = np.arange(0.5, 3.0, 0.1)
    in_span = t_fast[(t_fast >= t_slow[0]) & (t_fast <= t_slow[-1])]
    assert rec.time_s == pytest.approx(in_span)     # common span, Hw's time base
    assert rec.hw == pytest.approx(np.sin(in_span))
    assert rec.ch == pytest.approx(np.cos(in_span))
    assert rec.osc == pytest.approx(2 * in_span)    # interpolated from the 5 ms raster
    # zero-order hold: 0.5 s up to the sample at 1.5 s, 0.25 s from the one at 1.6 s
    expected = np.where(in_span < 1.6 - 1e-9, 0.5, 0.25)
    assert rec.period_s == pytest.approx(expected)
    assert rec.signals.hw.startswith(THESIS_SIGNALS.hw)   # asammdf also knows "name\\dev"
    assert rec.signals.hw == (THESIS_SIGNALS.hw + suffix if suffix.startswith(".") else
                              THESIS_SIGNALS.hw)
    assert rec.data_start_line is None and rec.line_of(3) is None


def test_mdf_signal_map_and_missing_osc(tmp_path):
    t = np.arange(0, 1, 0.01)
    path = write_mdf(tmp_path / "rec.mf4", [[Signal(t, t, name="u"), Signal(-t, t, name="y"),
                                             Signal(np.full(t.size, 0.2), t, name="T")]])
    rec = read_recording(path, parse_signal_map("hw=u,ch=y,period=T"))
    assert rec.ch == pytest.approx(-t) and rec.osc is None
    with pytest.raises(RecordingError, match="signal not found") as info:
        read_recording(path, {"hw": "u", "ch": "y", "period": "T", "osc": "o"})
    assert info.value.key == "o"


def test_mdf_unknown_and_ambiguous_names(tmp_path):
    groups, _ = inca_groups(".ETKC.1", with_osc=False)
    t = np.arange(0, 1, 0.01)
    groups.append([Signal(t, t, name=THESIS_SIGNALS.ch + ".ETKC.2")])
    path = write_mdf(tmp_path / "rec.mf4", groups)
    with pytest.raises(RecordingError, match="ambiguous signal name: matches") as info:
        read_recording(path)
    assert info.value.key == THESIS_SIGNALS.ch
    with pytest.raises(RecordingError, match="signal not found .signals in the file: ") as info:
        read_recording(path, {"hw": "nope"})
    assert str(info.value).startswith(f"{path}: nope: signal not found")


def test_mdf_nan_sample_and_bad_file(tmp_path):
    t = np.arange(0, 1, 0.01)
    hw = np.sin(t)
    hw[30] = np.nan
    path = write_mdf(tmp_path / "nan.mf4", [[Signal(hw, t, name="u"), Signal(hw, t, name="y"),
                                             Signal(np.ones(t.size), t, name="T")]])
    with pytest.raises(RecordingError, match=r"t = 0.3 s is not a finite number"):
        read_recording(path, {"hw": "u", "ch": "y", "period": "T"})
    bad = tmp_path / "bad.mf4"
    bad.write_bytes(b"MDF     " + b"\0" * 40)
    with pytest.raises(RecordingError, match="not a readable MDF file"):
        read_recording(bad)
