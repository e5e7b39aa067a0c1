"""Two or more sweeps of the same tunings: margins side by side, differences, and a verdict.

How a difference is judged: each margin comes with a 95 % interval ``[lo, hi]``; its
half-width ``h = (hi - lo) / 2`` is read as ``1.96 s`` with ``s`` the margin's standard
error. The difference ``d = m_k - m_1`` of two independent sweeps then has the standard
error ``sqrt(s_1^2 + s_k^2)``, and ``d`` is *larger than the intervals explain* when

    |d| > 1.96 sqrt(s_1^2 + s_k^2) = sqrt(h_1^2 + h_k^2),

a two-sided test at the 5 % level. (Whether two intervals merely overlap is the wrong
test: it is far too lenient.) A margin without an interval (the modulus margin, a
crossing not bracketed) is shown but not judged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from benchctl.report.cells import NA, Cell, Num, Source, Table, text_cell

RULE = ("a difference is larger than the intervals explain when |d| > 1.96·√(s₁² + s₂²) "
        "= √(h₁² + h₂²), with h the half-widths of the two 95 % intervals (s = h / 1.96): "
        "a two-sided test at the 5 % level, the sweeps taken as independent")


@dataclass(frozen=True)
class Quantity:
    """A margin compared: its key in ``margins``, its interval's key, label and format."""

    key: str
    ci_key: str | None
    label: str
    spec: str


QUANTITIES = (
    Quantity("gm_db", "gm_db_ci", "GM [dB]", ".2f"),
    Quantity("pm_deg", "pm_deg_ci", "PM [deg]", ".1f"),
    Quantity("omega_pc_rad_s", None, "ω_pc [rad/s]", ".4g"),
    Quantity("omega_gc_rad_s", None, "ω_gc [rad/s]", ".4g"),
    Quantity("modulus_margin", None, "modulus margin", ".3f"),
)


def combined_half_width(ci_a: tuple[float, float], ci_b: tuple[float, float]) -> float:
    """``sqrt(h_a^2 + h_b^2)``: the 95 % half-width of the difference of two estimates."""
    return math.hypot((ci_a[1] - ci_a[0]) / 2.0, (ci_b[1] - ci_b[0]) / 2.0)


def comparison_table(sources: Sequence[Source], labels: Sequence[str],
                     tunings: Sequence[str]) -> Table:
    """Margins of every sweep side by side; each later sweep's difference from the first.

    Parameters
    ----------
    sources : sequence of Source
        The sweeps, the first is the reference.
    labels : sequence of str
        Their names in the report.
    tunings : sequence of str
        The tunings compared (every sweep has them).

    Returns
    -------
    Table
        One row per tuning and quantity.
    """
    header = ["tuning", "margin"] + list(labels)
    for label in labels[1:]:
        header += [f"{label} − {labels[0]}", "explained up to ±", "larger than the intervals?"]
    rows = []
    for name in tunings:
        indices = [_tuning_index(s, name) for s in sources]
        for quantity in QUANTITIES:
            paths = [f"tunings[{i}].margins" for i in indices]
            row = [text_cell(name, css="name"), text_cell(quantity.label)]
            for source, path in zip(sources, paths):
                row.append(_value_cell(source, path, quantity))
            for source, path in zip(sources[1:], paths[1:]):
                row += _difference_cells(sources[0], paths[0], source, path, quantity)
            rows.append(tuple(row))
    return Table(header=tuple(header), rows=tuple(rows), css="comparison",
                 caption="Margins compared with " + labels[0])


def _tuning_index(source: Source, name: str) -> int:
    return next(i for i, t in enumerate(source.results["tunings"]) if t["name"] == name)


def _value_cell(source: Source, path: str, quantity: Quantity) -> Cell:
    value = source.num(f"{path}.{quantity.key}", quantity.spec)
    if value is None:
        return Cell((NA,), css="num na")
    if quantity.ci_key:
        lo = source.num(f"{path}.{quantity.ci_key}[0]", quantity.spec)
        hi = source.num(f"{path}.{quantity.ci_key}[1]", quantity.spec)
        if lo and hi:
            return Cell((value, " [", lo, ", ", hi, "]"), css="num")
    return Cell((value,), css="num")


def _difference_cells(ref: Source, ref_path: str, other: Source, path: str,
                      quantity: Quantity) -> list[Cell]:
    a = other.num(f"{path}.{quantity.key}", quantity.spec)
    b = ref.num(f"{ref_path}.{quantity.key}", quantity.spec)
    if a is None or b is None or a.key is None or b.key is None:
        return [Cell((NA,), css="num na"), Cell((NA,), css="num na"),
                text_cell("cannot judge: a margin is missing", css="verdict na")]
    d = a.value - b.value
    spec = "+" + quantity.spec
    diff = Cell((Num(d, spec, op="sub", args=(a.key, b.key)),), css="num")
    ci_a = _interval(other, f"{path}.{quantity.ci_key}") if quantity.ci_key else None
    ci_b = _interval(ref, f"{ref_path}.{quantity.ci_key}") if quantity.ci_key else None
    if ci_a is None or ci_b is None or quantity.ci_key is None:
        return [diff, Cell((NA,), css="num na"),
                text_cell("not judged: no interval", css="verdict na")]
    limit = combined_half_width(ci_a, ci_b)
    limit_num = Num(limit, quantity.spec, op="hyp_half",
                    args=(other.key(f"{path}.{quantity.ci_key}"),
                          ref.key(f"{ref_path}.{quantity.ci_key}")))
    if abs(d) > limit:
        verdict = text_cell("yes: larger than the intervals explain", css="verdict significant",
                            title=RULE)
    else:
        verdict = text_cell("no: within the intervals", css="verdict", title=RULE)
    return [diff, Cell((limit_num,), css="num"), verdict]


def _interval(source: Source, path: str) -> tuple[float, float] | None:
    lo, hi = source.num(f"{path}[0]"), source.num(f"{path}[1]")
    return (lo.value, hi.value) if lo and hi else None
