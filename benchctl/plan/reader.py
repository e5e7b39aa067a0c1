"""Typed, problem-recording access to one mapping of the plan.

A :class:`Section` wraps a ``dict`` from the YAML together with its key path. Its
getters convert and range-check a value; a bad or missing value is recorded in the
:class:`~benchctl.plan.problems.ProblemLog` (with the key's line) and ``None`` is
returned, so validation goes on and reports everything at once. Every key a section
is asked for is known to it; :meth:`Section.finish` reports the others as unknown, with
a did-you-mean.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import Any, TypeVar

from benchctl.plan.problems import ProblemLog, did_you_mean
from benchctl.plan.yaml_lines import KeyPath

T = TypeVar("T")

NAME_PATTERN = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\[\]]*$")
"""An ECU object name as A2L writes it (identifiers, ``struct.member``, ``array[3]``)."""


class Invalid(Exception):
    """A value is wrong; the message says how (converters and checks raise it)."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


def describe(value: Any) -> str:
    """Name a YAML value for a message: ``the string 'abc'``, ``a list``, ``nothing (null)``."""
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (int, float)):
        return f"the number {value!r}"
    if isinstance(value, str):
        shown = value if len(value) <= 40 else value[:37] + "..."
        return f"the string {shown!r}"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return f"a {type(value).__name__}"


