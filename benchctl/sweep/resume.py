"""``benchctl resume DIR``: continue a sweep a watchdog, a fault or a signal stopped.

A sweep records, at its start, where its plan is and a fingerprint of what its points
mean (:func:`new_sweep_header`: the plan is copied into DIR as ``plan.yaml``). A resume
reads ``results.json`` and that copy (:func:`prepare_resume`), refuses what it must
(:class:`~benchctl.errors.RefusedError`, nothing touched), connects, verifies the ECU is
in the sweep's initial state (:meth:`ResumeRequest.verify`), and runs the same
:class:`~benchctl.sweep.engine.Sweep` from a :class:`ResumeState`: completed tunings
skipped, the interrupted tuning's measured points given back unchanged and only its
remaining frequencies measured, the same ``results.json`` continued (a ``resumed``
entry), the recording continued as a new segment ``recording-N.mf4``.

A fresh sweep runs from ``ResumeState()`` (nothing done), so the engine has one path.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

from benchctl.errors import BenchError, RefusedError
from benchctl.estimation.types import Interval, PointEstimate
from benchctl.plan import load_plan
from benchctl.plan.model import FrequencyPoint, Plan
from benchctl.report.results import ResultsFile, load_results
from benchctl.sweep.ports import EcuPort
from benchctl.sweep.stops import RESUMABLE_STOP_KINDS

PLAN_COPY = "plan.yaml"
"""The plan's copy in the results directory, written when a sweep starts."""

RECORDING = "recording.mf4"
"""The first recording segment; a resume writes ``recording-2.mf4``, ``recording-3.mf4``, ..."""

PERIOD_MATCH_REL = 1e-3
"""Relative tolerance between a measured point's period and the plan's period it belongs to."""

MODE_RUN, MODE_DRY_RUN = "run", "dry-run"

EVENT_RESUMED = "resumed: "
"""How a resumed segment's recording says so, first thing."""


# ----------------------------------------------------------------------------- the plan


