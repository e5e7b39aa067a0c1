"""The describing function at the amplitude each measured point used.

With amplitude control (a plan's ``frequencies.amplitude`` range) every point of a
sweep runs the oscillator at its own amplitude, and with ``frequencies: auto`` the
frequencies are the sweep's own choice: the truth a point is to be compared with is
the loop's describing function at that point's frequency *and* amplitude.

:class:`AmplitudeSchedule` is the amplitude as a function of frequency: the measured
points' amplitudes, interpolated linearly in log frequency between them and constant
beyond the lowest and the highest (points at one frequency count once, with their
mean amplitude). :class:`ScheduledDescribingFunction` evaluates
``N(omega, A(omega))`` with one :class:`~sim.describing_function.DescribingFunction`
per amplitude, so :func:`~sim.describing_function.describing_function_truth` finds the
crossings on it (its ``evaluator``) the way it does at one amplitude: each margin is
then at the amplitude the schedule gives at its crossing, between the amplitudes of
the two measured points around it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from sim.config import SimConfig
from sim.describing_function import DEFAULT_MAX_TIME_S, DEFAULT_TOLERANCE, DescribingFunction, DfResponse
from sim.truth import DiscreteLoop


@dataclass(frozen=True)
class AmplitudeSchedule:
    """Oscillator amplitude against frequency, from measured points.

    Attributes
    ----------
    omega_rad_s : tuple of float
        The measured frequencies, ascending, each once.
    amplitude : tuple of float
        The amplitude at each (the mean of the points at that frequency).
    """

    omega_rad_s: tuple[float, ...]
    amplitude: tuple[float, ...]

    @classmethod
    def from_points(cls, omega_rad_s: Sequence[float], amplitude: Sequence[float]) -> AmplitudeSchedule:
        """The schedule of measured points (any order; repeated frequencies averaged).

        Raises
        ------
        ValueError
            No point, lengths differ, or a frequency or amplitude that is not positive and finite.
        """
        if len(omega_rad_s) != len(amplitude) or not len(omega_rad_s):
            raise ValueError("one amplitude per frequency, at least one point")
        by_omega: dict[float, list[float]] = {}
        for w, a in zip(omega_rad_s, amplitude):
            w, a = float(w), float(a)
            if not (w > 0.0 and math.isfinite(w) and a > 0.0 and math.isfinite(a)):
                raise ValueError(f"frequency and amplitude must be positive and finite, not {w}, {a}")
            by_omega.setdefault(w, []).append(a)
        omegas = tuple(sorted(by_omega))
        return cls(omegas, tuple(float(np.mean(by_omega[w])) for w in omegas))

    @property
    def constant(self) -> float | None:
        """The amplitude when every point used the same one, else None."""
        first = self.amplitude[0]
        return first if all(a == first for a in self.amplitude) else None

    def at(self, omega_rad_s: float) -> float:
        """The amplitude at ``omega_rad_s`` (log-frequency interpolation, constant outside)."""
        return float(np.interp(math.log(omega_rad_s), np.log(self.omega_rad_s), self.amplitude))


class ScheduledDescribingFunction:
    """``N(omega, A(omega))``: the describing function along an amplitude schedule, cached per frequency.

    Parameters
    ----------
    config : SimConfig
    calibration : mapping
        Calibration values the model uses.
    schedule : AmplitudeSchedule
    loop : DiscreteLoop
        The linearised loop of this calibration (the warm start of every amplitude).
    tolerance, max_time_s : float
        As :class:`~sim.describing_function.DescribingFunction`.
    """

    def __init__(self, config: SimConfig, calibration: Mapping[str, float], schedule: AmplitudeSchedule, *,
                 loop: DiscreteLoop, tolerance: float = DEFAULT_TOLERANCE,
                 max_time_s: float = DEFAULT_MAX_TIME_S) -> None:
        self.config = config
        self.calibration = dict(calibration)
        self.schedule = schedule
        self._loop = loop
        self._tolerance = tolerance
        self._max_time_s = max_time_s
        self._by_amplitude: dict[float, DescribingFunction] = {}
        self._cache: dict[float, DfResponse] = {}

    @property
    def sim_time_s(self) -> float:
        """Simulated time spent over every amplitude (diagnostics)."""
        return sum(df.sim_time_s for df in self._by_amplitude.values())

    def amplitude_at(self, omega_rad_s: float) -> float:
        """The amplitude ``N`` is taken at, at ``omega_rad_s``."""
        return self.schedule.at(omega_rad_s)

    def response(self, omega_rad_s: float) -> DfResponse:
        """The describing function at one frequency, at its scheduled amplitude."""
        cached = self._cache.get(omega_rad_s)
        if cached is not None:
            return cached
        amplitude = self.amplitude_at(omega_rad_s)
        df = self._by_amplitude.get(amplitude)
        if df is None:
            df = self._by_amplitude[amplitude] = DescribingFunction(
                self.config, self.calibration, amplitude, tolerance=self._tolerance,
                max_time_s=self._max_time_s, loop=self._loop)
        result = self._cache[omega_rad_s] = df.response(omega_rad_s)
        return result

    def __call__(self, omega_rad_s: Sequence[float] | np.ndarray | float) -> np.ndarray:
        """``N`` (complex) at the given angular frequencies, each at its scheduled amplitude."""
        omegas = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
        return np.array([self.response(float(w)).response for w in omegas], dtype=complex)


__all__ = ["AmplitudeSchedule", "ScheduledDescribingFunction"]
