"""Benchmark: where a sweep's bench time goes, per tuning and per point role.

Reads a sweep's output directory (``results.json`` and ``recording.mf4``: the events
and calibration writes with their ECU times) and splits the bench time into:

``quiet``
    from the tuning's event to its first point: the rest with the oscillator off, the
    tuning's writes and the quiet check (``stop.quiet_s``).
``host``
    from a point's checkpoint event to its first write (results.json on disk, the host's
    bookkeeping; in a dry run the host's latency times the simulator's speed), plus the
    writes themselves (period, amplitude, enable).
``ramp``
    the amplitude ramp before the period write (over one period of the *old* point).
``switch``
    from the period write to the DAQ block that shows it in effect.
``discard``
    from the period in effect to the first sample the estimate uses (transient
    dropped by the settle rules or the split-half check).
``minimum``
    the estimate's first periods, as many as the settle rule accepts at the least
    (``settle.min_periods``, and 2 per split-half check, 1 where the transient is
    modelled): what any point at that period costs.
``integrate``
    the periods measured beyond that, to meet the point's CI targets (or until its
    ``max_periods``).
``tail``
    from the estimate's last sample to the point's done event (block granularity and
    the host's settle decision).

    python benchmarks/auto_time.py results/static-waves-2-auto   # an existing output dir
    python benchmarks/auto_time.py --run configs/static-waves-2-auto.yaml

:func:`breakdown` is also used by ``benchmarks/sweep.py`` (printed for the auto plan).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

PARTS = ("quiet", "host", "ramp", "switch", "discard", "minimum", "integrate", "tail")
TUNING_EVENT = "next: tuning "
POINT_EVENT = "next: point "
EFFECT_EVENT = "period in effect: "
DONE_EVENT = "point done: "


@dataclass
class PointTime:
    """One point's bench time by part (s)."""

    role: str
    omega_rad_s: float
    period_s: float
    periods_used: int
    parts: dict[str, float] = field(default_factory=dict)

    @property
    def total_s(self) -> float:
        return sum(self.parts.values())


@dataclass
class TuningTime:
    """One tuning's bench time: its quiet part and its points."""

    name: str
    quiet_s: float
    points: list[PointTime]

    @property
    def total_s(self) -> float:
        return self.quiet_s + sum(p.total_s for p in self.points)


def _texts(mdf, name: str) -> list[tuple[float, str]]:
    if name not in mdf.channels_db:
        return []
    sig = mdf.get(name)
    return [(float(t), bytes(s).rstrip(b"\0").decode("utf-8", "replace"))
            for t, s in zip(sig.timestamps, sig.samples)]


def least_periods(min_periods: int, period_s: float) -> int:
    """The fewest periods the settle rule accepts at this period (``settle.min_periods``,
    and two per split-half, one per half where the transient is modelled)."""
    from benchctl.estimation.settling import (
        DEFAULT_TRANSIENT_TAUS_S,
        MIN_HALF_PERIODS,
        MIN_HALF_PERIODS_MODELLED,
    )
    from benchctl.estimation.sinefit import TRANSIENT_MIN_PERIOD_FACTOR

    modelled = period_s >= TRANSIENT_MIN_PERIOD_FACTOR * max(DEFAULT_TRANSIENT_TAUS_S)
    return max(min_periods, 2 * (MIN_HALF_PERIODS_MODELLED if modelled else MIN_HALF_PERIODS))