def to_float(value: Any) -> float:
    """A finite number (ints and floats, not booleans, not strings)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise Invalid(f"expected a number, got {describe(value)}")
    number = float(value)
    if not math.isfinite(number):
        raise Invalid(f"expected a finite number, got {value!r}")
    return number


def to_int(value: Any) -> int:
    """An integer; ``0x7E0`` and ``"0x7E0"`` work, so does ``5.0``, ``5.5`` does not."""
    if isinstance(value, str):
        try:
            return int(value.strip(), 0)
        except ValueError:
            raise Invalid(f"expected an integer, got {describe(value)}") from None
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        return int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise Invalid(f"expected an integer, got {describe(value)}")
    return value


def to_str(value: Any) -> str:
    """A non-empty string; a number is refused with a hint to quote it."""
    if isinstance(value, str):
        if not value.strip():
            raise Invalid("expected a non-empty string")
        return value
    if isinstance(value, bool):
        hint = " (quote it)"
    elif isinstance(value, (int, float)):
        hint = f' (quote it: "{value}")'
    else:
        hint = ""
    raise Invalid(f"expected a string, got {describe(value)}{hint}")


def to_bool(value: Any) -> bool:
    """``true`` / ``false`` (YAML also reads yes/no/on/off)."""
    if not isinstance(value, bool):
        raise Invalid(f"expected true or false, got {describe(value)}")
    return value


def to_name(value: Any) -> str:
    """An ECU object name (see :data:`NAME_PATTERN`)."""
    name = to_str(value)
    if not NAME_PATTERN.match(name):
        raise Invalid(f"{name!r} is not a valid ECU object name (letters, digits, _ . [ ])")
    return name


def check_range(
    value: float,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> None:
    """Raise :class:`Invalid` unless ``value`` lies in the given bounds."""
    for bound, ok, sign in (
        (gt, lambda b: value > b, ">"),
        (ge, lambda b: value >= b, ">="),
        (lt, lambda b: value < b, "<"),
        (le, lambda b: value <= b, "<="),
    ):
        if bound is not None and not ok(bound):
            raise Invalid(f"must be {sign} {bound:g}, got {value:g}")


class Section:
    """One mapping of the plan, read key by key.

    Parameters
    ----------
    log : ProblemLog
        Where problems go.
    path : KeyPath
        Key path of this mapping.
    mapping : dict
        Its content.
    """

    def __init__(self, log: ProblemLog, path: KeyPath, mapping: dict[str, Any]) -> None:
        self.log = log
        self.path = path
        self.mapping = mapping
        self._known: list[str] = []

    @classmethod
    def of(cls, log: ProblemLog, path: KeyPath, value: Any) -> Section | None:
        """Wrap ``value`` if it is a mapping, else record a problem and return ``None``."""
        if isinstance(value, dict):
            return cls(log, path, value)
        log.add(path, f"expected a mapping (key: value lines), got {describe(value)}")
        return None

    def where(self, key: str | int) -> KeyPath:
        """Key path of ``key`` in this section."""
        return (*self.path, key)

    def has(self, key: str) -> bool:
        """Whether ``key`` is given (and mark it as a known key)."""
        self._known.append(key)
        return key in self.mapping

    def get(
        self,
        key: str,
        convert: Callable[[Any], T],
        *,
        required: bool = False,
        default: T | None = None,
        nullable: bool = False,
        check: Callable[[T], None] | None = None,
    ) -> T | None:
        """Read ``key`` with ``convert`` and ``check``.

        Parameters
        ----------
        key : str
            The key in this mapping.
        convert : callable
            Value -> typed value, raising :class:`Invalid`.
        required : bool
            Record "missing required key" (at this section's line) when absent.
        default : optional
            Returned when the key is absent.
        nullable : bool
            An explicit ``null`` is allowed and returned as ``None``.
        check : callable, optional
            Further check on the converted value, raising :class:`Invalid`.

        Returns
        -------
        The typed value, ``default`` when absent, ``None`` when invalid.
        """
        if not self.has(key):
            if required:
                self.missing(key)
            return default
        raw = self.mapping[key]
        if raw is None and nullable:
            return None
        try:
            value = convert(raw)
            if check is not None:
                check(value)
        except Invalid as exc:
            self.log.add(self.where(key), exc.message)
            return None
        return value

    def missing(self, key: str, message: str | None = None) -> None:
        """Record that ``key`` is required here but absent."""
        self.log.add(self.path, message or f"missing required key '{key}'")

    def number(self, key: str, *, required: bool = False, default: float | None = None,
               nullable: bool = False, **bounds: float) -> float | None:
        """A finite number in ``bounds`` (``gt``, ``ge``, ``lt``, ``le``)."""
        return self.get(key, to_float, required=required, default=default, nullable=nullable,
                        check=lambda v: check_range(v, **bounds))

    def integer(self, key: str, *, required: bool = False, default: int | None = None,
                **bounds: float) -> int | None:
        """An integer in ``bounds`` (``gt``, ``ge``, ``lt``, ``le``)."""
        return self.get(key, to_int, required=required, default=default,
                        check=lambda v: check_range(v, **bounds))

    def string(self, key: str, *, required: bool = False, default: str | None = None,
               choices: tuple[str, ...] | None = None) -> str | None:
        """A non-empty string, one of ``choices`` if given."""

        def check(value: str) -> None:
            if choices is not None and value not in choices:
                options = ", ".join(choices)
                raise Invalid(f"must be one of {options}, got {value!r}{did_you_mean(value, choices)}")

        return self.get(key, to_str, required=required, default=default, check=check)

    def name(self, key: str, *, required: bool = False) -> str | None:
        """An ECU object name."""
        return self.get(key, to_name, required=required)

    def boolean(self, key: str, *, default: bool) -> bool | None:
        """``true`` / ``false``."""
        return self.get(key, to_bool, default=default)

    def section(self, key: str, *, required: bool = False) -> Section | None:
        """The mapping under ``key`` as a :class:`Section` (an optional ``null`` is empty)."""
        if not self.has(key):
            if required:
                self.missing(key)
            return None
        if self.mapping[key] is None and not required:  # `key:` with everything commented out
            return Section(self.log, self.where(key), {})
        return Section.of(self.log, self.where(key), self.mapping[key])

    def sequence(self, key: str, *, required: bool = False, what: str = "values") -> list[Any] | None:
        """The list under ``key`` (an optional ``null`` is empty; a single value is refused)."""
        if not self.has(key):
            if required:
                self.missing(key)
            return None
        value = self.mapping[key]
        if value is None and not required:  # `key:` with everything commented out
            return []
        if not isinstance(value, list):
            hint = f" (write [{value}])" if isinstance(value, (int, float, str)) else ""
            self.log.add(self.where(key), f"expected a list of {what}, got {describe(value)}{hint}")
            return None
        return value

    def number_list(self, key: str, *, required: bool = False, **bounds: float) -> tuple[float, ...] | None:
        """A non-empty list of numbers, each in ``bounds``; ``None`` if anything is wrong."""
        items = self.sequence(key, required=required, what="numbers")
        if items is None:
            return None
        if not items:
            self.log.add(self.where(key), "must not be empty")
            return None
        values = [convert_item(self.log, (*self.where(key), i), item, to_float,
                               check=lambda v: check_range(v, **bounds))
                  for i, item in enumerate(items)]
        return None if any(v is None for v in values) else tuple(values)  # type: ignore[arg-type]

    def finish(self) -> None:
        """Report every key of this mapping that no getter asked for."""
        for key in self.mapping:
            if key not in self._known:
                hint = did_you_mean(key, self._known)
                if not hint and self._known:
                    hint = "; expected one of: " + ", ".join(dict.fromkeys(self._known))
                self.log.add(self.where(key), f"unknown key{hint}")


def convert_item(
    log: ProblemLog,
    path: KeyPath,
    value: Any,
    convert: Callable[[Any], T],
    *,
    check: Callable[[T], None] | None = None,
) -> T | None:
    """Convert one value outside a mapping (a list item, a mapping's value).

    Returns
    -------
    The typed value, or ``None`` after recording the problem at ``path``.
    """
    try:
        converted = convert(value)
        if check is not None:
            check(converted)
    except Invalid as exc:
        log.add(path, exc.message)
        return None
    return converted