def _canonical(value: Any) -> Any:
    """Plain JSON data of a plan part (dataclasses, mappings, tuples, paths)."""
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: _canonical(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    return value


def plan_fingerprint(plan: Plan) -> str:
    """sha256 of what a sweep's points mean: tunings, frequencies, setup, oscillator, ECU.

    The canonical JSON (sorted keys) of the plan's ``tunings``, ``frequencies``,
    ``setup``, ``oscillator``, ``ecu`` (its A2L file's content included) and ``sim``
    sections. Thresholds, settle criteria, watchdogs and the output are not part of it:
    changing them does not change what a measured point is.

    Returns
    -------
    str
        ``"sha256:<hex>"``.
    """
    ecu = _canonical(plan.ecu)
    if plan.ecu is not None and plan.ecu.a2l is not None:
        try:
            ecu["a2l_sha256"] = hashlib.sha256(Path(plan.ecu.a2l).read_bytes()).hexdigest()
        except OSError as exc:
            ecu["a2l_sha256"] = f"unreadable: {exc.strerror or exc}"
    parts = {
        "tunings": _canonical(plan.tunings),
        "frequencies": _canonical(plan.frequencies),
        "setup": _canonical(plan.setup),
        "oscillator": _canonical(plan.oscillator),
        "ecu": ecu,
        "sim": _canonical(plan.sim),
    }
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return "sha256:" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def new_sweep_header(plan: Plan, out_dir: Path, *, dry_run: bool) -> dict[str, Any]:
    """Copy the plan into ``out_dir`` and return the header a new sweep records.

    Returns
    -------
    dict
        ``plan_file`` (``"plan.yaml"``, in DIR), ``plan_source`` (the original path),
        ``plan_fingerprint`` (:func:`plan_fingerprint`), ``mode`` (``run``/``dry-run``).
    """
    copy = Path(out_dir) / PLAN_COPY
    source = Path(plan.source)
    if source.resolve() != copy.resolve():
        shutil.copyfile(source, copy)
    return {"plan_file": PLAN_COPY, "plan_source": str(source),
            "plan_fingerprint": plan_fingerprint(plan),
            "mode": MODE_DRY_RUN if dry_run else MODE_RUN}


def now_utc() -> str:
    """Wall time of a bookkeeping entry (not a measurement: those use ECU time)."""
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


# ----------------------------------------------------------------------------- points


def point_from_dict(entry: Mapping[str, Any]) -> PointEstimate:
    """The :class:`PointEstimate` a ``results.json`` point was written from.

    :func:`benchctl.report.serialize.point_to_dict` of the result gives ``entry`` back
    (a null number is NaN here and null there again).
    """
    def num(key: str) -> float:
        value = entry.get(key)
        return math.nan if value is None else float(value)

    def interval(key: str) -> Interval | None:
        lo, hi = entry.get(key) or (None, None)
        if lo is None and hi is None:
            return None
        return Interval(math.nan if lo is None else float(lo), math.nan if hi is None else float(hi))

    def opt(key: str) -> float | None:
        value = entry.get(key)
        return None if value is None else float(value)

    def factor(key: str) -> float:  # 1.0: not widened (also a results.json written before the field)
        value = entry.get(key)
        return 1.0 if value is None else float(value)

    return PointEstimate(
        period_s=num("period_s"), omega_rad_s=num("omega_rad_s"), gain=num("gain"),
        gain_db=num("gain_db"), phase_deg=num("phase_deg"),
        gain_db_ci=interval("gain_db_ci"), phase_deg_ci=interval("phase_deg_ci"),
        periods_used=int(entry.get("periods_used") or 0),
        samples_used=int(entry.get("samples_used") or 0),
        settled=bool(entry.get("settled")), t_start_s=num("t_start_s"), t_end_s=num("t_end_s"),
        reason=str(entry.get("reason") or ""), snr_hw_db=opt("snr_hw_db"), snr_ch_db=opt("snr_ch_db"),
        gaps=int(entry.get("gaps") or 0), estimator=str(entry.get("estimator") or ""),
        ci_method=str(entry.get("ci_method") or ""),
        ci_selection_factor=factor("ci_selection_factor"),
        ci_serial_factor_gain=factor("ci_serial_factor_gain"),
        ci_serial_factor_phase=factor("ci_serial_factor_phase"),
        ci_lag1_gain=opt("ci_lag1_gain"), ci_lag1_phase=opt("ci_lag1_phase"),
    )


def _plan_index(period_s: float | None, points: Sequence[FrequencyPoint], taken: set[int]) -> int | None:
    """The plan point a measured period belongs to (nearest, within tolerance, not taken)."""
    if period_s is None or not math.isfinite(period_s):
        return None
    best = None
    for i, fp in enumerate(points):
        err = abs(period_s - fp.period_s) / fp.period_s
        if i not in taken and err <= PERIOD_MATCH_REL and (best is None or err < best[0]):
            best = (err, i)
    return None if best is None else best[1]


# ----------------------------------------------------------------------------- the state


@dataclass
class ResumeState:
    """Where a sweep starts: nothing done (a new sweep) or what an earlier run measured.

    Attributes
    ----------
    document : dict or None
        The earlier ``results.json`` (None: a new sweep).
    recording_name : str
        This run's recording segment.
    done : dict
        Plan tuning index -> plan point indices already measured.
    finished : set of int
        Tunings the earlier run finished (it had begun a later one); skipped whatever
        points a planner chose for them.
    measured : dict
        Plan tuning index -> the measured points (in the order stored).
    entry : dict
        This resume's ``resumed`` entry.
    """

    document: dict[str, Any] | None = None
    recording_name: str = RECORDING
    done: dict[int, set[int]] = field(default_factory=dict)
    finished: set[int] = field(default_factory=set)
    measured: dict[int, list[PointEstimate]] = field(default_factory=dict)
    point_dicts: dict[int, list[dict[str, Any]]] = field(default_factory=dict)
    entry: dict[str, Any] = field(default_factory=dict)

    def tuning_done(self, index: int, n_points: int) -> bool:
        """Tuning ``index`` was finished, or every plan point of it is measured: skip it."""
        return index in self.finished or len(self.done.get(index, ())) >= n_points

    def measured_points(self, index: int) -> list[PointEstimate]:
        """The points of tuning ``index`` measured before, in measurement order (a new list)."""
        return sorted(self.measured.get(index, []), key=lambda p: p.t_start_s)

    def kept_dicts(self, index: int) -> dict[float, dict[str, Any]]:
        """The earlier run's ``results.json`` entries of tuning ``index``, by ECU start time."""
        return {float(d["t_start_s"]): d for d in self.point_dicts.get(index, []) if d.get("t_start_s") is not None}

    def remaining(self, index: int, n_points: int) -> list[int]:
        """Plan point indices of tuning ``index`` still to measure, in plan order."""
        done = self.done.get(index, set())
        return [i for i in range(n_points) if i not in done]

    def events(self) -> list[str]:
        """What the recording says first (nothing for a new sweep)."""
        if self.document is None:
            return []
        before = self.entry.get("reason_before") or self.entry.get("status_before")
        return [f"{EVENT_RESUMED}segment {self.recording_name}; stopped before: {before}"]

    def begin(self, results: ResultsFile, plan: Plan, out_dir: Path, *, dry_run: bool) -> dict[str, Any]:
        """Start the results: a new sweep's header, or the earlier document reopened.

        Returns
        -------
        dict
            The header fields for ``sweep_started``.
        """
        if self.document is None:
            return new_sweep_header(plan, out_dir, dry_run=dry_run)
        results.reopen(self.document)
        resumed = list(self.document.get("resumed") or [])
        resumed.append(dict(self.entry, at=now_utc()))
        return {"resumed": resumed}


# ----------------------------------------------------------------------------- preparing


@dataclass(frozen=True)
class EcuCheck:
    """The ECU read back against a sweep's ``calibration_initial``.

    Attributes
    ----------
    readings : dict
        Name -> value read.
    problems : list of str
        Each calibration that differs, the oscillator on, each read that failed.
    """

    readings: dict[str, float]
    problems: list[str]

    @property
    def ok(self) -> bool:
        """Nothing differs."""
        return not self.problems


def check_ecu_state(port: EcuPort, calibration_initial: Mapping[str, float], plan: Plan) -> EcuCheck:
    """Read every calibration of ``calibration_initial`` back; the oscillator must be off.

    The oscillator's amplitude and enable are checked for *off* (amplitude 0 or enable
    0), not for their initial value: the safe state leaves an oscillator that was on
    before the sweep off.
    """
    osc = plan.oscillator
    readings: dict[str, float] = {}
    problems: list[str] = []
    for name, initial in calibration_initial.items():
        try:
            readings[name] = value = port.read(name)
        except BenchError as exc:
            problems.append(f"{name}: cannot read: {exc}")
            continue
        if name in (osc.amplitude, osc.enable):
            continue
        if initial is None or value != initial:
            problems.append(f"{name} is {value:g}, not its initial {initial}")
    amplitude = readings.get(osc.amplitude)
    enable = readings.get(osc.enable) if osc.enable else None
    if osc.amplitude not in readings and osc.amplitude not in calibration_initial:
        try:
            amplitude = port.read(osc.amplitude)
        except BenchError as exc:
            problems.append(f"{osc.amplitude}: cannot read: {exc}")
    if amplitude not in (None, 0.0) and (osc.enable is None or enable not in (None, 0.0)):
        problems.append(f"the oscillator is on ({osc.amplitude} = {amplitude:g})")
    return EcuCheck(readings, problems)


def load_plan_copy(out_dir: Path, document: Mapping[str, Any], plan_path: str | Path | None) -> Plan:
    """The sweep's plan: ``plan_path``, else its copy in ``out_dir`` (relative paths from the original's folder)."""
    if plan_path is not None:
        return load_plan(plan_path)
    copy = out_dir / str(document.get("plan_file") or PLAN_COPY)
    if not copy.is_file():
        raise RefusedError(f"{out_dir}: no plan copy {copy.name} (a sweep from before benchctl "
                           "recorded its plan); nothing to resume from")
    source = document.get("plan_source")
    base = Path(source).parent if source else None
    return load_plan(copy, base_dir=base if base is not None and base.is_dir() else None)


def check_plan_unchanged(out_dir: Path, document: Mapping[str, Any], plan: Plan) -> None:
    """Refuse unless ``plan``'s fingerprint is the one the sweep recorded."""
    recorded = document.get("plan_fingerprint")
    if not recorded:
        raise RefusedError(f"{out_dir}: results.json records no plan_fingerprint; cannot tell "
                           "whether the plan changed")
    now = plan_fingerprint(plan)
    if now != recorded:
        raise RefusedError(f"{out_dir}: the plan changed since the sweep started (its tunings, "
                           f"frequencies, setup, oscillator or ECU: {plan.source}); refusing to "
                           "mix points of two plans")


def load_sweep(out_dir: str | Path) -> tuple[Path, dict[str, Any]]:
    """The results directory and its ``results.json``; refused when there is no sweep."""
    out = Path(out_dir)
    path = out / "results.json"
    if not out.is_dir():
        raise RefusedError(f"{out}: no such directory")
    if not path.is_file():
        raise RefusedError(f"{out}: holds no sweep (no results.json)")
    return out, load_results(path)


def next_recording_name(out_dir: Path) -> str:
    """``recording-N.mf4`` with the first N >= 2 that is free."""
    n = 2
    while (out_dir / f"recording-{n}.mf4").exists():
        n += 1
    return f"recording-{n}.mf4"


@dataclass
class ResumeRequest:
    """A sweep that may be resumed: its plan, its document, what is left.

    Attributes
    ----------
    out_dir : Path
    plan : Plan
    document : dict
    mode : str
        ``run`` or ``dry-run``: how the sweep ran, and so how it resumes.
    state : ResumeState
        Tunings done and points measured; ``verify`` hands it to the sweep.
    """

    out_dir: Path
    plan: Plan
    document: dict[str, Any]
    mode: str
    state: ResumeState

    def verify(self, port: EcuPort) -> ResumeState:
        """Refuse (:class:`RefusedError`) unless the ECU is in the sweep's initial state."""
        initial = self.document.get("calibration_initial") or {}
        check = check_ecu_state(port, initial, self.plan)
        if not check.ok:
            raise RefusedError(
                f"{self.out_dir}: the ECU is not in the sweep's initial state "
                f"({'; '.join(check.problems)}); run `benchctl restore {self.out_dir}` first")
        return self.state


def prepare_resume(out_dir: str | Path, *, plan_path: str | Path | None = None) -> ResumeRequest:
    """Read a stopped sweep and decide what is left; refuse what cannot be resumed.

    Parameters
    ----------
    out_dir : path-like
        The sweep's results directory.
    plan_path : path-like, optional
        The plan to use instead of the copy in ``out_dir`` (its fingerprint must match).

    Raises
    ------
    RefusedError
        No sweep there; still running (host died: restore first); completed; stopped
        by a threshold (or no ``stop_kind`` recorded); the plan changed since. Nothing in
        ``out_dir`` is touched.
    """
    out, document = load_sweep(out_dir)
    status = document["status"]
    if status == "running":
        raise RefusedError(f"{out}: the sweep never finished (status running: its host died, "
                           f"or it still runs); run `benchctl restore {out}` first")
    if status == "completed":
        raise RefusedError(f"{out}: the sweep completed; nothing to resume")
    kind = document.get("stop_kind")
    if kind not in RESUMABLE_STOP_KINDS:
        why = {"threshold": "a threshold stopped it", "instability": "the loop went unstable"}.get(
            str(kind), f"its stop_kind is {kind!r}")
        raise RefusedError(f"{out}: not resumable: {why} ({document.get('stop_reason')})")
    if not document.get("calibration_initial"):
        raise RefusedError(f"{out}: results.json has no calibration_initial to verify the ECU against")
    plan = load_plan_copy(out, document, plan_path)
    check_plan_unchanged(out, document, plan)
    state = _state_of(out, document, plan)
    return ResumeRequest(out, plan, document, str(document.get("mode") or MODE_RUN), state)


def _state_of(out: Path, document: dict[str, Any], plan: Plan) -> ResumeState:
    points = plan.frequencies.points
    tunings = document["tunings"]
    if len(tunings) > len(plan.tunings):
        raise RefusedError(f"{out}: results.json holds {len(tunings)} tunings, the plan {len(plan.tunings)}")
    done: dict[int, set[int]] = {}
    measured: dict[int, list[PointEstimate]] = {}
    point_dicts: dict[int, list[dict[str, Any]]] = {}
    kept: dict[str, int] = {}
    for ti, entry in enumerate(tunings):
        if entry["name"] != plan.tunings[ti].name:
            raise RefusedError(f"{out}: tuning {ti + 1} is {entry['name']!r} in results.json, "
                               f"{plan.tunings[ti].name!r} in the plan")
        taken: set[int] = set()
        for point in entry["points"]:  # a point off the plan's list (a planner's) is kept, not counted
            pi = _plan_index(point.get("period_s"), points, taken)
            if pi is not None:
                taken.add(pi)
        done[ti] = taken
        measured[ti] = [point_from_dict(p) for p in entry["points"]]
        point_dicts[ti] = [dict(p) for p in entry["points"]]
        kept[entry["name"]] = len(taken)
    finished = set(range(len(tunings) - 1))  # the sweep begins a tuning only when the one before is done
    skipped = [t.name for ti, t in enumerate(plan.tunings)
               if ti in finished or len(done.get(ti, ())) >= len(points)]
    entry = {
        "reason_before": document.get("stop_reason"),
        "status_before": document.get("status"),
        "stop_kind_before": document.get("stop_kind"),
        "bench_time_s_before": document.get("bench_time_s"),
        "recording": next_recording_name(out),
        "tunings_skipped": skipped,
        "points_kept": kept,
    }
    return ResumeState(document=document, recording_name=entry["recording"], done=done,
                       finished=finished, measured=measured, point_dicts=point_dicts, entry=entry)


def run_resume(request: ResumeRequest, *, speed: float | None = None,
               observer: Any = None) -> Any:
    """Continue ``request``'s sweep the way it ran (``run`` or ``dry-run``).

    Returns
    -------
    SweepOutcome
        As :func:`~benchctl.sweep.wiring.run_on_bench` / ``dry_run`` return it.

    Raises
    ------
    RefusedError
        The ECU is not in the sweep's initial state (nothing written).
    """
    from benchctl.sweep import wiring  # wiring imports this module

    if request.mode == MODE_DRY_RUN:
        return wiring.dry_run(request.plan, request.out_dir, speed=speed, observer=observer,
                              resume=request)
    return wiring.run_on_bench(request.plan, request.out_dir, observer, resume=request)


__all__ = ["EcuCheck", "PLAN_COPY", "ResumeRequest", "ResumeState", "check_ecu_state",
           "check_plan_unchanged", "load_plan_copy", "load_sweep", "new_sweep_header",
           "next_recording_name", "now_utc", "plan_fingerprint", "point_from_dict",
           "prepare_resume", "run_resume"]
