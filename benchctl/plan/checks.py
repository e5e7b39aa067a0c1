"""Checks across sections, run once every section is valid on its own.

- the oscillator's calibrations are the sweep's: neither setup nor a tuning writes them;
- a calibration is either in setup or in the tunings, and every tuning sets the same
  ones, so that what the ECU holds at any time (and what is restored) is unambiguous;
- every value written lies inside the plan's ``limits`` and the explicit symbols' bounds,
  and every limit names a calibration the plan writes (a misspelt limit protects nothing);
- with an explicit symbol table and no A2L, every name is in it, with the right kind;
- every watchdog watches a recorded signal.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from benchctl.ecu.config import EcuConfig, SymbolDef
from benchctl.plan.model import FrequencyPlan, OscillatorConfig, SignalsConfig, StopConfig, Tuning
from benchctl.plan.problems import ProblemLog, did_you_mean
from benchctl.plan.yaml_lines import KeyPath


@dataclass(frozen=True)
class PlanParts:
    """The validated sections the cross-checks look at."""

    ecu: EcuConfig | None
    sim_a2l: bool
    signals: SignalsConfig
    oscillator: OscillatorConfig
    setup: dict[str, float]
    tunings: tuple[Tuning, ...]
    frequencies: FrequencyPlan
    stop: StopConfig


@dataclass(frozen=True)
class _Write:
    """One value the plan writes to a calibration, and where the plan says so."""

    name: str
    value: float
    path: KeyPath


def check_plan(log: ProblemLog, parts: PlanParts) -> None:
    """Run every cross-section check, recording problems in ``log``."""
    _check_oscillator_ownership(log, parts)
    _check_setup_vs_tunings(log, parts)
    _check_same_names_in_tunings(log, parts.tunings)
    if parts.ecu is not None:
        _check_limits(log, parts, parts.ecu)
        _check_symbols(log, parts, parts.ecu)
    recorded = parts.signals.recorded()
    for index, rule in enumerate(parts.stop.operating_point):
        if rule.signal not in recorded:
            log.add(("stop", "operating_point", index, "signal"),
                    f"{rule.signal!r} is not recorded: add it to signals.extra"
                    f"{did_you_mean(rule.signal, recorded)}")
    for index, watchdog in enumerate(parts.stop.watchdogs):
        if watchdog.signal not in recorded:
            log.add(("stop", "watchdogs", index, "signal"),
                    f"{watchdog.signal!r} is not recorded: add it to signals.extra"
                    f"{did_you_mean(watchdog.signal, recorded)}")


def _check_oscillator_ownership(log: ProblemLog, parts: PlanParts) -> None:
    roles = {parts.oscillator.period: "period", parts.oscillator.amplitude: "amplitude"}
    if parts.oscillator.enable:
        roles[parts.oscillator.enable] = "enable"
    for name in parts.setup:
        if name in roles:
            log.add(("setup", name), f"is the oscillator's {roles[name]} calibration "
                    f"(oscillator.{roles[name]}): the sweep writes it, leave it out of setup")
    for index, tuning in enumerate(parts.tunings):
        for name in tuning.calibration:
            if name in roles:
                log.add(("tunings", index, "calibration", name),
                        f"is the oscillator's {roles[name]} calibration (oscillator.{roles[name]}): "
                        "a tuning must not write it, the sweep sets it per frequency")


def _check_setup_vs_tunings(log: ProblemLog, parts: PlanParts) -> None:
    for index, tuning in enumerate(parts.tunings):
        for name in tuning.calibration:
            if name in parts.setup:
                log.add(("tunings", index, "calibration", name),
                        f"is also in setup (line {log.document.line(('setup', name))}): put it "
                        "in setup or in every tuning, not both")


def _check_same_names_in_tunings(log: ProblemLog, tunings: tuple[Tuning, ...]) -> None:
    if not tunings:
        return
    reference = tunings[0]
    for index, tuning in enumerate(tunings[1:], start=1):
        for name in reference.calibration:
            if name not in tuning.calibration:
                log.add(("tunings", index, "calibration"),
                        f"does not set {name!r}, which tunings[0] ({reference.name!r}) sets: every "
                        "tuning must set the same calibrations, or a value carries over")
        for name in tuning.calibration:
            if name not in reference.calibration:
                log.add(("tunings", index, "calibration", name),
                        f"is not set by tunings[0] ({reference.name!r}): every tuning must set "
                        "the same calibrations, or a value carries over")


def _writes(log: ProblemLog, parts: PlanParts) -> Iterator[_Write]:
    for name, value in parts.setup.items():
        yield _Write(name, value, ("setup", name))
    for index, tuning in enumerate(parts.tunings):
        for name, value in tuning.calibration.items():
            yield _Write(name, value, ("tunings", index, "calibration", name))
    per_point = ("frequencies", "amplitudes") in log.document.lines
    for index, point in enumerate(parts.frequencies.points):
        yield _Write(parts.oscillator.period, point.period_s,
                     ("frequencies", parts.frequencies.given_as, index))
        path: KeyPath = ("frequencies", "amplitudes", index) if per_point else ("frequencies", "amplitude")
        yield _Write(parts.oscillator.amplitude, point.amplitude, path)


def _check_limits(log: ProblemLog, parts: PlanParts, ecu: EcuConfig) -> None:
    symbols = {symbol.name: symbol for symbol in ecu.symbols}
    reported: set[tuple[KeyPath, str]] = set()
    for write in _writes(log, parts):
        bounds = []
        if write.name in ecu.limits:
            lower, upper = ecu.limits[write.name]
            bounds.append((lower, upper, f"the plan's limits (ecu.limits.{write.name})"))
        symbol = symbols.get(write.name)
        if symbol is not None and (symbol.lower is not None or symbol.upper is not None):
            bounds.append((symbol.lower, symbol.upper, "the bounds of its symbol (ecu.symbols)"))
        for lower, upper, source in bounds:
            too_low = lower is not None and write.value < lower
            too_high = upper is not None and write.value > upper
            if (too_low or too_high) and (write.path, source) not in reported:
                reported.add((write.path, source))
                log.add(write.path, f"{write.value:g} for {write.name} is outside {source} "
                        f"[{_bound(lower, '-inf')}, {_bound(upper, 'inf')}]")
    written = set(_written_names(parts))
    for name in ecu.limits:
        if name not in written:
            log.add(("ecu", "limits", name), "is not a calibration this plan writes, so the limit "
                    f"protects nothing{did_you_mean(name, written)}")


def _check_symbols(log: ProblemLog, parts: PlanParts, ecu: EcuConfig) -> None:
    symbols = {symbol.name: symbol for symbol in ecu.symbols}
    complete = ecu.a2l is None and not parts.sim_a2l  # the symbol table is all there is
    for path, name in _signal_uses(parts.signals):
        if complete and name not in symbols:
            log.add(path, f"{name!r} is not in ecu.symbols (and there is no A2L)"
                    f"{did_you_mean(name, symbols)}")
    for path, name in _calibration_uses(parts):
        symbol: SymbolDef | None = symbols.get(name)
        if symbol is None:
            if complete:
                log.add(path, f"{name!r} is not in ecu.symbols (and there is no A2L)"
                        f"{did_you_mean(name, symbols)}")
        elif symbol.kind != "calibration":
            log.add(path, f"{name!r} is a measurement in ecu.symbols: only calibrations can be written")


def _signal_uses(signals: SignalsConfig) -> Iterator[tuple[KeyPath, str]]:
    for key in ("hw", "ch", "osc", "period"):
        name = getattr(signals, key)
        if name:
            yield ("signals", key), name
    for index, name in enumerate(signals.extra):
        yield ("signals", "extra", index), name


def _calibration_uses(parts: PlanParts) -> Iterator[tuple[KeyPath, str]]:
    for key in ("period", "amplitude", "enable"):
        name = getattr(parts.oscillator, key)
        if name:
            yield ("oscillator", key), name
    for name in parts.setup:
        yield ("setup", name), name
    for index, tuning in enumerate(parts.tunings):
        for name in tuning.calibration:
            yield ("tunings", index, "calibration", name), name


def _written_names(parts: PlanParts) -> Iterator[str]:
    for _, name in _calibration_uses(parts):
        yield name


def _bound(value: float | None, unbounded: str) -> str:
    return unbounded if value is None else f"{value:g}"
