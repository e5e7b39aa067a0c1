"""Tests of benchctl.report.results: results.json, rewritten atomically after every change."""

from __future__ import annotations

import errno
import json
import math
import os
import signal
import stat
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchctl.errors import EXIT_BAD_INPUT, InputError
from benchctl.report.results import (
    ResultsFile,
    atomic_write_bytes,
    dumps_strict,
    load_results,
    to_json_value,
)

POINT = {
    "period_s": 1.0, "omega_rad_s": 2 * math.pi, "gain": 0.5, "gain_db": -6.02,
    "phase_deg": -120.0, "gain_db_ci": [-6.5, -5.5], "phase_deg_ci": [-123.0, -117.0],
    "periods_used": 10, "samples_used": 1000, "settled": True, "t_start_s": 3.0,
    "t_end_s": 13.0,
}
MARGINS = {
    "gm": 4.8, "gm_db": 13.64, "omega_pc_rad_s": 16.3, "pm_deg": 77.2, "omega_gc_rad_s": 4.1,
    "modulus_margin": 0.6, "gm_db_ci": [12.9, 14.3], "pm_deg_ci": [75.0, 79.5],
}


def strict_load(path: Path) -> Any:
    """json.load that refuses NaN/Infinity literals."""
    def refuse(literal: str) -> None:
        raise AssertionError(f"non-strict JSON literal {literal}")
    return json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)


def temp_files(directory: Path) -> list[Path]:
    return [p for p in directory.iterdir() if p.name.endswith(".tmp")]


@pytest.fixture
def results(tmp_path: Path) -> ResultsFile:
    """A started results file with two tunings, "P=1" and "P=2"."""
    results = ResultsFile(tmp_path / "results.json")
    results.start("plan A", {"P": 1.0})
    results.begin_tuning("P=1", {"P": 1.0})
    results.begin_tuning("P=2", {"P": 2.0})
    return results


# ----------------------------------------------------------------------------- the document


def test_a_whole_sweep_round_trips_through_the_file(tmp_path: Path) -> None:
    path = tmp_path / "results.json"
    results = ResultsFile(path)
    assert not path.exists()  # nothing before start()
    results.start("throttle P sweep", {"P": 1.0})
    assert strict_load(path)["status"] == "running"
    index = results.begin_tuning("P=0.2", {"P": 0.2})
    assert strict_load(path)["tunings"] == [
        {"name": "P=0.2", "calibration": {"P": 0.2}, "points": [], "margins": None}]
    assert results.add_point(index, POINT) == 0
    assert results.add_point("P=0.2", {**POINT, "reason": "not settled", "settled": False}) == 1
    results.set_margins(index, MARGINS)
    results.set_truth("P=0.2", {"points": [{"omega_rad_s": 1.0, "gain_db": 0.5,
                                            "phase_deg": -30.0}], "margins": MARGINS})
    results.finish("stopped_early", "GM below 3 dB", bench_time_s=812.5,
                   calibration_final={"P": 1.0})
    on_disk = load_results(path)
    assert on_disk == results.document == strict_load(path)
    assert on_disk["status"] == "stopped_early" and on_disk["stop_reason"] == "GM below 3 dB"
    assert on_disk["bench_time_s"] == 812.5 and on_disk["calibration_final"] == {"P": 1.0}
    (entry,) = on_disk["tunings"]
    assert entry["points"][0] == POINT and entry["points"][1]["reason"] == "not settled"
    assert entry["margins"] == MARGINS and entry["truth"]["margins"] == MARGINS


@pytest.mark.parametrize("step", range(9))
def test_every_write_is_byte_for_byte_dumps_strict(results: ResultsFile, step: int) -> None:
    # the writer keeps each tuning's text until that tuning changes; the file must not notice
    changes: list[Callable[[], Any]] = [
        lambda: results.add_point("P=1", POINT),
        lambda: results.set_truth(0, {"points": [{"omega_rad_s": 1.0, "gain_db": float("nan")}], "margins": {}}),
        lambda: results.add_point("P=2", {**POINT, "gain": np.float32(0.25)}),
        lambda: results.set_margins("P=1", MARGINS),
        lambda: results.set_points(1, [POINT, POINT]),
        lambda: results.begin_tuning("P=3 é", {}),
        lambda: results.set_margins(-1, None),
        lambda: results.add_point(0, {**POINT, "settled": False}),
        lambda: results.finish("completed", bench_time_s=12.5, calibration_final={"P": 2.0}),
    ]
    for change in changes[: step + 1]:
        change()
    assert results.path.read_text(encoding="utf-8") == dumps_strict(results.document)


