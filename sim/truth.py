"""The exact frequency response and margins of the loop the simulated ECU runs.

The ECU runs its loop as a discrete-time system at the loop task period ``T``:
``Hw`` is held from one loop task to the next, the plant and the 1 ms task
advance in 1 ms ticks in between, and ``Ch`` is computed at the next loop task.
Seen from task to task the linear part of a model is therefore a discrete
state-space map over one period::

    x[k+1]  = A x[k] + B hw[k]        (state after loop task k+1)
    ch[k+1] = C x[k] + D hw[k]        (Ch computed by loop task k+1)

:func:`linearise` obtains ``A, B, C, D`` by finite differences of the model's own
step code (``PlantModel.get_state``/``set_state``) on a *linear* copy of the
model (nonlinearities and noise off), which is affine, so the differences are
exact up to rounding. Hence ``Ch/Hw = z^-1 (C (zI - A)^-1 B + D)`` and the loop
``L(e^{jwT}) = -Ch/Hw`` is what a noise-free, nonlinearity-free run of the ECU
produces at the loop task samples, including the sample-and-hold and the 1 ms
sub-steps. With the nonlinearities on, this is the small-signal model with the
non-smooth effects (friction, open/close asymmetry, saturation) left out.

Margins are found on a dense logarithmic grid up to the Nyquist frequency
``pi/T`` and refined with ``brentq``: the gain margin is the smallest over all
-180 deg (mod 360) crossings, the phase margin the smallest over all 0 dB
crossings; the modulus margin is ``min |1 + L|``. ``stable`` means the closed
loop (``hw = ch + osc``) has all poles strictly inside the unit circle.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg, optimize

_DEFAULT_POINTS = 300
_DENSE_POINTS = 2000


@dataclass(frozen=True)
class DiscreteLoop:
    """A loop task's linear step map (see the module docstring).

    Attributes
    ----------
    a, b, c, d : numpy.ndarray
        State-space matrices of one loop period, shapes (n, n), (n, 1), (1, n), (1, 1).
    period_s : float
        Loop task period ``T``.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    period_s: float

    @property
    def order(self) -> int:
        """Number of states."""
        return int(self.a.shape[0])


class LoopEvaluator:
    """Evaluates ``L(e^{jwT})`` fast for many frequencies (complex Schur form).

    Parameters
    ----------
    loop : DiscreteLoop
    """

    def __init__(self, loop: DiscreteLoop) -> None:
        self.period_s = loop.period_s
        self._d = complex(loop.d[0, 0])
        if loop.order == 0:
            self._t = np.zeros((0, 0), complex)
            self._rhs = np.zeros(0, complex)
            self._cz = np.zeros(0, complex)
            return
        t, z = linalg.schur(loop.a.astype(float), output="complex")
        self._t = t
        self._rhs = (z.conj().T @ loop.b.astype(complex))[:, 0]
        self._cz = (loop.c.astype(complex) @ z)[0]

    def __call__(self, omega_rad_s: np.ndarray | Sequence[float] | float) -> np.ndarray:
        """Return ``L`` (complex) at the given angular frequencies."""
        omega = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
        zs = np.exp(1j * omega * self.period_s)
        n = self._t.shape[0]
        y = np.zeros((n, omega.size), complex)
        t, rhs = self._t, self._rhs
        # back substitution of (zI - T) y = rhs, vectorised over the frequencies
        for i in range(n - 1, -1, -1):
            y[i] = (rhs[i] + t[i, i + 1 :] @ y[i + 1 :]) / (zs - t[i, i])
        return -(self._cz @ y + self._d) / zs


def linearise(
    get_state: Callable[[], list[float]],
    set_state: Callable[[Sequence[float]], None],
    step: Callable[[float], float],
    hw_operating_point: float,
    period_s: float,
    perturbation: float = 1e-3,
) -> DiscreteLoop:
    """Linearise a model's one-period step map by central finite differences.

    Parameters
    ----------
    get_state, set_state : callable
        Read and restore the model's complete state (a flat list of floats).
    step : callable
        ``step(hw) -> ch``: run one loop period with ``hw`` held (the fast ticks, then
        the loop task) and return the Ch the loop task computed.
    hw_operating_point : float
        Hw around which to linearise.
    period_s : float
        Loop task period.
    perturbation : float
        Step of the finite differences (scaled by ``max(1, |x|)`` per component).

    Returns
    -------
    DiscreteLoop
    """
    x0 = list(get_state())
    n = len(x0)
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    c = np.zeros((1, n))
    d = np.zeros((1, 1))

    def run(x: list[float], hw: float) -> tuple[np.ndarray, float]:
        set_state(x)
        ch = step(hw)
        return np.asarray(get_state(), float), ch

    for i in range(n + 1):
        h = perturbation * max(1.0, abs(x0[i] if i < n else hw_operating_point))
        plus, minus = list(x0), list(x0)
        hw_plus = hw_minus = hw_operating_point
        if i < n:
            plus[i] += h
            minus[i] -= h
        else:
            hw_plus += h
            hw_minus -= h
        x_plus, ch_plus = run(plus, hw_plus)
        x_minus, ch_minus = run(minus, hw_minus)
        column = (x_plus - x_minus) / (2.0 * h)
        slope = (ch_plus - ch_minus) / (2.0 * h)
        if i < n:
            a[:, i] = column
            c[0, i] = slope
        else:
            b[:, 0] = column
            d[0, 0] = slope
    set_state(x0)
    return DiscreteLoop(a=a, b=b, c=c, d=d, period_s=period_s)


