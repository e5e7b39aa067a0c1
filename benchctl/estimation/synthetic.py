"""Synthetic closed-loop data with a known loop, for tests, benchmarks and examples.

The loop is discrete (what an ECU task runs), ``L(z) = B(z^-1) / A(z^-1)`` strictly
proper. The oscillator is superimposed on the controller output and the controller
closes the loop::

    Hw = Ch + osc,    Ch = -L Hw + v    =>    Hw = (osc + v) / (1 + L),  Ch = Hw - osc

``v`` is process noise (it reaches both channels, correlated and coloured by the
loop); white measurement noise can be added to the recorded Hw and Ch on top.
Generation is vectorised over independent trials (rows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import signal


@dataclass(frozen=True)
class DiscreteLoop:
    """A strictly proper discrete loop ``L = B(z^-1) / A(z^-1)``.

    Attributes
    ----------
    b, a : numpy.ndarray
        Coefficients in powers of ``z^-1``; ``b[0] == 0``.
    sample_interval_s : float
        Sample interval in s.
    """

    b: np.ndarray
    a: np.ndarray
    sample_interval_s: float

    @classmethod
    def from_continuous(cls, num, den, sample_interval_s: float, delay_samples: int = 0
                        ) -> DiscreteLoop:
        """Zero-order-hold discretisation of ``num(s)/den(s)`` times ``z^-delay``.

        Parameters
        ----------
        num, den : array_like
            Polynomial coefficients in decreasing powers of ``s`` (strictly proper).
        sample_interval_s : float
            Sample interval in s.
        delay_samples : int
            Extra transport delay in samples.
        """
        numd, dend, _ = signal.cont2discrete((num, den), sample_interval_s, method="zoh")
        b = np.concatenate((np.zeros(delay_samples), np.asarray(numd, float).reshape(-1)))
        return cls(np.trim_zeros(b, "b"), np.asarray(dend, dtype=float), sample_interval_s)

    def response(self, omega_rad_s) -> np.ndarray:
        """``L(e^{j omega Ts})`` at the given frequencies (rad/s)."""
        w = np.atleast_1d(np.asarray(omega_rad_s, dtype=float)) * self.sample_interval_s
        _, h = signal.freqz(self.b, self.a, worN=w)
        return h

    def sensitivity_filter(self) -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` of ``1 / (1 + L) = A / (A + B)`` in powers of ``z^-1``."""
        m = max(self.a.size, self.b.size)
        return self.a, np.pad(self.a, (0, m - self.a.size)) + np.pad(self.b, (0, m - self.b.size))


@dataclass(frozen=True)
class LoopData:
    """Recorded signals, shape ``(n,)`` or ``(trials, n)``.

    Attributes
    ----------
    t_s : numpy.ndarray
        Time in s, shape ``(n,)``.
    hw, ch, osc : numpy.ndarray
        Recorded Hw and Ch (noise included) and the oscillator output.
    period_s : float
        Oscillator period in s.
    """

    t_s: np.ndarray
    hw: np.ndarray
    ch: np.ndarray
    osc: np.ndarray
    period_s: float