def test_the_document_property_is_a_copy(results: ResultsFile) -> None:
    results.document["tunings"].clear()
    assert [t["name"] for t in results.document["tunings"]] == ["P=1", "P=2"]


def test_later_changes_to_a_caller_dict_do_not_leak_in(results: ResultsFile) -> None:
    point = {"omega_rad_s": 1.0, "gain_db_ci": [1.0, 2.0]}
    results.add_point(0, point)
    point["gain_db_ci"][0] = 99.0
    assert results.document["tunings"][0]["points"][0]["gain_db_ci"] == [1.0, 2.0]


@pytest.mark.parametrize(("value", "expected"), [
    (float("nan"), None),
    (float("inf"), None),
    (-math.inf, None),
    (np.float32(1.5), 1.5),
    (np.float64("nan"), None),
    (np.int64(3), 3),
    (np.bool_(True), True),
    (np.array([1.0, np.nan, np.inf]), [1.0, None, None]),
    (np.array([[1, 2], [3, 4]], dtype=np.int16), [[1, 2], [3, 4]]),
    ((1.0, float("nan")), [1.0, None]),
    ({"a": {"b": [np.nan]}}, {"a": {"b": [None]}}),
    ("NaN", "NaN"),
])
def test_nan_inf_and_numpy_are_written_as_strict_json(results: ResultsFile, value: Any,
                                                     expected: Any) -> None:
    results.add_point("P=1", {"omega_rad_s": 1.0, "gain_db": value})
    stored = strict_load(results.path)["tunings"][0]["points"][0]["gain_db"]
    assert stored == expected
    assert type(stored) is type(expected)


@pytest.mark.parametrize(("value", "message"), [
    ({1: "a"}, "key 1 is not a str"),
    ({"x": {1, 2}}, "x: set is not JSON serialisable"),
    ([object()], r"\[0\]: object"),
    (1j, "complex"),
])
def test_values_json_cannot_hold_are_a_type_error(value: Any, message: str) -> None:
    with pytest.raises(TypeError, match=message):
        to_json_value(value)


def test_dumps_strict_never_writes_nan() -> None:
    text = dumps_strict({"a": [math.nan, np.inf, 1.0]})
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": [None, None, 1.0]}


# ----------------------------------------------------------------------------- tunings, misuse


@pytest.mark.parametrize(("ref", "index"), [("P=1", 0), ("P=2", 1), (0, 0), (1, 1), (-1, 1),
                                            (np.int64(1), 1)])
def test_a_tuning_is_named_by_index_or_name(results: ResultsFile, ref: Any, index: int) -> None:
    results.set_margins(ref, MARGINS)
    assert [t["margins"] for t in load_results(results.path)["tunings"]][index] == MARGINS


@pytest.mark.parametrize(("ref", "error"), [("P=9", KeyError), (2, IndexError),
                                            (-3, IndexError), (True, TypeError),
                                            (1.0, TypeError)])
def test_an_unknown_tuning_is_an_error(results: ResultsFile, ref: Any,
                                       error: type[Exception]) -> None:
    with pytest.raises(error):
        results.add_point(ref, POINT)


def finished(results: ResultsFile) -> ResultsFile:
    results.finish("completed")
    return results


@pytest.mark.parametrize(("prepare", "action", "error"), [
    (lambda r: ResultsFile(r.path.with_name("new.json")), lambda r: r.begin_tuning("x"),
     RuntimeError),
    (lambda r: r, lambda r: r.start("again"), RuntimeError),
    (lambda r: r, lambda r: r.begin_tuning("P=1"), ValueError),
    (lambda r: r, lambda r: r.finish("running"), ValueError),
    (lambda r: r, lambda r: r.finish("done"), ValueError),
    (finished, lambda r: r.add_point(0, POINT), RuntimeError),
    (finished, lambda r: r.finish("failed"), RuntimeError),
])
def test_misuse_raises_and_leaves_the_file_alone(
    results: ResultsFile, prepare: Callable[[ResultsFile], ResultsFile],
    action: Callable[[ResultsFile], Any], error: type[Exception],
) -> None:
    target = prepare(results)
    before = target.path.read_bytes() if target.path.exists() else None
    with pytest.raises(error):
        action(target)
    assert (target.path.read_bytes() if target.path.exists() else None) == before


