"""Truths for a dry run, computed ahead in a worker process so the sweep never waits.

A dry run asks for each tuning's truth right after writing its calibration, on the
sweep's thread, while the simulated ECU keeps running: every wall second spent there
is ``speed`` seconds of bench time (0.2 s for the linear truth is 14 s at 70x), and
the describing-function truth simulates the plant for minutes. The calibrations a
plan will set are known before it starts, so :class:`TruthService` computes both
truths for each of them in one worker process (the other core), in the
plan's order, and :meth:`TruthService.get` returns them from there - or computes
them here when the calibration was not foreseen.

Results are JSON-ready dicts (``Truth.to_dict()``); the key of a calibration is its
sorted ``(name, value)`` items as the ECU holds them (F32-rounded).

Where the frequencies or the amplitudes are the sweep's choice (``frequencies: auto``,
amplitude control), the describing function cannot be computed ahead: the sweep asks
for it once a tuning's points are measured (:meth:`TruthService.submit_measured`, in
the same worker, :func:`compute_measured_df`), at each point's frequency and amplitude.
"""

from __future__ import annotations

import collections
import os
import pickle
import struct
import subprocess
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from sim.config import SimConfig

CalibrationKey = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class TruthPair:
    """The linear and the describing-function truth of one calibration (``Truth.to_dict()`` each).

    Attributes
    ----------
    linear : dict
        The linearised loop (``sim.truth``).
    describing_function : dict or None
        The nonlinear loop at the oscillator amplitude (``sim.describing_function``),
        with the amplitude it is at (:func:`describing_function_dict`); None when no
        amplitude was given.
    """

    linear: dict[str, Any]
    describing_function: dict[str, Any] | None


_OSCILLATOR_CALIBRATIONS = frozenset(("cVcAesCo_t_OscrPerd", "cVcAesCo_X_OscrAmp", "cVcAesCo_B_OscrEna"))


def calibration_key(calibration: Mapping[str, float]) -> CalibrationKey:
    """The cache key of a calibration: its values but the oscillator's (they do not change the loop)."""
    return tuple(sorted((str(name), float(value)) for name, value in calibration.items()
                        if name not in _OSCILLATOR_CALIBRATIONS))


AMPLITUDE_FROM_PLAN = "plan"
"""``amplitude_source`` of a describing-function truth at the plan's amplitude and frequencies."""
AMPLITUDE_FROM_POINTS = "measured points"
"""``amplitude_source`` of one at the measured points' frequencies and amplitudes."""


def describing_function_dict(truth: Any, amplitude_at: Callable[[float], float], *, amplitude: float | None,
                             source: str) -> dict[str, Any]:
    """A describing-function ``Truth`` as JSON-ready data, with the amplitude it is at.

    ``Truth.to_dict()`` plus ``amplitude`` (one amplitude for all, or None when it differs
    per point), ``amplitude_source`` (:data:`AMPLITUDE_FROM_PLAN` or
    :data:`AMPLITUDE_FROM_POINTS`), ``amplitude`` on every point and ``gm_amplitude`` /
    ``pm_amplitude`` in the margins (the amplitude at the crossing; None without one).
    """
    out = truth.to_dict()
    for point in out["points"]:
        point["amplitude"] = float(amplitude_at(point["omega_rad_s"]))
    margins = out["margins"]
    for key, omega_key in (("gm_amplitude", "omega_pc_rad_s"), ("pm_amplitude", "omega_gc_rad_s")):
        omega = margins.get(omega_key)
        margins[key] = float(amplitude_at(omega)) if omega is not None else None
    out["amplitude"] = None if amplitude is None else float(amplitude)
    out["amplitude_source"] = source
    return out


def _set_calibration(config: SimConfig, calibration: Mapping[str, float]) -> Any:
    from sim.ecu import SimulatedEcu

    ecu = SimulatedEcu(config)
    for name, value in calibration.items():
        ecu.memory.set(name, value)
    return ecu


