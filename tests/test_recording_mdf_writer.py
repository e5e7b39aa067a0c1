"""Tests of the streaming MDF4 raw recording (benchctl.recording.mdf_writer).

Everything written is read back with asammdf ``MDF(path)``, the way ``benchctl analyze``,
the asammdf GUI and MATLAB users see it.
"""

from __future__ import annotations

import os
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from asammdf import MDF
from asammdf.blocks import v4_constants as v4c

from benchctl.errors import BenchError, RecordingWriteError
from benchctl.recording import mdf_blocks as blk
from benchctl.recording.mdf_writer import (
    MdfRecorder,
    RecordingInputError,
    RecordingTruncationWarning,
    SignalSpec,
)


class FakeClock:
    """Deterministic monotonic clock, advanced by hand."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def f32_bits(*words: int) -> np.ndarray:
    return np.array(words, dtype="<u4").view("<f4")


def f64_bits(*words: int) -> np.ndarray:
    return np.array(words, dtype="<u8").view("<f8")


# Special values that must survive bit for bit: quiet/signalling NaN with payloads,
# infinities, signed zeros, smallest/largest denormals, extremes.
F32_SPECIAL = f32_bits(
    0x7FC00000, 0xFFC00001, 0x7F800001, 0x7FBFFFFF, 0x7F800000, 0xFF800000, 0x00000000,
    0x80000000, 0x00000001, 0x807FFFFF, 0x00800000, 0x7F7FFFFF, 0x3F800000, 0xBF9DF3B6,
)  # fmt: skip
F64_SPECIAL = f64_bits(
    0x7FF8000000000000, 0xFFF8000000000001, 0x7FF0000000000001, 0x7FF0000000000000,
    0xFFF0000000000000, 0x8000000000000000, 0x0000000000000001, 0x800FFFFFFFFFFFFF,
    0x7FEFFFFFFFFFFFFF, 0x3FF0000000000000,
)  # fmt: skip


def int_extremes(dtype: str) -> np.ndarray:
    info = np.iinfo(dtype)
    return np.array([info.min, info.max, 0, 1, info.max // 3], dtype=dtype)


def read_signal(path: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    with MDF(path) as mdf:
        sig = mdf.get(name)
        return sig.samples.copy(), sig.timestamps.copy()


def as_bits(values: np.ndarray) -> np.ndarray:
    return values.view(f"<u{values.dtype.itemsize}")


def make_block(start: int, n: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Deterministic block of samples ``start .. start+n-1`` of 4 F32 signals."""
    index = np.arange(start, start + n)
    t = index * 0.001
    values = {
        f"s{k}": (np.sin(0.01 * index + k) * 10.0**k).astype(np.float32) for k in range(4)
    }
    return t, values


SPECS4 = [SignalSpec(f"s{k}", "V", "F32", f"signal {k}") for k in range(4)]


# -- round trip -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("dtype", "values"),
    [
        ("F32", F32_SPECIAL),
        ("F64", F64_SPECIAL),
        ("U8", int_extremes("u1")),
        ("I8", int_extremes("i1")),
        ("U16", int_extremes("u2")),
        ("I16", int_extremes("i2")),
        ("U32", int_extremes("u4")),
        ("I32", int_extremes("i4")),
        ("U64", int_extremes("u8")),
        ("I64", int_extremes("i8")),
    ],
)
def test_special_values_round_trip_bit_for_bit(
    tmp_path: Path, dtype: str, values: np.ndarray
) -> None:
    path = tmp_path / "rec.mf4"
    t = np.arange(values.size) * 0.01 + 1e-9
    with MdfRecorder(path, [SignalSpec("x", "u", dtype), SignalSpec("ref", "", "F64")]) as rec:
        rec.append_samples(t, {"x": values, "ref": t})
    samples, timestamps = read_signal(path, "x")
    assert samples.dtype == values.dtype
    np.testing.assert_array_equal(as_bits(samples), as_bits(values))
    np.testing.assert_array_equal(as_bits(timestamps), as_bits(t))


