"""The sweep: one state machine for the bench and the simulator.

For each tuning: write its calibrations. For each frequency: write the oscillator period
and amplitude, wait until the ECU's period signal shows the new period, feed the online
estimator from the DAQ stream until the point has settled and met its confidence
targets (or hit its limits), hand the point to the sinks, update the tuning's margins,
and stop at once when a threshold or a watcher says so.

The state machine only measures and decides. What it measures goes to sinks
(:mod:`benchctl.sweep.sinks`: the recording, ``results.json``), what it sees is judged by
watchers (:mod:`benchctl.sweep.watchers`), and every exit -- completion, an early stop,
an ECU error, Ctrl-C, SIGTERM, a bug, a full disk -- ends in the safe state
(:mod:`benchctl.sweep.safe_state`), which talks only to the ECU port, before any
bookkeeping is finished.

The clock is the ECU's DAQ timestamps, never the host's (only the DAQ stall watchdog
uses wall time, because a stalled stream has no timestamps).
"""

from __future__ import annotations

import logging
import math
import queue
import time
import traceback
from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchctl.errors import EXIT_FAILURE, EXIT_OK, EXIT_STOPPED_EARLY, BenchError
from benchctl.estimation import bode_order, compute_margins
from benchctl.estimation.types import PointEstimate
from benchctl.plan.model import Plan
from benchctl.recording.readers import POINT_EVENT_PREFIX, TUNING_EVENT_PREFIX
from benchctl.report.results import ResultsFile
from benchctl.report.serialize import margins_to_dict, point_to_dict
from benchctl.sweep.excitation import OscillatorState
from benchctl.sweep.forecast import TuningForecaster
from benchctl.sweep.instability import InstabilityDetector
from benchctl.sweep.instability_results import quiet_verdict
from benchctl.sweep.kick import Kick, choose_kick
from benchctl.sweep.observer import NullObserver, PointStatus, SweepObserver
from benchctl.sweep.outcome import OutputFailed, SweepOutcome
from benchctl.sweep.planner import PlannedPoint, make_planner
from benchctl.sweep.point import PointWindow
from benchctl.sweep.ports import DaqBlockLike, DaqStreamPort, EcuPort, WriteRecordLike
from benchctl.sweep.resume import ResumeState
from benchctl.sweep.safe_state import OscillatorNames, SafeState, SafeStateReport
from benchctl.sweep.signals import Interrupted, interrupts_deferred, interrupts_raise
from benchctl.sweep.sinks import RecordingSink, ResultsSink, SinkSet, SweepSink
from benchctl.sweep.stops import InstabilityStop, ThresholdStop, stop_kind
from benchctl.sweep.thresholds import threshold_breach
from benchctl.sweep.watchdog import GrowthDetector
from benchctl.sweep.watchers import OperatingPointWatch, StopSweep, block_watchers

log = logging.getLogger(__name__)

WALL_STALL_MIN_S = 2.0
"""Shortest wall-clock wait for a DAQ block before the stall watchdog trips (host hiccups)."""

REST_BETWEEN_TUNINGS_S = 0.25
"""The oscillator stops this long (ECU time) before the next tuning is written."""

AMPLITUDE_RAMP_STEPS = 4
"""An amplitude change is written in this many steps over one oscillator period."""
AMPLITUDE_STEP_REL = 0.1
"""A relative amplitude change up to this is written at once."""

DEFAULT_SAFE_STATE_TIMEOUT_S = 60.0
"""How long the safe state keeps trying when the plan's ECU section does not say."""

EVENT_POINT_DONE = "point done: "
EVENT_PERIOD_IN_EFFECT = "period in effect: "


@dataclass
class _Clock:
    """ECU time as the DAQ stream tells it."""

    now_s: float | None = None
    first_write_s: float | None = None
    wrote_any: bool = False


