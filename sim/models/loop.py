"""A generic open loop with a known answer: ``L(s) = K num(s)/den(s) exp(-s delay)``.

In the loop, ``Ch = -L * Hw`` and (with the oscillator) ``Hw = Ch + osc``. The
rational part is discretised at the loop task period ``T`` with a zero-order
hold on Hw (held from one loop task to the next, as the ECU holds it) and Ch
sampled at the tasks; the delay is split into ``d`` whole samples and a
fractional part ``tau = delay - d T`` in ``[0, T)``, and the fractional part is
discretised *exactly* for a ZOH input (the modified z-transform)::

    x[k+1] = Phi x[k] + Gamma0 u[k] + Gamma1 u[k-1]
    Phi    = exp(A T)
    Gamma0 = int_0^{T - tau} exp(A s) ds B
    Gamma1 = exp(A (T - tau)) int_0^{tau} exp(A s) ds B
    y[k]   = C x[k]

with ``u[k] = Hw[k - d]`` from a delay line, so the sampled response of this
model equals the sampled response of the continuous ``L(s)`` with a ZOH input,
for any delay. ``K`` is the calibration named by ``gain_calibration`` (default
``loop_gain``, boot value 1.0) and scales the output, so a change takes effect
at the next loop task. The 1 ms task does nothing. There is no nonlinearity;
the only noise is the ECU's noise on the reported Hw and Ch.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import linalg, signal

from sim.config import SimConfig
from sim.memory import SymbolSpec
from sim.models.base import DelayLine, PlantModel


@dataclass(frozen=True)
class ZohDelaySystem:
    """Exact ZOH discretisation of a strictly proper ``num/den`` with an input delay.

    Attributes are plain nested lists (fast per-sample arithmetic in Python).
    """

    phi: tuple[tuple[float, ...], ...]
    gamma0: tuple[float, ...]
    gamma1: tuple[float, ...]
    c: tuple[float, ...]
    whole_delay_samples: int

    @property
    def order(self) -> int:
        """Number of states of the rational part."""
        return len(self.gamma0)


def _integral_expm(a: np.ndarray, b: np.ndarray, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``exp(A t)`` and ``int_0^t exp(A s) ds B`` (Van Loan block exponential)."""
    n = a.shape[0]
    block = np.zeros((n + 1, n + 1))
    block[:n, :n] = a * t_s
    block[:n, n] = b[:, 0] * t_s
    e = linalg.expm(block)
    return e[:n, :n], e[:n, n : n + 1]


def discretise_zoh_delay(
    num: Sequence[float], den: Sequence[float], delay_s: float, period_s: float
) -> ZohDelaySystem:
    """Discretise ``num(s)/den(s) exp(-s delay_s)`` exactly for a ZOH input.

    Parameters
    ----------
    num, den : sequence of float
        Polynomial coefficients, descending powers of s; strictly proper.
    delay_s : float
        Input delay (>= 0).
    period_s : float
        Sample period.

    Returns
    -------
    ZohDelaySystem
    """
    a, b, c, d = signal.tf2ss(np.asarray(num, float), np.asarray(den, float))
    if np.any(np.abs(d) > 0.0):
        raise ValueError("num/den must be strictly proper")
    whole = int(math.floor(delay_s / period_s + 1e-12))
    tau = delay_s - whole * period_s
    if tau < 1e-12 * period_s:
        tau = 0.0
    phi, _ = _integral_expm(a, b, period_s)
    e_rest, int_rest = _integral_expm(a, b, period_s - tau)
    _, int_tau = _integral_expm(a, b, tau)
    gamma0 = int_rest
    gamma1 = e_rest @ int_tau
    return ZohDelaySystem(
        phi=tuple(tuple(float(v) for v in row) for row in phi),
        gamma0=tuple(float(v) for v in gamma0[:, 0]),
        gamma1=tuple(float(v) for v in gamma1[:, 0]),
        c=tuple(float(v) for v in c[0]),
        whole_delay_samples=whole,
    )


class LoopModel(PlantModel):
    """The generic loop ``L(s)`` (see the module docstring)."""

    signal_unit = "-"
    signal_limits = (-1.0e4, 1.0e4)

    def __init__(
        self, config: SimConfig, *, linear: bool = False, rng: random.Random | None = None
    ) -> None:
        super().__init__(config, linear=linear, rng=rng)
        params = config.loop
        self.system = discretise_zoh_delay(params.num, params.den, params.delay_s, config.task_period_s)
        self._gain_name = config.gain_calibration
        self.gain = 1.0
        self._x = [0.0] * self.system.order
        self._u_prev = 0.0
        self._delay = DelayLine(self.system.whole_delay_samples)
        self._delay.delay = self.system.whole_delay_samples
        self._pending_hw = 0.0

    @classmethod
    def symbol_specs(cls, config: SimConfig) -> list[SymbolSpec]:
        return [
            SymbolSpec(
                config.gain_calibration,
                "F32",
                "calibration",
                initial=1.0,
                unit="-",
                lower=0.0,
                upper=100.0,
                description="Loop gain K of the generic loop model L(s)",
            )
        ]

    def apply_calibration(self, values: Mapping[str, float]) -> None:
        self.gain = float(values[self._gain_name])

    @property
    def hw_operating_point(self) -> float:
        return 0.0

    def fast_task(self, hw: float) -> None:
        self._pending_hw = hw

    def fast_ticks(self, hw: float, count: int) -> None:
        if count > 0:
            self._pending_hw = hw

    def loop_task(self) -> float:
        # advance the state over the period that just ended, with Hw held over it
        u = self._delay.push(self._pending_hw)
        sys_, x, u_prev = self.system, self._x, self._u_prev
        new = []
        for row, g0, g1 in zip(sys_.phi, sys_.gamma0, sys_.gamma1):
            acc = g0 * u + g1 * u_prev
            for coef, xi in zip(row, x):
                acc += coef * xi
            new.append(acc)
        self._x = new
        self._u_prev = u
        y = 0.0
        for ci, xi in zip(self.system.c, self._x):
            y += ci * xi
        return -self.gain * y

    def get_state(self) -> list[float]:
        return [*self._x, self._u_prev, *self._delay.get_state()]

    def set_state(self, state: Sequence[float]) -> None:
        n = self.system.order
        d = self.system.whole_delay_samples
        self._x = [float(v) for v in state[:n]]
        self._u_prev = float(state[n])
        self._delay.set_state(state[n + 1 : n + 1 + d])