@pytest.mark.parametrize(
    ("block_size", "blocks", "flush_every"),
    [(1, 300, 7), (10, 120, 10), (100, 40, 3), (1000, 12, 1), (37, 50, 50)],
)
def test_many_blocks_several_flushes_round_trip(
    tmp_path: Path, block_size: int, blocks: int, flush_every: int
) -> None:
    path = tmp_path / "rec.mf4"
    rng = np.random.default_rng(block_size)
    words = rng.integers(0, 2**32, size=(4, block_size * blocks), dtype=np.uint64).astype("<u4")
    expected = {f"s{k}": words[k].view("<f4") for k in range(4)}  # random bits: NaNs, denormals
    t_all = np.cumsum(rng.uniform(0.0005, 0.0015, block_size * blocks))
    with MdfRecorder(path, SPECS4, flush_interval_s=1e9) as rec:
        for b in range(blocks):
            part = slice(b * block_size, (b + 1) * block_size)
            rec.append_samples(t_all[part], {k: v[part] for k, v in expected.items()})
            if (b + 1) % flush_every == 0:
                rec.flush()
                assert rec.flushed.daq_samples == (b + 1) * block_size
    for name, values in expected.items():
        samples, timestamps = read_signal(path, name)
        np.testing.assert_array_equal(as_bits(samples), as_bits(values))
        np.testing.assert_array_equal(timestamps, t_all)


def test_automatic_flush_when_interval_passed_on_append(tmp_path: Path) -> None:
    clock = FakeClock()
    path = tmp_path / "rec.mf4"
    with MdfRecorder(path, SPECS4, flush_interval_s=0.5, clock=clock) as rec:
        history = []
        for b in range(10):
            clock.now_s = 0.2 * (b + 1)
            rec.append_samples(*make_block(b * 10, 10))
            history.append(rec.flushed.daq_samples)
        # flushes at 0.6 s (b=2), 1.2 s (b=5), 1.8 s (b=8)
        assert history == [0, 0, 30, 30, 30, 60, 60, 60, 90, 90]
        clock.now_s = 2.1
        assert rec.flush_if_due() is False
        clock.now_s = 2.4
        assert rec.flush_if_due() is True
        assert rec.flushed.daq_samples == 100
        assert rec.flushed.last_daq_time_s == pytest.approx(0.099)


def test_calibration_writes_group_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "rec.mf4"
    writes = [
        (0.5, "Kp", 1200, 1.2),
        (0.5, "Ti_s", 0.25, 0.25),
        (1.25, "Zündwinkel_Offset", -7, -1.75),
        (2.0, "x" * 64, 2**32 - 1, 4294967295.0),
        (3.0, "nan_cal", float("nan"), float("inf")),
    ]
    with MdfRecorder(path, SPECS4) as rec:
        rec.append_samples(*make_block(0, 5))
        for w in writes:
            rec.log_write(*w)
    with MDF(path) as mdf:
        names = mdf.get("calibration_name")
        raw = mdf.get("calibration_raw").samples
        physical = mdf.get("calibration_physical").samples
    assert [n.decode("utf-8") for n in names.samples] == [w[1] for w in writes]
    np.testing.assert_array_equal(names.timestamps, [w[0] for w in writes])
    np.testing.assert_array_equal(raw, np.array([w[2] for w in writes], dtype=float))
    np.testing.assert_array_equal(physical, np.array([w[3] for w in writes], dtype=float))


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("a" * 65, "a" * 64),
        ("é" * 40, "é" * 32),  # 2-byte chars: cut at a character boundary
        ("ab" + "€" * 30, "ab" + "€" * 20),  # 3-byte chars: 62 bytes fit, not 65
    ],
)
def test_long_calibration_name_truncated_with_warning(
    tmp_path: Path, name: str, expected: str
) -> None:
    path = tmp_path / "rec.mf4"
    with MdfRecorder(path, SPECS4) as rec:
        with pytest.warns(RecordingTruncationWarning):
            rec.log_write(0.0, name, 1, 1.0)
    with MDF(path) as mdf:
        assert mdf.get("calibration_name").samples[0].decode("utf-8") == expected


def test_events_group_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "rec.mf4"
    events = [(0.0, "sweep start"), (1.5, "point 1 start T=2 s"), (9.0, "stop: gain margin < 3 dB")]
    with MdfRecorder(path, SPECS4) as rec:
        for e in events:
            rec.log_event(*e)
        with pytest.warns(RecordingTruncationWarning):
            rec.log_event(9.5, "y" * 300)
    with MDF(path) as mdf:
        sig = mdf.get("event_text")
    texts = [s.decode("utf-8") for s in sig.samples]
    assert texts == [e[1] for e in events] + ["y" * 256]
    np.testing.assert_array_equal(sig.timestamps, [0.0, 1.5, 9.0, 9.5])


