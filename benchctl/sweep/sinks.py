"""Where a sweep's outputs go: sinks fed by the state machine, never able to stop a restore.

The sweep (:mod:`benchctl.sweep.engine`) tells a :class:`SinkSet` what happens -- DAQ
samples, calibration writes, events, points, margins, the end -- and the set hands each
call to every sink, the way python-can's ``Notifier`` feeds its listeners. A sink that
raises is recorded in :attr:`SinkSet.failures` and not called again; it never propagates
into the sweep. The sweep checks :attr:`SinkSet.failed` after each step: when the
recording or ``results.json`` can no longer be written (a full disk), measuring on is
pointless and the sweep stops -- through the safe state, which talks only to the ECU.

Two sinks ship: :class:`RecordingSink` (the MDF4 recording) and :class:`ResultsSink`
(``results.json``). The live display keeps its own interface,
:class:`~benchctl.sweep.observer.SweepObserver`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchctl.recording.mdf_writer import MdfRecorder, SignalSpec
from benchctl.report.results import ResultsFile
from benchctl.sweep.ports import DaqBlockLike, WriteRecordLike

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SinkFailure:
    """A sink that failed: which, in which call, and why."""

    sink: str
    call: str
    error: str

    def __str__(self) -> str:
        return f"{self.sink} ({self.call}): {self.error}"


class SweepSink:
    """Base sink: every hook does nothing. ``name`` identifies it in failures."""

    name = "sink"
    critical = True
    """A critical sink's failure stops the sweep (the data would not be kept)."""

    def sweep_started(self, plan_name: str, calibration_initial: Mapping[str, float] | None,
                      header: Mapping[str, Any]) -> None:
        """The sweep begins; ``header`` holds extra top-level fields (e.g. ``resumed``)."""

    def samples(self, block: DaqBlockLike) -> None:
        """A DAQ block arrived (ECU time)."""

    def calibration_written(self, record: WriteRecordLike, t_s: float | None) -> None:
        """A calibration was written (and verified)."""

    def event(self, t_s: float | None, text: str) -> None:
        """Something the sweep did or saw (one line)."""

    def checkpoint(self) -> None:
        """Everything so far must be on disk now (a risky step follows)."""

    def tuning_started(self, index: int, name: str, calibration: Mapping[str, float]) -> None:
        """A tuning begins (its calibration is about to be written)."""

    def tuning_field(self, index: int, key: str, value: Any) -> None:
        """A per-tuning field (truth, quiet check, prediction, operating point, ...)."""

    def points(self, index: int, points: list[dict[str, Any]], margins: dict[str, Any] | None) -> None:
        """The tuning's points (Bode order) and margins so far."""

    def field(self, key: str, value: Any) -> None:
        """A top-level field of the results (link counts, critical value, ...)."""

    def sweep_finished(self, status: str, reason: str | None, bench_time_s: float | None,
                       calibration_final: Mapping[str, float] | None) -> None:
        """The sweep ended, after the safe state."""

    def close(self) -> None:
        """Release files; idempotent."""


class SinkSet(SweepSink):
    """Feeds every sink; a sink's exception is kept, never raised.

    Parameters
    ----------
    sinks : sequence of SweepSink
    """

    name = "sinks"

    def __init__(self, sinks: Sequence[SweepSink]) -> None:
        self._sinks = list(sinks)
        self._broken: set[int] = set()
        self.failures: list[SinkFailure] = []

    @property
    def failed(self) -> SinkFailure | None:
        """The first failure of a critical sink, or None."""
        critical = {s.name for s in self._sinks if s.critical}
        return next((f for f in self.failures if f.sink in critical), None)

    def _dispatch(self, call: str, *args: Any) -> None:
        for i, sink in enumerate(self._sinks):
            if i in self._broken:
                continue
            try:
                getattr(sink, call)(*args)
            except Exception as exc:  # noqa: BLE001 - a sink never stops the sweep or its safe state
                self._broken.add(i)
                failure = SinkFailure(sink.name, call, f"{type(exc).__name__}: {exc}")
                self.failures.append(failure)
                log.error("output failed: %s", failure)

    def sweep_started(self, plan_name: str, calibration_initial: Mapping[str, float] | None,
                      header: Mapping[str, Any]) -> None:
        self._dispatch("sweep_started", plan_name, calibration_initial, header)

    def samples(self, block: DaqBlockLike) -> None:
        self._dispatch("samples", block)

    def calibration_written(self, record: WriteRecordLike, t_s: float | None) -> None:
        self._dispatch("calibration_written", record, t_s)

    def event(self, t_s: float | None, text: str) -> None:
        self._dispatch("event", t_s, text)

    def checkpoint(self) -> None:
        self._dispatch("checkpoint")

    def tuning_started(self, index: int, name: str, calibration: Mapping[str, float]) -> None:
        self._dispatch("tuning_started", index, name, calibration)

    def tuning_field(self, index: int, key: str, value: Any) -> None:
        self._dispatch("tuning_field", index, key, value)

    def points(self, index: int, points: list[dict[str, Any]], margins: dict[str, Any] | None) -> None:
        self._dispatch("points", index, points, margins)

    def field(self, key: str, value: Any) -> None:
        self._dispatch("field", key, value)

    def sweep_finished(self, status: str, reason: str | None, bench_time_s: float | None,
                       calibration_final: Mapping[str, float] | None) -> None:
        self._dispatch("sweep_finished", status, reason, bench_time_s, calibration_final)

    def close(self) -> None:
        self._dispatch("close")


