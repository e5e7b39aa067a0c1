"""Benchmark: ``benchctl analyze`` on a one-hour recording at 1 kHz (3.6 M samples).

Generates a seeded synthetic closed loop (``benchctl.estimation.synthetic``) with 12
oscillator segments of 290 s and 10 s pauses, writes it as CSV into a temporary
directory (not timed), then times:

- ``python -m benchctl analyze REC --json OUT`` as a user runs it (interpreter start
  and imports included; target < 10 s),
- in process, where the time goes: reading, estimating the segments, margins + JSON.

Run: ``python benchmarks/analyze_speed.py [--keep DIR]`` (about a minute; the CSV is
~180 MB).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchctl.estimation import compute_margins, estimate_segments, unwrap_points
from benchctl.estimation.synthetic import DiscreteLoop, simulate_closed_loop
from benchctl.recording.readers import read_recording

TS_S = 0.001
PERIODS_S = (5.0, 2.0, 1.2, 1.0, 0.8, 0.6, 0.5, 0.45, 0.4, 0.3, 0.25, 0.2)
SEGMENT_S, PAUSE_S = 290.0, 10.0


def make_recording(path: Path) -> int:
    loop = DiscreteLoop.from_continuous([2.5 * 0.6, 2.5], np.polymul([0.6, 0.0],
                                        np.polymul([0.3, 1.0], [0.05, 1.0])), TS_S,
                                        delay_samples=60)
    rng = np.random.default_rng(1)
    n_seg, n_pause = int(SEGMENT_S / TS_S), int(PAUSE_S / TS_S)
    parts = []
    t0 = 0.0
    for period_s in PERIODS_S:
        data = simulate_closed_loop(loop, period_s, n_seg + n_pause, process_noise_std=0.05,
                                    process_noise_tau_s=0.05, measurement_noise_std=0.02,
                                    rng=rng, offset=19.0)
        period = np.r_[np.full(n_seg, period_s), np.zeros(n_pause)]
        osc = np.r_[data.osc[:n_seg], np.zeros(n_pause)]
        parts.append(np.column_stack([t0 + data.t_s, data.hw, data.ch, period, osc]))
        t0 += (n_seg + n_pause) * TS_S
    table = np.concatenate(parts)
    import pandas as pd
    frame = pd.DataFrame(table, columns=["time", "hw", "ch", "period", "osc"])
    frame.to_csv(path, index=False, float_format="%.8g")
    return table.shape[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", type=Path, help="write the recording here and keep it")
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"Python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        rec_path, out = folder / "one_hour_1khz.csv", folder / "out.json"
        start = time.perf_counter()
        n = make_recording(rec_path)
        print(f"generated {n} samples ({n * TS_S / 3600:.2f} h at {1 / TS_S:g} Hz), "
              f"{rec_path.stat().st_size / 1e6:.0f} MB CSV in {time.perf_counter() - start:.1f} s "
              "(not timed)")

        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "benchctl", "analyze", str(rec_path),
                               "--json", str(out)], capture_output=True, text=True)
        total = time.perf_counter() - start
        if proc.returncode != 0:
            raise SystemExit(f"analyze failed: {proc.stderr}")
        print(f"benchctl analyze (subprocess, startup included): {total:.2f} s "
              f"(target < 10 s): {'OK' if total < 10 else 'TOO SLOW'}")

        start = time.perf_counter()
        rec = read_recording(rec_path)
        t_read = time.perf_counter() - start
        start = time.perf_counter()
        results = estimate_segments(rec.time_s, rec.hw, rec.ch, rec.period_s, rec.osc)
        t_est = time.perf_counter() - start
        start = time.perf_counter()
        margins = compute_margins(unwrap_points([r.point for r in results]))
        t_margins = time.perf_counter() - start
        start = time.perf_counter()
        thesis = estimate_segments(rec.time_s, rec.hw, rec.ch, rec.period_s, rec.osc,
                                   estimator="thesis")
        t_thesis = time.perf_counter() - start
        print(f"in process: read {t_read:.2f} s, estimate (default) {t_est:.2f} s, "
              f"margins {t_margins * 1e3:.1f} ms; thesis estimator {t_thesis:.2f} s")
        print(f"{len(results)} points; gain margin {margins.gm_db:.2f} dB at "
              f"{margins.omega_pc_rad_s:.3g} rad/s, phase margin {margins.pm_deg:.1f} deg; "
              f"thesis points {len(thesis)}")
        assert math.isfinite(margins.gm_db)


if __name__ == "__main__":
    main()
