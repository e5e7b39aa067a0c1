"""The ramp pre-sweep: the oscillator period swept over the band once, a rough response read from it.

The thesis's first approach (section 4.2.1): instead of the first tuning's coarse pass
(one point per octave, 72 s of bench time at P = 0.2 on the simulated throttle), the
period is written every ``step_s`` along a schedule of constant cycles per octave, from
the band's longest period to its shortest (:class:`RampSchedule`: the period then falls
linearly in time, ``T(t) = T0 - t ln2 / C``, as the thesis's 120 s ramp did), the
oscillator is switched off and a tail recorded. :func:`estimate_ramp` reads ``L(jw)`` as
the ratio of the Fourier transforms of Ch and Hw over the whole record, each referred to
the oscillator's (cross spectra summed over 1/``SMOOTH_PER_OCTAVE`` octave): exact for a
linear loop from rest to rest whatever the ramp rate. A reading at the instantaneous
frequency (a sliding fit) is biased by the loop's transient: 2-9 deg at 1-3 rad/s and up
to 90 deg near a lightly damped -180 deg crossing at 3 cycles per octave, which is the
thesis's finding that one ramp was too fast at the low frequencies
(``benchmarks/presweep.py``). At 3 cycles per octave over 1-35 rad/s (28 s with the tail)
the spectral reading located every crossing of P = 0.2, 1.0, 2.1 within 0.08 octave
there; the planner places its bracket points around them (the coarse pass brackets
within 1 octave only).

The ramp's estimates are :class:`~benchctl.estimation.types.PointEstimate` on a grid of
``GRID_PER_OCTAVE`` points per octave, marked ``estimator="presweep"``, CIs from
:data:`ROUGH_GAIN_DB` / :data:`ROUGH_PHASE_DEG`: what the planner reads as the previous
tuning's response. They are never margins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from benchctl.estimation.types import Interval, PointEstimate
from benchctl.plan.model import PresweepConfig

SMOOTH_PER_OCTAVE = 8.0
"""Cross spectra summed over 1/8 octave around each grid frequency."""
GRID_PER_OCTAVE = 6.0
"""Grid of the rough response, points per octave (the ramp's first and last 1/4 octave left out)."""
ROUGH_GAIN_DB = 1.0
ROUGH_PHASE_DEG = 5.0
"""Half-widths given to the rough estimates (what the benchmark saw at most, rounded up)."""
ESTIMATOR_NAME = "presweep"


@dataclass(frozen=True)
class RampSchedule:
    """The period writes of a ramp from ``lo_rad_s`` to ``hi_rad_s``.

    Attributes
    ----------
    lo_rad_s, hi_rad_s : float
        The band.
    config : PresweepConfig
        Cycles per octave, the time between writes, the tail.
    amplitude : float
        The oscillator amplitude, the same over the whole ramp.
    """

    lo_rad_s: float
    hi_rad_s: float
    config: PresweepConfig
    amplitude: float

    @property
    def duration_s(self) -> float:
        """ECU time from the first period write to the oscillator off."""
        t0, t1 = 2 * math.pi / self.lo_rad_s, 2 * math.pi / self.hi_rad_s
        return (t0 - t1) * self.config.cycles_per_octave / math.log(2.0)

    @property
    def bench_s(self) -> float:
        """The ramp and its tail."""
        return self.duration_s + self.config.tail_s

    def period_at(self, t_s: float) -> float:
        """The period written ``t_s`` after the ramp's start (held ``step_s``: its mid-step value)."""
        t0, t1 = 2 * math.pi / self.lo_rad_s, 2 * math.pi / self.hi_rad_s
        mid = min(t_s + 0.5 * self.config.step_s, self.duration_s)
        return max(t0 - mid * math.log(2.0) / self.config.cycles_per_octave, t1)

    def write_times_s(self) -> tuple[float, ...]:
        """The writes' times from the ramp's start, the first at 0."""
        n = max(int(math.ceil(self.duration_s / self.config.step_s)), 1)
        return tuple(k * self.config.step_s for k in range(n))


@dataclass(frozen=True)
class RampReading:
    """What the ramp measured.

    Attributes
    ----------
    points : tuple of PointEstimate
        The rough response on the grid (``estimator="presweep"``).
    t_start_s, t_end_s : float
        ECU time of the ramp's first write and of its record's end.
    samples : int
        Loop-task samples used.
    """

    points: tuple[PointEstimate, ...]
    t_start_s: float
    t_end_s: float
    samples: int

    def to_dict(self) -> dict:
        """JSON-ready: the rough response (marked rough: never a margin) and its times."""
        return {
            "kind": "ramp pre-sweep (rough response: seeds the placement, never a margin)",
            "t_start_s": self.t_start_s, "t_end_s": self.t_end_s, "samples": self.samples,
            "points": [{"omega_rad_s": p.omega_rad_s, "gain_db": p.gain_db, "phase_deg": p.phase_deg}
                       for p in self.points],
        }


def estimate_ramp(t_s: np.ndarray, hw: np.ndarray, ch: np.ndarray, osc: np.ndarray,
                  period_s: np.ndarray, schedule: RampSchedule) -> RampReading:
    """The rough ``L(jw) = -Ch/Hw`` of a ramp's record (see the module docstring).

    Parameters
    ----------
    t_s, hw, ch, osc, period_s : numpy.ndarray
        The loop task's samples from before the first write (oscillator off) to the tail's
        end: ECU time, Hw, Ch, the oscillator's output and the period in effect.
    schedule : RampSchedule

    Returns
    -------
    RampReading
        No points when the record is too short or the oscillator never ran.
    """
    t = np.asarray(t_s, dtype=float)
    hw, ch, osc = (np.asarray(x, dtype=float) for x in (hw, ch, osc))
    on = np.asarray(period_s, dtype=float) > 0
    good = np.isfinite(t) & np.isfinite(hw) & np.isfinite(ch) & np.isfinite(osc)
    t, hw, ch, osc, on = t[good], hw[good], ch[good], osc[good], on[good]
    if t.size < 16 or not on.any():
        return RampReading((), float(t[0]) if t.size else math.nan, float(t[-1]) if t.size else math.nan, int(t.size))
    first_on = int(np.argmax(on))
    rest = slice(0, first_on) if first_on > 0 else slice(0, 1)
    hw = hw - float(np.mean(hw[rest]))
    ch = ch - float(np.mean(ch[rest]))
    lo, hi = schedule.lo_rad_s * 2 ** 0.25, schedule.hi_rad_s * 2 ** -0.1
    n_grid = max(int(round(math.log2(hi / lo) * GRID_PER_OCTAVE)) + 1, 2)
    grid = np.geomspace(lo, hi, n_grid)
    span_s = float(t[-1] - t[0])
    edge = 2 ** (0.5 / SMOOTH_PER_OCTAVE)
    # the transforms on a log grid dense enough for the record's resolution (2 pi / span)
    n_dense = int(math.ceil(math.log(hi * edge / (lo / edge)) * hi * span_s / math.pi)) + 64
    dense = np.geomspace(lo / edge, hi * edge, min(n_dense, 6000))
    rel = t - t[0]
    points = []
    log_dense = np.log2(dense)
    chunk = 512
    s_ho = np.empty(dense.size, complex)
    s_co = np.empty(dense.size, complex)
    for i in range(0, dense.size, chunk):
        e = np.exp(-1j * np.outer(dense[i:i + chunk], rel))
        o_f = e @ osc
        s_ho[i:i + chunk] = (e @ hw) * np.conj(o_f)
        s_co[i:i + chunk] = (e @ ch) * np.conj(o_f)
    for w in grid:
        sel = np.abs(log_dense - math.log2(w)) <= 0.5 / SMOOTH_PER_OCTAVE
        den = complex(np.sum(s_ho[sel]))
        if not sel.any() or den == 0:
            continue
        value = -complex(np.sum(s_co[sel])) / den
        gain = abs(value)
        if not gain > 0:
            continue
        gain_db = 20 * math.log10(gain)
        phase = math.degrees(math.atan2(value.imag, value.real))
        points.append(PointEstimate(
            period_s=2 * math.pi / float(w), omega_rad_s=float(w), gain=gain, gain_db=gain_db, phase_deg=phase,
            gain_db_ci=Interval(gain_db - ROUGH_GAIN_DB, gain_db + ROUGH_GAIN_DB),
            phase_deg_ci=Interval(phase - ROUGH_PHASE_DEG, phase + ROUGH_PHASE_DEG),
            periods_used=0, samples_used=int(t.size), settled=False,
            t_start_s=float(t[0]), t_end_s=float(t[-1]), reason="ramp pre-sweep (rough)",
            estimator=ESTIMATOR_NAME))
    return RampReading(tuple(points), float(t[first_on]), float(t[-1]), int(t.size))


__all__ = ["ESTIMATOR_NAME", "RampReading", "RampSchedule", "estimate_ramp"]
