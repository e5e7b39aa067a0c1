"""Prediction across tunings: the next tuning's margins before it is written.

When the tunings differ in one calibration (the usual P sweep), a P-gain scales the
loop, so the gain margin in dB is a straight line in ``20 log10 P`` with slope -1:
``GM(P) = 20 log10(P_crit / P)``. The fit does not assume that slope; it fits
``margin = a + b * x`` with ``x = 20 log10(value)``, weighted by each margin's 95 %
interval, and so also follows a calibration that scales the loop less than
proportionally. With one tuning measured, the slope is taken as -1 +/- 0.5 (a gain that
scales the loop, with room for one that does not), which errs on the cautious side for
the next tuning up.

The interval of a prediction is the fit's 95 % interval (the measured intervals carried
through the weighted least squares, inflated by the scatter about the line when there
are three or more tunings). The critical value is where the predicted gain margin is
0 dB; its interval is where the interval's bounds cross 0 dB.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

Z95 = 1.959964
PRIOR_SLOPE = -1.0
PRIOR_SLOPE_SD = 0.25
"""One tuning measured: slope -1 with a standard deviation of 0.25 (95 %: -0.5 ... -1.5)."""
MIN_SD = 0.05
"""Floor of a margin's standard deviation (dB or degrees): no measurement is exact."""


@dataclass(frozen=True)
class MarginSample:
    """One tuning's measured margin against its calibration value."""

    value: float
    margin: float
    lo: float | None = None
    hi: float | None = None

    @property
    def sd(self) -> float:
        """Standard deviation from the 95 % interval (the wider half)."""
        halves = [abs(b - self.margin) for b in (self.lo, self.hi) if b is not None and math.isfinite(b)]
        return max(max(halves) / Z95 if halves else 0.0, MIN_SD)


@dataclass(frozen=True)
class Prediction:
    """A margin predicted at a calibration value, with its 95 % interval."""

    value: float
    margin: float
    lo: float
    hi: float
    tunings_used: int

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


@dataclass(frozen=True)
class CriticalValue:
    """Where the predicted gain margin is 0 dB, with the values where its bounds are."""

    calibration: str
    value: float
    lo: float | None
    hi: float | None
    tunings_used: int

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def swept_calibration(tunings: Sequence[Mapping[str, float]]) -> str | None:
    """The one calibration in which the tunings differ (all positive), or None."""
    if len(tunings) < 2:
        return None
    names = set(tunings[0])
    if any(set(t) != names for t in tunings):
        return None
    differing = [n for n in names if len({t[n] for t in tunings}) > 1]
    if len(differing) != 1:
        return None
    name = differing[0]
    return name if all(t[name] > 0 for t in tunings) else None


def _x(value: float) -> float:
    return 20.0 * math.log10(value)


@dataclass(frozen=True)
class _Line:
    a: float
    b: float
    cov: np.ndarray  # of (a, b)

    def at(self, x: float) -> tuple[float, float]:
        g = np.array([1.0, x])
        return self.a + self.b * x, float(math.sqrt(max(g @ self.cov @ g, 0.0)))


def _fit(samples: Sequence[MarginSample], prior_slope: float | None) -> _Line | None:
    if not samples:
        return None
    x = np.array([_x(s.value) for s in samples])
    y = np.array([s.margin for s in samples])
    w = np.array([1.0 / s.sd**2 for s in samples])
    rows = [np.column_stack([np.ones_like(x), x]) * np.sqrt(w)[:, None]]
    rhs = [y * np.sqrt(w)]
    if prior_slope is not None:  # a pseudo-observation of the slope
        rows.append(np.array([[0.0, 1.0 / PRIOR_SLOPE_SD]]))
        rhs.append(np.array([prior_slope / PRIOR_SLOPE_SD]))
    design = np.vstack(rows)
    target = np.concatenate(rhs)
    if np.linalg.matrix_rank(design) < 2:
        return None
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    cov = np.linalg.inv(design.T @ design)
    dof = len(samples) - 2
    if dof >= 1 and prior_slope is None:
        chi2 = float(np.sum(w * (y - design[: len(y)] @ coef / np.sqrt(w)) ** 2))
        cov = cov * max(chi2 / dof, 1.0)
    return _Line(float(coef[0]), float(coef[1]), cov)


def predict(samples: Sequence[MarginSample], value: float, *, gain: bool = True) -> Prediction | None:
    """The margin at ``value`` from the tunings measured so far.

    Parameters
    ----------
    samples : sequence of MarginSample
        Tunings with a measured margin (at least one).
    value : float
        The next tuning's calibration value (> 0).
    gain : bool
        Gain margin (a slope prior of -1 with one sample) or phase margin (with one sample
        no prediction).
    """
    if value <= 0 or not samples:
        return None
    if len(samples) == 1 and not gain:
        return None
    line = _fit(samples, PRIOR_SLOPE if len(samples) == 1 or (len(samples) == 2 and gain) else None)
    if line is None:
        return None
    margin, sd = line.at(_x(value))
    return Prediction(value, margin, margin - Z95 * sd, margin + Z95 * sd, len(samples))


def critical_value(calibration: str, samples: Sequence[MarginSample]) -> CriticalValue | None:
    """Where the predicted gain margin is 0 dB (None when the fit does not fall with the value)."""
    if not samples:
        return None
    line = _fit(samples, PRIOR_SLOPE if len(samples) <= 2 else None)
    if line is None or line.b >= 0:
        return None
    x_c = -line.a / line.b

    def bound_root(sign: float) -> float | None:
        # solve margin(x) + sign * Z95 * sd(x) = 0 near x_c by bisection over +/- 60 dB
        def f(x: float) -> float:
            m, sd = line.at(x)
            return m + sign * Z95 * sd

        lo_x, hi_x = x_c - 60.0, x_c + 60.0
        if f(lo_x) * f(hi_x) > 0:
            return None
        for _ in range(100):
            mid = 0.5 * (lo_x + hi_x)
            if f(lo_x) * f(mid) <= 0:
                hi_x = mid
            else:
                lo_x = mid
        return 10 ** (0.5 * (lo_x + hi_x) / 20.0)

    return CriticalValue(calibration, 10 ** (x_c / 20.0), bound_root(-1.0), bound_root(+1.0), len(samples))


__all__ = ["CriticalValue", "MarginSample", "Prediction", "critical_value", "predict", "swept_calibration"]