@dataclass(frozen=True)
class Truth:
    """Exact frequency response and margins of ``L = -Ch/Hw``.

    Attributes
    ----------
    omega_rad_s : numpy.ndarray
        Angular frequencies of the response (rad/s).
    gain_db, phase_deg : numpy.ndarray
        ``20 log10 |L|`` and the unwrapped phase of ``L`` (deg); the phase at the
        lowest frequency of the internal grid lies in (-270, 90].
    gm : float
        Gain margin (factor), the smallest over all -180 deg crossings; ``inf`` if none.
    gm_db : float
        ``20 log10 gm``.
    omega_pc_rad_s : float
        Phase-crossover frequency of ``gm`` (NaN if none).
    pm_deg : float
        Phase margin (deg), the smallest over all 0 dB crossings; ``inf`` if none.
    omega_gc_rad_s : float
        Gain-crossover frequency of ``pm`` (NaN if none).
    modulus_margin : float
        ``min |1 + L|`` over ``(0, pi/T]``.
    stable : bool
        The closed loop's poles all lie strictly inside the unit circle.
    spectral_radius : float
        Largest closed-loop pole modulus.
    phase_crossings_rad_s, gain_crossings_rad_s : tuple of float
        All -180 deg (mod 360) and 0 dB crossings, ascending.
    period_s : float
        The loop task period the response belongs to.
    """

    omega_rad_s: np.ndarray
    gain_db: np.ndarray
    phase_deg: np.ndarray
    gm: float
    gm_db: float
    omega_pc_rad_s: float
    pm_deg: float
    omega_gc_rad_s: float
    modulus_margin: float
    stable: bool
    spectral_radius: float
    phase_crossings_rad_s: tuple[float, ...]
    gain_crossings_rad_s: tuple[float, ...]
    period_s: float
    _evaluator: LoopEvaluator = field(repr=False, compare=False)

    def at(self, omega_rad_s: np.ndarray | Sequence[float] | float) -> np.ndarray:
        """``L(e^{jwT})`` (complex) at the given angular frequencies."""
        return self._evaluator(omega_rad_s)

    def to_dict(self) -> dict:
        """The response and margins as plain JSON-ready data (``None`` for inf/NaN)."""

        def clean(value: float) -> float | None:
            return float(value) if math.isfinite(value) else None

        return {
            "points": [
                {"omega_rad_s": float(w), "gain_db": float(g), "phase_deg": float(p)}
                for w, g, p in zip(self.omega_rad_s, self.gain_db, self.phase_deg)
            ],
            "margins": {
                "gm": clean(self.gm),
                "gm_db": clean(self.gm_db),
                "omega_pc_rad_s": clean(self.omega_pc_rad_s),
                "pm_deg": clean(self.pm_deg),
                "omega_gc_rad_s": clean(self.omega_gc_rad_s),
                "modulus_margin": clean(self.modulus_margin),
            },
            "stable": bool(self.stable),
        }


def _phase_near(value: complex | np.ndarray, reference_deg: float | np.ndarray) -> np.ndarray:
    """Phase of ``value`` in degrees on the 360-branch nearest ``reference_deg``."""
    raw = np.degrees(np.angle(value))
    return raw + 360.0 * np.round((reference_deg - raw) / 360.0)


def smallest_margins(phase_crossings: list[tuple[float, float]],
                     gain_crossings: list[tuple[float, float]]) -> tuple[float, float, float, float]:
    """The smallest gain and phase margins of a loop's crossings.

    Parameters
    ----------
    phase_crossings : list of (omega_rad_s, |L|)
        Where the phase crosses -180 + 360 k degrees.
    gain_crossings : list of (omega_rad_s, phase_deg)
        Where |L| crosses 1.

    Returns
    -------
    gm, omega_pc_rad_s, pm_deg, omega_gc_rad_s : float
        Linear gain margin (inf without a crossing) and phase margin (inf), each with the
        frequency it is read at (NaN without one).
    """
    gm, omega_pc = math.inf, math.nan
    for w, mag in phase_crossings:
        if mag > 0.0 and 1.0 / mag < gm:
            gm, omega_pc = 1.0 / mag, w
    pm, omega_gc = math.inf, math.nan
    for w, ph in gain_crossings:
        margin = (ph + 180.0) - 360.0 * round((ph + 180.0) / 360.0)
        if margin < pm:
            pm, omega_gc = margin, w
    return gm, omega_pc, pm, omega_gc


