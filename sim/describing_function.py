"""The describing-function truth: the nonlinear loop's response at the oscillator's amplitude.

:mod:`sim.truth` linearises the loop: exact for small signals, but near the edge the
throttle model's nonlinearities (spring preload and limp-home dead band, Coulomb
friction, open/close asymmetry, saturation) move the response a 1 % oscillator sees.
What a sweep measures there is the loop's *describing function* at its amplitude:
with the oscillator running at ``omega`` and amplitude ``A`` and the loop in periodic
steady state, the fundamentals of Hw and Ch give ``N(omega, A) = -Ch_1 / Hw_1``.

:func:`df_response` computes it the way the ECU runs: the plant model (noise off, its
nonlinearities as configured) is stepped tick by tick with the 1 ms and loop tasks,
``Hw = Ch + A sin(phi)`` with the oscillator's phase advance, from the equilibrium.
Each frequency starts from the *linearised* loop's periodic steady state at that
frequency (the phasor solution of the closed-loop step map of :mod:`sim.truth`, added
to the model's equilibrium state), so only the nonlinear part of the transient is
left to decay. After every ``window`` (whole periods, at least ``MIN_WINDOW_S``) the
fundamentals of Hw and Ch are fitted by least squares (offset, sine, cosine at
``omega``, the sweep's default estimator); the response is taken when two windows in
a row agree within ``tolerance`` (relative), else after ``max_time_s`` (``converged``
False; the response is then the average over the later half of the windows: near the
edge friction can leave a slow beat instead of a periodic state). On a linear model the first two windows agree at once.

:class:`DescribingFunction` caches responses by frequency.
:func:`describing_function_truth` evaluates it at the frequencies asked, finds every
-180 deg and 0 dB crossing between them and refines it (Brent's method on the cached
evaluator), and returns a :class:`~sim.truth.Truth` like the linear one: gain margin,
phase margin, modulus margin (on the frequencies evaluated). ``stable`` and
``spectral_radius`` are the linearised loop's.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy import optimize

from sim.config import SimConfig
from sim.models import model_class
from sim.models.base import PlantModel
from sim.truth import DiscreteLoop, Truth, smallest_margins

TWO_PI = 2.0 * math.pi
MIN_WINDOW_S = 1.0
DEFAULT_TOLERANCE = 2e-4  # relative change of N between two windows: ~0.002 dB, ~0.01 deg
DEFAULT_MAX_TIME_S = 60.0
MIN_WARMUP_S = 1.0  # always run this long before the first window counts
REFINE_XTOL_REL = 5e-4  # crossing frequencies to 0.05 %: margins to ~0.01 dB / 0.05 deg
GRID_POINTS = 10  # extra log-spaced frequencies between the lowest and highest asked, for crossings and the plot


@dataclass(frozen=True)
class DfResponse:
    """The describing function at one frequency.

    Attributes
    ----------
    omega_rad_s : float
    response : complex
        ``N = -Ch_1 / Hw_1``.
    sim_time_s : float
        Simulated time it took to converge.
    converged : bool
        Two windows agreed within the tolerance before ``max_time_s``.
    """

    omega_rad_s: float
    response: complex
    sim_time_s: float
    converged: bool


def _fundamental(values: np.ndarray, omega_t: np.ndarray) -> complex:
    """The complex amplitude ``c`` of the least-squares fit ``offset + Re(c e^{j omega t})``."""
    design = np.column_stack((np.ones_like(omega_t), np.cos(omega_t), np.sin(omega_t)))
    coef, *_ = np.linalg.lstsq(design, values, rcond=None)
    return complex(coef[1], -coef[2])


class DescribingFunction:
    """The loop's describing function at one amplitude and calibration, cached per frequency.

    Parameters
    ----------
    config : SimConfig
        The simulator configuration (its noise is switched off here).
    calibration : mapping
        Calibration values the model uses (``SimulatedEcu.calibration_values()``).
    amplitude : float
        Oscillator amplitude (signal units, % for the throttle model).
    tolerance : float
        Relative agreement of two consecutive windows that ends a frequency.
    max_time_s : float
        Most simulated time per frequency.
    loop : DiscreteLoop, optional
        The linearised loop of this calibration (``SimulatedEcu.linear_loop()``), for
        the warm start; computed when not given.

    Raises
    ------
    ValueError
        If ``amplitude`` is not positive.
    """

    def __init__(self, config: SimConfig, calibration: Mapping[str, float], amplitude: float, *,
                 tolerance: float = DEFAULT_TOLERANCE, max_time_s: float = DEFAULT_MAX_TIME_S,
                 loop: DiscreteLoop | None = None) -> None:
        if not amplitude > 0.0:
            raise ValueError(f"amplitude must be > 0, not {amplitude}")
        self.config = replace(config, noise=replace(config.noise, scale=0.0))
        self.calibration = dict(calibration)
        self.amplitude = float(amplitude)
        self.tolerance = tolerance
        self.max_time_s = max_time_s
        self.period_s = config.task_period_s
        self._ticks = config.ticks_per_task
        self._cache: dict[float, DfResponse] = {}
        if loop is None:
            from sim.ecu import SimulatedEcu

            ecu = SimulatedEcu(self.config)
            for name, value in self.calibration.items():
                if name in ecu.memory:
                    ecu.memory.set(name, value)
            loop = ecu.linear_loop()
        self._loop = loop
        self.sim_time_s = 0.0  # total simulated time spent (diagnostics)

    # -- evaluation -------------------------------------------------------------------
    def __call__(self, omega_rad_s: Sequence[float] | np.ndarray | float) -> np.ndarray:
        """``N`` (complex) at the given angular frequencies."""
        omegas = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
        return np.array([self.response(float(w)).response for w in omegas], dtype=complex)

    def response(self, omega_rad_s: float) -> DfResponse:
        """The describing function at one frequency (computed once, then cached)."""
        cached = self._cache.get(omega_rad_s)
        if cached is not None:
            return cached
        nyquist = math.pi / self.period_s
        if not 0.0 < omega_rad_s < nyquist:
            raise ValueError(f"omega must be in (0, {nyquist:g}) rad/s, not {omega_rad_s}")
        model, hw = self._start(omega_rad_s)
        result = self._run(model, hw, omega_rad_s)
        self._cache[omega_rad_s] = result
        return result

    def _fresh_model(self) -> PlantModel:
        model = model_class(self.config.model)(self.config)
        model.apply_calibration(self.calibration)
        return model

    def _start(self, omega: float) -> tuple[PlantModel, float]:
        """A model in the linearised loop's periodic steady state, one task before phase 0.

        Closed loop ``s[k+1] = M s[k] + N osc[k]`` with ``s = [x; ch]``, ``M = [[A, B], [C, D]]``,
        ``N = [B; D]`` (``hw[k] = ch[k] + osc[k]``) and ``osc[k] = Im(A e^{j omega k T})``:
        ``s[k] = Re(S e^{j omega k T})`` with ``(z I - M) S = -j A N``, ``z = e^{j omega T}``.
        """
        model = self._fresh_model()
        hw0 = model.hw_operating_point
        loop = self._loop
        n = loop.order
        x0 = model.get_state()
        if n == 0 or len(x0) != n:
            return model, hw0
        m = np.block([[loop.a, loop.b], [loop.c, loop.d]])
        forcing = np.concatenate([loop.b[:, 0], loop.d[:, 0]]).astype(complex) * (-1j * self.amplitude)
        z = np.exp(1j * omega * self.period_s)
        phasor = np.linalg.solve(z * np.eye(n + 1) - m, forcing)
        before = (phasor / z).real  # one task before phase 0
        model.set_state([x + dx for x, dx in zip(x0, before[:n])])
        ch = hw0 + before[n]
        return model, ch + self.amplitude * math.sin(-omega * self.period_s)

    def _run(self, model: PlantModel, hw: float, omega: float) -> DfResponse:
        phase = 0.0
        task_s, ticks, amplitude = self.period_s, self._ticks, self.amplitude
        step = omega * task_s
        samples_per_period = TWO_PI / step
        periods = max(1, math.ceil(MIN_WINDOW_S / (samples_per_period * task_s)))
        window = max(3, round(periods * samples_per_period))
        warmup = math.ceil(MIN_WARMUP_S / task_s)
        limit = math.ceil(self.max_time_s / task_s)
        fast_ticks, loop_task = model.fast_ticks, model.loop_task  # fast_ticks: bit for bit ticks x fast_task
        sin = math.sin
        hws = np.empty(window)
        chs = np.empty(window)
        phases = np.empty(window)
        previous: complex | None = None
        sums: list[tuple[complex, complex]] = []
        done = 0
        converged = False
        estimate = complex(math.nan, math.nan)
        while done < limit:
            for k in range(window):
                fast_ticks(hw, ticks)
                ch = loop_task()
                phases[k] = phase
                hw = ch + amplitude * sin(phase)
                phase += step
                if phase >= TWO_PI:
                    phase -= TWO_PI
                hws[k] = hw
                chs[k] = ch
            done += window
            if done < warmup:
                continue
            ch1, hw1 = _fundamental(chs, phases), _fundamental(hws, phases)
            sums.append((ch1, hw1))
            estimate = -ch1 / hw1
            if previous is not None and abs(estimate - previous) <= self.tolerance * abs(estimate):
                converged = True
                break
            previous = estimate
        if not converged and sums:  # no periodic steady state (e.g. a slow beat): average the later half
            later = sums[len(sums) // 2:]
            estimate = -sum(c for c, _ in later) / sum(h for _, h in later)
        sim_s = done * task_s
        self.sim_time_s += sim_s
        return DfResponse(omega, complex(estimate), sim_s, converged)


# -- the truth ---------------------------------------------------------------------------


def _phase_deg(values: np.ndarray, reference_deg: float) -> np.ndarray:
    phase = np.degrees(np.unwrap(np.angle(values)))
    if phase.size:
        phase = phase + 360.0 * np.round((reference_deg - phase[0]) / 360.0)
    return phase


def _near(value: complex, reference_deg: float) -> float:
    raw = math.degrees(math.atan2(value.imag, value.real))
    return raw + 360.0 * round((reference_deg - raw) / 360.0)


def describing_function_truth(
    config: SimConfig,
    calibration: Mapping[str, float],
    amplitude: float,
    omega_rad_s: Sequence[float] | np.ndarray,
    *,
    linear: Truth | None = None,
    evaluator: DescribingFunction | Callable[[Any], np.ndarray] | None = None,
) -> Truth:
    """Frequency response and margins of the nonlinear loop at oscillator amplitude ``amplitude``.

    Parameters
    ----------
    config : SimConfig
        The simulator configuration.
    calibration : mapping
        Calibration values in effect (``SimulatedEcu.calibration_values()``).
    amplitude : float
        The oscillator amplitude the sweep uses.
    omega_rad_s : array_like
        Frequencies to report (e.g. the plan's); crossings are searched between the
        lowest and the highest of them, on these plus ``GRID_POINTS`` log-spaced ones.
    linear : Truth, optional
        The linear truth of the same calibration: its ``stable`` and
        ``spectral_radius`` are taken over, and its phase at the lowest frequency picks
        the phase branch. Computed when not given.
    evaluator : DescribingFunction, optional
        A cache to reuse (same config, calibration and amplitude), or any evaluator of
        ``N`` at an array of frequencies, such as
        :class:`sim.df_schedule.ScheduledDescribingFunction` (an amplitude per frequency;
        ``amplitude`` is then unused).

    Returns
    -------
    Truth
        ``omega_rad_s`` are the frequencies asked (ascending); margins ``inf``/NaN
        where no crossing lies between the lowest and highest of them.
    """
    omegas = np.unique(np.asarray(omega_rad_s, dtype=float).ravel())
    if omegas.size == 0 or np.any(omegas <= 0.0) or not np.all(np.isfinite(omegas)):
        raise ValueError("omega_rad_s must be positive and finite, at least one")
    from sim.ecu import SimulatedEcu

    ecu = SimulatedEcu(config)
    for name, value in calibration.items():
        if name in ecu.memory:
            ecu.memory.set(name, value)
    df = evaluator or DescribingFunction(config, calibration, amplitude, loop=ecu.linear_loop())
    if linear is None:
        linear = ecu.truth(omegas)
    grid = omegas
    if omegas.size > 1:
        grid = np.unique(np.concatenate([omegas, np.geomspace(omegas[0], omegas[-1], GRID_POINTS)]))
    values = df(grid)
    # the phase branch of the linear truth at the lowest frequency
    branch = float(np.interp(np.log(grid[0]), np.log(linear.omega_rad_s), linear.phase_deg))
    phase = _phase_deg(values, _near(complex(linear.at(grid[0])[0]), branch))
    gain_db = 20.0 * np.log10(np.abs(values))
    xtol = REFINE_XTOL_REL * float(grid[0])

    def phase_at(w: float, ref: float) -> float:
        return _near(complex(df(w)[0]), ref)

    pc: list[tuple[float, float]] = []
    levels = np.floor((phase + 180.0) / 360.0)
    for i in np.nonzero(np.diff(levels))[0]:
        level = -180.0 + 360.0 * max(levels[i], levels[i + 1])
        ref = 0.5 * (phase[i] + phase[i + 1])
        w = optimize.brentq(lambda v, r=ref, lv=level: phase_at(v, r) - lv, grid[i], grid[i + 1],
                            xtol=xtol, rtol=REFINE_XTOL_REL)
        pc.append((w, abs(complex(df(w)[0]))))
    gc: list[tuple[float, float]] = []
    for i in np.nonzero(np.diff(np.sign(gain_db)))[0]:
        w = optimize.brentq(lambda v: 20.0 * math.log10(abs(complex(df(v)[0]))), grid[i], grid[i + 1],
                            xtol=xtol, rtol=REFINE_XTOL_REL)
        gc.append((w, phase_at(w, float(phase[i]))))
    gm, omega_pc, pm, omega_gc = smallest_margins(pc, gc)
    out = df(omegas)
    phase_out = np.interp(np.log(omegas), np.log(grid), phase)
    phase_out = np.array([_near(complex(v), float(r)) for v, r in zip(out, phase_out)])
    return Truth(
        omega_rad_s=omegas,
        gain_db=20.0 * np.log10(np.abs(out)),
        phase_deg=phase_out,
        gm=gm,
        gm_db=20.0 * math.log10(gm) if math.isfinite(gm) else math.inf,
        omega_pc_rad_s=omega_pc,
        pm_deg=pm,
        omega_gc_rad_s=omega_gc,
        modulus_margin=float(np.min(np.abs(1.0 + values))),
        stable=linear.stable,
        spectral_radius=linear.spectral_radius,
        phase_crossings_rad_s=tuple(sorted(w for w, _ in pc)),
        gain_crossings_rad_s=tuple(sorted(w for w, _ in gc)),
        period_s=config.task_period_s,
        _evaluator=df,  # type: ignore[arg-type]
    )


__all__ = ["DescribingFunction", "DfResponse", "describing_function_truth"]
