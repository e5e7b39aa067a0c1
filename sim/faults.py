"""Fault injection: the ``faults:`` entries of the simulator configuration.

Each entry is a mapping with a ``kind`` and that kind's fields; the list is validated
by :func:`parse_faults` (unknown kinds and keys get a did-you-mean) and applied by
:class:`sim.fault_injector.FaultInjector` in the runner, for CAN and Ethernet alike.

``nth`` counts from 1 since the simulator started, over the answers (``busy``: the
commands) the slave gives while it is connected, only those to ``command`` when that
is set. ``at_s`` and ``duration_s`` are simulated ECU time since power-on (the
simulator's own clock, which a ``reset`` does not restart); ``delay_s`` is wall-clock
time, because it is the master's (wall-clock) timeout it is meant to provoke.

========================  =========================================================
kind                      fields (default)
========================  =========================================================
``delay_answer``          ``nth``, ``delay_s``, ``command`` (any): that answer is sent
                          ``delay_s`` late; later commands are answered meanwhile
``drop_answer``           ``nth``, ``command`` (any): that answer is never sent
``busy``                  ``nth``, ``command`` (any): that command is not executed and
                          answered ERR_CMD_BUSY
``silence``               ``at_s``, ``duration_s``: no packet either way (commands
                          ignored, DAQ and answers lost); the ECU keeps running
``reset``                 ``at_s``, ``boot_s`` (0), ``restart_clock`` (true): the ECU
                          reboots: calibrations back at boot values, DAQ freed, session
                          ended (silent until CONNECT), seed & key locked again, the
                          XCP clock restarts from 0, TCP connection closed; silent for
                          ``boot_s`` more
``daq_loss``              ``rate``, ``seed`` (0): each DAQ packet is lost with
                          probability ``rate``
``jitter``                ``max_cycles``, ``seed`` (0), ``rate`` (0.05), ``event`` (all),
                          ``catch_up_us`` (30): with probability ``rate`` a sample of the
                          event's task is stamped and sent up to ``max_cycles`` cycles
                          late; the samples due meanwhile follow ``catch_up_us`` apart;
                          nothing is lost and the data are those of the sample's cycle
========================  =========================================================

A lost packet still takes its place in the XCP-on-Ethernet counter (CTR): it was sent
and lost on the way, so the master sees the gap.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Union

from sim.xcp.constants import Command


class FaultSpecError(ValueError):
    """A ``faults:`` entry is invalid; ``key`` is relative to the list (``[2].nth``)."""

    def __init__(self, message: str, key: str) -> None:
        self.message = message
        self.key = key
        super().__init__(f"{key}: {message}")


def _check(predicate: typing.Callable[[Any], bool], text: str) -> dict[str, Any]:
    return {"check": (predicate, text)}


_NTH = _check(lambda v: v >= 1, "must be >= 1")
_POS = _check(lambda v: v > 0.0, "must be > 0")
_NONNEG = _check(lambda v: v >= 0.0, "must be >= 0")
_RATE = _check(lambda v: 0.0 <= v <= 1.0, "must be in [0, 1]")


@dataclass(frozen=True)
class DelayAnswer:
    """The ``nth`` answer (to ``command``) is sent ``delay_s`` wall-clock seconds late."""

    kind: ClassVar[str] = "delay_answer"
    nth: int = field(metadata=_NTH)
    delay_s: float = field(metadata=_POS)
    command: str | None = None


@dataclass(frozen=True)
class DropAnswer:
    """The ``nth`` answer (to ``command``) is never sent."""

    kind: ClassVar[str] = "drop_answer"
    nth: int = field(metadata=_NTH)
    command: str | None = None


@dataclass(frozen=True)
class Busy:
    """The ``nth`` command (``command``) is not executed and answered ERR_CMD_BUSY."""

    kind: ClassVar[str] = "busy"
    nth: int = field(metadata=_NTH)
    command: str | None = None


@dataclass(frozen=True)
class Silence:
    """No packet either way from ECU time ``at_s`` for ``duration_s``."""

    kind: ClassVar[str] = "silence"
    at_s: float = field(metadata=_NONNEG)
    duration_s: float = field(metadata=_POS)


@dataclass(frozen=True)
class Reset:
    """The ECU reboots at ECU time ``at_s`` and stays silent ``boot_s`` longer."""

    kind: ClassVar[str] = "reset"
    at_s: float = field(metadata=_NONNEG)
    boot_s: float = field(default=0.0, metadata=_NONNEG)
    restart_clock: bool = True


@dataclass(frozen=True)
class DaqLoss:
    """Each DAQ packet is lost with probability ``rate`` (seeded)."""

    kind: ClassVar[str] = "daq_loss"
    rate: float = field(metadata=_RATE)
    seed: int = 0


@dataclass(frozen=True)
class Jitter:
    """A task's samples stamped and sent late, then catching up (nothing lost)."""

    kind: ClassVar[str] = "jitter"
    max_cycles: int = field(metadata=_NTH)
    seed: int = 0
    rate: float = field(default=0.05, metadata=_RATE)
    event: int | None = None
    catch_up_us: int = field(default=30, metadata=_check(lambda v: 1 <= v <= 900, "must be in 1..900"))


