"""Readers for the plan sections other than ``ecu:`` (each records its own problems).

Each ``read_*`` takes the section's :class:`~benchctl.plan.reader.Section` (or the root)
and returns the typed value, or ``None`` when something in it is wrong.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchctl.plan.model import (
    ESTIMATORS,
    SETTLE_MODES,
    AmplitudeRange,
    AutoBand,
    FrequencyPlan,
    OperatingPointRule,
    OscillatorConfig,
    OutputConfig,
    RefineConfig,
    ResponseLimit,
    SettleConfig,
    SignalsConfig,
    StopConfig,
    Tuning,
    Watchdog,
)
from benchctl.plan.reader import Invalid, Section, convert_item, describe, to_float, to_name, to_str

PLAN_NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._=+-]{0,99}$")


def to_plan_name(value: Any) -> str:
    """A plan name that is safe as a file name."""
    name = to_str(value)
    if not PLAN_NAME_PATTERN.match(name):
        raise Invalid(f"{name!r} cannot name output files: use letters, digits and - _ . = + "
                      "(at most 100, not starting with a dot)")
    return name


def to_calibration_value(value: Any) -> float:
    """A physical calibration value; ``true``/``false`` are 1 and 0."""
    return float(value) if isinstance(value, bool) else to_float(value)


def to_event(value: Any) -> str | int:
    """A DAQ event: a name, or a channel number 0..65535."""
    if isinstance(value, int) and not isinstance(value, bool):
        if not 0 <= value <= 0xFFFF:
            raise Invalid(f"event channel must be 0..65535, got {value}")
        return value
    return to_str(value)


def read_signals(section: Section) -> SignalsConfig | None:
    """Validate ``signals:``; every recorded name once."""
    hw = section.name("hw", required=True)
    ch = section.name("ch", required=True)
    osc = section.name("osc")
    period = section.name("period", required=True)
    items = section.sequence("extra", what="signal names") or []
    extra = [convert_item(section.log, (*section.where("extra"), i), v, to_name) for i, v in enumerate(items)]
    event = section.get("event", to_event, required=True)
    section.finish()
    seen: dict[str, str] = {}
    ok = True
    named: list[tuple[str | int, str | None]] = [("hw", hw), ("ch", ch), ("osc", osc), ("period", period)]
    named += [(i, name) for i, name in enumerate(extra)]
    for key, name in named:
        if name is None:
            continue
        path = section.where(key) if isinstance(key, str) else (*section.where("extra"), key)
        if name in seen:
            section.log.add(path, f"{name!r} is already recorded as signals.{seen[name]}")
            ok = False
        else:
            seen[name] = key if isinstance(key, str) else f"extra[{key}]"
    if not ok or None in (hw, ch, period, event) or None in extra:
        return None
    return SignalsConfig(hw=hw, ch=ch, period=period, osc=osc,  # type: ignore[arg-type]
                         extra=tuple(extra), event=event)  # type: ignore[arg-type]


def read_oscillator(section: Section) -> OscillatorConfig | None:
    """Validate ``oscillator:``: three different calibrations."""
    period = section.name("period", required=True)
    amplitude = section.name("amplitude", required=True)
    enable = section.name("enable")
    section.finish()
    ok = True
    if amplitude is not None and amplitude == period:
        section.log.add(section.where("amplitude"), "must differ from oscillator.period")
        ok = False
    if enable is not None and enable in (period, amplitude):
        section.log.add(section.where("enable"), "must differ from oscillator.period and .amplitude")
        ok = False
    if not ok or period is None or amplitude is None:
        return None
    return OscillatorConfig(period=period, amplitude=amplitude, enable=enable)


def read_calibration_map(section: Section) -> dict[str, float] | None:
    """Validate a ``{calibration: value}`` mapping (``setup:``, a tuning's ``calibration:``)."""
    values: dict[str, float] = {}
    ok = True
    for name, value in section.mapping.items():
        section.has(name)
        path = section.where(name)
        if convert_item(section.log, path, name, to_name) is None:
            ok = False
            continue
        number = convert_item(section.log, path, value, to_calibration_value)
        if number is None:
            ok = False
            continue
        values[name] = number
    return values if ok else None


def read_tunings(root: Section) -> tuple[Tuning, ...] | None:
    """Validate ``tunings:``: at least one, unique names, each a ``calibration:`` mapping."""
    items = root.sequence("tunings", required=True, what="tunings ({name: ..., calibration: {...}})")
    if items is None:
        return None
    if not items:
        root.log.add(root.where("tunings"), "needs at least one tuning")
        return None
    tunings: list[Tuning] = []
    first_index: dict[str, int] = {}
    ok = True
    for index, item in enumerate(items):
        section = Section.of(root.log, (*root.where("tunings"), index), item)
        if section is None:
            ok = False
            continue
        name = section.get("name", to_str, required=True)
        calibration_section = section.section("calibration", required=True)
        calibration = read_calibration_map(calibration_section) if calibration_section else None
        section.finish()
        if name is not None and name in first_index:
            root.log.add(section.where("name"), f"tuning name {name!r} is already used by tunings[{first_index[name]}]")
            ok = False
        elif name is not None:
            first_index[name] = index
        if name is None or calibration is None:
            ok = False
            continue
        tunings.append(Tuning(name=name, calibration=calibration))
    return tuple(tunings) if ok else None


def read_frequencies(section: Section, settle_mode: str = "adaptive") -> FrequencyPlan | None:
    """Validate ``frequencies:`` (without ``settle:``, see :func:`read_settle`).

    ``settle_mode`` (the plan's ``settle.mode``) gives ``refine``'s default: on in
    adaptive mode, off in fixed mode.
    """
    given = [key for key in ("periods_s", "omega_rad_s", "auto") if section.has(key)]
    periods: tuple[float, ...] | None = None
    auto: AutoBand | None = None
    if len(given) >= 2:
        section.log.add(section.path, f"give {' or '.join(given)}, not "
                        f"{'both' if len(given) == 2 else 'all three'}")
    elif not given:
        section.missing("periods_s", "missing required key 'periods_s' (or 'omega_rad_s'), or auto: "
                        "with a band")
    elif given[0] == "auto":
        auto_section = section.section("auto")
        auto = _auto_band(auto_section) if auto_section is not None else None
        periods = () if auto is not None else None
    else:
        values = section.number_list(given[0], gt=0)
        if values is not None:
            periods = values if given[0] == "periods_s" else tuple(2.0 * math.pi / w for w in values)
            periods = _unique_periods(section, given[0], values, periods)
    raw = section.mapping.get(given[0]) if len(given) == 1 and given[0] != "auto" else None
    count = len(raw) if isinstance(raw, list) and raw else (0 if auto is not None else None)
    amplitude = _amplitudes(section, count, auto=auto is not None)
    refine = _refine(section, settle_mode, auto=auto is not None)
    response = _response(section)
    if periods is None:
        amplitude = None
    estimator = section.string("estimator", default="default", choices=ESTIMATORS)
    section.has("settle")  # read by read_settle
    section.finish()
    if amplitude is not None:
        ranged = amplitude.range is not None
        if ranged and response is None and "response" not in section.mapping:
            section.log.add(section.where("amplitude"), "an amplitude range needs frequencies.response: "
                            "the limit the chosen amplitude keeps the response in")
            return None
        if not ranged and response is not None:
            section.log.add(section.where("response"), "needs an amplitude range "
                            "(amplitude: {min: ..., max: ...}) to choose the amplitude from")
            return None
    if periods is None or amplitude is None or estimator is None or refine is None:
        return None
    if "response" in section.mapping and response is None:
        return None
    return FrequencyPlan(periods_s=periods, amplitudes=amplitude.values, estimator=estimator,  # type: ignore[arg-type]
                         given_as=given[0], auto=auto, refine=refine,  # type: ignore[arg-type]
                         amplitude_range=amplitude.range, response=response,
                         default_amplitude=amplitude.single)


def _auto_band(section: Section) -> AutoBand | None:
    """``frequencies.auto:``: ``band_rad_s: [lo, hi]`` or ``band_periods_s: [long, short]``."""
    given = [key for key in ("band_rad_s", "band_periods_s") if section.has(key)]
    d = AutoBand(1.0, 2.0)
    coarse = section.number("coarse_octaves", default=d.coarse_octaves, gt=0, le=3)
    max_points = section.integer("max_points", default=d.max_points, ge=2, le=200)
    section.finish()
    if len(given) != 1:
        message = ("give band_rad_s or band_periods_s, not both" if given else
                   "missing required key 'band_rad_s' (or 'band_periods_s'): the band to choose "
                   "the frequencies in")
        section.log.add(section.path, message)
        return None
    key = given[0]
    values = section.number_list(key, gt=0)
    if values is None or coarse is None or max_points is None:
        return None
    if len(values) != 2:
        section.log.add(section.where(key), f"needs two values [{'lo, hi' if key == 'band_rad_s' else 'longest, shortest'}], "
                        f"got {len(values)}")
        return None
    omegas = values if key == "band_rad_s" else tuple(2.0 * math.pi / p for p in values)
    lo, hi = min(omegas), max(omegas)
    if hi / lo < 2.0 ** 0.5:
        section.log.add(section.where(key), f"the band {lo:.3g}-{hi:.3g} rad/s is narrower than half an "
                        "octave: give a wider band, or the periods themselves (periods_s)")
        return None
    return AutoBand(lo_rad_s=lo, hi_rad_s=hi, coarse_octaves=coarse, max_points=max_points,
                    given_as=key)  # type: ignore[arg-type]


def _refine(section: Section, settle_mode: str, *, auto: bool) -> RefineConfig | None:
    """``frequencies.refine:``: ``true``/``false`` or a mapping of settings."""
    default = settle_mode == "adaptive"
    d = RefineConfig()
    if not section.has("refine"):
        return RefineConfig(enabled=default or auto)
    raw = section.mapping["refine"]
    if isinstance(raw, bool):
        if auto and not raw:
            section.log.add(section.where("refine"), "frequencies.auto always refines: leave "
                            "refine out, or give its settings")
            return None
        return RefineConfig(enabled=raw or auto)
    sub = Section.of(section.log, section.where("refine"), {} if raw is None else raw)
    if sub is None:
        return None
    enabled = sub.boolean("enabled", default=default or auto)
    bracket = sub.number("max_bracket_octaves", default=d.max_bracket_octaves, gt=0, le=2)
    gap = sub.number("max_gap_octaves", default=d.max_gap_octaves, gt=0, le=6)
    max_added = sub.integer("max_added", default=d.max_added, ge=0, le=100)
    sub.finish()
    if None in (enabled, bracket, gap, max_added):
        return None
    if auto and not enabled:
        sub.log.add(sub.where("enabled"), "frequencies.auto always refines")
        return None
    return RefineConfig(enabled=enabled, max_bracket_octaves=bracket, max_gap_octaves=gap,  # type: ignore[arg-type]
                        max_added=max_added)  # type: ignore[arg-type]


def _response(section: Section) -> ResponseLimit | None:
    """``frequencies.response:``: ``{signal: hw | ch | <recorded>, max: ..., min: ...}``."""
    sub = section.section("response")
    if sub is None:
        return None
    signal = sub.name("signal", required=True)
    upper = sub.number("max", required=True, gt=0)
    lower = sub.number("min", gt=0)
    fraction = sub.number("target_fraction", default=0.5, gt=0, le=1)
    sub.finish()
    if signal is None or upper is None or fraction is None or ("min" in sub.mapping and lower is None):
        return None
    if lower is not None and lower >= upper:
        sub.log.add(sub.where("min"), f"must be < max ({upper:g}), got {lower:g}")
        return None
    return ResponseLimit(signal=signal, max=upper, min=lower, target_fraction=fraction)


def _unique_periods(section: Section, key: str, values: tuple[float, ...],
                    periods: tuple[float, ...]) -> tuple[float, ...] | None:
    first: dict[float, int] = {}
    ok = True
    for index, value in enumerate(values):
        if value in first:
            section.log.add((*section.where(key), index),
                            f"{value:g} is already {key}[{first[value]}]: each frequency once")
            ok = False
        else:
            first[value] = index
    return periods if ok else None


@dataclass(frozen=True)
class _Amplitude:
    """What ``amplitude:`` / ``amplitudes:`` said."""

    values: tuple[float, ...]
    single: float | None = None
    range: AmplitudeRange | None = None


def _amplitudes(section: Section, count: int | None, *, auto: bool = False) -> _Amplitude | None:
    """``amplitude`` (a number repeated ``count`` times, or a range ``{min:, max:, start:}``)
    or ``amplitudes`` (``count`` numbers; not with ``auto``)."""
    given = [key for key in ("amplitude", "amplitudes") if section.has(key)]
    if len(given) == 2:
        section.log.add(section.path, "give amplitude (one for all) or amplitudes (one per frequency), not both")
        return None
    if not given:
        section.missing("amplitude", "missing required key 'amplitude' (or 'amplitudes', one per frequency)")
        return None
    if given[0] == "amplitude":
        if isinstance(section.mapping["amplitude"], dict):
            return _amplitude_range(section, count)
        amplitude = section.number("amplitude", ge=0)
        if amplitude is None or count is None:
            return None
        return _Amplitude((amplitude,) * count, single=amplitude)
    if auto:
        section.log.add(section.where("amplitudes"), "one amplitude per frequency needs the frequencies: "
                        "with auto give amplitude (a number or {min: ..., max: ...})")
        return None
    amplitudes = section.number_list("amplitudes", ge=0)
    raw = section.mapping["amplitudes"]
    if count is not None and isinstance(raw, list) and raw and len(raw) != count:
        section.log.add(section.where("amplitudes"),
                        f"has {len(raw)} values for {count} frequencies: one per frequency")
        return None
    if amplitudes is None or count is None:
        return None
    return _Amplitude(amplitudes)


def _amplitude_range(section: Section, count: int | None) -> _Amplitude | None:
    sub = Section(section.log, section.where("amplitude"), section.mapping["amplitude"])
    lower = sub.number("min", required=True, gt=0)
    upper = sub.number("max", required=True, gt=0)
    start = sub.number("start", gt=0)
    sub.finish()
    if lower is None or upper is None or ("start" in sub.mapping and start is None):
        return None
    if upper < lower:
        sub.log.add(sub.where("max"), f"must be >= min ({lower:g}), got {upper:g}")
        return None
    start = lower if start is None else start
    if not lower <= start <= upper:
        sub.log.add(sub.where("start"), f"must lie in [min, max] = [{lower:g}, {upper:g}], got {start:g}")
        return None
    if count is None:
        return None
    return _Amplitude((start,) * count, range=AmplitudeRange(min=lower, max=upper, start=start))


def read_settle(section: Section | None) -> SettleConfig | None:
    """Validate ``frequencies.settle:`` (absent: the defaults)."""
    if section is None:
        return SettleConfig()
    d = SettleConfig()
    mode = section.string("mode", default=d.mode, choices=SETTLE_MODES)
    min_periods = section.integer("min_periods", default=d.min_periods, ge=1)
    max_periods = section.integer("max_periods", default=d.max_periods, ge=1)
    max_time_s = section.number("max_time_s", default=d.max_time_s, gt=0)
    ci_gain_db = section.number("ci_gain_db", default=d.ci_gain_db, gt=0)
    ci_phase_deg = section.number("ci_phase_deg", default=d.ci_phase_deg, gt=0, lt=180)
    settle_periods = section.integer("settle_periods", default=d.settle_periods, ge=0)
    measure_periods = section.integer("measure_periods", default=d.measure_periods, ge=1)
    period_timeout_s = section.number("period_timeout_s", default=d.period_timeout_s, gt=0)
    critical_ci_factor = section.number("critical_ci_factor", default=d.critical_ci_factor,
                                        gt=0, le=1)
    section.finish()
    values = (mode, min_periods, max_periods, max_time_s, ci_gain_db, ci_phase_deg,
              settle_periods, measure_periods, period_timeout_s, critical_ci_factor)
    if min_periods is not None and max_periods is not None and max_periods < min_periods:
        section.log.add(section.where("max_periods"), f"must be >= min_periods ({min_periods}), got {max_periods}")
        return None
    if None in values:
        return None
    return SettleConfig(*values)  # type: ignore[arg-type]


def read_stop(section: Section) -> StopConfig | None:
    """Validate ``stop:``; both margin thresholds must be given (``null`` disables one)."""
    gm = section.number("min_gain_margin_db", required=True, nullable=True, ge=0)
    pm = section.number("min_phase_margin_deg", required=True, nullable=True, ge=0, lt=180)
    missing = [k for k in ("min_gain_margin_db", "min_phase_margin_deg") if k not in section.mapping]
    watchdogs = _watchdogs(section)
    growth_factor = section.number("growth_factor", default=2.0, gt=1)
    growth_periods = section.integer("growth_periods", default=5, ge=1)
    daq_timeout_s = section.number("daq_timeout_s", default=1.0, gt=0)
    quiet_s = section.number("quiet_s", default=2.0, ge=0)
    kick_periods = section.number("kick_periods", default=1.0, ge=0, le=5)
    predict = section.get("predict", _to_bool, default=True)
    remeasure = section.integer("remeasure", default=2, ge=0)
    operating_point = _operating_point(section)
    section.finish()
    if missing or watchdogs is None or operating_point is None or None in (
            growth_factor, growth_periods, daq_timeout_s, quiet_s, kick_periods, predict, remeasure):
        return None
    if _invalid(section, "min_gain_margin_db", gm) or _invalid(section, "min_phase_margin_deg", pm):
        return None
    return StopConfig(min_gain_margin_db=gm, min_phase_margin_deg=pm, watchdogs=watchdogs,
                      growth_factor=growth_factor, growth_periods=growth_periods,  # type: ignore[arg-type]
                      daq_timeout_s=daq_timeout_s, quiet_s=quiet_s,  # type: ignore[arg-type]
                      kick_periods=kick_periods,  # type: ignore[arg-type]
                      predict=predict, operating_point=operating_point,  # type: ignore[arg-type]
                      remeasure=remeasure)  # type: ignore[arg-type]


def _to_bool(value: Any) -> bool:
    if not isinstance(value, bool):
        raise Invalid(f"must be true or false, got {describe(value)}")
    return value


def _item_sections(parent: Section, key: str, what: str) -> tuple[list[Section], bool] | None:
    """The mappings of the list ``key`` as sections; None when the key is there but no list.

    The flag is False when an item is not a mapping (already recorded as a problem).
    """
    items = parent.sequence(key, what=what)
    if items is None:
        return ([], True) if key not in parent.mapping else None
    sections = [Section.of(parent.log, (*parent.where(key), index), item) for index, item in enumerate(items)]
    return [s for s in sections if s is not None], None not in sections


def _operating_point(stop: Section) -> tuple[OperatingPointRule, ...] | None:
    found = _item_sections(stop, "operating_point", "operating-point rules ({signal: ..., tolerance: ...})")
    if found is None:
        return None
    sections, ok = found
    rules: list[OperatingPointRule] = []
    for section in sections:
        signal = section.name("signal", required=True)
        tolerance = section.number("tolerance", required=True, gt=0)
        section.finish()
        if signal is None or tolerance is None:
            ok = False
            continue
        rules.append(OperatingPointRule(signal=signal, tolerance=tolerance))
    return tuple(rules) if ok else None


def _invalid(section: Section, key: str, value: float | None) -> bool:
    """A nullable threshold that came back ``None`` although not written as ``null``."""
    return value is None and section.mapping.get(key) is not None


def _watchdogs(stop: Section) -> tuple[Watchdog, ...] | None:
    found = _item_sections(stop, "watchdogs", "watchdogs ({signal: ..., min: ..., max: ...})")
    if found is None:
        return None
    sections, ok = found
    watchdogs: list[Watchdog] = []
    for section in sections:
        signal = section.name("signal", required=True)
        lower = section.number("min", nullable=True)
        upper = section.number("max", nullable=True)
        section.finish()
        if section.mapping.get("min") is None and section.mapping.get("max") is None:
            section.log.add(section.path, "needs min:, max: or both")
            ok = False
        elif lower is not None and upper is not None and lower > upper:
            section.log.add(section.where("max"), f"must be >= min ({lower:g}), got {upper:g}")
            ok = False
        if signal is None or (lower is None and section.mapping.get("min") is not None) or (
            upper is None and section.mapping.get("max") is not None
        ):
            ok = False
            continue
        watchdogs.append(Watchdog(signal=signal, lower=lower, upper=upper))
    return tuple(watchdogs) if ok else None


def read_output(section: Section | None, plan_name: str | None) -> OutputConfig | None:
    """Validate ``output:`` (absent: ``results/<plan name>``)."""
    default = Path("results") / (plan_name or "plan")
    if section is None:
        return OutputConfig(directory=default)
    directory = section.get("dir", to_str)
    section.finish()
    if directory is None and "dir" in section.mapping:
        return None
    return OutputConfig(directory=Path(directory).expanduser() if directory else default)


def read_description(root: Section) -> str | None:
    """``description:``: free text, may be absent or empty."""

    def convert(value: Any) -> str:
        if not isinstance(value, str):
            raise Invalid(f"expected text, got {describe(value)} (quote it)")
        return value.strip()

    return root.get("description", convert, default="", nullable=True) or ""