def truth_from_loop(loop: DiscreteLoop, omega_rad_s: Sequence[float] | np.ndarray | None = None) -> Truth:
    """Frequency response and margins of a discrete loop.

    Parameters
    ----------
    loop : DiscreteLoop
        The loop's step map.
    omega_rad_s : array_like, optional
        Frequencies for the response; default a log grid of 300 points from
        0.05 rad/s to just below ``pi/T``.

    Returns
    -------
    Truth
    """
    evaluator = LoopEvaluator(loop)
    nyquist = math.pi / loop.period_s
    if omega_rad_s is None:
        omega = np.logspace(math.log10(0.05), math.log10(0.999 * nyquist), _DEFAULT_POINTS)
    else:
        omega = np.asarray(omega_rad_s, dtype=float).ravel()
        if omega.size and (np.any(omega <= 0.0) or not np.all(np.isfinite(omega))):
            raise ValueError("omega_rad_s must be positive and finite")
    low = min(1e-3, float(omega.min()) / 2.0) if omega.size else 1e-3
    dense = np.logspace(math.log10(low), math.log10(0.99999 * nyquist), _DENSE_POINTS)
    l_dense = evaluator(dense)
    phase_dense = np.degrees(np.unwrap(np.angle(l_dense)))
    shift = 360.0 * math.ceil((phase_dense[0] - 90.0) / 360.0)
    phase_dense = phase_dense - shift  # lowest-frequency phase now in (-270, 90]
    gain_dense = 20.0 * np.log10(np.abs(l_dense))

    def phase_at(w: float, reference: float) -> float:
        return float(_phase_near(evaluator(w)[0], reference))

    def gain_at(w: float) -> float:
        return float(20.0 * np.log10(np.abs(evaluator(w)[0])))

    # phase crossings of -180 + 360 m
    pc: list[tuple[float, float]] = []  # (omega, |L|)
    levels = np.floor((phase_dense + 180.0) / 360.0)
    for i in np.nonzero(np.diff(levels))[0]:
        level = -180.0 + 360.0 * max(levels[i], levels[i + 1])
        ref = 0.5 * (phase_dense[i] + phase_dense[i + 1])
        w = optimize.brentq(lambda v, r=ref, lv=level: phase_at(v, r) - lv, dense[i], dense[i + 1], xtol=1e-12, rtol=1e-12)
        pc.append((w, float(abs(evaluator(w)[0]))))
    # a real negative L at exactly pi/T (e.g. odd whole-sample delays) is a crossing too
    l_nyquist = complex(evaluator(nyquist)[0])
    phase_nyquist = float(_phase_near(l_nyquist, float(phase_dense[-1])))
    if abs(l_nyquist.imag) <= 1e-12 * max(abs(l_nyquist), 1e-300) and l_nyquist.real < 0.0:
        if not pc or pc[-1][0] < dense[-1]:
            pc.append((nyquist, abs(l_nyquist)))
    del phase_nyquist
    # gain crossings of 0 dB
    gc: list[tuple[float, float]] = []  # (omega, phase)
    sign = np.sign(gain_dense)
    for i in np.nonzero(np.diff(sign))[0]:
        if gain_dense[i] == 0.0:
            w = float(dense[i])
        else:
            w = optimize.brentq(gain_at, dense[i], dense[i + 1], xtol=1e-12, rtol=1e-12)
        gc.append((w, phase_at(w, float(phase_dense[i]))))

    gm, omega_pc, pm, omega_gc = smallest_margins(pc, gc)
    distance = np.abs(1.0 + l_dense)
    i_min = int(np.argmin(distance))
    lo, hi = dense[max(i_min - 1, 0)], dense[min(i_min + 1, dense.size - 1)]
    modulus = float(distance[i_min])
    if hi > lo:
        res = optimize.minimize_scalar(
            lambda v: float(abs(1.0 + evaluator(v)[0])), bounds=(lo, hi), method="bounded"
        )
        modulus = min(modulus, float(res.fun))

    l_out = evaluator(omega)
    phase_ref = np.interp(np.log(omega), np.log(dense), phase_dense) if omega.size else omega
    a_cl = np.block([[loop.a, loop.b], [loop.c, loop.d]])
    radius = float(np.max(np.abs(np.linalg.eigvals(a_cl)))) if a_cl.size else 0.0
    return Truth(
        omega_rad_s=omega,
        gain_db=20.0 * np.log10(np.abs(l_out)),
        phase_deg=_phase_near(l_out, phase_ref) if omega.size else omega,
        gm=gm,
        gm_db=20.0 * math.log10(gm) if math.isfinite(gm) else math.inf,
        omega_pc_rad_s=omega_pc,
        pm_deg=pm,
        omega_gc_rad_s=omega_gc,
        modulus_margin=modulus,
        stable=radius < 1.0,
        spectral_radius=radius,
        phase_crossings_rad_s=tuple(sorted(w for w, _ in pc)),
        gain_crossings_rad_s=tuple(sorted(w for w, _ in gc)),
        period_s=loop.period_s,
        _evaluator=evaluator,
    )
