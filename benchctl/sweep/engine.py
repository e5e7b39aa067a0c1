"""The sweep: one state machine for the bench and the simulator, owner of the safe state.

For each tuning: write its calibrations. For each frequency: write the oscillator period
and amplitude, wait until the ECU's period signal shows the new period, feed the online
estimator from the DAQ stream until the point has settled and met its confidence
targets (or hit its limits), record the point, update the tuning's margins, and stop at
once when a threshold or a watchdog says so.

Whatever happens -- completion, an early stop, an ECU error, Ctrl-C, SIGTERM, a bug --
:meth:`Sweep.run` ends in the safe state: oscillator amplitude 0 and disabled, every
calibration written restored to its original value and verified by read-back, DAQ
stopped, the recording closed, and the reason in ``results.json``.

The sweep reaches the ECU only through :class:`~benchctl.sweep.ports.EcuPort`; the
clock is the ECU's DAQ timestamps, never the host's (only the DAQ stall watchdog uses
wall time, because a stalled stream has no timestamps).
"""

from __future__ import annotations

import logging
import math
import queue
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchctl.errors import (
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_STOPPED_EARLY,
    BenchError,
)
from benchctl.estimation import PointTracker, bode_order, compute_margins
from benchctl.plan.model import FrequencyPoint, Plan
from benchctl.recording.mdf_writer import MdfRecorder, SignalSpec
from benchctl.report.results import ResultsFile
from benchctl.report.serialize import margins_to_dict, point_to_dict
from benchctl.sweep.criteria import settle_criteria
from benchctl.sweep.observer import NullObserver, PointStatus, SweepObserver
from benchctl.sweep.ports import EcuPort
from benchctl.sweep.signals import Interrupted, interrupts_deferred, interrupts_raise
from benchctl.sweep.thresholds import threshold_breach
from benchctl.sweep.watchdog import GrowthDetector, SignalLimit, Trip, check_finite, check_limits

log = logging.getLogger(__name__)

PERIOD_MATCH_REL = 1e-5
"""Relative tolerance between a written period and the period signal (F32 rounding)."""


WALL_STALL_MIN_S = 2.0
"""Shortest wall-clock wait for a DAQ block before the stall watchdog trips (host hiccups)."""


class _StopEarly(Exception):
    """Internal: a threshold or watchdog stops the sweep."""