def simulate_closed_loop(loop: DiscreteLoop, period_s: float, n_samples: int, *,
                         amplitude: float = 1.0, process_noise_std: float = 0.0,
                         process_noise_tau_s: float | None = None,
                         measurement_noise_std: float = 0.0, trials: int | None = None,
                         rng: np.random.Generator | None = None, start_phase_rad: float = 0.0,
                         offset: float = 0.0) -> LoopData:
    """Simulate the closed loop from rest with the oscillator switched on at ``t = 0``.

    Parameters
    ----------
    loop : DiscreteLoop
        The loop.
    period_s : float
        Oscillator period in s.
    n_samples : int
        Samples per trial.
    amplitude : float
        Oscillator amplitude.
    process_noise_std : float
        Standard deviation of ``v`` (after its filter).
    process_noise_tau_s : float, optional
        ``v`` is white (``None``) or first-order low-pass filtered with this time
        constant.
    measurement_noise_std : float
        White noise added to the recorded Hw and Ch, independently.
    trials : int, optional
        Independent realisations (rows); ``None`` for 1-D arrays.
    rng : numpy.random.Generator, optional
        Random source (default seeded 0).
    start_phase_rad : float
        Phase of the oscillator sine at ``t = 0``.
    offset : float
        Operating point added to both recorded channels.

    Returns
    -------
    LoopData
    """
    rng = np.random.default_rng(0) if rng is None else rng
    shape = (n_samples,) if trials is None else (trials, n_samples)
    ts = loop.sample_interval_s
    t = np.arange(n_samples) * ts
    osc = amplitude * np.sin(2.0 * math.pi * t / period_s + start_phase_rad)
    drive = np.broadcast_to(osc, shape).copy()
    if process_noise_std > 0.0:
        v = rng.standard_normal(shape)
        if process_noise_tau_s is not None:
            k = math.exp(-ts / process_noise_tau_s)
            v = signal.lfilter([1.0 - k], [1.0, -k], v * math.sqrt((1 + k) / (1 - k)), axis=-1)
        drive += process_noise_std * v
    num, den = loop.sensitivity_filter()
    hw = signal.lfilter(num, den, drive, axis=-1)
    ch = hw - osc
    if measurement_noise_std > 0.0:
        hw = hw + measurement_noise_std * rng.standard_normal(shape)
        ch = ch + measurement_noise_std * rng.standard_normal(shape)
    return LoopData(t, hw + offset, ch + offset, osc, period_s)


def sine_pair(response: complex, period_s: float, n_samples: int, sample_interval_s: float,
              *, snr_db: float, trials: int | None = None,
              rng: np.random.Generator | None = None, hw_amplitude: float = 1.0,
              hw_phase_rad: float = 0.3) -> LoopData:
    """Hw and Ch = -L Hw as pure sines plus white noise of a given SNR on each channel.

    Parameters
    ----------
    response : complex
        The loop ``L(j omega)`` to embed.
    period_s : float
        Period in s.
    n_samples : int
        Samples per trial.
    sample_interval_s : float
        Sample interval in s.
    snr_db : float
        Per channel: sine power ``A^2 / 2`` over the noise variance, in dB.
    trials : int, optional
        Independent realisations (rows).
    rng : numpy.random.Generator, optional
        Random source (default seeded 0).
    hw_amplitude, hw_phase_rad : float
        Hw's sine.

    Returns
    -------
    LoopData
        ``osc`` is Hw's noiseless sine.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    shape = (n_samples,) if trials is None else (trials, n_samples)
    t = np.arange(n_samples) * sample_interval_s
    w = 2.0 * math.pi / period_s
    h = hw_amplitude * np.exp(1j * hw_phase_rad)
    c = -response * h
    clean_h = np.abs(h) * np.cos(w * t + np.angle(h))
    clean_c = np.abs(c) * np.cos(w * t + np.angle(c))
    scale = 1.0 / math.sqrt(2.0 * 10.0 ** (snr_db / 10.0))
    hw = clean_h + abs(h) * scale * rng.standard_normal(shape)
    ch = clean_c + abs(c) * scale * rng.standard_normal(shape)
    return LoopData(t, hw, ch, clean_h, period_s)


class StdBound(NamedTuple):
    """Standard deviations of a gain (dB) and a phase (deg)."""

    gain_db: float
    phase_deg: float


def cramer_rao_std(n_samples: int, snr_db: float) -> StdBound:
    """Cramer-Rao bound on the std of ``gain_db`` and ``phase_deg`` for :func:`sine_pair`.

    Per channel ``var(A) >= 2 sigma^2 / N`` and ``var(phi) >= 2 sigma^2 / (N A^2)``
    (sine of known frequency in white noise); for the ratio the two channels add:
    ``var(ln|L|) = var(arg L) = sum 2 sigma^2 / (N A^2) = 2 / (N SNR)``.

    Parameters
    ----------
    n_samples : int
        Samples used.
    snr_db : float
        SNR of each channel in dB.

    Returns
    -------
    StdBound
        Lowest standard deviation of an unbiased estimator of gain (dB), phase (deg).
    """
    var_log = 2.0 / (n_samples * 10.0 ** (snr_db / 10.0))
    return StdBound(20.0 / math.log(10.0) * math.sqrt(var_log), math.degrees(math.sqrt(var_log)))
