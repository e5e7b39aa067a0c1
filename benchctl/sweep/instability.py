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
ECU time whatever the oscillator's period. A window is analysed every ``hop_s`` of ECU
time however long the DAQ block.

With the oscillator off (the quiet check after a tuning write, the rest between
tunings) nothing drives the loop, and *quiet rules* replace the ratio tests above (all
but ``ratio_hard``, which there counts only whole windows and against at least the
ringing the oscillator left). Their windows have a fixed length (``quiet_window_s``) and
start after the later of the oscillator's stop and the last tuning write
(:meth:`InstabilityDetector.tuning_written` restarts them), each with its line's
amplitude, frequency and height over the window's median line (``snr``):

* *growing*: one clear line (``quiet_min_snr``, one frequency within
  ``quiet_omega_tolerance``) whose log-amplitude grows faster than
  ``quiet_growth_per_s`` plus its scatter (``quiet_snr_margin / (snr quiet_span_s)``)
  over ``quiet_span_s``: no ratio to a baseline needed, so an unstable tuning is caught
  while its mode is still small (the throttle at P = 3.0 grows at 0.37/s, P = 2.6 rings
  down at 0.3/s);
* *persisting*: one clear line at ``ratio_trip`` times the quiet baseline or more for
  ``confirm_s`` that does not decay faster than ``quiet_decay_per_s`` (a limit cycle).

What rings at a tuning write with the oscillator off (the line of the last window, or
the forced response the oscillator just left) belongs to the old tuning and raises the
baseline there without decaying; when the oscillator then starts, a clear line of the
last quiet windows (else what the last one held above the quiet baseline) is allowed
on top, decaying at the rate the quiet stretch measured.

How fast the quiet rules can see an unstable tuning depends on what its mode starts
from: the old tuning's ringing (a short rest between tunings) is seen within about
1.2 s of the write; a mode that starts from the noise (a long rest lets the ringing
die) has to grow out of it first, seconds at 0.4-1/s.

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

from benchctl.sweep.instability_config import InstabilityConfig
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
        self._carry_tau_s = self.config.carry_tau_s  # the carry's decay: at least the loop's ring-down
        self._ring_tau_s = 0.0  # the ring-down time constant the sweep gave for the running excitation
        self._inherited = 0.0  # the ringing a quiet check's tuning inherited at its write
        self._ringing = (0.0, 0.0)  # (amplitude, rate 1/s) of the line the quiet stretch ended with
        self._quiet: deque[_QuietWindow] = deque()  # oscillator off, since the last write
        self._baseline: dict[tuple[float, float] | None, float] = {}
        self._quiet_baseline = math.nan
        self._floor_cache: tuple[int, object, float] = (-1, None, 0.0)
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
    def set_excitation(self, omega_rad_s: float | None, amplitude: float, t_s: float | None = None, *,
                       ring_tau_s: float | None = None) -> None:
        """The oscillator's new frequency (None or amplitude 0: off) and amplitude.

        Parameters
        ----------
        omega_rad_s : float or None
        amplitude : float
        t_s : float, optional
            ECU time of the write; default the last sample fed.
        ring_tau_s : float, optional
            The loop's ring-down time constant at the new excitation, as the sweep
            estimated it (:mod:`benchctl.sweep.ringing`): near a lightly damped mode
            the forced response rings on for longer than ``carry_tau_s`` after the
            next change (throttle P = 2.6 at 20 rad/s: 3 s), and the new one starts
            with a transient that long. The carry decays with the longest of the
            two and ``carry_tau_s``.
        """
        new: _Excitation = None
        if omega_rad_s is not None and omega_rad_s > 0.0 and amplitude > 0.0:
            new = (float(omega_rad_s), float(amplitude))
        if _key(new) == _key(self._excitation):
            return
        ring_new = float(ring_tau_s) if ring_tau_s is not None and math.isfinite(ring_tau_s) else 0.0
        self._carry_tau_s = max(self.config.carry_tau_s, self._ring_tau_s, ring_new) if self.config.carry_tau_s > 0.0 else 0.0
        self._ring_tau_s = ring_new
        was_quiet = self._excitation is None
        self._excitation = new
        start = (t_s if t_s is not None else self._last_t()) + self.config.switch_latency_s
        last = self._last
        carry = last.explained_amplitude if last is not None else 0.0  # the forced response rings on
        self._carry_amplitude = carry
        self._inherited = carry if new is None else 0.0  # the oscillator stops: what it leaves rings
        self._ringing = (0.0, 0.0)
        quiet = list(self._quiet)
        if was_quiet and quiet:
            # the oscillator starts on a loop that may still ring: a clear line in the last
            # quiet windows, else what the last one holds above the quiet baseline, rings
            # on, decaying as it did there
            cfg = self.config
            rate = min(_log_slope([(w.t_s, w.amplitude, 0.0) for w in quiet]), 0.0) if len(quiet) >= 3 else 0.0
            if len(quiet) >= 3 and _one_clear_line(quiet, cfg):
                self._ringing = (quiet[-1].amplitude, rate)
            elif math.isfinite(self._quiet_baseline):
                floor = self._quiet_baseline * math.sqrt(cfg.window_s / cfg.quiet_window_s)
                self._ringing = (max(quiet[-1].amplitude - floor, 0.0), rate)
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
            if self._carry_tau_s > 0.0 and self._carry_amplitude > 0.0:
                age = max(float(t_s) - self._carry_start_s, 0.0)
                ringing = max(ringing, self._carry_amplitude * math.exp(-age / self._carry_tau_s))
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

    @property
    def quiet_baseline_amplitude(self) -> float:
        """Ch's largest noise line with the oscillator off on the last stable tuning (NaN: not learned)."""
        return self._quiet_baseline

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
        if self._carry_new:  # the new forced response's start-up transient, once
            self._carry_amplitude += a.explained_amplitude
            self._carry_new = False
        if self._carry_amplitude > 0.0 and self._carry_tau_s > 0.0:
            age = a.t_end_s - 0.5 * a.duration_s - self._carry_start_s
            level += self._carry_amplitude * math.exp(-max(age, 0.0) / self._carry_tau_s)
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
            # a more aggressive stable tuning amplifies the noise more than the last one did:
            # its own quiet check (passed) sets a floor, the median of its quiet windows
            own = self._tuning_levels.get(None) if key is not None else None
            floor = self._quiet_floor(own) if own else 0.0
            return max(learned, floor, cfg.min_amplitude), "tuning"
        if math.isfinite(self._quiet_baseline):
            level = self._quiet_baseline + cfg.distortion_fraction * a.explained_amplitude
            return max(level, cfg.min_amplitude), "quiet"
        if not math.isfinite(self._self_reference):
            self._self_reference = a.unexplained_amplitude
        return max(self._self_reference, cfg.min_amplitude), "self"

    def _quiet_floor(self, own: list[tuple[float, float]]) -> float:
        """The median of this tuning's quiet windows (recomputed only when one was added)."""
        if self._floor_cache[0] != len(own) or self._floor_cache[1] is not own:
            self._floor_cache = (len(own), own, float(np.median([u for _, u in own])))
        return self._floor_cache[2]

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