class RecordingSink(SweepSink):
    """The MDF4 recording: every DAQ sample, write and event, flushed twice a second.

    Parameters
    ----------
    path : Path
    signals : sequence of (name, unit)
    metadata : mapping
    """

    name = "recording"

    def __init__(self, path: Path, signals: Sequence[tuple[str, str]], metadata: Mapping[str, str]) -> None:
        self._path = Path(path)
        self._signals = list(signals)
        self._metadata = dict(metadata)
        self._recorder: MdfRecorder | None = None
        self._t_last_s: float | None = None

    @property
    def path(self) -> Path:
        """Where the recording is."""
        return self._path

    def sweep_started(self, plan_name: str, calibration_initial: Mapping[str, float] | None,
                      header: Mapping[str, Any]) -> None:
        specs = [SignalSpec(name, unit, "F64") for name, unit in self._signals]
        self._recorder = MdfRecorder(self._path, specs, metadata=self._metadata)

    def _open(self) -> MdfRecorder | None:
        rec = self._recorder
        return None if rec is None or rec.closed else rec

    def samples(self, block: DaqBlockLike) -> None:
        rec = self._open()
        if rec is None or len(block.ecu_time_s) == 0:
            return
        rec.append_samples(block.ecu_time_s, block.values)
        rec.flush_if_due()
        self._t_last_s = float(block.ecu_time_s[-1])

    def calibration_written(self, record: WriteRecordLike, t_s: float | None) -> None:
        rec = self._open()
        if rec is None:
            return
        t = t_s if t_s is not None else self._t_last_s
        rec.log_write(t if t is not None else math.nan, record.name, record.raw_value, record.physical)

    def event(self, t_s: float | None, text: str) -> None:
        rec = self._open()
        t = t_s if t_s is not None else self._t_last_s
        if rec is not None and t is not None:
            rec.log_event(t, text)

    def checkpoint(self) -> None:
        rec = self._open()
        if rec is not None:
            rec.flush()

    def points(self, index: int, points: list[dict[str, Any]], margins: dict[str, Any] | None) -> None:
        self.checkpoint()  # the samples behind a point are on disk before the point is

    def sweep_finished(self, status: str, reason: str | None, bench_time_s: float | None,
                       calibration_final: Mapping[str, float] | None) -> None:
        self.close()

    def close(self) -> None:
        rec = self._recorder
        if rec is not None and not rec.closed:
            rec.close()


class ResultsSink(SweepSink):
    """``results.json``, rewritten atomically after every change.

    Parameters
    ----------
    results : ResultsFile
    """

    name = "results.json"

    def __init__(self, results: ResultsFile) -> None:
        self.results = results

    def sweep_started(self, plan_name: str, calibration_initial: Mapping[str, float] | None,
                      header: Mapping[str, Any]) -> None:
        if not self.results.started:
            self.results.start(plan_name, calibration_initial)
        for key, value in header.items():
            self.results.set_field(key, value)

    def tuning_started(self, index: int, name: str, calibration: Mapping[str, float]) -> None:
        if index < len(self.results.document["tunings"]):
            return  # resumed: the tuning is there already
        self.results.begin_tuning(name, dict(calibration))

    def tuning_field(self, index: int, key: str, value: Any) -> None:
        self.results.set_tuning_field(index, key, value)

    def points(self, index: int, points: list[dict[str, Any]], margins: dict[str, Any] | None) -> None:
        self.results.set_points(index, points)
        self.results.set_margins(index, margins)

    def field(self, key: str, value: Any) -> None:
        self.results.set_field(key, value)

    def sweep_finished(self, status: str, reason: str | None, bench_time_s: float | None,
                       calibration_final: Mapping[str, float] | None) -> None:
        self.results.finish(status, reason, bench_time_s, calibration_final)


__all__ = ["RecordingSink", "ResultsSink", "SinkFailure", "SinkSet", "SweepSink"]