FaultSpec = Union[DelayAnswer, DropAnswer, Busy, Silence, Reset, DaqLoss, Jitter]  # noqa: UP007 - runtime alias
FAULT_KINDS: Mapping[str, type] = {
    cls.kind: cls for cls in (DelayAnswer, DropAnswer, Busy, Silence, Reset, DaqLoss, Jitter)
}
_COMMANDS = tuple(command.name for command in Command)


def parse_faults(raw: Any) -> tuple[FaultSpec, ...]:
    """Validate the ``faults:`` list.

    Parameters
    ----------
    raw : list of mapping or None
        The entries as read from YAML.

    Returns
    -------
    tuple of FaultSpec

    Raises
    ------
    FaultSpecError
        Naming the entry and key (``[1].nth``) of the first problem.
    """
    if raw is None:
        return ()
    if not isinstance(raw, Sequence) or isinstance(raw, (str, bytes)):
        raise FaultSpecError(f"expected a list of faults, got {raw!r}", "")
    return tuple(_parse_entry(entry, f"[{index}]") for index, entry in enumerate(raw))


def _parse_entry(entry: Any, path: str) -> FaultSpec:
    if not isinstance(entry, Mapping):
        raise FaultSpecError(f"expected a mapping with a kind, got {entry!r}", path)
    kind = entry.get("kind")
    cls = FAULT_KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        close = difflib.get_close_matches(str(kind), list(FAULT_KINDS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise FaultSpecError(f"unknown fault kind {kind!r}{hint}; one of {', '.join(FAULT_KINDS)}", f"{path}.kind")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for key, value in entry.items():
        if key == "kind":
            continue
        key_path = f"{path}.{key}"
        if key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise FaultSpecError(f"unknown key for {kind}{hint}", key_path)
        converted = _convert(hints[key], value, key_path)
        check = fields[key].metadata.get("check")
        if check is not None and converted is not None and not check[0](converted):
            raise FaultSpecError(f"{check[1]}, got {value!r}", key_path)
        values[key] = converted
    missing = [name for name, f in fields.items() if name not in values and f.default is dataclasses.MISSING]
    if missing:
        raise FaultSpecError(f"{kind} needs {', '.join(missing)}", f"{path}.{missing[0]}")
    command = values.get("command")
    if command is not None and command not in _COMMANDS:
        close = difflib.get_close_matches(command, _COMMANDS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise FaultSpecError(f"unknown XCP command {command!r}{hint}", f"{path}.command")
    spec: FaultSpec = cls(**values)
    return spec


def _convert(hint: Any, raw: Any, key: str) -> Any:
    optional = typing.get_origin(hint) in (Union, types.UnionType) and type(None) in typing.get_args(hint)
    if optional:
        if raw is None:
            return None
        hint = next(arg for arg in typing.get_args(hint) if arg is not type(None))
    if hint is bool:
        if not isinstance(raw, bool):
            raise FaultSpecError(f"expected true or false, got {raw!r}", key)
        return raw
    if hint is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise FaultSpecError(f"expected an integer, got {raw!r}", key)
        return raw
    if hint is float:
        if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
            raise FaultSpecError(f"expected a finite number, got {raw!r}", key)
        return float(raw)
    if hint is str:
        if not isinstance(raw, str):
            raise FaultSpecError(f"expected a string, got {raw!r}", key)
        return raw
    raise FaultSpecError(f"unsupported type {hint!r}", key)  # pragma: no cover