def compute_truths(config: SimConfig, calibration: Mapping[str, float], amplitude: float | None,
                   omegas: Sequence[float]) -> TruthPair:
    """Both truths of one calibration (runs in the worker, or in the caller's thread)."""
    from sim.describing_function import describing_function_truth

    ecu = _set_calibration(config, calibration)
    linear = ecu.truth()
    df = None
    if amplitude is not None and amplitude > 0.0 and len(omegas):
        truth = describing_function_truth(config, ecu.calibration_values(), amplitude, omegas, linear=linear)
        a = float(amplitude)
        df = describing_function_dict(truth, lambda _w: a, amplitude=a, source=AMPLITUDE_FROM_PLAN)
    return TruthPair(linear.to_dict(), df)


def compute_measured_df(config: SimConfig, calibration: Mapping[str, float], omegas: Sequence[float],
                        amplitudes: Sequence[float]) -> dict[str, Any]:
    """The describing-function truth at measured points: each at its frequency and amplitude.

    Parameters
    ----------
    config : SimConfig
    calibration : mapping
        The calibration the points were measured at.
    omegas, amplitudes : sequence of float
        Each measured point's frequency (rad/s) and oscillator amplitude.

    Returns
    -------
    dict
        :func:`describing_function_dict` of the truth along the points'
        :class:`~sim.df_schedule.AmplitudeSchedule` (crossings searched between the lowest
        and the highest frequency).
    """
    from sim.describing_function import describing_function_truth
    from sim.df_schedule import AmplitudeSchedule, ScheduledDescribingFunction

    schedule = AmplitudeSchedule.from_points(omegas, amplitudes)
    ecu = _set_calibration(config, calibration)
    values = ecu.calibration_values()
    linear = ecu.truth()
    evaluator = ScheduledDescribingFunction(config, values, schedule, loop=ecu.linear_loop())
    truth = describing_function_truth(config, values, schedule.amplitude[0], schedule.omega_rad_s,
                                      linear=linear, evaluator=evaluator)
    return describing_function_dict(truth, schedule.at, amplitude=schedule.constant, source=AMPLITUDE_FROM_POINTS)


_TASKS: dict[str, Callable[..., Any]] = {"truths": compute_truths, "measured_df": compute_measured_df}
"""What the worker computes, by the request's name."""


def expected_calibrations(config: SimConfig, steps: Sequence[Mapping[str, float]]) -> list[dict[str, float]]:
    """The calibrations the ECU will hold after each of ``steps`` (cumulative writes).

    Each step's values pass through the ECU's memory (F32 rounding, limits) exactly as
    an XCP write would leave them.
    """
    from sim.ecu import SimulatedEcu

    ecu = SimulatedEcu(config)
    out = []
    for step in steps:
        for name, value in step.items():
            if name in ecu.memory:
                ecu.memory.set(name, value)
        out.append(ecu.calibration_values())
    return out


class WorkerError(RuntimeError):
    """The truth worker process failed or is gone (the caller then computes in-thread)."""


class _Worker:
    """One ``python -m sim.truth_service`` child: pickled ``(task name, arguments)`` in, results out.

    A plain subprocess, not :mod:`multiprocessing`: a spawned multiprocessing child
    re-imports the parent's ``__main__`` (a script without a main guard would run its
    dry run again in the child). The child reads length-prefixed pickles on stdin and
    answers on stdout, in order; it ends when stdin closes (also when the parent is
    killed), after the task at hand.
    """

    def __init__(self) -> None:
        self._process = subprocess.Popen(
            [sys.executable, "-m", "sim.truth_service"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
        )
        self._futures: collections.deque[Future[Any]] = collections.deque()
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, name="truth-worker-reader", daemon=True)
        self._reader.start()

    def submit(self, task: str, arguments: tuple[Any, ...]) -> Future[Any]:
        future: Future[Any] = Future()
        with self._lock:
            try:
                _write_message(self._process.stdin, (task, arguments))
            except (OSError, ValueError) as exc:
                future.set_exception(WorkerError(f"truth worker: {exc}"))
                return future
            self._futures.append(future)
        return future

    def _read(self) -> None:
        stdout = self._process.stdout
        try:
            while True:
                ok, value = _read_message(stdout)
                with self._lock:
                    future = self._futures.popleft()
                if ok:
                    future.set_result(value)
                else:
                    future.set_exception(WorkerError(f"truth worker: {value}"))
        except Exception:  # noqa: BLE001 - the reader's edge: whatever ends it fails the waiting futures
            pass
        with self._lock:
            while self._futures:
                self._futures.popleft().set_exception(WorkerError("truth worker ended"))

    def close(self) -> None:
        if self._process.stdin is not None:
            try:
                self._process.stdin.close()
            except OSError:
                pass
        try:
            self._process.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()


