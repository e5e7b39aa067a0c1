"""What a plan will do, as data for ``benchctl validate`` (no printing here).

The bench-time estimate per frequency point, with ``T`` the period and ``n_s`` the
settling periods:

- fixed mode: ``(n_s + measure_periods) T`` (min = typical = max);
- adaptive mode: min ``(n_s + min_periods) T``, max ``min((n_s + max_periods) T,
  max_time_s)``, typical halfway between (a guess: the noise decides when the
  confidence target is reached);
- plus the period switch: at least nothing, typically :data:`SWITCH_TYPICAL_S`, at most
  ``period_timeout_s``.

A plan's total is that sum over the frequencies, times the number of tunings, plus
what the sweep does around the points (:class:`OverheadSummary`):

- the quiet checks, ``stop.quiet_s`` of oscillator at 0: once after the setup is
  written (the bench time starts at that first write: without a setup the first check
  comes before it and is not counted) and once after each tuning's write;
- the kick before every tuning's write but the first (``stop.kick_periods`` periods of
  the oscillator at one of the last tuning's points, the one closest to -1: at least at
  the plan's shortest period, typically its median one, at most its longest); with the
  kick off, the rest instead: the oscillator is stopped :data:`REST_BETWEEN_TUNINGS_S`
  (at most ``stop.quiet_s``) before the write;
- the amplitude ramps: a running oscillator's amplitude changed by more than
  :data:`AMPLITUDE_STEP_REL` is ramped in :data:`AMPLITUDE_RAMP_STEPS` steps over one
  period of the previous point (``(steps - 1) / steps`` of it). With the plan's own
  amplitudes these are known; with an amplitude range (chosen per point) none at
  least, every point but a tuning's first at most, half of them typically.

Frequencies the sweep chooses (``refine``, ``auto``) are estimated per tuning, as an
:class:`ExcitationSummary`:

- refine: the gap points that are certain (the plan's own gaps wider than
  ``max_gap_octaves``, halved in log frequency until none is left) are counted in the
  typical time; up to ``max_added`` points at the longest period added points can
  have (the plan's longest) in the maximum;
- auto: the first tuning's coarse pass is known; a later tuning measures at least two
  points per crossing, counted as four points at the band's geometric centre
  (min and typical); the maximum is ``max_points`` at the band's longest period, per
  tuning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from benchctl.ecu.config import CanTransport
from benchctl.plan.model import AmplitudeRange, Plan, ResponseLimit, SettleConfig, StopConfig

REST_BETWEEN_TUNINGS_S = 0.25
"""The sweep's rest, oscillator off, before each later tuning's write (``benchctl.sweep.engine``'s)."""
AMPLITUDE_RAMP_STEPS = 4
"""Steps of an amplitude ramp over one period (``benchctl.sweep.engine``'s)."""
AMPLITUDE_STEP_REL = 0.1
"""A relative amplitude change up to this is written as a step (``benchctl.sweep.engine``'s)."""

SWITCH_TYPICAL_S = 0.5
"""Typical time to write a new period and amplitude, read them back and see the period
signal show the new period (a few DAQ cycles)."""


@dataclass(frozen=True)
class DurationRange:
    """A duration that is only known within bounds, in s."""

    min_s: float
    typical_s: float
    max_s: float

    def __add__(self, other: DurationRange) -> DurationRange:
        return DurationRange(self.min_s + other.min_s, self.typical_s + other.typical_s,
                             self.max_s + other.max_s)

    def scaled(self, factor: float) -> DurationRange:
        """This range times ``factor``."""
        return DurationRange(self.min_s * factor, self.typical_s * factor, self.max_s * factor)


@dataclass(frozen=True)
class PointSummary:
    """One frequency of the sweep and the time it takes (per tuning).

    Attributes
    ----------
    period_s, omega_rad_s, frequency_hz : float
        The frequency three ways.
    amplitude : float
        Oscillator amplitude.
    measure : DurationRange
        Settling plus measuring.
    switch : DurationRange
        Switching the oscillator to this period.
    """

    period_s: float
    omega_rad_s: float
    frequency_hz: float
    amplitude: float
    measure: DurationRange
    switch: DurationRange

    @property
    def total(self) -> DurationRange:
        """Switch plus measure."""
        return self.measure + self.switch


@dataclass(frozen=True)
class ExcitationSummary:
    """What the sweep may choose beyond the plan's own frequencies and amplitudes.

    Attributes
    ----------
    mode : {"static", "refined", "auto"}
        ``static``: the plan's frequencies only; ``refined``: points may be added;
        ``auto``: the sweep chooses every frequency in ``band_rad_s``.
    band_rad_s : tuple of float or None
        Auto: the band, in rad/s.
    coarse_periods_s : tuple of float
        Auto: the first tuning's coarse pass, in measurement order.
    certain_added_periods_s : tuple of float
        Refined: the points a gap in the plan makes certain, per tuning.
    max_points_per_tuning : int
        Most points a tuning may measure (plan points included).
    added_per_tuning : DurationRange
        Bench time the chosen points may cost per tuning (auto: every point; refined:
        the added ones), switches included.
    first_tuning : DurationRange
        Auto: bench time of the first tuning (its coarse pass, min/typical; max as any).
    amplitude_range : AmplitudeRange or None
        The range the amplitude is chosen from (``None``: the plan's amplitudes).
    response : ResponseLimit or None
        The limit it keeps the response in.
    max_bracket_octaves, max_gap_octaves : float
        The refinement's settings.
    """

    mode: str = "static"
    band_rad_s: tuple[float, float] | None = None
    coarse_periods_s: tuple[float, ...] = ()
    certain_added_periods_s: tuple[float, ...] = ()
    max_points_per_tuning: int = 0
    added_per_tuning: DurationRange = field(default_factory=lambda: DurationRange(0.0, 0.0, 0.0))
    first_tuning: DurationRange = field(default_factory=lambda: DurationRange(0.0, 0.0, 0.0))
    amplitude_range: AmplitudeRange | None = None
    response: ResponseLimit | None = None
    max_bracket_octaves: float = 0.5
    max_gap_octaves: float = 1.5


@dataclass(frozen=True)
class OverheadSummary:
    """Bench time the sweep spends around the points (see the module docstring), in s.

    Attributes
    ----------
    quiet_s : float
        ``stop.quiet_s``: one quiet check (0: off).
    quiet_checks : int
        How many: before the first tuning and after each tuning's write.
    rest_s : float
        The rest before each later tuning's write.
    rests : int
        How many (tunings - 1; 0 with the kick on).
    kicks : int
        Kicks before a tuning's write (tunings - 1; 0 with the kick or the quiet check off).
    kick : DurationRange
        One kick.
    ramps_per_tuning : DurationRange
        Amplitude ramps in one tuning.
    total : DurationRange
        All of it over the plan.
    """

    quiet_s: float = 0.0
    quiet_checks: int = 0
    rest_s: float = 0.0
    rests: int = 0
    kicks: int = 0
    kick: DurationRange = field(default_factory=lambda: DurationRange(0.0, 0.0, 0.0))
    ramps_per_tuning: DurationRange = field(default_factory=lambda: DurationRange(0.0, 0.0, 0.0))
    total: DurationRange = field(default_factory=lambda: DurationRange(0.0, 0.0, 0.0))


@dataclass(frozen=True)
class CalibrationSummary:
    """One calibration the plan writes.

    Attributes
    ----------
    name : str
        Calibration name.
    role : str
        ``setup``, ``tuning``, ``oscillator period``, ``oscillator amplitude`` or
        ``oscillator enable``.
    values : tuple of float
        The values written, in order (distinct, for the oscillator).
    restored : bool
        The sweep puts the value read before the sweep back afterwards (and in the
        safe state); true for every calibration a plan writes.
    """

    name: str
    role: str
    values: tuple[float, ...]
    restored: bool = True


@dataclass(frozen=True)
class PlanSummary:
    """Everything ``benchctl validate`` shows about a valid plan.

    Attributes
    ----------
    name, description : str
    source : Path
    target : str
        What the plan talks to (ECU transport, or the simulator only).
    dry_run_only : bool
    tunings : tuple of str
        Tuning names in sweep order.
    points : tuple of PointSummary
        Frequencies in sweep order.
    per_tuning : DurationRange
        Bench time of one tuning (every frequency, its quiet check, rest and ramps).
    total : DurationRange
        Bench time of the whole plan (``overhead`` included).
    calibrations : tuple of CalibrationSummary
    signals : tuple of str
        Recorded measurements.
    event : str or int
        DAQ event.
    estimator : str
    settle : SettleConfig
    stop : StopConfig
    output_dir : Path
    """

    name: str
    description: str
    source: Path
    target: str
    dry_run_only: bool
    tunings: tuple[str, ...]
    points: tuple[PointSummary, ...]
    per_tuning: DurationRange
    total: DurationRange
    calibrations: tuple[CalibrationSummary, ...]
    signals: tuple[str, ...]
    event: str | int
    estimator: str
    settle: SettleConfig
    stop: StopConfig
    output_dir: Path
    excitation: ExcitationSummary = field(default_factory=ExcitationSummary)
    overhead: OverheadSummary = field(default_factory=OverheadSummary)

    @property
    def measurements(self) -> int:
        """Number of (tuning, frequency) points the sweep measures (the plan's own)."""
        return len(self.tunings) * len(self.points)


def point_duration(period_s: float, settle: SettleConfig) -> DurationRange:
    """Time to settle and measure one frequency (without the period switch).

    Parameters
    ----------
    period_s : float
        Oscillator period in s.
    settle : SettleConfig
        Settling criteria.

    Returns
    -------
    DurationRange
        See the module docstring.
    """
    if settle.mode == "fixed":
        fixed_s = (settle.settle_periods + settle.measure_periods) * period_s
        return DurationRange(fixed_s, fixed_s, fixed_s)
    min_s = min((settle.settle_periods + settle.min_periods) * period_s, settle.max_time_s)
    max_s = min((settle.settle_periods + settle.max_periods) * period_s, settle.max_time_s)
    return DurationRange(min_s, 0.5 * (min_s + max_s), max_s)


def switch_duration(settle: SettleConfig) -> DurationRange:
    """Time to switch the oscillator to a new period."""
    return DurationRange(0.0, min(SWITCH_TYPICAL_S, settle.period_timeout_s), settle.period_timeout_s)


def summarize(plan: Plan) -> PlanSummary:
    """Describe what ``plan`` will do.

    Parameters
    ----------
    plan : Plan
        A validated plan.

    Returns
    -------
    PlanSummary
    """
    points = tuple(
        PointSummary(
            period_s=p.period_s, omega_rad_s=p.omega_rad_s, frequency_hz=p.frequency_hz,
            amplitude=p.amplitude, measure=point_duration(p.period_s, plan.settle),
            switch=switch_duration(plan.settle),
        )
        for p in plan.frequencies.points
    )
    per_tuning = DurationRange(0.0, 0.0, 0.0)
    for point in points:
        per_tuning = per_tuning + point.total
    excitation = _excitation(plan)
    per_tuning = per_tuning + excitation.added_per_tuning
    total = per_tuning.scaled(len(plan.tunings))
    if plan.frequencies.auto is not None:
        later = excitation.added_per_tuning.scaled(len(plan.tunings) - 1)
        total = DurationRange(excitation.first_tuning.min_s + later.min_s,
                              excitation.first_tuning.typical_s + later.typical_s,
                              excitation.added_per_tuning.max_s * len(plan.tunings))
    overhead = _overhead(plan, excitation)
    tunings = max(len(plan.tunings), 1)
    per_tuning = per_tuning + overhead.total.scaled(1.0 / tunings)
    total = total + overhead.total
    return PlanSummary(
        name=plan.name, description=plan.description, source=plan.source, target=_target(plan),
        dry_run_only=plan.dry_run_only, tunings=tuple(t.name for t in plan.tunings), points=points,
        per_tuning=per_tuning, total=total, excitation=excitation, overhead=overhead,
        calibrations=_calibrations(plan), signals=plan.signals.recorded(), event=plan.signals.event,
        estimator=plan.frequencies.estimator, settle=plan.settle, stop=plan.stop,
        output_dir=plan.output.directory,
    )


def _excitation(plan: Plan) -> ExcitationSummary:
    freq, settle = plan.frequencies, plan.settle
    switch = switch_duration(settle)

    def points_at(period_s: float, count: int) -> DurationRange:
        return (point_duration(period_s, settle) + switch).scaled(count)

    common = ExcitationSummary(amplitude_range=freq.amplitude_range, response=freq.response,
                               max_bracket_octaves=freq.refine.max_bracket_octaves,
                               max_gap_octaves=freq.refine.max_gap_octaves)
    if freq.auto is not None:
        band = (freq.auto.lo_rad_s, freq.auto.hi_rad_s)
        coarse = tuple(2.0 * math.pi / w for w in reversed(_log_grid(*band, freq.auto.coarse_octaves)))
        first = DurationRange(0.0, 0.0, 0.0)
        for period_s in coarse:
            first = first + point_duration(period_s, settle) + switch
        centre_s = 2.0 * math.pi / math.sqrt(band[0] * band[1])
        later = points_at(centre_s, 4)
        most = points_at(freq.auto.periods_s[0], freq.auto.max_points)
        return replace(
            common, mode="auto", band_rad_s=band, coarse_periods_s=coarse,
            max_points_per_tuning=freq.auto.max_points,
            added_per_tuning=DurationRange(later.min_s, later.typical_s, most.max_s),
            first_tuning=DurationRange(first.min_s, first.typical_s, most.max_s))
    if not freq.refine.enabled:
        return replace(common, max_points_per_tuning=len(freq.periods_s))
    certain = _gap_fill(sorted(2.0 * math.pi / p for p in freq.periods_s), freq.refine.max_gap_octaves)
    certain = certain[:freq.refine.max_added]
    typical = DurationRange(0.0, 0.0, 0.0)
    for omega in certain:
        typical = typical + point_duration(2.0 * math.pi / omega, settle) + switch
    most = points_at(max(freq.periods_s), freq.refine.max_added)
    return replace(
        common, mode="refined", certain_added_periods_s=tuple(2.0 * math.pi / w for w in certain),
        max_points_per_tuning=len(freq.periods_s) + freq.refine.max_added,
        added_per_tuning=DurationRange(typical.min_s, typical.typical_s, most.max_s))


def _overhead(plan: Plan, excitation: ExcitationSummary) -> OverheadSummary:
    quiet_s = plan.stop.quiet_s
    tunings = len(plan.tunings)
    # the check before the first tuning is bench time (from the first write on) only after a setup write
    checks = (tunings + (1 if plan.setup else 0)) if quiet_s > 0 else 0
    rest_s = min(quiet_s, REST_BETWEEN_TUNINGS_S)
    kick_periods = plan.stop.kick_periods if quiet_s > 0 else 0.0
    kicks = max(tunings - 1, 0) if kick_periods > 0 else 0
    rests = max(tunings - 1, 0) if rest_s > 0 and not kicks else 0
    periods = sorted(plan.frequencies.auto.periods_s if plan.frequencies.auto is not None
                     else plan.frequencies.periods_s)
    kick = (DurationRange(kick_periods * periods[0], kick_periods * periods[len(periods) // 2],
                          kick_periods * periods[-1]) if kicks and periods else DurationRange(0.0, 0.0, 0.0))
    ramps = _ramps_per_tuning(plan, excitation)
    fixed_s = checks * quiet_s + rests * rest_s
    total = DurationRange(fixed_s, fixed_s, fixed_s) + ramps.scaled(tunings) + kick.scaled(kicks)
    return OverheadSummary(quiet_s=quiet_s, quiet_checks=checks, rest_s=rest_s, rests=rests, kicks=kicks,
                           kick=kick, ramps_per_tuning=ramps, total=total)


def _ramps_per_tuning(plan: Plan, excitation: ExcitationSummary) -> DurationRange:
    """Amplitude ramps in one tuning: over ``(steps - 1) / steps`` of the previous point's period."""
    ramp = (AMPLITUDE_RAMP_STEPS - 1) / AMPLITUDE_RAMP_STEPS
    freq = plan.frequencies
    if freq.amplitude_range is None:  # the plan's amplitudes, in the plan's order
        known_s = 0.0
        for before, after in zip(freq.points[:-1], freq.points[1:]):
            a, b = before.amplitude, after.amplitude
            if a > 0.0 and abs(b - a) > AMPLITUDE_STEP_REL * max(a, b):
                known_s += ramp * before.period_s
        return DurationRange(known_s, known_s, known_s)
    if freq.auto is not None:  # typically four points at the band's centre; at most max_points at its longest period
        lo, hi = freq.auto.lo_rad_s, freq.auto.hi_rad_s
        typical_s = 3 * ramp * 2.0 * math.pi / math.sqrt(lo * hi)
        max_s = max(freq.auto.max_points - 1, 0) * ramp * max(freq.auto.periods_s)
        return DurationRange(0.0, 0.5 * typical_s, max_s)
    periods = list(freq.periods_s) + list(excitation.certain_added_periods_s)
    typical_s = ramp * (sum(periods) - periods[-1]) if periods else 0.0
    points = max(excitation.max_points_per_tuning, len(periods))
    max_s = max(points - 1, 0) * ramp * max(periods, default=0.0)
    return DurationRange(0.0, 0.5 * typical_s, max_s)


def _log_grid(lo: float, hi: float, step_octaves: float) -> list[float]:
    steps = max(int(math.ceil(math.log2(hi / lo) / step_octaves - 1e-9)), 1)
    return [lo * (hi / lo) ** (i / steps) for i in range(steps + 1)]


def _gap_fill(omegas: list[float], max_gap_octaves: float) -> list[float]:
    """Geometric midpoints, recursively, until no two adjacent frequencies are further apart."""
    added: list[float] = []
    for a, b in zip(omegas[:-1], omegas[1:]):
        stack = [(a, b)]
        while stack:
            lo, hi = stack.pop()
            if math.log2(hi / lo) > max_gap_octaves:
                mid = math.sqrt(lo * hi)
                added.append(mid)
                stack += [(lo, mid), (mid, hi)]
    return sorted(added)


def _target(plan: Plan) -> str:
    if plan.ecu is None:
        return "the simulator only (dry run; no ecu: section)"
    transport = plan.ecu.transport
    if isinstance(transport, CanTransport):
        width = "29-bit" if transport.extended_id else "11-bit"
        fd = ""
        if transport.fd:
            fd = f", CAN FD data {transport.data_bitrate} bit/s" if transport.data_bitrate else ", CAN FD"
        text = (f"XCP on CAN: {transport.interface} channel {transport.channel}, {transport.bitrate} bit/s"
                f"{fd}, ids 0x{transport.can_id_master:X} -> 0x{transport.can_id_slave:X} ({width})")
    else:
        text = f"XCP on Ethernet: {transport.protocol.upper()} {transport.host}:{transport.port}"
    if plan.sim_a2l:
        text += "; names from the simulator's A2L (dry run only)"
    elif plan.ecu.a2l is not None:
        text += f"; A2L {plan.ecu.a2l}"
    if plan.ecu.a2l_include_path:
        text += f" (includes also from {', '.join(str(p) for p in plan.ecu.a2l_include_path)})"
    if plan.ecu.symbols:
        text += f"; {len(plan.ecu.symbols)} explicit symbols"
    ecu = plan.ecu
    text += (f"; command timeout {ecu.timeout_s:g} s, {ecu.retries} repeat(s) after SYNCH, "
             f"safe state keeps trying for {ecu.safe_state_timeout_s:g} s")
    return text


def _calibrations(plan: Plan) -> tuple[CalibrationSummary, ...]:
    rows = [CalibrationSummary(name, "setup", (value,)) for name, value in plan.setup.items()]
    tuning_names: dict[str, None] = {}
    for tuning in plan.tunings:
        tuning_names.update(dict.fromkeys(tuning.calibration))
    for name in tuning_names:
        values = tuple(t.calibration[name] for t in plan.tunings if name in t.calibration)
        rows.append(CalibrationSummary(name, "tuning", values))
    oscillator = plan.oscillator
    rows.append(CalibrationSummary(oscillator.period, "oscillator period", plan.frequencies.periods_s))
    amplitudes = tuple(dict.fromkeys(plan.frequencies.amplitudes))
    rows.append(CalibrationSummary(oscillator.amplitude, "oscillator amplitude", amplitudes))
    if oscillator.enable:
        rows.append(CalibrationSummary(oscillator.enable, "oscillator enable", (1.0, 0.0)))
    return tuple(rows)