def breakdown(out_dir: Path) -> list[TuningTime]:
    """Bench time per tuning and point, by part (see the module docstring)."""
    from asammdf import MDF

    from benchctl.plan import load_plan

    doc = json.loads((out_dir / "results.json").read_text())
    plan = load_plan(out_dir / doc.get("plan_file", "plan.yaml"))
    min_periods = plan.settle.min_periods
    period_name = plan.oscillator.period
    mdf = MDF(out_dir / "recording.mf4")
    try:
        events = _texts(mdf, "event_text")
        writes = _texts(mdf, "calibration_name")
    finally:
        mdf.close()
    tunings: list[TuningTime] = []
    starts = [i for i, (_, text) in enumerate(events) if text.startswith(TUNING_EVENT)]
    for k, i0 in enumerate(starts):
        i1 = starts[k + 1] if k + 1 < len(starts) else len(events)
        chunk = events[i0:i1]
        name = chunk[0][1][len(TUNING_EVENT):]
        tuning = next((t for t in doc["tunings"] if t["name"] == name), None)
        if tuning is None:
            continue
        by_start = sorted(tuning["points"], key=lambda p: p["t_start_s"] or 0.0)
        nexts = [t for t, text in chunk if text.startswith(POINT_EVENT)]
        effects = [t for t, text in chunk if text.startswith(EFFECT_EVENT)]
        dones = [t for t, text in chunk if text.startswith(DONE_EVENT)]
        end_s = events[i1][0] if i1 < len(events) else (doc.get("bench_time_s") or chunk[-1][0])
        quiet_s = (nexts[0] if nexts else end_s) - chunk[0][0]
        points = []
        for j, p in enumerate(by_start[:len(dones)]):
            t_next, t_effect, t_done = nexts[j], effects[j], dones[j]
            t_writes = [(w, what) for w, what in writes if t_next <= w <= t_effect]
            period = float(p["period_s"])
            t_start, t_end = float(p["t_start_s"]), float(p["t_end_s"])
            n = int(p["periods_used"])
            first_write = t_writes[0][0] if t_writes else t_effect
            period_write = next((w for w, what in t_writes if what == period_name), first_write)
            # the ramp: the amplitude writes before the period's, each followed by a rest
            ramp_s = period_write - first_write
            host_s = first_write - t_next
            switch_s = t_effect - period_write
            measured = max(t_end - t_start, 0.0)
            minimum = min(measured, least_periods(min_periods, period) * period)
            points.append(PointTime(p.get("role", "plan"), float(p["omega_rad_s"]), period, n, {
                "host": host_s, "ramp": ramp_s, "switch": switch_s,
                "discard": max(t_start - t_effect, 0.0), "minimum": minimum,
                "integrate": measured - minimum, "tail": max(t_done - max(t_end, t_start), 0.0),
            }))
        # the last point's done event to the next tuning (or the end)
        tunings.append(TuningTime(name, quiet_s + max(end_s - (dones[-1] if dones else end_s), 0.0), points))
    return tunings


def report(tunings: list[TuningTime], bench_time_s: float | None = None) -> str:
    """The breakdown as text: per tuning by part, per role by part, and the totals."""
    lines = []
    head = "tuning   points   total " + "".join(f"{p:>10s}" for p in PARTS)
    lines.append(head)
    totals: dict[str, float] = defaultdict(float)
    roles: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    role_n: dict[str, int] = defaultdict(int)
    for t in tunings:
        parts = defaultdict(float, {"quiet": t.quiet_s})
        for p in t.points:
            for k, v in p.parts.items():
                parts[k] += v
                roles[p.role][k] += v
            role_n[p.role] += 1
        for k, v in parts.items():
            totals[k] += v
        lines.append(f"{t.name:8s} {len(t.points):5d} {t.total_s:7.1f} " + "".join(f"{parts[k]:10.1f}" for k in PARTS))
    lines.append(f"{'all':8s} {sum(len(t.points) for t in tunings):5d} {sum(totals.values()):7.1f} "
                 + "".join(f"{totals[k]:10.1f}" for k in PARTS))
    if bench_time_s is not None:
        lines.append(f"(bench time {bench_time_s:.1f} s; before the first tuning "
                     f"{bench_time_s - sum(totals.values()):.1f} s)")
    lines.append("role     points   total " + "".join(f"{p:>10s}" for p in PARTS[1:]))
    for role, parts in sorted(roles.items()):
        lines.append(f"{role:8s} {role_n[role]:5d} {sum(parts.values()):7.1f} "
                     + "".join(f"{parts[k]:10.1f}" for k in PARTS[1:]))
    return "\n".join(lines)


def points_table(tunings: list[TuningTime]) -> str:
    """Every point: role, frequency, periods and its parts."""
    lines = ["tuning   role      omega  period   n  " + "".join(f"{p:>8s}" for p in PARTS[1:])]
    for t in tunings:
        for p in t.points:
            lines.append(f"{t.name:8s} {p.role:8s} {p.omega_rad_s:6.2f} {p.period_s:6.2f} {p.periods_used:4d}  "
                         + "".join(f"{p.parts[k]:8.1f}" for k in PARTS[1:]))
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", nargs="?", type=Path, help="a sweep's output directory")
    parser.add_argument("--run", type=Path, help="dry-run this plan first (CAN FD, as fast as the cap allows)")
    parser.add_argument("--points", action="store_true", help="also print every point")
    args = parser.parse_args()
    if args.run is None and args.out_dir is None:
        parser.error("give an output directory or --run PLAN")
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = args.out_dir
        if args.run is not None:
            from benchctl.plan import load_plan
            from benchctl.sweep.wiring import dry_run

            plan = load_plan(args.run)
            plan = dataclasses.replace(plan, sim={**dict(plan.sim or {}), "can_fd": True, "speed": 1000.0})
            out_dir = out_dir or Path(tmp) / "out"
            dry_run(plan, out_dir)
        doc = json.loads((out_dir / "results.json").read_text())
        tunings = breakdown(out_dir)
        print(report(tunings, doc.get("bench_time_s")))
        if args.points:
            print(points_table(tunings))
    return 0


if __name__ == "__main__":
    sys.exit(main())
