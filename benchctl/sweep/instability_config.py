"""Settings of the instability detector (:mod:`benchctl.sweep.instability`).

The plan exposes some under ``stop:``; every key is named ``stop.instability.<field>`` in
a bad-value error.
"""

from __future__ import annotations

from dataclasses import dataclass

from benchctl.errors import InputError

__all__ = ["InstabilityConfig"]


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
