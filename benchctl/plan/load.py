"""Read a plan file and validate it completely: :func:`load_plan`.

Every problem is collected (file, line, key path, message) and raised together as
:class:`~benchctl.plan.problems.PlanErrors`; no input, however broken, gives a
traceback. The ``sim:`` section is checked by the simulator's own
``sim.config.SimConfig.from_mapping``; its error keys are mapped back to lines.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from benchctl.plan.checks import PlanParts, check_plan
from benchctl.plan.ecu_section import EcuSection, read_ecu
from benchctl.plan.model import FrequencyPlan, Plan, SettleConfig
from benchctl.plan.problems import PlanErrors, PlanProblem, ProblemLog
from benchctl.plan.reader import Section, describe
from benchctl.plan.sections import (
    read_calibration_map,
    read_description,
    read_frequencies,
    read_oscillator,
    read_output,
    read_settle,
    read_signals,
    read_stop,
    read_tunings,
    to_plan_name,
)
from benchctl.plan.yaml_lines import KeyPath, YamlDocument, YamlLoadError, load_yaml

MAX_PLAN_BYTES = 1_000_000
"""A plan file larger than this is refused unread."""


class SimSectionError(Exception):
    """The ``sim:`` section is invalid (what a :data:`SimValidator` raises).

    Parameters
    ----------
    message : str
        What is wrong.
    key : str or None
        Dotted path inside ``sim:`` (``plant.tau_s``, ``noise[0]``), if known.
    """

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.key = key


SimValidator = Callable[[Mapping[str, Any]], None]
"""Checks a ``sim:`` mapping, raising :class:`SimSectionError`."""


def validate_sim_section(mapping: Mapping[str, Any]) -> None:
    """Check ``sim:`` with the simulator's own ``SimConfig.from_mapping``.

    Raises
    ------
    SimSectionError
        With the simulator's message and key path, or when the simulator is missing.
    """
    try:
        from sim.config import SimConfig, SimConfigError
    except ImportError as exc:
        raise SimSectionError(f"cannot be checked: the simulator is not importable ({exc})") from exc
    try:
        SimConfig.from_mapping(dict(mapping))
    except SimConfigError as exc:
        raise SimSectionError(getattr(exc, "message", str(exc)), getattr(exc, "key", None)) from exc
    except (ValueError, TypeError, KeyError) as exc:  # a simulator that checks less than it should
        raise SimSectionError(f"rejected by the simulator: {exc}") from exc


def load_plan(path: str | os.PathLike[str], *, sim_validator: SimValidator | None = None,
              base_dir: str | os.PathLike[str] | None = None) -> Plan:
    """Read and validate a test plan.

    Parameters
    ----------
    path : str or path-like
        The YAML plan. Relative paths inside it (``ecu.a2l``, a seed & key library)
        start at its folder.
    sim_validator : callable, optional
        Checks the ``sim:`` section; default :func:`validate_sim_section`.
    base_dir : path-like, optional
        Where relative paths start instead of the plan's folder (``benchctl resume``
        reads the plan's copy in a results directory as if it were the original).

    Returns
    -------
    Plan
        The validated plan.

    Raises
    ------
    PlanErrors
        Every problem found (a :class:`benchctl.errors.PlanError`, exit status 2).
    """
    file = os.fspath(path)
    document = _read_document(file)
    log = ProblemLog(file, document)
    for issue in document.issues:
        log.add(issue.path, issue.message, line=issue.line)
    plan = _build(log, document.data, Path(file).resolve(), sim_validator or validate_sim_section,
                  Path(base_dir).resolve() if base_dir is not None else None)
    log.raise_if_any()
    if plan is None:  # every part that fails records why; this keeps that promise explicit
        raise _fail(file, "invalid plan", 1)
    return plan


def _fail(file: str, message: str, line: int | None = None) -> PlanErrors:
    return PlanErrors([PlanProblem(file, line, "", message)])


def _read_document(file: str) -> YamlDocument:
    try:
        with open(file, "rb") as stream:
            raw = stream.read(MAX_PLAN_BYTES + 1)
    except FileNotFoundError:
        raise _fail(file, "no such plan file") from None
    except IsADirectoryError:
        raise _fail(file, "is a folder, not a plan file") from None
    except OSError as exc:
        raise _fail(file, f"cannot read the plan: {exc.strerror or exc}") from None
    if len(raw) > MAX_PLAN_BYTES:
        raise _fail(file, f"larger than {MAX_PLAN_BYTES} bytes: not a plan")
    text = _decode(file, raw)
    try:
        document = load_yaml(text)
    except YamlLoadError as exc:
        raise _fail(file, exc.message, exc.line) from None
    if document.data is None:
        raise _fail(file, "the plan is empty (it needs name:, signals:, oscillator:, tunings:, "
                    "frequencies:, stop:, and ecu: or sim:)", 1)
    if not isinstance(document.data, dict):
        raise _fail(file, "a plan is a mapping of sections (name:, ecu:, signals:, ...), "
                    f"got {describe(document.data)}", document.line(()))
    return document


def _decode(file: str, raw: bytes) -> str:
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        encoding = "utf-16"
    else:
        encoding = "utf-8-sig"
    try:
        return raw.decode(encoding)
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise _fail(file, f"not a text file: byte 0x{raw[exc.start]:02x} at offset {exc.start} "
                    f"is not {encoding.removesuffix('-sig').upper()}", line) from None


def _build(log: ProblemLog, data: dict[str, Any], source: Path, sim_validator: SimValidator,
           base_dir: Path | None = None) -> Plan | None:
    root = Section(log, (), data)
    name = root.get("name", to_plan_name, required=True)
    description = read_description(root)
    ecu = _read_ecu(root, base_dir or source.parent, has_sim="sim" in data)
    signals_section = root.section("signals", required=True)
    signals = read_signals(signals_section) if signals_section else None
    oscillator_section = root.section("oscillator", required=True)
    oscillator = read_oscillator(oscillator_section) if oscillator_section else None
    setup_section = root.section("setup")
    setup = read_calibration_map(setup_section) if setup_section else None
    if "setup" not in data:
        setup = {}
    tunings = read_tunings(root)
    frequencies_section = root.section("frequencies", required=True)
    settle = read_settle(frequencies_section.section("settle")) if frequencies_section else None
    settle_mode = settle.mode if settle is not None else "adaptive"
    frequencies = read_frequencies(frequencies_section, settle_mode) if frequencies_section else None
    stop_section = root.section("stop", required=True)
    stop = read_stop(stop_section) if stop_section else None
    output_section = root.section("output")
    output = read_output(output_section, name)
    if "output" in data and output_section is None:  # present but not a mapping
        output = None
    sim = _read_sim(root, sim_validator)
    root.finish()
    parts = (name, signals, oscillator, setup, tunings, frequencies, settle, stop, output)
    if None in parts:
        return None
    assert settle is not None and frequencies is not None and signals is not None and oscillator is not None
    assert setup is not None and tunings is not None and stop is not None  # checked just above
    if settle.mode == "adaptive":
        _check_adaptive_feasible(log, frequencies.periods_s, settle, frequencies.given_as)
        _check_auto_feasible(log, frequencies, settle)
    check_plan(log, PlanParts(ecu=ecu.config, sim_a2l=ecu.sim_a2l, signals=signals, oscillator=oscillator,
                              setup=setup, tunings=tunings, frequencies=frequencies, stop=stop))
    if len(log):
        return None
    return Plan(name=name, description=description, source=source, ecu=ecu.config,  # type: ignore[arg-type]
                signals=signals, oscillator=oscillator, setup=setup, tunings=tunings,  # type: ignore[arg-type]
                frequencies=frequencies, settle=settle, stop=stop, output=output,  # type: ignore[arg-type]
                sim=sim, sim_a2l=ecu.sim_a2l)


def _read_ecu(root: Section, plan_dir: Path, *, has_sim: bool) -> EcuSection:
    if not root.has("ecu"):
        if not has_sim:
            root.missing("ecu", "missing required key 'ecu' (only a dry-run-only plan with sim: may omit it)")
        return EcuSection(None)
    section = Section.of(root.log, ("ecu",), root.mapping["ecu"])
    return read_ecu(section, plan_dir, has_sim=has_sim) if section else EcuSection(None)


def _read_sim(root: Section, validator: SimValidator) -> dict[str, Any] | None:
    if not root.has("sim"):
        return None
    value = root.mapping["sim"]
    if not isinstance(value, dict):
        root.log.add(("sim",), f"expected a mapping (key: value lines), got {describe(value)}")
        return None
    try:
        validator(value)
    except SimSectionError as exc:
        path = _sim_key_path(exc.key)
        message = exc.message
        if exc.key and message.startswith(f"{exc.key}: "):
            message = message[len(exc.key) + 2:]
        root.log.add(path, message)
    return value


def _sim_key_path(key: str | None) -> KeyPath:
    path: list[str | int] = ["sim"]
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", key or ""):
        path.append(int(part[1:-1]) if part.startswith("[") else part)
    return tuple(path)


def _check_adaptive_feasible(log: ProblemLog, periods_s: tuple[float, ...], settle: SettleConfig, key: str) -> None:
    """Adaptive mode: settling plus ``min_periods`` must fit into ``max_time_s`` at every period."""
    needed = settle.settle_periods + settle.min_periods
    for index, period_s in enumerate(periods_s):
        if needed * period_s > settle.max_time_s:
            log.add(("frequencies", key, index),
                    f"at a period of {period_s:g} s, {settle.settle_periods} settling + "
                    f"{settle.min_periods} measured periods take {needed * period_s:g} s, more than "
                    f"settle.max_time_s = {settle.max_time_s:g} s: the point can never finish")


def _check_auto_feasible(log: ProblemLog, frequencies: FrequencyPlan, settle: SettleConfig) -> None:
    """The longest period of an auto band must fit in ``settle.max_time_s`` as a point must."""
    if frequencies.auto is None:
        return
    needed = settle.settle_periods + settle.min_periods
    longest_s = frequencies.auto.periods_s[0]
    if needed * longest_s > settle.max_time_s:
        log.add(("frequencies", "auto", frequencies.auto.given_as),
                f"at the band's longest period, {longest_s:.3g} s, {settle.settle_periods} settling + "
                f"{settle.min_periods} measured periods take {needed * longest_s:.3g} s, more than "
                f"settle.max_time_s = {settle.max_time_s:g} s: raise max_time_s or the band's low end")