@pytest.mark.parametrize(("finish_first", "status", "reason"), [
    (False, "failed", "EcuTimeoutError: no answer"),
    (True, "completed", None),
])
def test_leaving_with_an_exception_records_a_failure(
    tmp_path: Path, finish_first: bool, status: str, reason: str | None
) -> None:
    from benchctl.errors import EcuTimeoutError

    path = tmp_path / "results.json"
    with pytest.raises(EcuTimeoutError), ResultsFile(path) as results:
        results.start("plan")
        if finish_first:
            results.finish("completed")
        raise EcuTimeoutError("no answer")
    assert (load_results(path)["status"], load_results(path)["stop_reason"]) == (status, reason)


# ----------------------------------------------------------------------------- atomicity


@pytest.mark.parametrize("failing", ["replace", "fsync", "write"])
def test_a_failed_rewrite_leaves_the_old_file_valid(
    results: ResultsFile, monkeypatch: pytest.MonkeyPatch, failing: str
) -> None:
    results.add_point(0, POINT)
    before = results.path.read_bytes()

    def broken(*_args: Any, **_kwargs: Any) -> None:
        raise OSError(errno.EIO, f"{failing} failed")

    if failing == "write":  # the disk fills up half way through the temp file
        real_fdopen = os.fdopen

        class HalfFull:
            def __init__(self, handle: Any) -> None:
                self.handle = handle

            def __enter__(self) -> HalfFull:
                return self

            def __exit__(self, *exc: object) -> None:
                self.handle.close()

            def write(self, data: bytes) -> None:
                self.handle.write(data[: len(data) // 2])
                self.handle.flush()
                broken()

        monkeypatch.setattr(os, "fdopen", lambda fd, mode: HalfFull(real_fdopen(fd, mode)))
    else:
        monkeypatch.setattr(os, failing, broken)
    with pytest.raises(OSError, match=f"{failing} failed"):
        results.add_point(0, {**POINT, "omega_rad_s": 99.0})
    monkeypatch.undo()
    assert results.path.read_bytes() == before
    assert len(strict_load(results.path)["tunings"][0]["points"]) == 1
    assert temp_files(results.path.parent) == []
    results.set_margins(0, MARGINS)  # the change kept in memory lands with the next write
    assert [p["omega_rad_s"] for p in load_results(results.path)["tunings"][0]["points"]] == [
        POINT["omega_rad_s"], 99.0]


def test_every_write_fsyncs_the_file_and_the_directory(
    results: ResultsFile, monkeypatch: pytest.MonkeyPatch
) -> None:
    synced: list[str] = []
    real_fsync = os.fsync

    def recording_fsync(fd: int) -> None:
        synced.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    results.add_point(0, POINT)
    assert synced == ["file", "dir"]


def test_the_file_gets_ordinary_permissions(tmp_path: Path) -> None:
    old_umask = os.umask(0o022)
    try:
        path = atomic_write_bytes(tmp_path / "r.json", b"{}")
    finally:
        os.umask(old_umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


WRITER = """
import itertools, sys
from benchctl.report.results import ResultsFile
results = ResultsFile(sys.argv[1])
results.start("kill -9 test", {f"cal_{i}": i / 7 for i in range(3000)})  # ~100 kB a write
results.begin_tuning("P=1")
for n in itertools.count():
    results.add_point(0, {"omega_rad_s": float(n), "gain_db": float("nan"), "phase_deg": -90.0})
"""


@pytest.mark.parametrize("points_before_kill", [1, 7, 30])
def test_sigkill_while_rewriting_leaves_a_valid_file(tmp_path: Path,
                                                     points_before_kill: int) -> None:
    path = tmp_path / "results.json"
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(path)],
                              stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60.0  # a guard against hanging, not a timing assertion
    seen = 0
    try:
        while seen < points_before_kill:
            assert writer.poll() is None, writer.stderr.read().decode() if writer.stderr else ""
            assert time.monotonic() < deadline, "the writer made no progress"
            if path.exists():  # every read while it rewrites must find a whole document
                tunings = load_results(path)["tunings"]
                seen = len(tunings[0]["points"]) if tunings else 0
    finally:
        writer.send_signal(signal.SIGKILL)
        writer.wait()
        if writer.stderr:
            writer.stderr.close()
    assert writer.returncode == -signal.SIGKILL
    document = strict_load(path)
    assert load_results(path) == document
    assert document["status"] == "running"
    omegas = [p["omega_rad_s"] for p in document["tunings"][0]["points"]]
    assert omegas == [float(n) for n in range(len(omegas))] and len(omegas) >= seen
    assert all(p["gain_db"] is None for p in document["tunings"][0]["points"])


# ----------------------------------------------------------------------------- reading


def write(path: Path, content: Any) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


def doc(**changes: Any) -> dict[str, Any]:
    tuning = {"name": "P=1", "points": [dict(POINT)], "margins": dict(MARGINS)}
    return {"plan": "p", "status": "completed", "tunings": [tuning], **changes}


def tuning_doc(**changes: Any) -> dict[str, Any]:
    return doc(tunings=[{"name": "P=1", "points": [dict(POINT)], **changes}])


def point_doc(**changes: Any) -> dict[str, Any]:
    return doc(tunings=[{"name": "P=1", "points": [{**POINT, **changes}]}])


@pytest.mark.parametrize(("content", "line", "key", "message"), [
    (None, None, None, "cannot read results"),
    (b"\xff\xfe\x00garbage", None, None, "not UTF-8"),
    ('{\n  "status": "running",\n  "tunings": [\n', 4, None, "not valid JSON"),
    ("[]", None, None, "object, not a list"),
    (doc(status="done"), None, "status", "must be one of running"),
    (doc(status=None), None, "status", "not None"),
    (doc(plan=3), None, "plan", "a string or null, not a number"),
    (doc(bench_time_s="long"), None, "bench_time_s", "a number or null, not a string"),
    (doc(calibration_final=[1]), None, "calibration_final", "an object or null"),
    (doc(tunings={}), None, "tunings", "must be a list, not an object"),
    (doc(tunings=["P=1"]), None, "tunings[0]", "an object, not a string"),
    (doc(tunings=[{"points": []}]), None, "tunings[0].name", "a string, not null"),
    (tuning_doc(points=None), None, "tunings[0].points", "a list, not null"),
    (tuning_doc(margins="big"), None, "tunings[0].margins", "an object or null"),
    (tuning_doc(margins={"gm_db": True}), None, "tunings[0].margins.gm_db", "not a boolean"),
    (tuning_doc(margins={"pm_deg_ci": [1.0]}), None, "tunings[0].margins.pm_deg_ci", "[lo, hi]"),
    (tuning_doc(truth=[]), None, "tunings[0].truth", "an object or null"),
    (tuning_doc(truth={"points": [{"phase_deg": "x"}]}), None,
     "tunings[0].truth.points[0].phase_deg", "a number or null"),
    (tuning_doc(truth={"points": [], "margins": 5}), None, "tunings[0].truth.margins",
     "an object, not a number"),
    (point_doc(gain_db="-6"), None, "tunings[0].points[0].gain_db", "not a string"),
    (point_doc(gain_db_ci=[1, 2, 3]), None, "tunings[0].points[0].gain_db_ci", "[lo, hi]"),
    (point_doc(settled="yes"), None, "tunings[0].points[0].settled", "a boolean or null"),
])
def test_a_broken_file_is_an_input_error_naming_where(
    tmp_path: Path, content: Any, line: int | None, key: str | None, message: str
) -> None:
    path = tmp_path / "results.json"
    if content is not None:
        write(path, content)
    with pytest.raises(InputError) as caught:
        load_results(path)
    error = caught.value
    assert error.exit_status == EXIT_BAD_INPUT
    assert (error.file, error.line, error.key) == (str(path), line, key)
    assert message in error.message
    assert str(error).startswith(str(path))


def test_loading_accepts_nan_literals_and_unknown_keys(tmp_path: Path) -> None:
    text = ('{"status": "running", "extra": 1, "tunings": [{"name": "a", "points": '
            '[{"gain_db": NaN, "omega_rad_s": Infinity, "phase_deg": -Infinity, "new": 2}]}]}')
    document = load_results(write(tmp_path / "results.json", text))
    assert document["tunings"][0]["points"][0] == {"gain_db": None, "omega_rad_s": None,
                                                   "phase_deg": None, "new": 2}
