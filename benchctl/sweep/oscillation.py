"""Window numerics of the instability detector: what the oscillator does not explain.

One short window of Ch (ECU time) is fitted by least squares with what a stable loop
driven by the oscillator produces there: an offset, a linear drift and a sine at the
oscillator's frequency and its first harmonics (the forced response, nonlinear
distortion included). What is left over is what the oscillator does not explain; its
strongest spectral line (Hann window, zero-padded FFT) gives the amplitude and the
frequency of an unexplained oscillation. A noise-like residual spreads its energy over
all lines, a self-oscillation puts it into one, so the line is far more sensitive than
the residual's RMS (a sine at the noise's standard deviation stands out of 100 samples
by about 14 dB).

Pure numpy, no state: :mod:`benchctl.sweep.instability` keeps the state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WindowAnalysis:
    """What one window of Ch holds.

    Attributes
    ----------
    t_end_s : float
        ECU time of the window's last sample.
    duration_s : float
        Time from its first to its last sample.
    unexplained_amplitude : float
        Amplitude (signal units, zero to peak) of the strongest sinusoid in the residual.
    unexplained_omega_rad_s : float
        Its frequency; NaN when the window is too short to have a band.
    explained_amplitude : float
        Half the swing of the fitted forced response and drift (0 when the oscillator
        is off).
    residual_rms : float
        RMS of the whole residual (noise plus any unexplained oscillation).
    pp : float
        Peak-to-peak of Ch in the window.
    noise_amplitude : float
        The residual's typical line amplitude: the median of its spectrum over the
        searched band, in the same units as ``unexplained_amplitude`` (a noise-like
        residual's strongest line is about 2.5 times this, a clear self-oscillation
        many times).
    """

    t_end_s: float
    duration_s: float
    unexplained_amplitude: float
    unexplained_omega_rad_s: float
    explained_amplitude: float
    residual_rms: float
    pp: float
    noise_amplitude: float = math.nan

    @property
    def line_snr(self) -> float:
        """The strongest line over the residual's typical line (NaN when unknown)."""
        if not self.noise_amplitude > 0.0:
            return math.nan
        return self.unexplained_amplitude / self.noise_amplitude


def analyse_window(
    t_s: np.ndarray,
    ch: np.ndarray,
    omega_rad_s: float | None,
    *,
    harmonics: int = 2,
    min_cycles: float = 1.5,
    pad_factor: int = 4,
    drift_degree: int = 1,
) -> WindowAnalysis:
    """Fit the oscillator's forced response to one window of Ch and analyse the rest.

    Parameters
    ----------
    t_s : ndarray
        ECU time of the samples, s, increasing (at least 8 samples).
    ch : ndarray
        Ch at those times.
    omega_rad_s : float or None
        The oscillator's frequency; ``None`` when it is off.
    harmonics : int
        Harmonics of the oscillator fitted with it (1 = the fundamental only); those at
        or above 0.8 times the Nyquist frequency are left out, and those under half a
        cycle in the window are fitted as a cubic drift instead (a sine and a linear
        drift are nearly collinear there).
    min_cycles : float
        The lowest frequency searched for a line has this many cycles in the window
        (below it, the drift term absorbs the oscillation).
    pad_factor : int
        Zero padding of the FFT, for the line's frequency.
    drift_degree : int
        Degree of the drift polynomial (1: offset and linear drift; 3 also absorbs an
        oscillation under a cycle in the window, which would leak into the band's
        lowest lines).

    Returns
    -------
    WindowAnalysis
    """
    n = len(t_s)
    t0 = float(t_s[0])
    duration = float(t_s[-1]) - t0
    tau = t_s - (t0 + 0.5 * duration)
    dt = duration / (n - 1) if n > 1 else 1.0
    nyquist = math.pi / dt
    x = tau / max(duration, 1e-12)
    columns = [x**k for k in range(max(drift_degree, 1) + 1)]
    if omega_rad_s is not None and omega_rad_s > 0.0:
        for k in range(1, harmonics + 1):
            w = k * omega_rad_s
            if k > 1 and w >= 0.8 * nyquist:
                break
            if w * duration < math.pi:  # under half a cycle: a cubic is the sine, well conditioned
                if len(columns) < 4:
                    columns += [x**k for k in range(len(columns), 4)]
                continue
            phase = w * t_s
            columns += [np.sin(phase), np.cos(phase)]
    design = np.empty((n, len(columns)))
    for j, column in enumerate(columns):
        design[:, j] = column
    coef, *_ = np.linalg.lstsq(design, ch, rcond=None)
    fitted = design @ coef
    residual = ch - fitted
    # half the swing of the fit: bounded by the data, whatever the oscillator's period
    explained = 0.5 * float(fitted.max() - fitted.min()) if omega_rad_s is not None and omega_rad_s > 0.0 else 0.0
    amplitude, omega, noise = _strongest_line(residual, dt, duration, min_cycles, pad_factor)
    return WindowAnalysis(
        t_end_s=float(t_s[-1]),
        duration_s=duration,
        unexplained_amplitude=amplitude,
        unexplained_omega_rad_s=omega,
        explained_amplitude=float(explained),
        residual_rms=float(np.sqrt(np.mean(residual * residual))),
        pp=float(ch.max() - ch.min()),
        noise_amplitude=noise,
    )


