"""The validated test plan: typed, immutable, in physical units.

:func:`benchctl.plan.load_plan` builds a :class:`Plan` from a YAML file; everything
downstream (the sweep, the dry run, the report) reads only these types. Each class
documents the YAML keys it comes from; ``configs/example-plan.yaml`` shows them all.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from benchctl.ecu.config import EcuConfig

EstimatorName = Literal["default", "thesis"]
SettleMode = Literal["adaptive", "fixed"]
ESTIMATORS: tuple[str, ...] = ("default", "thesis")
SETTLE_MODES: tuple[str, ...] = ("adaptive", "fixed")


@dataclass(frozen=True)
class SignalsConfig:
    """What is streamed by DAQ (plan section ``signals:``).

    Attributes
    ----------
    hw : str
        Measurement of Hw, the loop's input after the oscillator is added (``hw:``).
    ch : str
        Measurement of Ch, the loop's output fed back (``ch:``); ``L(jw) = -Ch/Hw``.
    period : str
        Measurement of the oscillator period the ECU is actually running, in s
        (``period:``); the sweep waits for it to show a new period before measuring.
    osc : str or None
        Measurement of the oscillator output itself (``osc:``, optional).
    extra : tuple of str
        Further measurements to record, and to watch (``stop.watchdogs``).
    event : str or int
        DAQ event: a name resolved through the A2L (``10ms``) or a channel number.
    """

    hw: str
    ch: str
    period: str
    osc: str | None = None
    extra: tuple[str, ...] = ()
    event: str | int = "10ms"

    def recorded(self) -> tuple[str, ...]:
        """Every measurement the plan streams, in DAQ order (hw, ch, osc, period, extra)."""
        names = [self.hw, self.ch] + ([self.osc] if self.osc else []) + [self.period]
        return tuple(names) + self.extra


@dataclass(frozen=True)
class OscillatorConfig:
    """Calibrations that drive the ECU's sine oscillator (plan section ``oscillator:``).

    Attributes
    ----------
    period : str
        Calibration of the oscillator period, in s.
    amplitude : str
        Calibration of the oscillator amplitude, in the physical unit of Hw.
    enable : str or None
        Calibration switching the oscillator on (1) and off (0); without it the safe
        state is amplitude 0.
    """

    period: str
    amplitude: str
    enable: str | None = None

    def names(self) -> tuple[str, ...]:
        """The calibrations the oscillator owns (period, amplitude, enable)."""
        return (self.period, self.amplitude) + ((self.enable,) if self.enable else ())


@dataclass(frozen=True)
class Tuning:
    """One named calibration set; the sweep measures every frequency with each.

    Attributes
    ----------
    name : str
        Unique name (``"P=0.2"``), used in results and file names.
    calibration : dict of str -> float
        Calibration name -> physical value. Every tuning sets the same names.
    """

    name: str
    calibration: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class FrequencyPoint:
    """One static sine of the sweep.

    Attributes
    ----------
    period_s : float
        Oscillator period in s.
    omega_rad_s : float
        Angular frequency in rad/s, ``2 pi / period_s``.
    amplitude : float
        Oscillator amplitude, physical unit of the amplitude calibration.
    """

    period_s: float
    omega_rad_s: float
    amplitude: float

    @property
    def frequency_hz(self) -> float:
        """Frequency in Hz."""
        return 1.0 / self.period_s


@dataclass(frozen=True)
class AutoBand:
    """``frequencies.auto:``: the sweep chooses the frequencies inside a band.

    Attributes
    ----------
    lo_rad_s, hi_rad_s : float
        The band, in rad/s (``band_rad_s: [lo, hi]``, or ``band_periods_s: [long, short]``
        converted as ``2 pi / T``).
    coarse_octaves : float
        Largest step of the coarse pass over the band, in octaves (``coarse_octaves:``).
    max_points : int
        Most points measured per tuning (``max_points:``), coarse pass included.
    given_as : {"band_rad_s", "band_periods_s"}
        Which key the plan used.
    """

    lo_rad_s: float
    hi_rad_s: float
    coarse_octaves: float = 1.0
    max_points: int = 20
    given_as: Literal["band_rad_s", "band_periods_s"] = "band_rad_s"

    @property
    def periods_s(self) -> tuple[float, float]:
        """The band as periods, longest first, in s."""
        return (2.0 * math.pi / self.lo_rad_s, 2.0 * math.pi / self.hi_rad_s)


@dataclass(frozen=True)
class RefineConfig:
    """``frequencies.refine:``: points added where the measured response needs them.

    A static plan's own frequencies are measured first; then a point is added wherever
    a 0 dB or -180 deg crossing is not bracketed within ``max_bracket_octaves`` (or its
    margin's interpolation error exceeds the critical CI target), and wherever two
    measured points are more than ``max_gap_octaves`` apart. ``frequencies.auto`` always
    refines, with the same settings.

    Attributes
    ----------
    enabled : bool
        ``refine: true`` / ``false``; default true in adaptive settle mode, false in fixed.
    max_bracket_octaves : float
        Widest bracket a margin is read from (``max_bracket_octaves:``, octaves).
    max_gap_octaves : float
        Widest gap left between measured points (``max_gap_octaves:``, octaves).
    max_added : int
        Most points added to a static plan per tuning (``max_added:``).
    """

    enabled: bool = False
    max_bracket_octaves: float = 0.5
    max_gap_octaves: float = 1.5
    max_added: int = 10


@dataclass(frozen=True)
class AmplitudeRange:
    """``frequencies.amplitude: {min:, max:, start:}``: the oscillator amplitude is chosen per point.

    Attributes
    ----------
    min, max : float
        Range of the oscillator amplitude, physical unit of the amplitude calibration.
    start : float
        Amplitude of the first point, before anything is measured (default ``min``).
    """

    min: float
    max: float
    start: float


@dataclass(frozen=True)
class ResponseLimit:
    """``frequencies.response:``: what the chosen amplitude must keep the loop's response in.

    The response to an oscillator amplitude ``a`` at ``omega`` is ``a / |1 + L|`` for Hw,
    ``a |L| / |1 + L|`` for Ch, and ``a r(omega) / |1 + L|`` for a recorded signal, with
    ``r`` (its amplitude per unit of Hw) learnt from the points measured.

    Attributes
    ----------
    signal : str
        ``hw``, ``ch``, or a recorded signal (``signals.extra``) whose excursion (half
        its peak-to-peak around its mean) is limited.
    max : float
        The response's amplitude must stay below this (physical unit of the signal).
    min : float or None
        ... and above this where the amplitude range allows (the noise floor).
    target_fraction : float
        The amplitude aims at ``target_fraction * max`` (``target_fraction:``, default
        0.5), the rest being headroom for the prediction's error.
    """

    signal: str
    max: float
    min: float | None = None
    target_fraction: float = 0.5


@dataclass(frozen=True)
class FrequencyPlan:
    """The static frequencies, in sweep order (plan section ``frequencies:``).

    Attributes
    ----------
    periods_s : tuple of float
        Periods in s (from ``periods_s:``, or ``2 pi / omega`` from ``omega_rad_s:``).
    amplitudes : tuple of float
        Oscillator amplitude per period (``amplitude:`` repeated, or ``amplitudes:``).
    estimator : {"default", "thesis"}
        Sine estimator: ``default`` (benchctl's), ``thesis`` (the thesis's method).
    given_as : {"periods_s", "omega_rad_s", "auto"}
        Which key the plan used, for showing the plan back in its own terms.
    auto : AutoBand or None
        ``frequencies.auto``: the sweep chooses the frequencies (``periods_s`` and
        ``amplitudes`` are then empty).
    refine : RefineConfig
        ``frequencies.refine``: points added to a static plan.
    amplitude_range : AmplitudeRange or None
        ``amplitude: {min:, max:}``: the amplitude is chosen per point (``amplitudes``
        then holds ``start`` for every plan frequency).
    response : ResponseLimit or None
        ``frequencies.response``: the limit the chosen amplitude keeps the response in;
        given exactly when ``amplitude_range`` is.
    default_amplitude : float or None
        ``amplitude:`` when one number for every point (``None`` for ``amplitudes:``
        or a range).
    """

    periods_s: tuple[float, ...]
    amplitudes: tuple[float, ...]
    estimator: EstimatorName = "default"
    given_as: Literal["periods_s", "omega_rad_s", "auto"] = "periods_s"
    auto: AutoBand | None = None
    refine: RefineConfig = RefineConfig()
    amplitude_range: AmplitudeRange | None = None
    response: ResponseLimit | None = None
    default_amplitude: float | None = None

    def amplitude_for_added(self) -> float:
        """Oscillator amplitude of a point the plan does not list (auto, refine), without
        amplitude control: ``amplitude:`` if one for all, else the smallest of ``amplitudes``."""
        if self.default_amplitude is not None:
            return self.default_amplitude
        if self.amplitude_range is not None:
            return self.amplitude_range.start
        return min(self.amplitudes) if self.amplitudes else 0.0

    @property
    def points(self) -> tuple[FrequencyPoint, ...]:
        """Every frequency as a :class:`FrequencyPoint`, in sweep order."""
        return tuple(
            FrequencyPoint(period_s=p, omega_rad_s=2.0 * math.pi / p, amplitude=a)
            for p, a in zip(self.periods_s, self.amplitudes, strict=True)
        )


@dataclass(frozen=True)
class SettleConfig:
    """When a frequency point has settled and is measured enough (``frequencies.settle:``).

    The transient after the period signal shows a new period is discarded: in fixed
    mode exactly ``settle_periods`` periods, as the thesis did; in adaptive mode the
    periods until the per-period estimates are stationary, at most ``settle_periods``.

    Attributes
    ----------
    mode : {"adaptive", "fixed"}
        ``adaptive``: measure until the 95 % confidence half-widths reach
        ``ci_gain_db`` and ``ci_phase_deg`` (at least ``min_periods``, at most
        ``max_periods`` periods or ``max_time_s``). ``fixed``: exactly
        ``measure_periods`` periods, as the thesis did.
    min_periods, max_periods : int
        Adaptive mode: measured periods at least / at most.
    max_time_s : float
        Adaptive mode: longest time at one frequency, settling included, in s.
    ci_gain_db, ci_phase_deg : float
        Adaptive mode: target 95 % confidence half-width of the gain (dB) and phase (deg).
    settle_periods : int
        Fixed mode: periods discarded after a period switch. Adaptive mode: the most
        periods the stationarity test may discard.
    measure_periods : int
        Fixed mode: periods measured.
    period_timeout_s : float
        Longest wait for the period signal to show a newly written period, in s.
    critical_ci_factor : float
        Adaptive mode: the CI targets are multiplied by this for a point near the
        -180 deg or the 0 dB crossing (within 30 deg / 3 dB), where the margins are
        read; 1 treats every point alike.
    """

    mode: SettleMode = "adaptive"
    min_periods: int = 5
    max_periods: int = 60
    max_time_s: float = 120.0
    ci_gain_db: float = 0.5
    ci_phase_deg: float = 3.0
    settle_periods: int = 3
    measure_periods: int = 20
    period_timeout_s: float = 10.0
    critical_ci_factor: float = 0.5


@dataclass(frozen=True)
class Watchdog:
    """Stop the sweep when a recorded signal leaves ``[lower, upper]`` (``stop.watchdogs``).

    Attributes
    ----------
    signal : str
        A recorded measurement (one of ``signals:``).
    lower, upper : float or None
        Physical bounds (YAML ``min:`` / ``max:``); ``None`` means unbounded on that side.
    """

    signal: str
    lower: float | None = None
    upper: float | None = None


@dataclass(frozen=True)
class OperatingPointRule:
    """A signal that defines the operating point (``stop.operating_point[]``).

    Attributes
    ----------
    signal : str
        A recorded measurement (engine speed, load, lambda, ...).
    tolerance : float
        Largest allowed deviation, in the signal's physical unit, of a DAQ block's mean
        from the signal's value at the start of the sweep.
    """

    signal: str
    tolerance: float


@dataclass(frozen=True)
class StopConfig:
    """When to stop early and put the ECU in its safe state (plan section ``stop:``).

    Attributes
    ----------
    min_gain_margin_db : float or None
        Stop when the lower 95 % confidence bound of the gain margin falls below this,
        in dB; ``None`` (YAML ``null``) disables this stop.
    min_phase_margin_deg : float or None
        Same for the phase margin, in degrees.
    watchdogs : tuple of Watchdog
        Signal bounds.
    growth_factor : float
        Stop when the Ch amplitude grows by this factor over ``growth_periods`` periods
        at constant oscillator amplitude (a loop going unstable).
    growth_periods : int
        Window of the growth check, in periods.
    daq_timeout_s : float
        Stop when no DAQ sample arrives for this long (ECU time gap or wall time), in s.
    quiet_s : float
        After each tuning's write, the oscillator stays at 0 this long (ECU time) while the
        instability detector watches; a tuning that oscillates by itself is never
        excited. 0 turns the quiet check off.
    kick_periods : float
        Before each later tuning's write, the oscillator runs this many periods at the last
        tuning's measured point closest to -1 (its amplitude there), then stops as the
        tuning lands: an unstable mode starts from that ringing, not from the noise, and
        the quiet check sees it grow at once. 0 turns the kick off (the oscillator then
        stops 0.25 s before the write).
    predict : bool
        When the tunings differ in one calibration, predict the next tuning's margins
        from those measured and do not write a tuning predicted below a threshold.
    operating_point : tuple of OperatingPointRule
        Signals that define the operating point, each with its tolerance.
    remeasure : int
        How often a point measured off the operating point is measured again before the
        sweep stops.
    """

    min_gain_margin_db: float | None
    min_phase_margin_deg: float | None
    watchdogs: tuple[Watchdog, ...] = ()
    growth_factor: float = 2.0
    growth_periods: int = 5
    daq_timeout_s: float = 1.0
    quiet_s: float = 2.0
    kick_periods: float = 1.0
    predict: bool = True
    operating_point: tuple[OperatingPointRule, ...] = ()
    remeasure: int = 2


@dataclass(frozen=True)
class OutputConfig:
    """Where results go (plan section ``output:``).

    Attributes
    ----------
    directory : Path
        Results directory (YAML ``dir:``), relative to the current directory as written;
        default ``results/<plan name>``. The CLI's ``--out`` overrides it.
    """

    directory: Path


@dataclass(frozen=True)
class Plan:
    """A validated test plan.

    Attributes
    ----------
    name : str
        Plan name, used to name outputs (letters, digits, ``- _ . = +``).
    description : str
        Free text (may be empty).
    source : Path
        Absolute path of the plan file.
    ecu : EcuConfig or None
        The ECU link; ``None`` for a dry-run-only plan (``ecu:`` omitted, ``sim:`` given).
    signals : SignalsConfig
    oscillator : OscillatorConfig
    setup : dict of str -> float
        Calibrations written once before the sweep and restored after it.
    tunings : tuple of Tuning
        Calibration sets, swept in order; at least one.
    frequencies : FrequencyPlan
    settle : SettleConfig
    stop : StopConfig
    output : OutputConfig
    sim : mapping or None
        The ``sim:`` section as written (for ``sim.config.SimConfig.from_mapping``);
        only ``benchctl dry-run`` uses it.
    sim_a2l : bool
        ``ecu.a2l`` is ``sim``: names come from the simulator's own A2L, so the plan
        can only be dry-run (``ecu.a2l`` is then ``None``).
    """

    name: str
    description: str
    source: Path
    ecu: EcuConfig | None
    signals: SignalsConfig
    oscillator: OscillatorConfig
    setup: dict[str, float]
    tunings: tuple[Tuning, ...]
    frequencies: FrequencyPlan
    settle: SettleConfig
    stop: StopConfig
    output: OutputConfig
    sim: Mapping[str, Any] | None = None
    sim_a2l: bool = False

    @property
    def dry_run_only(self) -> bool:
        """Whether the plan cannot drive a real bench (no ``ecu:``, or ``a2l: sim``)."""
        return self.ecu is None or self.sim_a2l

    def calibrations_written(self) -> list[str]:
        """Every calibration the plan writes (and the sweep must restore), in write order.

        Returns
        -------
        list of str
            Setup calibrations, then tuning calibrations, then the oscillator's.
        """
        names: dict[str, None] = dict.fromkeys(self.setup)
        for tuning in self.tunings:
            names.update(dict.fromkeys(tuning.calibration))
        names.update(dict.fromkeys(self.oscillator.names()))
        return list(names)