def test_file_is_complete_mdf4_after_each_flush(tmp_path: Path) -> None:
    path = tmp_path / "rec.mf4"
    with MdfRecorder(path, SPECS4, flush_interval_s=1e9) as rec:
        for step in range(5):
            rec.append_samples(*make_block(step * 50, 50))
            rec.log_write(step * 0.05, f"cal{step}", step, step * 0.5)
            rec.flush()
            copy = tmp_path / f"copy{step}.mf4"
            shutil.copy(path, copy)
            assert copy.read_bytes()[:8] == blk.FILE_ID_FINALISED
            with MDF(copy) as mdf:
                got = mdf.get("s2")
                cal = mdf.get("calibration_raw").samples
                info = mdf.info()
            n = (step + 1) * 50
            _, expected = make_block(0, n)
            np.testing.assert_array_equal(got.samples, expected["s2"])
            np.testing.assert_array_equal(cal, np.arange(step + 1, dtype=float))
            assert info["group 0"]["cycles"] == n
            assert info["group 1"]["cycles"] == step + 1


def test_crash_inside_flush_leaves_recoverable_file_and_retry_completes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A death after the records are written but before the counters are patched."""
    path = tmp_path / "rec.mf4"
    rec = MdfRecorder(path, SPECS4, flush_interval_s=1e9)
    rec.append_samples(*make_block(0, 100))
    rec.flush()
    rec.append_samples(*make_block(100, 100))
    rec.log_event(0.15, "point 2 start")

    def die(*_args: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rec, "_patch_headers", die)
    with pytest.raises(RecordingWriteError, match="No space left"):
        rec.flush()
    assert rec.flushed.daq_samples == 100
    crashed = tmp_path / "crashed.mf4"
    shutil.copy(path, crashed)
    assert crashed.read_bytes()[:8] == blk.FILE_ID_UNFINALISED
    with MDF(crashed) as mdf:  # asammdf finalises it on open: every written record is there
        s0 = mdf.get("s0")
        events = mdf.get("event_text").samples
    np.testing.assert_array_equal(s0.samples, make_block(0, 200)[1]["s0"])
    assert [e.decode() for e in events] == ["point 2 start"]

    monkeypatch.undo()
    rec.close()  # the retry rewrites the same records at the same place: no duplicates
    assert path.read_bytes()[:8] == blk.FILE_ID_FINALISED
    samples, timestamps = read_signal(path, "s0")
    np.testing.assert_array_equal(samples, make_block(0, 200)[1]["s0"])
    np.testing.assert_array_equal(timestamps, make_block(0, 200)[0])


_CRASH_SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    from benchctl.recording.mdf_writer import MdfRecorder, SignalSpec

    path, block, interval_s = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    specs = [SignalSpec(f"s{k}", "V", "F32") for k in range(4)]
    rec = MdfRecorder(path, specs, flush_interval_s=interval_s)
    start = 0
    while True:
        index = np.arange(start, start + block)
        rec.append_samples(index * 0.001, {f"s{k}": (index + k * 0.25).astype(np.float32)
                                           for k in range(4)})
        rec.log_write(start * 0.001, "Kp", start, start * 0.5)
        start += block
        counts = rec.flushed
        print(counts.daq_samples, counts.calibration_writes, flush=True)
    """
)


