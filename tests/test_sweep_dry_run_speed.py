"""The dry run's transport (CAN FD by default, classic CAN on request), its speed cap from the
frames per sample, and its two truths per tuning (linearised and describing function)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from asammdf import MDF
from test_sweep_dry_run import write_plan

from benchctl.plan import load_plan
from benchctl.sweep.dry_run_speed import frames_per_sample, max_dry_run_speed
from benchctl.sweep.wiring import dry_run


@pytest.mark.parametrize(("sizes", "max_dto", "frames"), [
    ([4] * 6, 8, 7),        # classic CAN: the timestamp leaves 3 bytes, each F32 its own frame
    ([4] * 4, 8, 5),
    ([2, 1], 8, 1),         # two small ones fit beside the timestamp
    ([2, 2], 8, 2),
    ([4] * 6, 64, 1),       # CAN FD: 59 bytes after PID and timestamp
    ([4] * 14, 64, 1),
    ([4] * 15, 64, 2),
    ([8, 8, 4], 16, 2),     # first fit by decreasing size: 8 beside the timestamp, 8 + 4
])
def test_frames_per_sample_follow_pyxcps_packing(sizes, max_dto, frames):
    assert frames_per_sample(sizes, max_dto) == frames


def test_a_signal_larger_than_a_dto_is_refused():
    with pytest.raises(ValueError, match="does not fit"):
        frames_per_sample([8], 8)


@pytest.mark.parametrize(("fd", "requested", "speed", "capped", "limit"), [
    (False, 1000.0, 9000.0 / 700.0, True, "frames"),   # 7 frames x 100 samples/s
    (True, 1000.0, 40.0, True, "samples"),
    (True, 20.0, 20.0, False, "samples"),
    (True, None, 40.0, False, "samples"),
])
def test_speed_cap_of_the_static_waves_2_signal_set(fd, requested, speed, capped, limit):
    pace = max_dry_run_speed([4] * 6, 0.01, fd=fd, requested=requested)
    assert pace.speed == pytest.approx(speed) and pace.capped is capped and pace.limit == limit
    assert pace.frames_per_sample == (1 if fd else 7)


@pytest.mark.parametrize("can_fd", [True, False], ids=["can-fd", "classic-can"])
def test_dry_run_on_either_transport_loses_nothing_and_reports_both_truths(tmp_path: Path, can_fd: bool):
    plan_path = write_plan(tmp_path, sim={"can_fd": can_fd, "speed": 1000},
                           tunings=[{"name": "K=2", "calibration": {"loop_gain": 2.0}}])
    outcome = dry_run(load_plan(plan_path), tmp_path / "out")
    assert outcome.status == "completed"
    doc = json.loads(outcome.results_path.read_text())
    (tuning,) = doc["tunings"]
    linear, df = tuning["truth"], tuning["truth"]["describing_function"]
    assert df["amplitude"] == 1.0 and len(df["points"]) == 5
    # the loop model is linear: its describing function is its linear response
    assert df["margins"]["gm_db"] == pytest.approx(linear["margins"]["gm_db"], abs=0.02)
    assert df["margins"]["pm_deg"] == pytest.approx(linear["margins"]["pm_deg"], abs=0.2)
    assert abs(tuning["margins"]["gm_db"] - df["margins"]["gm_db"]) < 0.5
    hw = MDF(tmp_path / "out" / "recording.mf4").get("sVcAesHw_X_ThrTar")
    steps = np.diff(hw.timestamps)
    assert abs(steps.min() - 0.01) < 1e-6 and abs(steps.max() - 0.01) < 1e-6  # nothing lost
    a2l = (tmp_path / "out" / "sim.a2l").read_text(encoding="latin-1")
    assert ("/begin CAN_FD" in a2l) is can_fd
