"""The bench-time estimate of ``benchctl validate`` against a short dry run's actual bench time.

The actual time is the ECU's, from the first write to the end; the host's own delays add to it
(more at a higher simulator speed), so the estimate's minimum and the overhead it counts are
lower bounds of what happened, and its maximum an upper bound.
"""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from report_support import PLANS

from benchctl.plan import load_plan, summarize
from benchctl.sweep.wiring import dry_run


def test_the_estimate_bounds_a_short_dry_runs_bench_time_and_counts_what_happened(tmp_path: Path) -> None:
    plan = yaml.safe_load((PLANS / "loop-short.yaml").read_text())
    plan["tunings"] = [{"name": "K=0.5", "calibration": {"loop_gain": 0.5}},
                       {"name": "K=1", "calibration": {"loop_gain": 1.0}}]
    plan["frequencies"]["periods_s"] = [0.25, 0.2]
    del plan["frequencies"]["amplitude"]
    plan["frequencies"]["amplitudes"] = [1.0, 0.5]  # a ramp over 3/4 of 0.25 s per tuning
    plan["frequencies"]["settle"] = {"mode": "fixed", "settle_periods": 2, "measure_periods": 4}
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(plan, sort_keys=False))
    loaded = load_plan(path)
    summary = summarize(loaded)
    outcome = dry_run(loaded, tmp_path / "run", speed=5.0)
    assert outcome.status == "completed", outcome.stop_reason
    document = json.loads((tmp_path / "run" / "results.json").read_text())
    actual_s = document["bench_time_s"]
    assert summary.total.min_s <= actual_s <= summary.total.max_s
    overhead = summary.overhead
    # no setup: the check before the first tuning comes before the first write, outside the bench time
    assert "quiet_check_initial" in document
    quiet = [t["quiet_check"] for t in document["tunings"]]
    assert len(quiet) == overhead.quiet_checks == 2
    assert sum(q["duration_s"] for q in quiet) >= overhead.quiet_checks * overhead.quiet_s
    # outside the points' settling and measuring (fixed: 6 periods each) lies at least the overhead counted
    points_s = sum((2 + 4) * p["period_s"] for t in document["tunings"] for p in t["points"])
    assert actual_s - points_s >= overhead.total.min_s
    assert overhead.total.min_s > 0.25 * (actual_s - points_s)  # and it is most of it, not a token