@pytest.mark.parametrize(
    ("block", "flush_interval_s", "flushes_before_kill"),
    # 1e-6 s: a flush on every append, so the kill usually lands inside a flush
    [(10, 0.02, 5), (100, 0.02, 12), (1, 0.02, 40), (10, 1e-6, 30), (100, 1e-6, 7)],
)
def test_sigkill_loses_at_most_what_was_not_flushed(
    tmp_path: Path, block: int, flush_interval_s: float, flushes_before_kill: int
) -> None:
    path = tmp_path / "killed.mf4"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.Popen(
        [sys.executable, "-c", _CRASH_SCRIPT, str(path), str(block), str(flush_interval_s)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    reported = []
    try:
        for line in proc.stdout:
            daq, cal = map(int, line.split())
            if not reported or daq != reported[-1][0]:
                reported.append((daq, cal))
            if len(reported) > flushes_before_kill:
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    last_daq, last_cal = reported[-1]
    assert last_daq > 0
    with MDF(path) as mdf:
        s3 = mdf.get("s3")
        raw = mdf.get("calibration_raw").samples
    n = s3.samples.size
    assert n >= last_daq and n % block == 0  # never less than reported flushed; whole blocks
    index = np.arange(n)
    np.testing.assert_array_equal(s3.samples, (index + 0.75).astype(np.float32))
    np.testing.assert_array_equal(s3.timestamps, index * 0.001)
    assert raw.size >= last_cal
    np.testing.assert_array_equal(raw, np.arange(raw.size, dtype=float) * block)


# -- what asammdf sees ------------------------------------------------------------------


def test_info_groups_and_header(tmp_path: Path) -> None:
    path = tmp_path / "rec.mf4"
    with MdfRecorder(path, SPECS4, metadata={"plan": "throttle.yaml", "speed": 20}) as rec:
        rec.append_samples(*make_block(0, 20))
        rec.log_write(0.001, "Kp", 3, 0.3)
    raw_bytes = path.read_bytes()
    assert raw_bytes[:8] == b"MDF     " and raw_bytes[8:16] == b"4.10    "
    assert struct.unpack_from("<2H", raw_bytes, 60) == (0, 0)  # no unfinalised flags
    with MDF(path) as mdf:
        info = mdf.info()
        frames = list(mdf.iter_groups(time_from_zero=False))
        acq_names = [g.channel_group.acq_name for g in mdf.groups]
        units = {name: mdf.get(name).unit for name in ("s0", "s1")}
        comment = mdf.get("s1").comment
        header = mdf.header.comment
        fh_comment = mdf.file_history[0].comment
    assert info["version"] == "4.10" and info["groups"] == 3
    assert [info[f"group {i}"]["cycles"] for i in range(3)] == [20, 1, 0]
    assert acq_names == ["DAQ", "calibration_writes", "sweep_events"]
    assert list(frames[0].columns) == ["s0", "s1", "s2", "s3"]
    np.testing.assert_array_equal(frames[0]["s1"].to_numpy(), make_block(0, 20)[1]["s1"])
    np.testing.assert_array_equal(frames[0].index.to_numpy(), make_block(0, 20)[0])
    assert units == {"s0": "V", "s1": "V"} and comment == "signal 1"
    assert 'name="plan">throttle.yaml<' in header and 'name="speed">20<' in header
    assert "benchctl" in fh_comment


def test_block_layouts_match_asammdf_definitions() -> None:
    assert len(blk.identification_block(finalised=True)) == v4c.IDENTIFICATION_BLOCK_SIZE
    header = blk.header_block(
        first_dg_addr=0x1234,
        file_history_addr=0x88,
        comment_addr=0,
        start_time_ns=1_700_000_000_123_456_789,
        tz_offset_min=60,
        dst_offset_min=60,
    )
    assert len(header) == v4c.HEADER_BLOCK_SIZE
    fields = struct.unpack(v4c.FMT_HEADER_BLOCK, header)
    hd = dict(zip(v4c.KEYS_HEADER_BLOCK, fields, strict=True))
    assert (hd["id"], hd["first_dg_addr"], hd["file_history_addr"]) == (b"##HD", 0x1234, 0x88)
    assert hd["abs_time"] == 1_700_000_000_123_456_789
    assert (hd["tz_offset"], hd["daylight_save_time"]) == (60, 60)
    fh = blk.file_history_block(comment_addr=0, time_ns=0, tz_offset_min=0, dst_offset_min=0)
    assert len(fh) == v4c.FH_BLOCK_SIZE
    dg = blk.data_group_block(first_cg_addr=0, data_block_addr=0, record_id_len=1)
    assert len(dg) == v4c.DG_BLOCK_SIZE
    cg = blk.channel_group_block(
        next_cg_addr=0,
        first_cn_addr=0,
        acq_name_addr=0,
        comment_addr=0,
        record_id=7,
        cycle_count=12345,
        samples_byte_nr=9,
    )
    assert len(cg) == v4c.CG_BLOCK_SIZE
    fields = struct.unpack(v4c.FMT_CHANNEL_GROUP, cg)
    parsed = dict(zip(v4c.KEYS_CHANNEL_GROUP, fields, strict=True))
    assert (parsed["record_id"], parsed["cycles_nr"], parsed["samples_byte_nr"]) == (7, 12345, 9)
    assert struct.unpack_from("<Q", cg, blk.CG_CYCLE_COUNT_OFFSET)[0] == 12345
    layout = blk.ChannelLayout("x", blk.DATA_TYPE_REAL_INTEL, 9, 4)
    cn = blk.channel_block(layout, next_cn_addr=0, name_addr=0, unit_addr=0, comment_addr=0)
    fields = struct.unpack(v4c.FMT_SIMPLE_CHANNEL, cn)
    values = dict(zip(v4c.KEYS_SIMPLE_CHANNEL, fields, strict=True))
    assert len(cn) == v4c.CN_BLOCK_SIZE
    assert (values["byte_offset"], values["bit_count"], values["data_type"]) == (9, 32, 4)
    assert len(blk.text_block("abcdefg")) % 8 == 0 and len(blk.text_block("abcdefgh")) == 40


def test_empty_recording_opens(tmp_path: Path) -> None:
    path = tmp_path / "rec.mf4"
    MdfRecorder(path, SPECS4).close()
    with MDF(path) as mdf:
        assert mdf.get("s0").samples.size == 0
        assert mdf.info()["group 0"]["cycles"] == 0


# -- bad inputs: a benchctl error, nothing half-written ---------------------------------

BAD_APPENDS = [
    ("unknown signal", lambda t, v: (t, {**v, "s9": v["s0"]}), "s9"),
    ("missing signal", lambda t, v: (t, {k: x for k, x in v.items() if k != "s2"}), "s2"),
    ("short values", lambda t, v: (t, {**v, "s1": v["s1"][:-1]}), "s1"),
    ("2-D values", lambda t, v: (t, {**v, "s1": v["s1"].reshape(2, -1)}), "s1"),
    ("2-D time", lambda t, v: (t.reshape(2, -1), v), "1-D"),
    ("time goes back", lambda t, v: (t[::-1].copy(), v), "goes back"),
    ("before last block", lambda t, v: (t - 1.0, v), "before the last"),
    ("nan time", lambda t, v: (np.where(np.arange(t.size) == 3, np.nan, t), v), "NaN"),
    ("inf time", lambda t, v: (np.where(np.arange(t.size) == 9, np.inf, t), v), "NaN or inf"),
    ("text values", lambda t, v: (t, {**v, "s0": np.array(["a"] * t.size)}), "not numbers"),
    ("text time", lambda t, v: (np.array(["x"] * t.size), v), "not an array of numbers"),
]


@pytest.mark.parametrize(("case", "mutate", "match"), BAD_APPENDS, ids=[b[0] for b in BAD_APPENDS])
def test_bad_append_raises_and_writes_nothing(
    tmp_path: Path, case: str, mutate: object, match: str
) -> None:
    path = tmp_path / "rec.mf4"
    with MdfRecorder(path, SPECS4) as rec:
        rec.append_samples(*make_block(0, 10))
        t, values = make_block(10, 10)
        bad_t, bad_values = mutate(t, values)  # type: ignore[operator]
        with pytest.raises(RecordingInputError, match=match) as excinfo:
            rec.append_samples(bad_t, bad_values)
        assert isinstance(excinfo.value, BenchError) and isinstance(excinfo.value, ValueError)
        rec.append_samples(t, values)  # the good block still goes in after the refusal
    samples, timestamps = read_signal(path, "s0")
    np.testing.assert_array_equal(samples, make_block(0, 20)[1]["s0"])
    np.testing.assert_array_equal(timestamps, make_block(0, 20)[0])


@pytest.mark.parametrize(
    ("dtype", "values", "match"),
    [
        ("U8", [0, 256], "outside the range"),
        ("I8", [-129, 0], "outside the range"),
        ("U16", [1.5, 2.0], "non-integer"),
        ("I32", [np.nan, 1.0], "non-integer"),
        ("U32", [-1, 0], "outside the range"),
    ],
)
def test_integer_signal_refuses_values_it_cannot_hold(
    tmp_path: Path, dtype: str, values: list[float], match: str
) -> None:
    with MdfRecorder(tmp_path / "rec.mf4", [SignalSpec("n", "", dtype)]) as rec:
        with pytest.raises(RecordingInputError, match=match):
            rec.append_samples(np.array([0.0, 0.1]), {"n": np.array(values)})
        assert rec.flushed.daq_samples == 0


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda r: r.log_write(float("nan"), "Kp", 1, 1.0), "NaN"),
        (lambda r: r.log_write(4.0, "Kp", 1, 1.0), "before the last"),
        (lambda r: r.log_write(6.0, "Kp", "12", 1.0), "must be a number"),
        (lambda r: r.log_write(6.0, "Kp", 1, "x"), "not a float64"),
        (lambda r: r.log_write(6.0, 42, 1, 1.0), "must be a string"),
        (lambda r: r.log_write(6.0, "Kp", 10**400, 1.0), "not a float64"),
        (lambda r: r.log_event(4.0, "late"), "before the last"),
        (lambda r: r.log_event("soon", "x"), "not a number"),
    ],
)
def test_bad_write_or_event_raises_and_records_nothing(
    tmp_path: Path, call: object, match: str
) -> None:
    path = tmp_path / "rec.mf4"
    with MdfRecorder(path, SPECS4) as rec:
        rec.log_write(5.0, "Ti", 2, 2.0)
        rec.log_event(5.0, "start")
        with pytest.raises(RecordingInputError, match=match):
            call(rec)  # type: ignore[operator]
    with MDF(path) as mdf:
        assert mdf.get("calibration_raw").samples.tolist() == [2.0]
        assert mdf.get("event_text").samples.tolist() == [b"start"]