@dataclass
class TuningState:
    """What the sweep knows of one tuning while it runs."""

    index: int
    name: str
    measured: list[PointEstimate] = field(default_factory=list)
    planned: list[PlannedPoint | None] = field(default_factory=list)
    kept: dict[float, dict[str, Any]] = field(default_factory=dict)
    """Resumed: the earlier run's entries of the points measured before, by start time."""


class Sweep:
    """Run one plan's sweep against an ECU port.

    Parameters
    ----------
    plan : Plan
        The validated plan.
    ecu : EcuPort
        The connected ECU (an :class:`~benchctl.ecu.session.EcuSession`).
    out_dir : Path
        Results directory; created.
    observer : SweepObserver, optional
        Progress display.
    truth : callable, optional
        Dry run only: returns the simulator's truth dict (``points``, ``margins``) for
        the calibration currently in the ECU.
    sinks : sequence of SweepSink, optional
        Outputs; default the recording and ``results.json`` in ``out_dir``.
    safe_state_timeout_s : float, optional
        How long the safe state keeps trying; default the plan's ``ecu.safe_state_timeout_s``.
    resume : ResumeState, optional
        Where to start (:mod:`benchctl.sweep.resume`); default a new sweep.
    pace : callable, optional
        Dry run only: called with the last ECU time of each DAQ block the sweep takes
        (the simulator's clock runs in lockstep with it: :mod:`sim.lockstep`).
    host_busy : callable, optional
        Dry run only: a context manager around each calibration write and checkpoint
        (the lockstep clock runs at real time meanwhile, as a real ECU's does while its
        master works: :meth:`sim.lockstep.LockstepGate.holding`).
    before_outputs : callable, optional
        Dry run only: called once the safe state is reached and ``results.json`` closed,
        before ``bode.png`` and ``report.html`` are drawn from it (the describing-function
        truth at the measured points goes in there: both show it, drawn once).
    """

    def __init__(
        self,
        plan: Plan,
        ecu: EcuPort,
        *,
        out_dir: Path,
        observer: SweepObserver | None = None,
        truth: Callable[[], Mapping[str, Any]] | None = None,
        sinks: list[SweepSink] | None = None,
        safe_state_timeout_s: float | None = None,
        resume: ResumeState | None = None,
        pace: Callable[[float], None] | None = None,
        host_busy: Callable[[], AbstractContextManager[None]] | None = None,
        before_outputs: Callable[[], object] | None = None,
    ) -> None:
        self.plan = plan
        self._before_outputs = before_outputs
        self.ecu = ecu
        self.out_dir = Path(out_dir)
        self.observer = observer or NullObserver()
        self._truth = truth
        self._pace = pace
        self._host_busy = host_busy or nullcontext
        self._safe_state_timeout_s = safe_state_timeout_s
        self._blocks: queue.Queue[DaqBlockLike] = queue.Queue()
        self._stream: DaqStreamPort | None = None
        self._clock = _Clock()
        self.results = ResultsFile(self.out_dir / "results.json")
        self._start = resume if resume is not None else ResumeState()
        self.recording_path = self.out_dir / self._start.recording_name
        if sinks is None:
            sinks = [self._recording_sink(), ResultsSink(self.results)]
        self.sinks = SinkSet(sinks)
        self._operating_point = OperatingPointWatch(plan.stop.operating_point)
        self._watchers = [*block_watchers(plan), self._operating_point]
        self._forecast = TuningForecaster(plan)
        self._planner = make_planner(plan)
        self._instability = InstabilityDetector()
        self._osc = OscillatorState(self._instability)
        self._growth = GrowthDetector(plan.stop.growth_factor, plan.stop.growth_periods)
        ecu.on_write = self.log_write
        ecu.on_link_event = self._event

    def _recording_sink(self) -> RecordingSink:
        signals = [(name, self._unit(name)) for name in self.plan.signals.recorded()]
        return RecordingSink(self.recording_path, signals,
                             {"plan": self.plan.name, "source": str(self.plan.source)})

    def _unit(self, name: str) -> str:
        try:
            return self.ecu.unit(name)
        except BenchError:
            return ""

    # ------------------------------------------------------------------ public

    def run(self) -> SweepOutcome:
        """Run the sweep to its end; always leaves the ECU in the safe state."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        status, reason, exit_status, kind = "failed", None, EXIT_FAILURE, None
        report: SafeStateReport | None = None
        with interrupts_raise():
            try:
                self._begin()
                self._run_sweep()
                status, exit_status = "completed", EXIT_OK
            except StopSweep as stop:
                status, reason, exit_status, kind = "stopped_early", str(stop), EXIT_STOPPED_EARLY, stop_kind(stop)
            except Interrupted as exc:
                status, reason, kind = "stopped_early", f"interrupted by {exc.signal_name}", stop_kind(exc)
            except KeyboardInterrupt as exc:
                status, reason, kind = "stopped_early", "interrupted by SIGINT", stop_kind(exc)
            except BenchError as exc:
                status, reason, kind = "failed", str(exc), stop_kind(exc)
            except Exception as exc:  # noqa: BLE001 - a bug must still end in the safe state
                status, reason, kind = "failed", f"internal error: {exc!r}", stop_kind(exc)
                self._write_error_log()
            finally:
                with interrupts_deferred() as late_signals:
                    report = self._safe_state()
                    if report.reset_detected:
                        reason = "; ".join([r for r in [reason] if r] + ["the ECU was reset mid-sweep"])
                        if status == "completed":
                            status, exit_status = "failed", EXIT_FAILURE
                    if not report.ok:
                        status, exit_status = "failed", EXIT_FAILURE
                        reason = "; ".join([r for r in [reason] if r] + report.problems)
                    self.sinks.field("stop_kind", kind)
                    bode_path = self._finish(status, reason, report)
                    if late_signals:
                        log.warning("signals during the safe state ignored: %s", late_signals)
        self.observer.sweep_finished(status, reason)
        return SweepOutcome(
            status=status,
            stop_reason=reason,
            exit_status=exit_status,
            results_path=self.results.path,
            bode_path=bode_path,
            recording_path=self.recording_path if self.recording_path.exists() else None,
            safe_state_ok=report.ok,
            output_problems=tuple(str(f) for f in self.sinks.failures),
        )

    # ------------------------------------------------------------------ the sweep

    def _begin(self) -> None:
        try:
            initial = {name: self.ecu.read(name) for name in self.plan.calibrations_written()}
        except BaseException:
            self.sinks.sweep_started(self.plan.name, None, {})
            raise
        header = self._start.begin(self.results, self.plan, self.out_dir, dry_run=self._truth is not None)
        self.sinks.sweep_started(self.plan.name, initial, {**header, "ecu_identity": dict(self.ecu.identity())})
        self._check_outputs()

    def _run_sweep(self) -> None:
        plan = self.plan
        self.observer.sweep_started(plan, len(plan.tunings), max(len(plan.frequencies.points), 1))
        self._stream = self.ecu.start_daq(plan.signals.recorded(), plan.signals.event, self._blocks.put)
        self._next_block()  # DAQ runs: time is known before anything is written
        for text in self._start.events():
            self._event(text)
        self._checkpoint("next: setup")
        for name, value in plan.setup.items():
            self._write(name, value)
        if plan.stop.quiet_s > 0:  # the loop as it was, oscillator off: the detector's first baseline
            self._instability.tuning_written(self._clock.now_s or 0.0)
            self.sinks.field("quiet_check_initial", self._quiet_check().to_dict())
            self._instability.commit_baseline()
        previous: list[PointEstimate] | None = None
        amplitudes: list[float | None] = []  # the oscillator amplitude of each of previous's points
        for ti, tuning in enumerate(plan.tunings):
            if ti in self._start.finished:  # resumed: measured before; the forecast still learns it
                previous = self._start.measured_points(ti)
                amplitudes = []  # not known: no kick before the next tuning
                self._forecast.tuning_measured(ti, compute_margins(previous) if previous else None)
                continue
            state = TuningState(ti, tuning.name, self._start.measured_points(ti))
            state.planned = [None] * len(state.measured)
            state.kept = self._start.kept_dicts(ti)
            first_new = len(state.measured)
            forecast = self._forecast.before(ti)
            if forecast is not None:
                self.sinks.field("forecast_next", {"tuning": tuning.name, **forecast.to_dict()})
                if forecast.stop_reason is not None:
                    self.observer.note(forecast.stop_reason)
                    raise ThresholdStop(forecast.stop_reason)
            self.sinks.tuning_started(ti, tuning.name, dict(tuning.calibration))
            if forecast is not None:
                self.sinks.tuning_field(ti, "prediction", forecast.to_dict())
            self.observer.tuning_started(ti, tuning)
            self._checkpoint(f"{TUNING_EVENT_PREFIX}{tuning.name}")
            kick = choose_kick(previous, amplitudes, plan.stop.kick_periods,
                               noise_amplitude=self._instability.quiet_baseline_amplitude
                               ) if previous and plan.stop.quiet_s > 0 else None
            if kick is not None:  # the last tuning's weakest mode ringing as this one lands
                self.sinks.tuning_field(ti, "kick", kick.to_dict())
                self._kick(kick)
            self._oscillator_off(rest_s=0.0 if kick is not None else min(plan.stop.quiet_s, REST_BETWEEN_TUNINGS_S))
            t_tuning = None
            for name, value in tuning.calibration.items():
                t_tuning = self._write(name, value)
            self._instability.tuning_written(t_tuning if t_tuning is not None else (self._clock.now_s or 0.0))
            if self._truth is not None:
                self.sinks.tuning_field(ti, "truth", self._truth())
            if plan.stop.quiet_s > 0:
                self._quiet_check(ti, t_tuning)
            self._planner.start_tuning(ti, previous, forecast.gain_margin_db if forecast is not None else None,
                                       forecast.gain_margin_lo_db if forecast is not None else None)
            while (fp := self._planner.next_point(state.measured)) is not None:
                pi = len(state.measured)
                point = self._measure_on_operating_point(ti, pi, fp, first=(pi == first_new))
                state.planned.append(fp)
                self._point_done(state, pi, fp, point)
            previous = list(state.measured)
            amplitudes = [fp.amplitude if fp is not None else None for fp in state.planned]
            self._tuning_done(state)  # the oscillator still runs the last point meanwhile
        self._oscillator_off(rest_s=0.0)

    def _oscillator_off(self, rest_s: float) -> None:
        """Oscillator at 0 (if running), then ``rest_s`` of ECU time watched.

        Between tunings the rest is short (:data:`REST_BETWEEN_TUNINGS_S`): the old tuning's
        ringing is still there when the next tuning lands, so an unstable mode starts from
        it, well above the noise, and the quiet check catches it in about a second.
        """
        if not self._osc.running:
            return
        t_off = self._write(self.plan.oscillator.amplitude, 0.0)
        self._osc.stopped(t_off)
        if rest_s > 0:
            self._rest(rest_s, t_off)

    def _kick(self, kick: Kick) -> None:
        """The oscillator at ``kick``'s period and amplitude for its duration, watched."""
        osc = self.plan.oscillator
        self._event(f"kick: T={kick.period_s:g} s at amplitude {kick.amplitude:g} for {kick.duration_s:g} s "
                    f"(|1 + L| = {kick.distance:.3g} there)")
        self._oscillator_off(rest_s=0.0)  # from rest: no ramp from the last point's amplitude
        t_sent = self._clock.now_s
        self._write(osc.period, kick.period_s)
        t_amplitude = self._write(osc.amplitude, kick.amplitude)
        self._osc.written(kick.period_s, kick.amplitude, t_sent, t_amplitude)
        self._rest(kick.duration_s, t_amplitude)

    def _measure_on_operating_point(self, ti: int, pi: int, fp: PlannedPoint, *, first: bool) -> PointEstimate:
        """Measure a point; one measured off the operating point is measured again."""
        op = self._operating_point
        for attempt in range(self.plan.stop.remeasure + 1):
            since = op.point_started()
            point = self._measure_point(ti, pi, fp, first=first and attempt == 0)
            drift = op.point_drift(since)
            if not drift:
                return point
            d = drift[0]
            text = (f"operating point left at T={fp.period_s:g} s: {d['signal']} = {d['value']:.4g} "
                    f"(start {d['reference']:.4g}, tolerance {d['tolerance']:g})")
            self._event(text)
            self.observer.note(text)
            self.sinks.tuning_field(ti, "operating_point_drift", op.drift)
        raise StopSweep(f"{text}; measured {self.plan.stop.remeasure + 1} times, never on the operating point")

    def _rest(self, duration_s: float, since_s: float | None = None) -> None:
        """Watch every block until ``duration_s`` of ECU time has passed since ``since_s``.

        ``since_s`` is the ECU time of the write that started it (the stream's blocks may
        lag behind the ECU's clock); default the last block's time.
        """
        now = self._clock.now_s or 0.0
        t0 = max(now, since_s) if since_s is not None else now
        while (self._clock.now_s or 0.0) - t0 < duration_s:
            self._next_block()

    def _quiet_check(self, ti: int | None = None, since_s: float | None = None) -> Any:
        """Oscillator at 0 for ``stop.quiet_s`` of ECU time (from ``since_s``) while the detector watches."""
        required_s = self.plan.stop.quiet_s
        t0 = max(self._clock.now_s or 0.0, since_s if since_s is not None else -math.inf)
        self._osc.stopped(t0)
        self._event(f"quiet check: {required_s:g} s, oscillator at 0")
        try:
            self._rest(required_s, t0)
        except StopSweep:
            trip = self._instability.tripped
            if trip is not None:
                result = quiet_verdict(self._instability.status(), trip, (self._clock.now_s or t0) - t0, required_s)
                if ti is not None:
                    self.sinks.tuning_field(ti, "quiet_check", result.to_dict())
            raise
        result = quiet_verdict(self._instability.status(), None, (self._clock.now_s or t0) - t0, required_s)
        if ti is not None:
            self.sinks.tuning_field(ti, "quiet_check", result.to_dict())
        return result

    def _tuning_done(self, state: TuningState) -> None:
        self._instability.commit_baseline()
        margins = compute_margins(state.measured) if state.measured else None
        critical = self._forecast.tuning_measured(state.index, margins)
        if critical is not None:
            self.sinks.field("critical", critical.to_dict())
            lo = f"{critical.lo:.3g}" if critical.lo is not None else "?"
            hi = f"{critical.hi:.3g}" if critical.hi is not None else "?"
            self.observer.note(f"critical {critical.calibration} (gain margin 0 dB) predicted at "
                               f"{critical.value:.3g} (95% {lo} ... {hi})")

    def _point_done(self, state: TuningState, pi: int, fp: PlannedPoint, point: PointEstimate) -> None:
        plan = self.plan
        state.measured.append(point)
        margins = compute_margins(state.measured)
        # bode_order returns unwrapped copies: points are matched by their ECU start time
        planned_of = {p.t_start_s: pp for p, pp in zip(state.measured, state.planned)}
        self.sinks.points(state.index, [state.kept.get(p.t_start_s) or point_to_dict(p, planned_of.get(p.t_start_s))
                                        for p in bode_order(state.measured)], margins_to_dict(margins))
        self._record_link()
        self._check_outputs()
        self.observer.point_done(state.index, pi, point, margins)
        self._event(f"{EVENT_POINT_DONE}{state.name} T={fp.period_s:g} s")
        reason = threshold_breach(
            margins,
            state.measured,
            min_gain_margin_db=plan.stop.min_gain_margin_db,
            min_phase_margin_deg=plan.stop.min_phase_margin_deg,
        )
        if reason is not None:
            raise ThresholdStop(f"tuning {state.name}: {reason}")

    def _measure_point(self, ti: int, pi: int, fp: PlannedPoint, *, first: bool) -> PointEstimate:
        plan = self.plan
        osc = plan.oscillator
        self._checkpoint(f"{POINT_EVENT_PREFIX}T={fp.period_s:g} s")
        self._ramp_amplitude(fp.amplitude)
        t_sent = self._clock.now_s
        t_written = self._write(osc.period, fp.period_s)
        t_amplitude = self._write(osc.amplitude, fp.amplitude)
        if first and osc.enable:
            t_amplitude = self._write(osc.enable, 1)
        self._osc.written(fp.period_s, fp.amplitude, t_sent, t_amplitude, ring_tau_s=fp.ring_tau_s)
        self.observer.point_update(PointStatus(ti, pi, fp, "waiting for period", 0, None, t_written))
        # the window (and its period timeout) from the last write: the first point of a
        # tuning starts the oscillator with the amplitude (or enable) write, after the period's
        t_last = max((t for t in (t_written, t_amplitude) if t is not None), default=None)
        window = PointWindow(plan, fp, t_last, self._growth)
        while True:
            block = self._next_block()
            just_started = window.feed(block)
            if just_started:
                self._operating_point.measuring()
                self._event(f"{EVENT_PERIOD_IN_EFFECT}{fp.period_s:g} s")
            tracker = window.tracker
            if window.started:
                self.observer.point_update(PointStatus(
                    ti, pi, fp, tracker.state, tracker.periods_collected, tracker.live(), t_written))
            if tracker.done:
                observation = window.response.observation()
                if observation is not None:
                    self._planner.observe(observation)
                return tracker.point()

    def _ramp_amplitude(self, target: float) -> None:
        """Change a running oscillator's amplitude in steps over one period, never as a step."""
        start = self._osc.amplitude
        if start <= 0.0 or abs(target - start) <= AMPLITUDE_STEP_REL * max(start, target):
            return
        period_s = self._osc.period_s
        for k in range(1, AMPLITUDE_RAMP_STEPS):
            t_w = self._write(self.plan.oscillator.amplitude, start + (target - start) * k / AMPLITUDE_RAMP_STEPS)
            self._rest(period_s / AMPLITUDE_RAMP_STEPS, t_w)

    # ------------------------------------------------------------------ plumbing

    def _next_block(self) -> DaqBlockLike:
        """The next non-empty DAQ block, recorded and checked by the watchers."""
        timeout_s = self.plan.stop.daq_timeout_s
        wall_timeout_s = max(timeout_s, WALL_STALL_MIN_S)
        deadline = time.monotonic() + wall_timeout_s
        while True:
            try:
                block = self._blocks.get(timeout=0.1)
            except queue.Empty:
                if time.monotonic() > deadline:
                    raise StopSweep(
                        f"watchdog: no DAQ sample for {wall_timeout_s:g} s "
                        "of wall time (DAQ stalled or ECU not sending)"
                    ) from None
                continue
            if len(block.ecu_time_s):
                break
        if self._pace is not None:
            self._pace(float(block.ecu_time_s[-1]))
        self.sinks.samples(block)
        self._check_outputs()
        t_prev = self._clock.now_s
        self._clock.now_s = float(block.ecu_time_s[-1])
        for watcher in self._watchers:
            trip = watcher.check(block, t_prev)
            if trip is not None:
                raise StopSweep(str(trip))
        sig = self.plan.signals
        if sig.period in block.values:
            self._osc.block(block.ecu_time_s, block.values[sig.period])
        unstable = self._instability.feed(block.ecu_time_s, block.values[sig.hw], block.values[sig.ch])
        if unstable is not None:
            self.sinks.field("instability_trip", unstable.to_dict())
            raise InstabilityStop(unstable.reason)
        return block

    def _write(self, name: str, value: float) -> float | None:
        """Write a calibration; return the ECU time of the write (None if unknown)."""
        first = not self._clock.wrote_any
        self._clock.wrote_any = True
        with self._host_busy():
            record = self.ecu.write(name, value)
        t_s = record.ecu_time_s if record.ecu_time_s is not None else self._clock.now_s
        if first:
            self._clock.first_write_s = t_s
        return t_s

    def log_write(self, record: WriteRecordLike) -> None:
        """Record one calibration write (the port's ``on_write`` hook)."""
        self.sinks.calibration_written(record, record.ecu_time_s)

    def _event(self, text: str) -> None:
        self.sinks.event(self._clock.now_s, text)

    def _checkpoint(self, text: str) -> None:
        """Put everything measured on disk before the next risky step (a write); ``text`` is its event."""
        self._event(text)
        with self._host_busy():
            self.sinks.checkpoint()
        self._check_outputs()

    def _check_outputs(self) -> None:
        failure = self.sinks.failed
        if failure is not None:
            raise OutputFailed(f"output failed, measuring stopped: {failure}")

    # ------------------------------------------------------------------ the end

    def _safe_state(self) -> SafeStateReport:
        osc = self.plan.oscillator
        timeout_s = self._safe_state_timeout_s
        if timeout_s is None:
            timeout_s = DEFAULT_SAFE_STATE_TIMEOUT_S
        safe = SafeState(self.ecu, OscillatorNames(osc.amplitude, osc.enable),
                         self.plan.calibrations_written(), timeout_s=timeout_s,
                         on_status=self.observer.note)
        report = safe.reach(wrote_any=self._clock.wrote_any, stream=self._stream)
        self._drain_blocks()
        for note in report.notes:
            self.observer.note(note)
        return report

    def _drain_blocks(self) -> None:
        while True:
            try:
                block = self._blocks.get_nowait()
            except queue.Empty:
                return
            if len(block.ecu_time_s):
                self.sinks.samples(block)
                self._clock.now_s = float(block.ecu_time_s[-1])
                if self._pace is not None:
                    self._pace(self._clock.now_s)

    def _finish(self, status: str, reason: str | None, report: SafeStateReport) -> Path | None:
        clock = self._clock
        bench_time_s = None
        if clock.first_write_s is not None and clock.now_s is not None:
            bench_time_s = clock.now_s - clock.first_write_s
        self._event(f"sweep {status}: {reason[:200]}" if reason else f"sweep {status}")
        self._record_link()
        self.sinks.sweep_finished(status, reason, bench_time_s, report.calibration_final)
        self.sinks.close()
        if not self.results.started:
            return None
        if self._before_outputs is not None:
            try:  # a dry run completes its describing-function truth in results.json here
                self._before_outputs()
            except Exception as exc:  # noqa: BLE001 - the truth is an oracle: never the reason outputs fail
                log.error("before the outputs: %s", exc)
        bode_path = None
        try:
            from benchctl.report.bode_plot import plot_bode

            bode_path = plot_bode(self.results.document, self.out_dir / "bode.png")
        except Exception as exc:  # noqa: BLE001 - the plot is a convenience; results.json is the record
            log.error("Bode plot failed: %s", exc)
        try:
            from benchctl.report.html import REPORT_NAME, write_report

            write_report([self.out_dir], self.out_dir / REPORT_NAME)
        except Exception as exc:  # noqa: BLE001 - the report is a convenience too
            log.error("report failed: %s", exc)
        return bode_path

    def _record_link(self) -> None:
        try:
            stats = self.ecu.link_stats.to_dict()
        except Exception as exc:  # noqa: BLE001 - bookkeeping never stops the end of a sweep
            log.error("link statistics: %s", exc)
            return
        self.sinks.field("link", stats)

    def _write_error_log(self) -> None:
        try:
            (self.out_dir / "error.log").write_text(traceback.format_exc())
        except OSError as exc:
            log.error("could not write error.log: %s", exc)


__all__ = ["OutputFailed", "Sweep", "SweepOutcome"]
