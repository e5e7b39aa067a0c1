"""Table cells that remember where each number came from.

Every number the report shows is a :class:`Num`: its value, how it is printed, and
either the key path in a sweep's ``results.json`` it was read from
(``"0:tunings[2].margins.gm_db"``: sweep 0 of the report) or the operation and keys it
was derived from (a difference, a combined interval). The HTML writes both into data
attributes, so a test can check every number of the page against ``results.json``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeGuard

NA = "n/a"
"""What a missing value is shown as."""


@dataclass(frozen=True)
class Num:
    """One number shown in the report.

    Attributes
    ----------
    value : float
        The exact value (from results.json, or derived).
    spec : str
        Format spec of the text shown (``".2f"``).
    key : str or None
        ``"SWEEP:path"`` of the value in results.json; None for a derived value.
    op : str or None
        Derived values: ``"sub"`` (args[0] - args[1]) or ``"hyp_half"`` (the root of the
        summed squared half-widths of the intervals args[0] and args[1]).
    args : tuple of str
        The keys ``op`` works on.
    """

    value: float
    spec: str = ".4g"
    key: str | None = None
    op: str | None = None
    args: tuple[str, ...] = ()

    @property
    def text(self) -> str:
        """str: the value as shown."""
        return format_number(self.value, self.spec)


Part = Num | str
"""A cell is text and numbers in a row."""


@dataclass(frozen=True)
class Cell:
    """One table cell: parts in order, a CSS class, an optional tooltip."""

    parts: tuple[Part, ...]
    css: str = ""
    title: str = ""

    @property
    def text(self) -> str:
        """str: the cell as plain text."""
        return "".join(p.text if isinstance(p, Num) else p for p in self.parts)


@dataclass(frozen=True)
class Table:
    """A table: header cells and rows of cells; ``css`` names its kind."""

    header: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]
    css: str = ""
    caption: str = ""


def format_number(value: float, spec: str) -> str:
    """``value`` with ``spec``, no ``-0``; a ``d`` spec shows a non-integer with ``g``."""
    if spec.endswith("d"):
        text = format(int(value), spec) if float(value).is_integer() else format(value, "g")
    else:
        text = format(value, spec)
    if re.fullmatch(r"-0(\.0*)?(e[+-]?0+)?", text):
        text = text[1:]
    return text


def is_number(value: Any) -> TypeGuard[int | float]:
    """A finite int or float (not a bool)."""
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value))


def lookup(document: Any, path: str) -> Any:
    """The value at ``path`` (``tunings[0].margins.gm_db_ci[1]``) in ``document``, or None."""
    value = document
    for name, index in re.findall(r"([^.\[\]]+)|\[(\d+)\]", path):
        if name:
            value = value.get(name) if isinstance(value, Mapping) else None
        else:
            i = int(index)
            value = value[i] if isinstance(value, Sequence) and not isinstance(value, str) \
                and i < len(value) else None
        if value is None:
            return None
    return value


class Source:
    """Reads numbers out of one sweep's results document as :class:`Num` parts.

    Parameters
    ----------
    index : int
        The sweep's number in the report (the ``SWEEP`` of the keys).
    results : mapping
        Its results document.
    """

    def __init__(self, index: int, results: Mapping[str, Any]) -> None:
        self.index = index
        self.results = results

    def key(self, path: str) -> str:
        """The full key of ``path`` in this sweep."""
        return f"{self.index}:{path}"

    def num(self, path: str, spec: str = ".4g") -> Num | None:
        """The number at ``path``, or None when it is absent, null or not a number."""
        value = lookup(self.results, path)
        return Num(float(value), spec, key=self.key(path)) if is_number(value) else None

    def cell(self, path: str, spec: str = ".4g", css: str = "num") -> Cell:
        """A cell with the number at ``path``, or :data:`NA`."""
        num = self.num(path, spec)
        return Cell((num,) if num else (NA,), css=css if num else f"{css} na")

    def interval(self, path: str, spec: str = ".4g") -> Cell:
        """``[lo, hi]`` of the interval at ``path``; :data:`NA` when either end is unknown."""
        lo, hi = self.num(f"{path}[0]", spec), self.num(f"{path}[1]", spec)
        if lo is None or hi is None:
            return Cell((NA,), css="ci na")
        return Cell(("[", lo, ", ", hi, "]"), css="ci")


def difference(a: Num | None, b: Num | None, spec: str) -> Cell:
    """A cell with ``a - b`` (derived), :data:`NA` when either is unknown."""
    if a is None or b is None or a.key is None or b.key is None:
        return Cell((NA,), css="num na")
    value = a.value - b.value
    return Cell((Num(value, spec, op="sub", args=(a.key, b.key)),), css="num")


def text_cell(text: str, css: str = "", title: str = "") -> Cell:
    """A cell of plain text."""
    return Cell((text,), css=css, title=title)
