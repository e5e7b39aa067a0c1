"""The kick before a tuning write: the loop's weakest mode set ringing, so the quiet check
sees at once whether the next tuning lets it grow.

With the oscillator off, a new tuning's unstable mode starts from the noise: on the
throttle model at P = 3.0-3.2 it took up to 5 s of ECU time to rise above it, and the quiet
check passed. Started from a known amplitude instead, it grows (or decays) in plain sight
from the write on. Where it starts matters: the mode a P-gain (or any loop-gain) change
makes unstable is the one nearest the critical point, at the frequency where the measured
``|1 + L(j omega)|`` is smallest (the modulus margin's frequency). So the last excitation
before a tuning write is :data:`KICK_PERIODS` periods of the oscillator at the last
tuning's measured point closest to -1, at the amplitude that point was measured with (the
last tuning was stable there at that level: nothing new is asked of the engine), then the
oscillator stops and the tuning is written at once.

Measured in the sweep's own sequence (``benchmarks/safety_detector.py``, 8 seeds): throttle
P = 2.1 -> 3.0 and -> 3.2, written 0.25 s after the oscillator stopped: tripped 1.15-5.35 s
after the write, one seed missed in 6 s; kicked at the last tuning's point closest to -1:
1.15-1.35 s every seed; no false trip at P = 2.6 (gain margin 0.6 dB) nor on the other
stable cases there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from benchctl.estimation.types import PointEstimate

KICK_PERIODS = 1.0
"""Oscillator periods of the kick: one sets the mode ringing (two gave the same detection
time, with twice the throttle movement at the trip)."""

KICK_SNR = 30.0
"""The kick's amplitude gives Ch this many times the quiet noise line (the detector's quiet
baseline) at the point, at most the point's own amplitude. Lower, a slowly growing mode
(throttle P = 3.0: 0.37/s) is not seen at once (10x: 3 of 8 seeds missed in 6 s); higher,
a fast one has grown further when it trips (loop 1.2 dB past the edge: Ch pp at the trip
7-8x its level on the last stable tuning at 30x, 9-11x at 40x, 12-14x at the point's
amplitude; the issue allows 10x)."""


@dataclass(frozen=True)
class Kick:
    """The excitation that ends a tuning, just before the next one is written.

    Attributes
    ----------
    period_s : float
        Oscillator period, in s (a measured point's).
    amplitude : float
        Oscillator amplitude the point was measured with.
    duration_s : float
        ECU time the kick runs, in s.
    distance : float
        ``|1 + L(j omega)|`` measured there (the smallest of the tuning's points).
    """

    period_s: float
    amplitude: float
    duration_s: float
    distance: float

    def to_dict(self) -> dict[str, float]:
        """``results.json`` form."""
        return {"period_s": self.period_s, "amplitude": self.amplitude, "duration_s": self.duration_s,
                "distance_to_minus_1": self.distance}


def distance_to_critical(gain_db: float, phase_deg: float) -> float:
    """``|1 + L|`` for ``L`` of gain ``gain_db`` and phase ``phase_deg``."""
    gain = 10.0 ** (gain_db / 20.0)
    phase = math.radians(phase_deg)
    return math.hypot(1.0 + gain * math.cos(phase), gain * math.sin(phase))


def choose_kick(points: Sequence[PointEstimate], amplitudes: Sequence[float | None],
                periods: float = KICK_PERIODS, noise_amplitude: float | None = None,
                snr: float = KICK_SNR) -> Kick | None:
    """The kick after a tuning measured at ``points`` (``amplitudes``: each one's, None unknown).

    Parameters
    ----------
    points : sequence of PointEstimate
        The tuning's measured points, in measuring order.
    amplitudes : sequence of float or None
        The oscillator amplitude each point was measured with (same order).
    periods : float
        Oscillator periods the kick lasts.
    noise_amplitude : float, optional
        The quiet noise line of Ch (same unit as Ch); None or not finite: the point's amplitude.
    snr : float
        Ch's forced amplitude at the point, ``amplitude |L| / |1 + L|``, is held at
        ``snr * noise_amplitude`` or below.

    Returns
    -------
    Kick or None
        None when no point has a finite response and a known amplitude, or ``periods`` is 0.
    """
    if periods <= 0.0:
        return None
    candidates = [(distance_to_critical(p.gain_db, p.phase_deg), p, float(a))
                  for p, a in zip(points, amplitudes, strict=False)
                  if a is not None and a > 0.0 and math.isfinite(p.gain_db) and math.isfinite(p.phase_deg)
                  and p.period_s > 0.0]
    if not candidates:
        return None
    distance, point, amplitude = min(candidates, key=lambda c: c[0])
    if noise_amplitude is not None and math.isfinite(noise_amplitude) and noise_amplitude > 0.0:
        closed_loop = 10.0 ** (point.gain_db / 20.0) / max(distance, 1e-9)  # |L / (1 + L)|: Ch per oscillator unit
        amplitude = min(amplitude, snr * noise_amplitude / closed_loop)
    period_s = float(point.period_s)
    return Kick(period_s=period_s, amplitude=amplitude, duration_s=periods * period_s, distance=distance)