_LENGTH = struct.Struct("<Q")


def _write_message(stream: Any, value: Any) -> None:
    data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_LENGTH.pack(len(data)) + data)
    stream.flush()


def _read_message(stream: Any) -> Any:
    header = stream.read(_LENGTH.size)
    if len(header) < _LENGTH.size:
        raise EOFError
    (length,) = _LENGTH.unpack(header)
    data = stream.read(length)
    if len(data) < length:
        raise EOFError
    return pickle.loads(data)


def _serve(stdin: Any, stdout: Any) -> None:
    """The worker's loop: ``(ok, result or error text)`` per request, until stdin closes."""
    while True:
        try:
            task, arguments = _read_message(stdin)
        except EOFError:
            return
        try:
            answer: tuple[bool, Any] = (True, _TASKS[task](*arguments))
        except Exception as exc:  # noqa: BLE001 - the worker's edge: report, keep serving
            answer = (False, f"{type(exc).__name__}: {exc}")
        _write_message(stdout, answer)


class TruthService:
    """Linear and describing-function truths of a simulator, computed ahead.

    Parameters
    ----------
    config : SimConfig
        The simulator's configuration.
    amplitude : float or None
        Oscillator amplitude of the describing function (None: linear truth only).
    omegas : sequence of float
        Frequencies of the describing-function truth (the plan's).
    workers : int
        Worker processes (0: compute in the caller's thread only).
    """

    def __init__(self, config: SimConfig, amplitude: float | None, omegas: Sequence[float], *,
                 workers: int = 1) -> None:
        self.config = config
        self.amplitude = amplitude
        self.omegas = tuple(float(w) for w in omegas)
        self._worker: _Worker | None = _Worker() if workers > 0 else None
        self._pending: dict[CalibrationKey, Future[TruthPair]] = {}
        self._done: dict[CalibrationKey, TruthPair] = {}

    def prefetch(self, calibrations: Sequence[Mapping[str, float]]) -> None:
        """Start computing the truths of ``calibrations`` (in this order) in the worker."""
        if self._worker is None:
            return
        for calibration in calibrations:
            key = calibration_key(calibration)
            if key not in self._pending and key not in self._done:
                self._pending[key] = self._worker.submit(
                    "truths", (self.config, dict(calibration), self.amplitude, self.omegas))

    def get(self, calibration: Mapping[str, float]) -> TruthPair:
        """Both truths of ``calibration``: from the worker if foreseen, else computed here."""
        key = calibration_key(calibration)
        done = self._done.get(key)
        if done is not None:
            return done
        future = self._pending.pop(key, None)
        pair = None
        if future is not None:
            try:
                pair = future.result()
            except WorkerError:
                pair = None  # the worker is gone: compute here
        if pair is None:
            pair = compute_truths(self.config, calibration, self.amplitude, self.omegas)
        self._done[key] = pair
        return pair

    def submit_measured(self, calibration: Mapping[str, float], omegas: Sequence[float],
                        amplitudes: Sequence[float]) -> Future[dict[str, Any]]:
        """Start :func:`compute_measured_df` in the worker (computed here, done, without one)."""
        arguments = (self.config, dict(calibration), tuple(map(float, omegas)), tuple(map(float, amplitudes)))
        if self._worker is not None:
            return self._worker.submit("measured_df", arguments)
        future: Future[dict[str, Any]] = Future()
        future.set_result(compute_measured_df(*arguments))
        return future

    def measured(self, future: Future[dict[str, Any]], calibration: Mapping[str, float], omegas: Sequence[float],
                 amplitudes: Sequence[float]) -> dict[str, Any]:
        """The result of :meth:`submit_measured`; computed here when the worker failed."""
        try:
            return future.result()
        except WorkerError:
            return compute_measured_df(self.config, calibration, omegas, amplitudes)

    def close(self) -> None:
        """Stop the worker (pending work is cancelled). Idempotent."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None

    def __enter__(self) -> TruthService:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


if __name__ == "__main__":
    from sim import truth_service  # the module by its name: results pickle as sim.truth_service.TruthPair

    _protocol_out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # a stray print must not corrupt the protocol
    truth_service._serve(sys.stdin.buffer, _protocol_out)
