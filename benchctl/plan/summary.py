"""What a plan will do, as data for ``benchctl validate`` (no printing here).

The bench-time estimate per frequency point, with ``T`` the period and ``n_s`` the
settling periods:

- fixed mode: ``(n_s + measure_periods) T`` (min = typical = max);
- adaptive mode: min ``(n_s + min_periods) T``, max ``min((n_s + max_periods) T,
  max_time_s)``, typical halfway between (a guess: the noise decides when the
  confidence target is reached);
- plus the period switch: at least nothing, typically :data:`SWITCH_TYPICAL_S`, at most
  ``period_timeout_s``.

A plan's total is that sum over the frequencies, times the number of tunings.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from benchctl.ecu.config import CanTransport
from benchctl.plan.model import Plan, SettleConfig, StopConfig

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
        Bench time of one tuning (every frequency).
    total : DurationRange
        Bench time of the whole plan.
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

    @property
    def measurements(self) -> int:
        """Number of (tuning, frequency) points the sweep measures."""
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
    return PlanSummary(
        name=plan.name, description=plan.description, source=plan.source, target=_target(plan),
        dry_run_only=plan.dry_run_only, tunings=tuple(t.name for t in plan.tunings), points=points,
        per_tuning=per_tuning, total=per_tuning.scaled(len(plan.tunings)),
        calibrations=_calibrations(plan), signals=plan.signals.recorded(), event=plan.signals.event,
        estimator=plan.frequencies.estimator, settle=plan.settle, stop=plan.stop,
        output_dir=plan.output.directory,
    )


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