@dataclass(frozen=True)
class SweepOutcome:
    """How a sweep ended.

    Attributes
    ----------
    status : str
        ``completed``, ``stopped_early`` or ``failed``.
    stop_reason : str or None
    exit_status : int
        0 completed, 3 stopped early by a threshold or watchdog, 1 failure/interrupted.
    results_path, bode_path, recording_path : Path or None
    safe_state_ok : bool
        The safe state was reached and verified.
    """

    status: str
    stop_reason: str | None
    exit_status: int
    results_path: Path
    bode_path: Path | None
    recording_path: Path | None
    safe_state_ok: bool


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
    """

    def __init__(
        self,
        plan: Plan,
        ecu: EcuPort,
        *,
        out_dir: Path,
        observer: SweepObserver | None = None,
        truth: Callable[[], Mapping[str, Any]] | None = None,
    ) -> None:
        self.plan = plan
        self.ecu = ecu
        self.out_dir = Path(out_dir)
        self.observer = observer or NullObserver()
        self._truth = truth
        self._blocks: queue.Queue = queue.Queue()
        self._stream = None
        self._recorder: MdfRecorder | None = None
        self._results: ResultsFile | None = None
        self._t_now_s: float | None = None
        self._t_first_write_s: float | None = None
        self._wrote_any = False
        self._limits = [SignalLimit(w.signal, w.lower, w.upper) for w in plan.stop.watchdogs]
        self._growth = GrowthDetector(plan.stop.growth_factor, plan.stop.growth_periods)

    # ------------------------------------------------------------------ public

    def run(self) -> SweepOutcome:
        """Run the sweep to its end; always leaves the ECU in the safe state."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._results = ResultsFile(self.out_dir / "results.json")
        status, reason, exit_status = "failed", None, EXIT_FAILURE
        with interrupts_raise():
            try:
                self._start_results()
                self._open_recording()
                self._run_sweep()
                status, exit_status = "completed", EXIT_OK
            except _StopEarly as stop:
                status, reason, exit_status = "stopped_early", str(stop), EXIT_STOPPED_EARLY
            except Interrupted as exc:
                status, reason = "stopped_early", f"interrupted by {exc.signal_name}"
            except KeyboardInterrupt:
                status, reason = "stopped_early", "interrupted by SIGINT"
            except BenchError as exc:
                status, reason = "failed", str(exc)
            except Exception as exc:  # noqa: BLE001 - a bug must still end in the safe state
                status, reason = "failed", f"internal error: {exc!r}"
                (self.out_dir / "error.log").write_text(traceback.format_exc())
            finally:
                with interrupts_deferred() as late_signals:
                    safe_ok, safe_problems, final = self._safe_state()
                    if not safe_ok:
                        status, exit_status = "failed", EXIT_FAILURE
                        reason = "; ".join([r for r in [reason] if r] + safe_problems)
                    if late_signals:
                        log.warning("signals during the safe state ignored: %s", late_signals)
        bode_path = self._finish(status, reason, final)
        self.observer.sweep_finished(status, reason)
        return SweepOutcome(
            status=status,
            stop_reason=reason,
            exit_status=exit_status,
            results_path=self._results.path,
            bode_path=bode_path,
            recording_path=self._recorder.path if self._recorder else None,
            safe_state_ok=safe_ok,
        )

    # ------------------------------------------------------------------ the sweep

    def _start_results(self) -> None:
        try:
            initial = {name: self.ecu.read(name) for name in self.plan.calibrations_written()}
        except BaseException:
            self._results.start(self.plan.name, None)
            raise
        self._results.start(self.plan.name, initial)

    def _open_recording(self) -> None:
        specs = [SignalSpec(name, self._unit(name), "F64") for name in self.plan.signals.recorded()]
        self._recorder = MdfRecorder(
            self.out_dir / "recording.mf4",
            specs,
            metadata={"plan": self.plan.name, "source": str(self.plan.source)},
        )

    def _unit(self, name: str) -> str:
        try:
            return self.ecu.symbols.resolve(name).unit
        except (BenchError, AttributeError):
            return ""

    def _run_sweep(self) -> None:
        plan = self.plan
        points = plan.frequencies.points
        self.observer.sweep_started(plan, len(plan.tunings), len(points))
        self._stream = self.ecu.start_daq(
            plan.signals.recorded(), plan.signals.event, self._blocks.put
        )
        self._next_block()  # DAQ runs: time is known before anything is written
        self._checkpoint("setup")
        for name, value in plan.setup.items():
            self._write(name, value)
        for ti, tuning in enumerate(plan.tunings):
            self._results.begin_tuning(tuning.name, dict(tuning.calibration))
            self.observer.tuning_started(ti, tuning)
            self._checkpoint(f"tuning {tuning.name}")
            for name, value in tuning.calibration.items():
                self._write(name, value)
            if self._truth is not None:
                self._results.set_truth(ti, self._truth())
            measured = []
            for pi, fp in enumerate(points):
                point = self._measure_point(ti, pi, fp, first=(pi == 0))
                measured.append(point)
                self._recorder.flush()  # the samples behind a point are on disk before it is
                self._results.set_points(ti, [point_to_dict(p) for p in bode_order(measured)])
                margins = compute_margins(measured)
                self._results.set_margins(ti, margins_to_dict(margins))
                self.observer.point_done(ti, pi, point, margins)
                self._event(f"point done: {tuning.name} T={fp.period_s:g} s")
                reason = threshold_breach(
                    margins,
                    measured,
                    min_gain_margin_db=plan.stop.min_gain_margin_db,
                    min_phase_margin_deg=plan.stop.min_phase_margin_deg,
                )
                if reason is not None:
                    raise _StopEarly(f"tuning {tuning.name}: {reason}")
            # between tunings: oscillator off while the next tuning's calibration lands
            self._write(plan.oscillator.amplitude, 0.0)

    def _measure_point(self, ti: int, pi: int, fp: FrequencyPoint, *, first: bool):
        plan = self.plan
        osc = plan.oscillator
        self._checkpoint(f"point T={fp.period_s:g} s")
        t_written = self._write(osc.period, fp.period_s)
        self._write(osc.amplitude, fp.amplitude)
        if first and osc.enable:
            self._write(osc.enable, 1)
        status = PointStatus(ti, pi, fp, "waiting for period", 0, None, t_written)
        self.observer.point_update(status)
        tracker = PointTracker(settle_criteria(plan.settle), estimator=plan.frequencies.estimator)
        self._growth.reset()
        sig = plan.signals
        started = False
        while True:
            block = self._next_block()
            t = block.ecu_time_s
            period = block.values[sig.period]
            if not started:
                match = np.abs(period - fp.period_s) <= PERIOD_MATCH_REL * fp.period_s
                if not match.any():
                    if t[-1] - t_written > plan.settle.period_timeout_s:
                        raise BenchError(
                            f"{sig.period} did not show the new period {fp.period_s:g} s "
                            f"within {plan.settle.period_timeout_s:g} s of writing "
                            f"{osc.period} (it shows {period[-1]:g} s)"
                        )
                    continue
                i0 = int(np.argmax(match))
                started = True
                self._event(f"period {fp.period_s:g} s in effect")
            else:
                i0 = 0
            sl = slice(i0, None)
            trip = self._growth.feed(t[sl], block.values[sig.ch][sl], period[sl])
            if trip is not None:
                raise _StopEarly(str(trip))
            tracker.feed(
                t[sl],
                block.values[sig.hw][sl],
                block.values[sig.ch][sl],
                period[sl],
                block.values[sig.osc][sl] if sig.osc else None,
            )
            status = PointStatus(
                ti, pi, fp, tracker.state, tracker.periods_collected, tracker.live(), t_written
            )
            self.observer.point_update(status)
            if tracker.done:
                return tracker.point()

    # ------------------------------------------------------------------ plumbing

    def _next_block(self):
        """The next DAQ block, recorded and checked by the watchdogs."""
        timeout_s = self.plan.stop.daq_timeout_s
        wall_timeout_s = max(timeout_s, WALL_STALL_MIN_S)
        deadline = time.monotonic() + wall_timeout_s
        while True:
            try:
                block = self._blocks.get(timeout=0.1)
                break
            except queue.Empty:
                if time.monotonic() > deadline:
                    raise _StopEarly(
                        f"watchdog: no DAQ sample for {wall_timeout_s:g} s "
                        "of wall time (DAQ stalled or ECU not sending)"
                    ) from None
        if len(block.ecu_time_s) == 0:
            return self._next_block()
        self._recorder.append_samples(block.ecu_time_s, block.values)
        self._recorder.flush_if_due()
        t_prev = self._t_now_s
        self._t_now_s = float(block.ecu_time_s[-1])
        trip: Trip | None = None
        if block.lost_samples:
            trip = Trip("lost_daq", None, self._t_now_s,
                        f"watchdog: {block.lost_samples} DAQ samples lost before t = "
                        f"{float(block.ecu_time_s[0]):.3f} s")
        elif t_prev is not None and float(block.ecu_time_s[0]) - t_prev > timeout_s:
            trip = Trip("stall", None, self._t_now_s,
                        f"watchdog: DAQ gap of {float(block.ecu_time_s[0]) - t_prev:.3f} s "
                        f"of ECU time at t = {t_prev:.3f} s")
        else:
            trip = check_finite(block.ecu_time_s, block.values) or check_limits(
                block.ecu_time_s, block.values, self._limits
            )
        if trip is not None:
            raise _StopEarly(str(trip))
        return block

    def _write(self, name: str, value: float) -> float | None:
        """Write a calibration; return the ECU time of the write (None if unknown)."""
        first = not self._wrote_any
        self._wrote_any = True
        record = self.ecu.write(name, value)
        t_s = getattr(record, "ecu_time_s", None)
        if t_s is None:
            t_s = self._t_now_s
        if first:
            self._t_first_write_s = t_s
        return t_s

    def log_write(self, record) -> None:
        """Record one calibration write (the session's ``on_write`` hook)."""
        if self._recorder is None or self._recorder.closed:
            return
        t = record.ecu_time_s if record.ecu_time_s is not None else self._t_now_s
        self._recorder.log_write(
            t if t is not None else math.nan, record.name, record.raw_value, record.physical
        )

    def _event(self, text: str) -> None:
        if self._recorder is not None and not self._recorder.closed and self._t_now_s is not None:
            self._recorder.log_event(self._t_now_s, text)

    def _checkpoint(self, what: str) -> None:
        """Put everything measured on disk before the next risky step (a write)."""
        self._event(f"next: {what}")
        if self._recorder is not None:
            self._recorder.flush()

    # ------------------------------------------------------------------ safe state

    def _safe_state(self) -> tuple[bool, list[str], dict[str, float] | None]:
        """Oscillator off, restore and verify, stop DAQ, close the recording.

        Every step is attempted whatever the previous one did; any exception (an ECU
        error or a bug) becomes a problem in the list, never a reason to skip a step.
        """
        problems: list[str] = []
        osc = self.plan.oscillator
        final: dict[str, float] | None = None

        def attempt(what: str, action: Callable[[], Any]) -> Any:
            try:
                return action()
            except Exception as exc:  # noqa: BLE001 - the safe state tries everything
                problems.append(f"{what}: {exc}" if isinstance(exc, BenchError)
                                else f"{what}: {type(exc).__name__}: {exc}")
                return None

        if self._wrote_any:
            for name, value in ((osc.amplitude, 0.0), (osc.enable, 0)):
                if name is not None:
                    attempt(f"oscillator off ({name})", lambda n=name, v=value: self.ecu.write(n, v))
            attempt("restore", self.ecu.restore)
            final = {}
            for name in self.plan.calibrations_written():
                value = attempt(f"read-back of {name}", lambda n=name: self.ecu.read(n))
                if value is not None:
                    final[name] = value
            problems += self._force_oscillator_off(final)
        if self._stream is not None:
            attempt("DAQ stop", self._stream.stop)
            attempt("DAQ drain", self._drain_blocks)
        if self._recorder is not None:
            attempt("recording", self._recorder.close)
        for p in problems:
            log.error("safe state: %s", p)
        return not problems, problems, final

    def _force_oscillator_off(self, final: dict[str, float]) -> list[str]:
        """If the ECU booted with the oscillator on, the restore switched it on again."""
        osc = self.plan.oscillator
        on = final.get(osc.amplitude, 0.0) != 0.0 and (osc.enable is None or final.get(osc.enable))
        if not on:
            return []
        try:
            for name in (osc.amplitude, osc.enable):
                if name:
                    self.ecu.write(name, 0)
                    final[name] = self.ecu.read(name)
        except Exception as exc:  # noqa: BLE001
            return [f"oscillator was on originally and could not be switched off: {exc}"]
        log.warning("the oscillator was on before the sweep; it was left off")
        return []

    def _drain_blocks(self) -> None:
        while True:
            try:
                block = self._blocks.get_nowait()
            except queue.Empty:
                return
            if self._recorder is not None and not self._recorder.closed and len(block.ecu_time_s):
                self._recorder.append_samples(block.ecu_time_s, block.values)
                self._t_now_s = float(block.ecu_time_s[-1])

    def _finish(self, status: str, reason: str | None, final: dict | None) -> Path | None:
        bench_time_s = None
        if self._t_first_write_s is not None and self._t_now_s is not None:
            bench_time_s = self._t_now_s - self._t_first_write_s
        self._results.finish(status, reason, bench_time_s, final)
        try:
            from benchctl.report.bode_plot import plot_bode

            return plot_bode(self._results.document, self.out_dir / "bode.png")
        except Exception as exc:  # noqa: BLE001 - the plot is a convenience; results.json is the record
            log.error("Bode plot failed: %s", exc)
            return None