_HANN_CACHE: dict[int, tuple[np.ndarray, float]] = {}


def _hann(n: int) -> tuple[np.ndarray, float]:
    cached = _HANN_CACHE.get(n)
    if cached is None:
        w = np.hanning(n + 2)[1:-1]
        cached = (w, float(w.sum()))
        if len(_HANN_CACHE) < 64:
            _HANN_CACHE[n] = cached
    return cached


def _strongest_line(
    residual: np.ndarray, dt: float, duration: float, min_cycles: float, pad_factor: int
) -> tuple[float, float, float]:
    """Amplitude and frequency of the strongest line of ``residual`` above ``min_cycles``,
    and the median line amplitude over that band (the noise floor)."""
    n = len(residual)
    window, gain = _hann(n)
    nfft = 1 << max(int(math.ceil(math.log2(n * pad_factor))), 4)
    spectrum = np.abs(np.fft.rfft(residual * window, nfft))
    size = len(spectrum)
    span = nfft * dt
    lo = _first_line_at(2.0 * math.pi * min_cycles / max(duration, 1e-12), span, size)
    if lo >= size:
        return 0.0, math.nan, math.nan
    band = spectrum[lo:]
    noise = 2.0 * _median(band) / gain
    k = lo + int(band.argmax())
    peak, step = float(spectrum[k]), 0.0
    if lo < k < len(spectrum) - 1 and peak > 0.0:  # parabola through the log-magnitudes
        left, right = math.log(max(spectrum[k - 1], 1e-300)), math.log(max(spectrum[k + 1], 1e-300))
        mid = math.log(peak)
        curvature = left - 2.0 * mid + right
        if curvature < 0.0:
            step = 0.5 * (left - right) / curvature
            peak = math.exp(mid - 0.25 * (left - right) * step)
    d_omega = 2.0 * math.pi / span  # omega[1] - omega[0] of the line frequencies, bit for bit
    return 2.0 * peak / gain, 2.0 * math.pi * k / span + step * d_omega, noise


def _first_line_at(omega_rad_s: float, span_s: float, size: int) -> int:
    """The first of the ``size`` lines ``2 pi i / span_s`` at or above ``omega_rad_s``.

    What ``np.searchsorted(2 pi arange(size) / span_s, omega_rad_s)`` returns (the same
    floating-point line frequencies), without building the array.
    """
    i = min(max(int(math.ceil(omega_rad_s * span_s / (2.0 * math.pi))), 0), size)
    while i > 0 and 2.0 * math.pi * (i - 1) / span_s >= omega_rad_s:
        i -= 1
    while i < size and 2.0 * math.pi * i / span_s < omega_rad_s:
        i += 1
    return i


def _median(values: np.ndarray) -> float:
    """``np.median(values)`` (NaN if one is NaN) by one partition, without its overhead."""
    n = values.size
    half = n // 2
    part = np.partition(values, [half - 1, half, n - 1] if n % 2 == 0 else [half, n - 1])
    if math.isnan(part[-1]):
        return math.nan
    if n % 2:
        return float(part[half])
    return (float(part[half - 1]) + float(part[half])) / 2.0