@pytest.mark.parametrize(
    ("signals", "kwargs", "match"),
    [
        ([], {}, "at least one"),
        ([SignalSpec("a", "", "F32"), SignalSpec("a", "", "F64")], {}, "twice"),
        ([SignalSpec("time", "s", "F64")], {}, "used by the recording"),
        ([SignalSpec("a", "", "F16")], {}, "unknown dtype"),  # type: ignore[arg-type]
        ([SignalSpec("", "", "F32")], {}, "non-empty"),
        ([SignalSpec("a", "", "F32")], {"flush_interval_s": 0.0}, "flush_interval_s"),
        ([SignalSpec("a", "", "F32")], {"flush_interval_s": float("nan")}, "flush_interval_s"),
        ([SignalSpec("a", "", "F32")], {"flush_interval_s": "0.5"}, "flush_interval_s"),
    ],
)
def test_bad_construction_raises_and_creates_no_file(
    tmp_path: Path, signals: list[SignalSpec], kwargs: dict[str, float], match: str
) -> None:
    path = tmp_path / "rec.mf4"
    with pytest.raises(RecordingInputError, match=match):
        MdfRecorder(path, signals, **kwargs)
    assert not path.exists()


def test_existing_file_is_not_overwritten_unless_asked(tmp_path: Path) -> None:
    path = tmp_path / "rec.mf4"
    path.write_bytes(b"precious")
    with pytest.raises(RecordingWriteError, match="cannot create"):
        MdfRecorder(path, SPECS4)
    assert path.read_bytes() == b"precious"
    MdfRecorder(path, SPECS4, overwrite=True).close()
    assert path.read_bytes()[:8] == blk.FILE_ID_FINALISED


