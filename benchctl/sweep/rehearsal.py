"""A planner run against a known loop: points from the exact response plus seeded noise.

For tests and ``benchmarks/planner.py``: no ECU, no time series. Each planned point is
"measured" by drawing its gain and phase around the exact ``L(j omega)`` with the
spread the sine fit would have after ``n`` periods, and ``n`` is the number of periods
the plan's settle criteria need for that spread (adaptive), or ``measure_periods``
(fixed). The noise model is white measurement noise of standard deviation
``hw_std`` / ``ch_std`` on Hw and Ch, sampled every ``sample_interval_s``; in closed
loop ``|Hw| = a / |1 + L|`` and ``|Ch| = a |L| / |1 + L|`` for oscillator amplitude
``a``, so one period of ``N`` samples gives ``L`` a relative standard error of
``sqrt((hw_std/|Hw|)^2 + (ch_std/|Ch|)^2) sqrt(2/N)``, i.e. ``8.69`` times that in dB
of gain and ``57.3`` times in degrees of phase. (On the simulated throttle loop at
P = 0.2, 4 periods of 4 s give +/-0.02 dB, as the dry run measures.)

A point's bench time is ``(settle_periods + n) T`` plus ``switch_s``: the settling the
plan allows is counted in full (part 4 of issue 11, shorter settling, would cut it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from benchctl.errors import EstimationError
from benchctl.estimation.margins import compute_margins
from benchctl.estimation.types import Interval, Margins, PointEstimate
from benchctl.plan.model import SettleConfig
from benchctl.sweep.planner import PlannedPoint, Planner

LoopResponse = Callable[[float], complex]
"""``omega_rad_s -> L(j omega)`` of one tuning."""

_Z95 = 1.959963984540054
_DB_PER_REL = 20.0 / math.log(10.0)
_DEG_PER_RAD = 180.0 / math.pi


@dataclass(frozen=True)
class MeasurementModel:
    """How long a point takes and how precise it comes out.

    Attributes
    ----------
    settle : SettleConfig
        The plan's settle criteria (mode, periods, CI targets, critical factor).
    hw_std, ch_std : float
        Measurement noise on Hw and Ch (physical units).
    sample_interval_s : float
        DAQ sample interval.
    switch_s : float
        Time to switch to a new period, in s.
    """

    settle: SettleConfig = SettleConfig()
    hw_std: float = 0.02
    ch_std: float = 0.02
    sample_interval_s: float = 0.01
    switch_s: float = 0.5

    def relative_std_one_period(self, response: complex, amplitude: float, period_s: float) -> float:
        """Relative standard error of ``L`` from one period at this amplitude."""
        sensitivity = amplitude / max(abs(1.0 + response), 1e-12)
        hw, ch = sensitivity, sensitivity * abs(response)
        samples = max(period_s / self.sample_interval_s, 1.0)
        spread = math.hypot(self.hw_std / max(hw, 1e-300), self.ch_std / max(ch, 1e-300))
        return spread * math.sqrt(2.0 / samples)

    def periods_needed(self, point: PlannedPoint, response: complex) -> tuple[int, bool]:
        """Measured periods of a point, and whether its CI targets are met."""
        s = self.settle
        if s.mode == "fixed":
            return s.measure_periods, True
        ci_gain, ci_phase = point.ci_gain_db, point.ci_phase_deg
        if ci_gain is None or ci_phase is None:
            critical = _critical(response)
            factor = s.critical_ci_factor if critical else 1.0
            ci_gain, ci_phase = factor * s.ci_gain_db, factor * s.ci_phase_deg
        rel = self.relative_std_one_period(response, point.amplitude, point.period_s)
        need = max(((_Z95 * rel * _DB_PER_REL) / ci_gain) ** 2,
                   ((_Z95 * rel * _DEG_PER_RAD) / ci_phase) ** 2)
        least = point.min_periods if point.min_periods is not None else s.min_periods
        n = max(least, int(math.ceil(need)))
        cap = point.max_periods if point.max_periods is not None else s.max_periods
        by_time = int((s.max_time_s - s.settle_periods * point.period_s) // point.period_s)
        cap = max(min(cap, by_time), least)
        return min(n, cap), n <= cap

    def point_time_s(self, point: PlannedPoint, periods: int) -> float:
        """Bench time of a point: switch, settling allowed, measured periods."""
        return self.switch_s + (self.settle.settle_periods + periods) * point.period_s


def _critical(response: complex) -> bool:
    """Within 30 deg of -180 deg or 3 dB of 0 dB (the settle module's rule)."""
    gain_db = 20.0 * math.log10(max(abs(response), 1e-300))
    phase = math.degrees(math.atan2(response.imag, response.real))
    return abs(abs(phase) - 180.0) <= 30.0 or abs(gain_db) <= 3.0


@dataclass(frozen=True)
class TuningRehearsal:
    """One tuning as the planner ran it.

    Attributes
    ----------
    planned : tuple of PlannedPoint
        What the planner asked for, in order.
    points : tuple of PointEstimate
        What was "measured".
    hw_amplitudes : tuple of float
        The true amplitude of Hw at each point (``amplitude / |1 + L|``).
    bench_time_s : float
        Sum of the points' times.
    margins : Margins or None
        From the points (``None`` if none was usable).
    """

    planned: tuple[PlannedPoint, ...]
    points: tuple[PointEstimate, ...]
    hw_amplitudes: tuple[float, ...]
    bench_time_s: float
    margins: Margins | None


def measure(point: PlannedPoint, response: complex, model: MeasurementModel,
            rng: np.random.Generator) -> tuple[PointEstimate, float]:
    """One synthetic point estimate and its bench time.

    Parameters
    ----------
    point : PlannedPoint
        What to measure.
    response : complex
        The exact ``L(j omega)`` there.
    model : MeasurementModel
    rng : numpy.random.Generator
        Seeded noise.

    Returns
    -------
    tuple of (PointEstimate, float)
        The estimate (CIs of the modelled spread) and its bench time in s.
    """
    periods, settled = model.periods_needed(point, response)
    rel = model.relative_std_one_period(response, point.amplitude, point.period_s) / math.sqrt(periods)
    gain_db = 20.0 * math.log10(abs(response)) + rng.normal(0.0, rel * _DB_PER_REL)
    phase_deg = math.degrees(math.atan2(response.imag, response.real)) + rng.normal(0.0, rel * _DEG_PER_RAD)
    phase_deg = (phase_deg + 180.0) % 360.0 - 180.0
    half_g, half_p = _Z95 * rel * _DB_PER_REL, _Z95 * rel * _DEG_PER_RAD
    estimate = PointEstimate(
        period_s=point.period_s, omega_rad_s=point.omega_rad_s, gain=10.0 ** (gain_db / 20.0),
        gain_db=gain_db, phase_deg=phase_deg,
        gain_db_ci=Interval(gain_db - half_g, gain_db + half_g),
        phase_deg_ci=Interval(phase_deg - half_p, phase_deg + half_p),
        periods_used=periods, samples_used=int(periods * point.period_s / model.sample_interval_s),
        settled=settled, t_start_s=0.0, t_end_s=periods * point.period_s,
        reason="synthetic", estimator="synthetic")
    return estimate, model.point_time_s(point, periods)


def rehearse(planner: Planner, loops: Sequence[LoopResponse], model: MeasurementModel, *,
             seed: int = 0, max_points_per_tuning: int = 100) -> list[TuningRehearsal]:
    """Run ``planner`` over the tunings ``loops``, measuring synthetically.

    Parameters
    ----------
    planner : Planner
    loops : sequence of callable
        One ``L(j omega)`` per tuning, in sweep order.
    model : MeasurementModel
    seed : int
        Noise seed.
    max_points_per_tuning : int
        A guard against a planner that never ends (raises ``EstimationError`` past it).

    Returns
    -------
    list of TuningRehearsal
    """
    rng = np.random.default_rng(seed)
    out: list[TuningRehearsal] = []
    previous: tuple[PointEstimate, ...] | None = None
    for index, loop in enumerate(loops):
        planner.start_tuning(index, previous)
        planned: list[PlannedPoint] = []
        points: list[PointEstimate] = []
        hw: list[float] = []
        time_s = 0.0
        while (point := planner.next_point(points)) is not None:
            if len(points) >= max_points_per_tuning:
                raise EstimationError(f"tuning {index}: the planner asked for more than "
                                      f"{max_points_per_tuning} points")
            response = complex(loop(point.omega_rad_s))
            estimate, duration_s = measure(point, response, model, rng)
            planned.append(point)
            points.append(estimate)
            hw.append(point.amplitude / abs(1.0 + response))
            time_s += duration_s
        try:
            margins = compute_margins(points) if points else None
        except EstimationError:
            margins = None
        out.append(TuningRehearsal(tuple(planned), tuple(points), tuple(hw), time_s, margins))
        previous = tuple(points) if points else None
    return out
