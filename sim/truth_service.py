"""Truths for a dry run, computed ahead in a worker process so the sweep never waits.

A dry run asks for each tuning's truth right after writing its calibration, on the
sweep's thread, while the simulated ECU keeps running: every wall second spent there
is ``speed`` seconds of bench time (0.2 s for the linear truth is 14 s at 70x), and
the describing-function truth simulates the plant for minutes. The calibrations a
plan will set are known before it starts, so :class:`TruthService` computes both
truths for each of them in one spawned worker process (the other core), in the
plan's order, and :meth:`TruthService.get` returns them from there - or computes
them here when the calibration was not foreseen.

Results are JSON-ready dicts (``Truth.to_dict()``); the key of a calibration is its
sorted ``(name, value)`` items as the ECU holds them (F32-rounded).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

from sim.config import SimConfig

CalibrationKey = tuple[tuple[str, float], ...]
PARENT_POLL_S = 0.2


@dataclass(frozen=True)
class TruthPair:
    """The linear and the describing-function truth of one calibration (``Truth.to_dict()`` each).

    Attributes
    ----------
    linear : dict
        The linearised loop (``sim.truth``).
    describing_function : dict or None
        The nonlinear loop at the oscillator amplitude (``sim.describing_function``),
        plus ``amplitude``; None when no amplitude was given.
    """

    linear: dict[str, Any]
    describing_function: dict[str, Any] | None


_OSCILLATOR_CALIBRATIONS = frozenset(("cVcAesCo_t_OscrPerd", "cVcAesCo_X_OscrAmp", "cVcAesCo_B_OscrEna"))


def calibration_key(calibration: Mapping[str, float]) -> CalibrationKey:
    """The cache key of a calibration: its values but the oscillator's (they do not change the loop)."""
    return tuple(sorted((str(name), float(value)) for name, value in calibration.items()
                        if name not in _OSCILLATOR_CALIBRATIONS))


def compute_truths(config: SimConfig, calibration: Mapping[str, float], amplitude: float | None,
                   omegas: Sequence[float]) -> TruthPair:
    """Both truths of one calibration (runs in the worker, or in the caller's thread)."""
    from sim.describing_function import describing_function_truth
    from sim.ecu import SimulatedEcu

    ecu = SimulatedEcu(config)
    for name, value in calibration.items():
        ecu.memory.set(name, value)
    linear = ecu.truth()
    df = None
    if amplitude is not None and amplitude > 0.0 and len(omegas):
        truth = describing_function_truth(config, ecu.calibration_values(), amplitude, omegas, linear=linear)
        df = {**truth.to_dict(), "amplitude": float(amplitude)}
    return TruthPair(linear.to_dict(), df)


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


def _detach_standard_streams() -> None:
    """Worker start: let go of the parent's stdin/stdout/stderr, and die with the parent.

    A worker holding them keeps a pipe open after its parent is killed (a caller reading
    the parent's output to its end would wait for it), and a worker busy with the truths
    queued ahead would only notice its parent's death when done: a watch thread ends it.
    """
    devnull = os.open(os.devnull, os.O_RDWR)
    for fd in (0, 1, 2):
        os.dup2(devnull, fd)
    os.close(devnull)
    parent = os.getppid()

    def _exit_with_parent() -> None:  # a killed parent leaves queued work behind: drop it
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(0)

    threading.Thread(target=_exit_with_parent, name="truth-worker-parent-watch", daemon=True).start()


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
        self._pool: ProcessPoolExecutor | None = None
        if workers > 0:
            self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_detach_standard_streams)
        self._pending: dict[CalibrationKey, Future[TruthPair]] = {}
        self._done: dict[CalibrationKey, TruthPair] = {}

    def prefetch(self, calibrations: Sequence[Mapping[str, float]]) -> None:
        """Start computing the truths of ``calibrations`` (in this order) in the worker."""
        if self._pool is None:
            return
        for calibration in calibrations:
            key = calibration_key(calibration)
            if key not in self._pending and key not in self._done:
                self._pending[key] = self._pool.submit(compute_truths, self.config, dict(calibration),
                                                       self.amplitude, self.omegas)

    def get(self, calibration: Mapping[str, float]) -> TruthPair:
        """Both truths of ``calibration``: from the worker if foreseen, else computed here."""
        key = calibration_key(calibration)
        done = self._done.get(key)
        if done is not None:
            return done
        future = self._pending.pop(key, None)
        pair = future.result() if future is not None else compute_truths(
            self.config, calibration, self.amplitude, self.omegas)
        self._done[key] = pair
        return pair

    def close(self) -> None:
        """Stop the worker (pending work is cancelled). Idempotent."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> TruthService:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