def test_close_is_idempotent_and_use_after_close_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "rec.mf4"
    with pytest.raises(ZeroDivisionError):
        with MdfRecorder(path, SPECS4) as rec:
            rec.append_samples(*make_block(0, 7))
            raise ZeroDivisionError  # the context manager still flushes and closes
    assert rec.closed
    rec.close()
    calls = (
        rec.flush,
        lambda: rec.append_samples(*make_block(7, 1)),
        lambda: rec.log_event(1.0, "x"),
    )
    for call in calls:
        with pytest.raises(RecordingWriteError, match="closed"):
            call()
    assert read_signal(path, "s0")[0].size == 7


def test_missing_directory_is_a_write_error(tmp_path: Path) -> None:
    with pytest.raises(RecordingWriteError, match="cannot create"):
        MdfRecorder(tmp_path / "no" / "such" / "rec.mf4", SPECS4)


def test_failed_final_flush_raises_closes_and_keeps_flushed_data(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "rec.mf4"
    rec = MdfRecorder(path, SPECS4)
    rec.append_samples(*make_block(0, 30))
    rec.flush()
    rec.append_samples(*make_block(30, 30))

    def disk_full(*_args: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rec, "_append_records", disk_full)
    with pytest.raises(RecordingWriteError, match="No space left"):
        rec.close()
    assert rec.closed
    rec.close()  # idempotent even after a failed close
    samples, _ = read_signal(path, "s0")
    np.testing.assert_array_equal(samples, make_block(0, 30)[1]["s0"])
