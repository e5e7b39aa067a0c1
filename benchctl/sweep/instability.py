"""Instability detector: an oscillation of Ch that the oscillator does not explain.

The sweep feeds every DAQ block, oscillator on or off. In short windows of ECU time
(``window_s``, evaluated every ``hop_s``) Ch is fitted with the forced response a
stable loop gives to the oscillator (offset, drift, the oscillator's frequency and its
harmonics: :func:`benchctl.sweep.oscillation.analyse_window`); the strongest spectral
line of what is left is the *unexplained oscillation*, with its amplitude and frequency.
Its amplitude is compared with a *baseline*:

* learned on the last stable tuning (:meth:`InstabilityDetector.commit_baseline`) at
  the same excitation (oscillator frequency and amplitude, or off), the largest value
  seen there, switch transients included;
* else, at an excitation the last stable tuning did not run, the quiet baseline (the
  oscillator off) plus ``distortion_fraction`` of the fitted forced response (the
  harmonics a nonlinear plant adds that the fit does not remove);
* else (nothing learned yet) the first window after the last excitation change: then
  only growth trips it.

It trips when the ratio to the baseline stays at or above ``ratio_trip`` for
``confirm_s`` and does not decay over that time (``decay_rate_per_s``): a saturated limit
cycle stays, an unstable loop grows, a stable loop's transient after a tuning write, a
period switch or an amplitude step decays. Sooner when it is growing
(``growth_rate_per_s`` over ``growth_span_s``) or at ``ratio_hard`` over three windows
that do not decay.
Neither needs unbounded growth nor a whole oscillator period: the windows are short in
ECU time whatever the oscillator's period.

Limitation: a self-oscillation at the oscillator's own frequency (within about one
FFT line, ``2 pi / window_s``) is indistinguishable from the forced response in a
window; a limit cycle entrained by the oscillator shows up when the oscillator moves
on or stops (the quiet check after every tuning write).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from benchctl.errors import InputError
from benchctl.sweep.instability_results import (
    InstabilityStatus,
    InstabilityTrip,
    QuietResult,
    quiet_verdict,
)
from benchctl.sweep.oscillation import WindowAnalysis, analyse_window

__all__ = [
    "InstabilityConfig",
    "InstabilityDetector",
    "InstabilityStatus",
    "InstabilityTrip",
    "QuietResult",
    "quiet_verdict",
]

_Excitation = tuple[float, float] | None  # (omega rad/s, amplitude) or off


@dataclass(frozen=True)
class InstabilityConfig:
    """Settings of the instability detector (the plan exposes some under ``stop:``).

    Attributes
    ----------
    window_s : float
        Length of the analysis window, ECU time (1.0 s: two to three periods of a
        20-30 rad/s self-oscillation, an FFT line every 6.3 rad/s).
    hop_s : float
        A window is analysed every ``hop_s`` of ECU time (0.1 s: ten FFTs a second).
    min_window_s : float
        After an excitation change the window restarts; it is analysed once it holds
        this much data from after the change (0.5 s).
    switch_latency_s : float
        Data up to this long after an excitation change is not used (the write lands
        at the next loop task, 0.05 s).
    harmonics : int
        Harmonics of the oscillator fitted as forced response (2: the fundamental and
        the second harmonic of an asymmetric throttle).
    ratio_trip : float
        Unexplained amplitude over the baseline that trips when it persists (4.0:
        12 dB, above the spread of a noise-driven resonance's line).
    confirm_s : float
        How long the ratio must persist without decaying (1.0 s).
    decay_rate_per_s : float
        The unexplained amplitude's decay rate over ``confirm_s`` (least-squares slope
        of its logarithm) must be slower than this to trip (0.2/s): the throttle at
        P = 2.6 (GM 0.6 dB) rings down at 0.3/s, P = 3.0 grows at 0.37/s.
    ratio_hard : float
        Ratio that trips after two windows that do not decay, without waiting for
        ``confirm_s`` (8.0, under the 10x growth the sweep allows).
    growth_rate_per_s, growth_span_s : float
        A ratio of ``ratio_trip`` trips without waiting for ``confirm_s`` when the
        unexplained amplitude grew faster than ``growth_rate_per_s`` over the last
        ``growth_span_s`` (0.5/s over 0.4 s), in windows whose first half holds no
        excitation change or tuning write (a window sliding over a step sees a rise
        that is no growth, until the step passes its Hann centre).
    distortion_fraction : float
        Without a baseline at this excitation, this fraction of the fitted forced
        response is allowed as unexplained (0.1).
    min_amplitude : float
        Floor of the baseline, signal units (0: none; a bench with a quantised Ch sets
        its resolution here).
    settle_s : float
        The baseline is learned from windows that end at least this long after an
        excitation change (1.0 s); the switch transient is left to the decay test.
    baseline_quantile : float
        The baseline at an excitation is this quantile of the unexplained amplitudes
        learned there (0.9).
    carry_tau_s : float
        After an excitation change the old forced response rings on as a free
        transient the new fit does not explain, and the new one starts with one; the
        oscillator put them there, so the baseline is raised by the old plus the new
        forced amplitude times ``exp(-age / carry_tau_s)``
        (1.0 s; 0 turns it off). An unstable loop outgrows it, a stable one decays.
    quiet_growth_per_s : float
        With the oscillator off, a line that grows faster than this (least-squares
        slope of its log-amplitude over ``quiet_span_s``) trips whatever its ratio to
        the baseline (0.12/s): nothing drives the loop there, so a stable loop's lines
        hold or decay (the throttle at P = 2.6 rings down at 0.3/s, P = 3.0 grows at
        0.37/s).
    quiet_span_s : float
        The windows of that slope (0.5 s), all after the oscillator stopped and after
        the last tuning write, each with the line at the same frequency (within
        ``quiet_omega_tolerance``) and standing ``quiet_min_snr`` above the noise.
    quiet_min_snr : float
        The line over the window's median line (6: pure noise reaches about 3).
    quiet_snr_margin : float
        The slope must exceed ``quiet_growth_per_s`` by this over ``snr * quiet_span_s``
        (2.0; ``snr`` the smallest over the span): a line's log-amplitude scatters by about
        ``1/snr`` from window to window, so a steady line 14x the noise may seem to grow
        at 0.15/s over 0.5 s.
    quiet_omega_tolerance : float
        Relative spread of the line's frequency over ``quiet_span_s`` (0.15).
    quiet_decay_per_s : float
        With the oscillator off, a line at ``ratio_trip`` times the quiet baseline or
        more for ``confirm_s`` trips unless it decays faster than this (0.02/s): the
        ringing a lightly damped stable loop keeps after the oscillator stops decays
        (0.2-0.3/s at throttle P = 2.6), a limit cycle does not. (With the oscillator
        off the ratio tests of the excited windows give way to these two, and
        ``ratio_hard`` counts against the ringing the oscillator left.)
    quiet_window_s : float
        The quiet growth test's windows have this fixed length (0.6 s: a line from
        15.7 rad/s up, 1.5 cycles), all after the later of the oscillator's stop and
        the last tuning write; a window that grows after a restart would see a rising
        amplitude that is no growth.
    quiet_min_cycles : float
        The quiet windows search lines from this many cycles per window up (1.5; a
        cubic drift absorbs slower content).
    """

    window_s: float = 1.0
    hop_s: float = 0.1
    min_window_s: float = 0.5
    switch_latency_s: float = 0.05
    harmonics: int = 2
    ratio_trip: float = 4.0
    confirm_s: float = 1.0
    decay_rate_per_s: float = 0.2
    ratio_hard: float = 8.0
    growth_rate_per_s: float = 0.5
    growth_span_s: float = 0.4
    distortion_fraction: float = 0.1
    min_amplitude: float = 0.0
    settle_s: float = 1.0
    baseline_quantile: float = 0.9
    carry_tau_s: float = 1.0
    quiet_growth_per_s: float = 0.12
    quiet_span_s: float = 0.5
    quiet_min_snr: float = 6.0
    quiet_snr_margin: float = 2.0
    quiet_omega_tolerance: float = 0.15
    quiet_decay_per_s: float = 0.02
    quiet_window_s: float = 0.6
    quiet_min_cycles: float = 1.5

    def __post_init__(self) -> None:
        checks = (
            ("window_s", self.window_s > 0.0, "must be > 0"),
            ("hop_s", self.hop_s > 0.0, "must be > 0"),
            ("min_window_s", 0.0 < self.min_window_s <= self.window_s, "must be in (0, window_s]"),
            ("switch_latency_s", self.switch_latency_s >= 0.0, "must be >= 0"),
            ("harmonics", self.harmonics >= 1, "must be >= 1"),
            ("ratio_trip", self.ratio_trip > 1.0, "must be > 1"),
            ("confirm_s", self.confirm_s >= 0.0, "must be >= 0"),
            ("decay_rate_per_s", self.decay_rate_per_s >= 0.0, "must be >= 0"),
            ("ratio_hard", self.ratio_hard >= self.ratio_trip, "must be >= ratio_trip"),
            ("growth_rate_per_s", self.growth_rate_per_s > 0.0, "must be > 0"),
            ("growth_span_s", 0.0 < self.growth_span_s <= self.confirm_s, "must be in (0, confirm_s]"),
            ("distortion_fraction", self.distortion_fraction >= 0.0, "must be >= 0"),
            ("min_amplitude", self.min_amplitude >= 0.0, "must be >= 0"),
            ("settle_s", self.settle_s >= 0.0, "must be >= 0"),
            ("baseline_quantile", 0.0 < self.baseline_quantile <= 1.0, "must be in (0, 1]"),
            ("carry_tau_s", self.carry_tau_s >= 0.0, "must be >= 0"),
            ("quiet_growth_per_s", self.quiet_growth_per_s > 0.0, "must be > 0"),
            ("quiet_span_s", self.quiet_span_s >= 2.0 * self.hop_s, "must be >= 2 hop_s"),
            ("quiet_min_snr", self.quiet_min_snr > 0.0, "must be > 0"),
            ("quiet_snr_margin", self.quiet_snr_margin >= 0.0, "must be >= 0"),
            ("quiet_omega_tolerance", 0.0 < self.quiet_omega_tolerance < 1.0, "must be in (0, 1)"),
            ("quiet_decay_per_s", self.quiet_decay_per_s >= 0.0, "must be >= 0"),
            ("quiet_min_cycles", self.quiet_min_cycles >= 1.0, "must be >= 1"),
            ("quiet_window_s", 0.0 < self.quiet_window_s <= self.window_s, "must be in (0, window_s]"),
        )
        for key, ok, text in checks:
            if not ok:
                raise InputError(f"{text}, not {getattr(self, key)!r}", key=f"stop.instability.{key}")


def _key(excitation: _Excitation) -> tuple[float, float] | None:
    if excitation is None:
        return None
    omega, amplitude = excitation
    return (round(omega, 6), round(amplitude, 6))


class InstabilityDetector:
    """Trips on an oscillation of Ch the oscillator does not explain (module docstring).

    Parameters
    ----------
    config : InstabilityConfig
    """

    def __init__(self, config: InstabilityConfig | None = None) -> None:
        self.config = config if config is not None else InstabilityConfig()
        self._t = np.empty(0)
        self._ch = np.empty(0)
        self._excitation: _Excitation = None
        self._segment_start_s = -math.inf
        self._pending_change = False
        self._last_eval_s = -math.inf
        self._history: deque[tuple[float, float, float]] = deque()  # (t, amplitude, ratio)
        self._self_reference = math.nan
        self._carry_amplitude = 0.0
        self._carry_new = False
        self._carry_start_s = -math.inf
        self._inherited = 0.0  # the ringing a quiet check's tuning inherited at its write
        self._ringing = (0.0, 0.0)  # (amplitude, rate 1/s) of the line the quiet stretch ended with
        self._quiet: deque[_QuietWindow] = deque()  # oscillator off, since the last write
        self._baseline: dict[tuple[float, float] | None, float] = {}
        self._quiet_baseline = math.nan
        self._tuning_levels: dict[tuple[float, float] | None, list[tuple[float, float]]] = {}
        self._tuning_t_s: float | None = None
        self._last: WindowAnalysis | None = None
        self._last_ratio = math.nan
        self._last_reference = math.nan
        self._last_source = "none"
        self._max_ratio = 0.0
        self._max_pp = 0.0
        self._omega_at_max: float | None = None
        self.tripped: InstabilityTrip | None = None

    # -- what the sweep tells it ----------------------------------------------------
    def set_excitation(self, omega_rad_s: float | None, amplitude: float, t_s: float | None = None) -> None:
        """The oscillator's new frequency (None or amplitude 0: off) and amplitude.

        Parameters
        ----------
        omega_rad_s : float or None
        amplitude : float
        t_s : float, optional
            ECU time of the write; default the last sample fed.
        """
        new: _Excitation = None
        if omega_rad_s is not None and omega_rad_s > 0.0 and amplitude > 0.0:
            new = (float(omega_rad_s), float(amplitude))
        if _key(new) == _key(self._excitation):
            return
        was_quiet = self._excitation is None
        self._excitation = new
        start = (t_s if t_s is not None else self._last_t()) + self.config.switch_latency_s
        last = self._last
        carry = last.explained_amplitude if last is not None else 0.0  # the forced response rings on
        self._carry_amplitude = carry
        self._inherited = carry if new is None else 0.0  # the oscillator stops: what it leaves rings
        self._ringing = (0.0, 0.0)
        quiet = list(self._quiet)
        if was_quiet and len(quiet) >= 3 and _one_clear_line(quiet, self.config):
            # the oscillator starts on a loop that rings (a clear line): it rings on as it did
            rate = _log_slope([(w.t_s, w.amplitude, 0.0) for w in quiet])
            self._ringing = (quiet[-1].amplitude, min(rate, 0.0))
        self._carry_new = True
        self._carry_start_s = start
        self._restart_segment(start)

    def tuning_written(self, t_s: float) -> None:
        """A new tuning's calibration landed at ECU time ``t_s``: its figures start afresh.

        With the oscillator off (the quiet check) the windows restart at the write: they
        see the new tuning only, and the quiet growth test watches its lines from there.
        """
        self._tuning_t_s = float(t_s)
        if self._excitation is None:
            # what rings at the write (the last window's line, or the forced response the
            # oscillator just left) is the old tuning's: a stable new one does not grow it
            cfg = self.config
            ringing = self._last.unexplained_amplitude if self._last is not None else 0.0
            if cfg.carry_tau_s > 0.0 and self._carry_amplitude > 0.0:
                age = max(float(t_s) - self._carry_start_s, 0.0)
                ringing = max(ringing, self._carry_amplitude * math.exp(-age / cfg.carry_tau_s))
            self._inherited = ringing
            self._restart_segment(float(t_s) + cfg.switch_latency_s)
        self._tuning_levels = {}
        self._max_ratio = 0.0
        self._max_pp = 0.0
        self._omega_at_max = None
        self.tripped = None

    def commit_baseline(self) -> None:
        """The tuning just finished was stable: its levels become the baseline."""
        cfg = self.config
        for key, entries in self._tuning_levels.items():
            settled = [u for age, u in entries if age >= cfg.settle_s] or [u for _, u in entries]
            level = float(np.quantile(settled, cfg.baseline_quantile))
            self._baseline[key] = level
            if key is None:
                self._quiet_baseline = level
        self._tuning_levels = {}

    # -- data -----------------------------------------------------------------------
    def feed(self, t_s: np.ndarray, hw: np.ndarray, ch: np.ndarray) -> InstabilityTrip | None:
        """Feed one DAQ block (ECU time, Hw, Ch); return a trip or None.

        Hw is accepted for the interface (``Hw - Ch`` is the oscillator); the statistic
        is computed on Ch. Non-finite samples are dropped (the NaN watchdog owns them).
        """
        del hw
        t = np.asarray(t_s, dtype=float)
        c = np.asarray(ch, dtype=float)
        if t.size == 0:
            return None
        good = np.isfinite(t) & np.isfinite(c)
        if not good.all():
            t, c = t[good], c[good]
            if t.size == 0:
                return None
        cfg = self.config
        # a window is analysed every hop_s of ECU time, however long the block (a dry
        # run's blocks hold about 0.9 s): keep what the next hop's window needs
        keep_from = min(t[-1], self._last_eval_s + cfg.hop_s) - cfg.window_s - cfg.switch_latency_s
        if self._t.size and self._t[0] < keep_from:
            first = int(np.searchsorted(self._t, keep_from))
            self._t, self._ch = self._t[first:], self._ch[first:]
        self._t = np.concatenate((self._t, t))
        self._ch = np.concatenate((self._ch, c))
        for t_end in t:
            if t_end - self._last_eval_s < cfg.hop_s - 1e-9:
                continue
            trip = self._evaluate(float(t_end))
            if trip is not None:
                return trip
        return None

    def status(self) -> InstabilityStatus:
        """Live figures of the last analysed window."""
        a = self._last
        exc = self._excitation
        return InstabilityStatus(
            t_s=a.t_end_s if a else None,
            ratio=self._last_ratio,
            amplitude=a.unexplained_amplitude if a else math.nan,
            baseline_amplitude=self._last_reference,
            omega_rad_s=_finite_or_none(a.unexplained_omega_rad_s) if a else None,
            explained_amplitude=a.explained_amplitude if a else math.nan,
            ch_pp=a.pp if a else math.nan,
            excitation_omega_rad_s=exc[0] if exc else None,
            baseline_source=self._last_source,
            max_ratio_since_tuning=self._max_ratio,
            max_ch_pp_since_tuning=self._max_pp,
            omega_at_max_rad_s=self._omega_at_max,
        )

    # -- internals ------------------------------------------------------------------
    def _last_t(self) -> float:
        return float(self._t[-1]) if self._t.size else -math.inf

    def _restart_segment(self, start_s: float) -> None:
        self._segment_start_s = start_s
        self._history.clear()
        self._quiet.clear()
        self._self_reference = math.nan

    def _reference(self, a: WindowAnalysis) -> tuple[float, str]:
        level, source = self._baseline_level(a)
        cfg = self.config
        if self._carry_new:  # the new forced response's start-up transient, once
            self._carry_amplitude += a.explained_amplitude
            self._carry_new = False
        if self._carry_amplitude > 0.0 and cfg.carry_tau_s > 0.0:
            age = a.t_end_s - 0.5 * a.duration_s - self._carry_start_s
            level += self._carry_amplitude * math.exp(-max(age, 0.0) / cfg.carry_tau_s)
        if self._excitation is None:
            level = max(level, self._inherited)
        ringing, rate = self._ringing
        if ringing > 0.0:
            age = a.t_end_s - 0.5 * a.duration_s - self._segment_start_s
            level += ringing * math.exp(rate * max(age, 0.0))
        return level, source

    def _baseline_level(self, a: WindowAnalysis) -> tuple[float, str]:
        cfg = self.config
        key = _key(self._excitation)
        learned = self._baseline.get(key)
        if learned is not None:
            return max(learned, cfg.min_amplitude), "tuning"
        if math.isfinite(self._quiet_baseline):
            level = self._quiet_baseline + cfg.distortion_fraction * a.explained_amplitude
            return max(level, cfg.min_amplitude), "quiet"
        if not math.isfinite(self._self_reference):
            self._self_reference = a.unexplained_amplitude
        return max(self._self_reference, cfg.min_amplitude), "self"

    def _evaluate(self, t_end: float) -> InstabilityTrip | None:
        cfg = self.config
        start = max(t_end - cfg.window_s, self._segment_start_s)
        first = int(np.searchsorted(self._t, start - 1e-9))
        last = int(np.searchsorted(self._t, t_end + 1e-9))
        t, ch = self._t[first:last], self._ch[first:last]
        if t.size < 8 or t[-1] - t[0] < cfg.min_window_s - 1e-9:
            return None
        self._last_eval_s = t_end
        omega = self._excitation[0] if self._excitation else None
        a = analyse_window(t, ch, omega, harmonics=cfg.harmonics)
        reference, source = self._reference(a)
        ratio = a.unexplained_amplitude / reference if reference > 0.0 else math.inf
        if a.unexplained_amplitude == 0.0:
            ratio = 0.0
        self._last, self._last_ratio, self._last_reference, self._last_source = a, ratio, reference, source
        key = _key(self._excitation)
        self._tuning_levels.setdefault(key, []).append((t_end - self._segment_start_s, a.unexplained_amplitude))
        self._max_pp = max(self._max_pp, a.pp)
        if ratio > self._max_ratio:
            self._max_ratio = ratio
            self._omega_at_max = _finite_or_none(a.unexplained_omega_rad_s)
        history = self._history
        history.append((t_end, a.unexplained_amplitude, ratio))
        while len(history) > 1 and history[1][0] <= t_end - cfg.confirm_s + 1e-9:
            history.popleft()
        if self._excitation is None:
            self._watch_quiet(t_end)
        if self.tripped is None and self._excitation is None:
            rule = self._quiet_rule()
            if rule is not None:
                self.tripped = self._trip(a, ratio, reference, quiet_rule=rule)
                return self.tripped
        if self.tripped is None and self._judge(ratio):
            self.tripped = self._trip(a, ratio, reference)
            return self.tripped
        return None

    def _judge(self, ratio: float) -> bool:
        cfg = self.config
        history = self._history
        quiet = self._excitation is None
        if ratio >= cfg.ratio_hard and len(history) >= 3:
            recent = list(history)[-3:]
            # oscillator off, nothing drives the loop: only whole windows after the restart
            # (a growing window draws a low line into its band)
            whole = not quiet or recent[0][0] - self._segment_start_s >= cfg.window_s - 1e-9
            return whole and all(r >= cfg.ratio_hard for _, _, r in recent) and _log_slope(recent) >= 0.0
        if quiet:  # oscillator off: the quiet rules judge the rest
            return False
        if ratio >= cfg.ratio_trip and self._growing(history):
            return True
        if history[-1][0] - history[0][0] < cfg.confirm_s - 1e-9:
            return False
        if any(r < cfg.ratio_trip for _, _, r in history):
            return False
        return _log_slope(list(history)) >= -cfg.decay_rate_per_s

    def _growing(self, history: deque[tuple[float, float, float]]) -> bool:
        cfg = self.config
        t_end = history[-1][0]
        span = [h for h in history if h[0] >= t_end - cfg.growth_span_s - 1e-9]
        if len(span) < 3 or span[-1][0] - span[0][0] < cfg.growth_span_s - 1e-9:
            return False
        clean_from = span[0][0] - 0.5 * cfg.window_s  # a step weighs most at the Hann centre
        if self._excitation is None:  # nothing drives the loop: only whole windows after the restart
            clean_from = span[0][0] - cfg.window_s
        if self._segment_start_s > clean_from or (self._tuning_t_s is not None and self._tuning_t_s > clean_from):
            return False
        return _log_slope(span) >= cfg.growth_rate_per_s

    def _watch_quiet(self, t_end: float) -> None:
        """Oscillator off: analyse the last ``quiet_window_s`` for the quiet growth test."""
        cfg = self.config
        start = t_end - cfg.quiet_window_s
        if start < self._segment_start_s - 1e-9:
            return
        first = int(np.searchsorted(self._t, start - 1e-9))
        last = int(np.searchsorted(self._t, t_end + 1e-9))
        t, ch = self._t[first:last], self._ch[first:last]
        if t.size < 8:
            return
        a = analyse_window(t, ch, None, drift_degree=3, min_cycles=cfg.quiet_min_cycles)
        quiet = self._quiet
        quiet.append(_QuietWindow(t_end, a.unexplained_amplitude, a.unexplained_omega_rad_s, a.line_snr))
        keep_s = max(cfg.quiet_span_s, cfg.confirm_s)
        while len(quiet) > 1 and quiet[1].t_s <= t_end - keep_s + 1e-9:
            quiet.popleft()

    def _quiet_rule(self) -> str | None:
        """Oscillator off: ``"growing"`` or ``"persisting"`` when a quiet rule trips."""
        cfg = self.config
        quiet = list(self._quiet)
        if len(quiet) < 3:
            return None
        t_end = quiet[-1].t_s
        span = [w for w in quiet if w.t_s >= t_end - cfg.quiet_span_s - 1e-9]
        if len(span) >= 3 and t_end - span[0].t_s >= cfg.quiet_span_s - 1e-9 and _one_clear_line(span, cfg):
            # a line's log-amplitude scatters by about 1/snr from window to window
            scatter = cfg.quiet_snr_margin / (min(w.snr for w in span) * cfg.quiet_span_s)
            if _log_slope([(w.t_s, w.amplitude, 0.0) for w in span]) >= cfg.quiet_growth_per_s + scatter:
                return "growing"
        if t_end - quiet[0].t_s < cfg.confirm_s - 1e-9 or not math.isfinite(self._quiet_baseline):
            return None
        # the quiet baseline was learned in 1 s windows: a noise line is larger in shorter ones
        floor = max(self._quiet_baseline, cfg.min_amplitude) * math.sqrt(cfg.window_s / cfg.quiet_window_s)
        if floor <= 0.0 or min(w.amplitude for w in quiet) < cfg.ratio_trip * floor:
            return None
        if not _one_clear_line(quiet, cfg):
            return None
        if _log_slope([(w.t_s, w.amplitude, 0.0) for w in quiet]) >= -cfg.quiet_decay_per_s:
            return "persisting"
        return None

    def _trip(self, a: WindowAnalysis, ratio: float, reference: float, *,
              quiet_rule: str | None = None) -> InstabilityTrip:
        exc = self._excitation
        omega = _finite_or_none(a.unexplained_omega_rad_s)
        at = f"at {omega:.3g} rad/s" if omega is not None else "at an unknown frequency"
        base = "its first window" if self._last_source == "self" else "its baseline"
        osc = f"not at the oscillator's {exc[0]:.3g} rad/s" if exc else "with the oscillator off"
        since = None if self._tuning_t_s is None else a.t_end_s - self._tuning_t_s
        if quiet_rule is not None:
            cfg = self.config
            t_end = self._quiet[-1].t_s
            span_s = cfg.quiet_span_s if quiet_rule == "growing" else cfg.confirm_s
            windows = [w for w in self._quiet if w.t_s >= t_end - span_s - 1e-9]
            slope = _log_slope([(w.t_s, w.amplitude, 0.0) for w in windows])
            last = windows[-1]
            at = f"at {last.omega_rad_s:.3g} rad/s"
            how = (f"growing {slope:.2g}/s" if quiet_rule == "growing"
                   else f"{slope:+.2g}/s, not decaying,") + f" over {t_end - windows[0].t_s:.2g} s"
            reason = (
                f"instability: Ch oscillates {at}, {how} "
                f"(amplitude {last.amplitude:.3g}, {last.snr:.2g}x the noise, Ch pp {a.pp:.3g}), {osc}"
            )
        else:
            reason = (
                f"instability: Ch oscillates {at}, {ratio:.3g}x {base} "
                f"(amplitude {a.unexplained_amplitude:.3g}, Ch pp {a.pp:.3g}), {osc}"
            )
        return InstabilityTrip(
            t_s=a.t_end_s, reason=reason, omega_rad_s=omega, ratio=float(ratio),
            excitation_omega_rad_s=exc[0] if exc else None, amplitude=a.unexplained_amplitude,
            baseline_amplitude=reference, ch_pp=a.pp, since_tuning_s=since,
        )


def _one_clear_line(windows: list[_QuietWindow], cfg: InstabilityConfig) -> bool:
    """Every window's line at one frequency and clear of the noise."""
    omegas = np.array([w.omega_rad_s for w in windows])
    if not np.isfinite(omegas).all():
        return False
    centre = float(np.median(omegas))
    if np.max(np.abs(omegas - centre)) > cfg.quiet_omega_tolerance * centre:
        return False
    return all(w.snr >= cfg.quiet_min_snr for w in windows)  # NaN compares False


@dataclass(frozen=True)
class _QuietWindow:
    """One window analysed with the oscillator off."""

    t_s: float
    amplitude: float
    omega_rad_s: float
    snr: float


def _log_slope(history: list[tuple[float, float, float]]) -> float:
    """Least-squares slope of ln(amplitude) against time, 1/s."""
    t = np.array([h[0] for h in history])
    y = np.log(np.maximum([h[1] for h in history], 1e-300))
    t -= t.mean()
    denom = float(t @ t)
    return float(t @ (y - y.mean()) / denom) if denom > 0.0 else 0.0


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None
