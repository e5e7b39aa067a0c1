"""Instability detector in the sweep's own sequence: time to trip and false trips.

In-process (the simulated ECU stepped as fast as it goes, no XCP), each case of
``tests/instability_support.SEQUENCE_CASES`` run as ``Sweep._run_sweep`` runs a plan:
the quiet check before the first tuning, then per tuning the write, the quiet check
(``stop.quiet_s`` = 2 s, oscillator off), the points, amplitude 0, a rest, and
``commit_baseline``; the last tuning is the one judged. Printed side by side for the
rests between tunings compared (2 s: an earlier engine; 0.25 s: the engine without a kick,
``stop.kick_periods: 0``; 0: the next tuning written as the oscillator stops) and the
engine's default, the kick (one period at the last tuning's point closest to -1, then the
write as the oscillator stops), over ``--seeds`` seeds (noise, and the points' lengths,
so the phase the oscillator stops at):

- an unstable last tuning: ECU time from its write to the trip (median over the seeds /
  worst of those that tripped, and the misses "m": not tripped within ``--last`` s), and
  Ch's peak-to-peak in the last second before the trip over its largest in a point of
  the last stable tuning (median / worst);
- a stable one: false trips out of the seeds (0 expected).

    python benchmarks/safety_detector.py              # 8 seeds, about 3 minutes here
    python benchmarks/safety_detector.py --seeds 3 --rests 0.25
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from instability_support import SEQUENCE_CASES, run_sequence_case  # noqa: E402


def _figures(values: list[float], fmt: str) -> str:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "-"
    return f"{fmt.format(float(np.median(finite)))}/{fmt.format(max(finite))}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--rests", type=float, nargs="+", default=[2.0, 0.25, 0.0], help="rests between tunings, s (then the kick)")
    parser.add_argument("--last", type=float, default=6.0, help="ECU time an unstable tuning is watched, s")
    args = parser.parse_args()
    t0 = time.monotonic()
    variants: list[tuple[float, bool]] = [(r, False) for r in args.rests] + [(0.0, True)]
    header = f"{'case':42s}" + "".join(f" | {'kick' if k else f'rest {r:g} s':9s}{'':17s}" for r, k in variants)
    print(f"{args.seeds} seeds; unstable: time to trip s (median/worst), misses; Ch pp at the trip over the last "
          f"stable tuning's (median/worst); stable: false trips")
    print(header)
    for case in SEQUENCE_CASES.values():
        cells = []
        for rest, kick in variants:
            runs = [run_sequence_case(case, seed, rest_s=rest, last_s=args.last if case.unstable else None, kick=kick)
                    for seed in range(args.seeds)]
            if case.unstable:
                times = [r.time_to_trip_s for r in runs]
                misses = sum(1 for t in times if not math.isfinite(t))
                finite = [t for t in times if math.isfinite(t)]
                worst = f"{max(finite):.2f}" if finite else "miss"
                median = float(np.median(times))
                ttt = f"{median:.2f}/{worst}" if math.isfinite(median) else "miss"
                growth = _figures([r.growth_excited for r in runs], "{:.2g}")
                cells.append(f"{ttt:>10s} {misses}m {growth:>10s}x")
            else:
                false = sum(1 for r in runs if r.trip is not None)
                cells.append(f"{f'{false}/{len(runs)} false':>25s}")
        print(f"{case.name:42s}" + "".join(f" | {c:26s}" for c in cells), flush=True)
    print(f"wall {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
