"""The thesis's estimator (section 6 and Appendix A: ``phase_freq``, ``zero_location``).

Faithful to the MATLAB code, on the periods selected:

1. Mean removal of Hw (input ``u``) and Ch (output ``y``) over the selection.
2. Zero-phase first-order filter, ``filtfilt(b=[1-K], a=[1, -K])`` with
   ``K = exp(-Ts / tau)`` (MATLAB's padding: 3 samples, odd reflection). ``Ts`` is the
   recording's nominal sample interval (the thesis hard-coded 0.01 s).
3. Zero crossings (sign change between two samples) located by linear interpolation
   (a sample exactly at zero is stepped over rather than missed, see
   :func:`zero_crossings`).
4. Period from the reference's crossings two apart, ``ref(i+2) - ref(i)``; the
   reference is the oscillator output when given (not mean-removed, as in the code),
   otherwise the mean-removed Hw.
5. Phase of each crossing pair ``(180/pi) * (2 pi / period) * (t_u - t_y) + 180``
   (the +180 is the loop sign of ``L = -Ch/Hw``); crossings are paired by index, as in
   the code, after skipping the output's initial crossings so that the first pair has
   the same direction and the nearest times (the thesis's "skips the initial unwanted
   crossings from the output"). The point's phase is the mean over the crossings.
6. Gain: ``sum |y| / sum |u|`` (the absolute value method), on the filtered signals
   (``filter_amplitude=True``, section 6.2.3 and 7.1.3) or on the mean-removed raw
   signals as ``phase_freq`` does (``filter_amplitude=False``).

A gap in time splits the data into runs that are filtered and searched for crossings
separately; no crossing is ever interpolated across a gap.

Not in the thesis, added so the estimator fits the common interface: confidence
intervals from the scatter of per-period values (per-period gain ratio and mean
crossing phase; t quantile, ``K - 1`` degrees of freedom), and per-period responses
for the settling test.

``filtfilt`` is not causal: :meth:`ThesisEstimator.estimate` re-processes the whole
buffered segment each time it is called (O(n) per call). :meth:`~ThesisEstimator.feed`
only buffers, O(1) per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal, special

from benchctl.errors import EstimationError
from benchctl.estimation.base import Block, SineEstimator
from benchctl.estimation.types import Interval, PointEstimate, wrap_deg

_PADLEN = 3  # MATLAB filtfilt: 3 * (max(len(a), len(b)) - 1)
_DB_PER_NEPER = 20.0 / math.log(10.0)


@dataclass(frozen=True)
class ZeroCrossings:
    """Zero crossings of one signal: times (s) and directions (+1 rising, -1 falling)."""

    t_s: np.ndarray
    direction: np.ndarray


def zero_phase_filter(x: np.ndarray, sample_interval_s: float, tau_s: float) -> np.ndarray:
    """The thesis's ``filtfilt(1-K, [1 -K], x)`` with ``K = exp(-Ts / tau)``.

    Parameters
    ----------
    x : numpy.ndarray
        Signal (more than 3 samples).
    sample_interval_s : float
        ``Ts`` in s.
    tau_s : float
        Filter time constant in s.

    Returns
    -------
    numpy.ndarray
        The filtered signal, same length, zero phase.
    """
    k = math.exp(-sample_interval_s / tau_s)
    return signal.filtfilt([1.0 - k], [1.0, -k], x, padtype="odd", padlen=_PADLEN)


def zero_crossings(t_s: np.ndarray, x: np.ndarray) -> ZeroCrossings:
    """Sign changes of ``x`` located by linear interpolation (``zero_location``).

    As the thesis: a crossing lies between two samples of opposite sign, at the zero of
    the straight line through them. Unlike the thesis's strict test
    ``x(i-1) * x(i) < 0``, samples exactly at zero are stepped over (the line runs
    between the nonzero samples around them): a sine whose period is an even number of
    samples has exact zeros, and the strict test would miss every crossing.

    Parameters
    ----------
    t_s, x : numpy.ndarray
        Time (s) and signal, same length.

    Returns
    -------
    ZeroCrossings
        Crossing times and directions, in time order.
    """
    nz = np.flatnonzero(x != 0.0)
    a, b = nz[:-1], nz[1:]
    change = x[a] * x[b] < 0.0
    a, b = a[change], b[change]
    xa, xb = x[a], x[b]
    t = t_s[a] + (t_s[b] - t_s[a]) * xa / (xa - xb)
    return ZeroCrossings(t, np.where(xb > 0.0, 1, -1))


def abs_sum_ratio(u: np.ndarray, y: np.ndarray) -> float:
    """The absolute value method: ``sum |y| / sum |u|``."""
    den = float(np.sum(np.abs(u)))
    return float(np.sum(np.abs(y))) / den if den > 0.0 else math.nan


@dataclass(frozen=True)
class CrossingPhases:
    """Per-crossing results of one run (``phase_freq``'s outputs, plus crossing times).

    Attributes
    ----------
    phase_deg : numpy.ndarray
        ``(180/pi) * omega * (t_u - t_y) + 180`` per crossing pair.
    omega_rad_s : numpy.ndarray
        ``2 pi / (ref(i+2) - ref(i))`` for the same index.
    t_s : numpy.ndarray
        Time of the input's crossing of each pair.
    """

    phase_deg: np.ndarray
    omega_rad_s: np.ndarray
    t_s: np.ndarray


def crossing_phases(u: ZeroCrossings, y: ZeroCrossings, ref: ZeroCrossings) -> CrossingPhases:
    """Pair input and output crossings and turn their time lags into phases.

    Parameters
    ----------
    u, y, ref : ZeroCrossings
        Crossings of the (filtered) input Hw, output Ch and the reference.

    Returns
    -------
    CrossingPhases
        Possibly empty.
    """
    empty = CrossingPhases(np.empty(0), np.empty(0), np.empty(0))
    if u.t_s.size == 0 or y.t_s.size == 0:
        return empty
    same = np.flatnonzero(y.direction == u.direction[0])
    if same.size == 0:
        return empty
    j0 = int(same[np.argmin(np.abs(y.t_s[same] - u.t_s[0]))])
    n = min(u.t_s.size, y.t_s.size - j0, ref.t_s.size - 2)
    if n <= 0:
        return empty
    t_lag = u.t_s[:n] - y.t_s[j0:j0 + n]
    omega = 2.0 * math.pi / (ref.t_s[2:n + 2] - ref.t_s[:n])
    return CrossingPhases(np.degrees(omega * t_lag) + 180.0, omega, u.t_s[:n])


class ThesisEstimator(SineEstimator):
    """The thesis's zero-crossing (phase) and absolute-value (gain) method.

    Parameters
    ----------
    tau_s : float or None
        Time constant of the zero-phase filter in s. The thesis leaves it to the user.
        ``None`` (default) takes ``period / (4 pi)``, a cut-off at twice the oscillator
        frequency: strong enough against noise at every period, and the filter acts on
        both channels alike, so it changes neither the gain ratio nor the phase.
    filter_amplitude : bool
        Compute the gain on the filtered signals (default, thesis text) rather than on
        the mean-removed raw ones (``phase_freq``'s code).
    ci_level : float
        Confidence level of the (added) intervals, default 0.95.
    """

    name = "thesis"

    def __init__(self, *, tau_s: float | None = None, filter_amplitude: bool = True,
                 ci_level: float = 0.95) -> None:
        if tau_s is not None and not tau_s > 0.0:
            raise ValueError(f"tau_s must be positive, not {tau_s!r}")
        if not 0.0 < ci_level < 1.0:
            raise ValueError(f"ci_level must lie in (0, 1), not {ci_level!r}")
        self.tau_s = None if tau_s is None else float(tau_s)
        self.filter_amplitude = bool(filter_amplitude)
        self.ci_level = float(ci_level)
        super().__init__()

    def _reset_state(self) -> None:
        self._blocks: list[Block] = []
        self._cache_key: tuple | None = None
        self._cache: _Processed | None = None

    def _feed_block(self, block: Block) -> None:
        self._blocks.append(block)

    # ------------------------------------------------------------------ processing

    def _known_period_s(self) -> float:
        """The oscillator period (known once a sample was fed, which processing needs)."""
        period_s = self.period_s
        if period_s is None:
            raise EstimationError("no oscillator period yet: nothing was fed")
        return period_s

    def _buffer(self) -> Block:
        if len(self._blocks) > 1:
            b = self._blocks
            osc = None if b[0].osc is None else np.concatenate([x.osc for x in b])
            self._blocks = [Block(np.concatenate([x.t_s for x in b]), np.concatenate([x.hw for x in b]),
                                  np.concatenate([x.ch for x in b]), osc,
                                  np.concatenate([x.period_index for x in b]),
                                  np.concatenate([x.run_start for x in b]))]
        return self._blocks[0]

    def _process(self, first: int, stop: int) -> _Processed | None:
        key = (first, stop, self.samples_seen)
        if key == self._cache_key:
            return self._cache
        self._cache_key, self._cache = key, None
        if not self._blocks:
            return None
        buf = self._buffer()
        lo, hi = np.searchsorted(buf.period_index, [first, stop])
        if hi <= lo:
            return None
        sel = slice(lo, hi)
        t, k = buf.t_s[sel], buf.period_index[sel]
        u = buf.hw[sel] - buf.hw[sel].mean()
        y = buf.ch[sel] - buf.ch[sel].mean()
        ref = u if buf.osc is None else buf.osc[sel]
        starts = np.flatnonzero(buf.run_start[sel])
        bounds = np.concatenate(([0], starts[starts > 0], [t.size]))
        dt = self._nominal_dt_s or (float(np.median(np.diff(t))) if t.size > 1 else 1.0)
        tau = self.tau_s if self.tau_s is not None else self._known_period_s() / (4.0 * math.pi)
        u_amp, y_amp = u.copy(), y.copy()
        phases = []
        for a, b in zip(bounds[:-1], bounds[1:]):
            if b - a <= _PADLEN:
                continue
            uf = zero_phase_filter(u[a:b], dt, tau)
            yf = zero_phase_filter(y[a:b], dt, tau)
            rf = uf if buf.osc is None else zero_phase_filter(ref[a:b], dt, tau)
            if self.filter_amplitude:
                u_amp[a:b], y_amp[a:b] = uf, yf
            tr = t[a:b]
            phases.append(crossing_phases(zero_crossings(tr, uf), zero_crossings(tr, yf),
                                          zero_crossings(tr, rf)))
        phase = np.concatenate([p.phase_deg for p in phases]) if phases else np.empty(0)
        omega = np.concatenate([p.omega_rad_s for p in phases]) if phases else np.empty(0)
        t_cross = np.concatenate([p.t_s for p in phases]) if phases else np.empty(0)
        self._cache = _Processed(t, k, u_amp, y_amp, phase, omega, t_cross, first, stop)
        return self._cache

    def estimate(self, first_period: int = 0, stop_period: int | None = None
                 ) -> PointEstimate | None:
        first = max(int(first_period), 0)
        stop = self._stop(stop_period)
        if stop <= first:
            return None
        proc = self._process(first, stop)
        if proc is None:
            return None
        gain = abs_sum_ratio(proc.u, proc.y)
        gaps = self.gaps_in(first, stop)
        notes = self.data_notes(first, stop)
        if proc.phase_deg.size:
            ref = float(np.median(proc.phase_deg))
            phase_deg = wrap_deg(float(np.mean(_wrap_around(proc.phase_deg, ref))))
            omega = float(np.mean(proc.omega_rad_s))
        else:
            phase_deg, omega = math.nan, 2.0 * math.pi / self._known_period_s()
            notes.append("no usable zero crossings")
        gain_k, phase_k = proc.per_period(ref_deg=phase_deg)
        gain_ci, phase_ci = self._intervals(gain, phase_deg, gain_k, phase_k)
        used = np.unique(proc.k)
        return PointEstimate(
            period_s=2.0 * math.pi / omega, omega_rad_s=omega, gain=gain,
            gain_db=_DB_PER_NEPER * math.log(gain) if gain > 0 else math.nan,
            phase_deg=phase_deg, gain_db_ci=gain_ci, phase_deg_ci=phase_ci,
            periods_used=int(used.size), samples_used=int(proc.t.size), settled=False,
            t_start_s=float(proc.t[0]), t_end_s=float(proc.t[-1]), reason="; ".join(notes),
            gaps=gaps, estimator=self.name,
            ci_method="period scatter" if gain_ci or phase_ci else "", first_period=first)

    def _intervals(self, gain: float, phase_deg: float, gain_k: np.ndarray,
                   phase_k: np.ndarray) -> tuple[Interval | None, Interval | None]:
        p = 0.5 + 0.5 * self.ci_level
        out: list[Interval | None] = []
        with np.errstate(divide="ignore", invalid="ignore"):
            log_gain_k = np.log(gain_k)
        for centre, values, scale in ((math.log(gain) if gain > 0 else math.nan, log_gain_k,
                                       _DB_PER_NEPER), (phase_deg, phase_k, 1.0)):
            values = values[np.isfinite(values)]
            if values.size < 2 or not math.isfinite(centre):
                out.append(None)
                continue
            half = float(special.stdtrit(values.size - 1, p) * np.std(values, ddof=1)
                         / math.sqrt(values.size))
            c = centre * scale
            out.append(Interval(c - half * scale, c + half * scale))
        return out[0], out[1]

    def period_responses(self) -> np.ndarray:
        """``L`` from each complete period alone (per-period gain ratio, mean phase)."""
        complete = self.periods_complete
        result = np.full(complete, np.nan + 0j)
        proc = self._process(0, complete)
        if proc is None:
            return result
        ref = float(np.median(proc.phase_deg)) if proc.phase_deg.size else 0.0
        gain_k, phase_k = proc.per_period(ref_deg=ref)
        n = min(complete, gain_k.size)
        result[:n] = gain_k[:n] * np.exp(1j * np.radians(phase_k[:n]))
        return result


@dataclass(frozen=True)
class _Processed:
    """The selection after mean removal, filtering and crossing search."""

    t: np.ndarray
    k: np.ndarray
    u: np.ndarray
    y: np.ndarray
    phase_deg: np.ndarray
    omega_rad_s: np.ndarray
    t_cross_s: np.ndarray
    first: int
    stop: int

    def per_period(self, ref_deg: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-period gain ratio and mean crossing phase (deg, near ``ref_deg``).

        Indexed by period number ``0 .. stop - 1``; NaN outside the selection and for
        periods without a crossing.
        """
        size = self.stop
        su = np.bincount(self.k, weights=np.abs(self.u), minlength=size)
        sy = np.bincount(self.k, weights=np.abs(self.y), minlength=size)
        with np.errstate(divide="ignore", invalid="ignore"):
            gain = np.where(su > 0, sy / su, np.nan)
        phase = np.full(size, np.nan)
        if self.phase_deg.size and math.isfinite(ref_deg):
            idx = np.clip(np.searchsorted(self.t, self.t_cross_s), 0, self.t.size - 1)
            kc = self.k[idx]
            dev = _wrap_around(self.phase_deg, ref_deg) - ref_deg
            total = np.bincount(kc, weights=dev, minlength=size)
            count = np.bincount(kc, minlength=size)
            with np.errstate(invalid="ignore"):
                phase = np.where(count > 0, ref_deg + total / np.maximum(count, 1), np.nan)
        gain[: self.first] = np.nan
        phase[: self.first] = np.nan
        return gain, phase


def _wrap_around(values_deg: np.ndarray, ref_deg: float) -> np.ndarray:
    """``values`` shifted by multiples of 360 into ``(ref - 180, ref + 180]``."""
    return ref_deg - np.remainder(ref_deg - values_deg + 180.0, 360.0) + 180.0
