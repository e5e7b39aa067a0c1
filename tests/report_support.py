"""A short dry run for the report tests, and a parser for the numbers in a report page."""

from __future__ import annotations

import json
import math
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import yaml

from benchctl.plan import load_plan
from benchctl.sweep.wiring import dry_run

PLANS = Path(__file__).parent / "data" / "plans"


def short_plan(directory: Path, periods_s: tuple[float, ...] = (0.5, 0.3, 0.25, 0.2)) -> Path:
    """loop-short with fewer points and looser targets: a sweep of a few simulated seconds."""
    plan = yaml.safe_load((PLANS / "loop-short.yaml").read_text())
    plan["frequencies"]["periods_s"] = list(periods_s)
    plan["frequencies"]["settle"] = {"min_periods": 4, "max_periods": 12, "ci_gain_db": 0.5,
                                     "ci_phase_deg": 3.0}
    path = directory / "plan.yaml"
    path.write_text(yaml.safe_dump(plan, sort_keys=False))
    return path


def run_short_sweep(directory: Path) -> Path:
    """Dry-run :func:`short_plan` into ``directory/run``; return that results directory."""
    out = directory / "run"
    outcome = dry_run(load_plan(short_plan(directory)), out, speed=1000.0)
    assert outcome.status == "completed", outcome.stop_reason
    return out


def copy_sweep(source: Path, target: Path, **changes: Any) -> Path:
    """Copy a results directory; top-level keys of results.json replaced by ``changes``."""
    shutil.copytree(source, target)
    if changes:
        path = target / "results.json"
        document = json.loads(path.read_text())
        document.update(changes)
        path.write_text(json.dumps(document))
    return target


class ReportNumbers(HTMLParser):
    """Every ``<span class="n">`` of a report page: its data attributes and its text."""

    def __init__(self) -> None:
        super().__init__()
        self.numbers: list[dict[str, str]] = []
        self._open: dict[str, str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = {k: v or "" for k, v in attrs}
        if tag == "span" and values.get("class") == "n":
            self._open = {**values, "text": ""}

    def handle_data(self, data: str) -> None:
        if self._open is not None:
            self._open["text"] += data

    def handle_endtag(self, tag: str) -> None:
        if tag == "span" and self._open is not None:
            self.numbers.append(self._open)
            self._open = None


def parse_numbers(page: str) -> list[dict[str, str]]:
    """The numbers of ``page`` (see :class:`ReportNumbers`)."""
    parser = ReportNumbers()
    parser.feed(page)
    return parser.numbers


def display_tolerance(text: str) -> float:
    """Half a unit of the last digit shown (``"12.34"`` -> 0.005, ``"1.2e+03"`` -> 50)."""
    match = re.fullmatch(r"[+-]?(\d+)(?:\.(\d+))?(?:e([+-]?\d+))?", text)
    assert match, f"not a number as the report prints them: {text!r}"
    decimals = len(match.group(2) or "")
    exponent = int(match.group(3) or 0)
    return 0.5 * 10.0 ** (exponent - decimals) * (1 + 1e-9)


def interval_half_width(interval: list[float]) -> float:
    """(hi - lo) / 2."""
    return (interval[1] - interval[0]) / 2.0


def combined(a: list[float], b: list[float]) -> float:
    """The comparison's rule, written out independently: sqrt(h_a^2 + h_b^2)."""
    return math.sqrt(interval_half_width(a) ** 2 + interval_half_width(b) ** 2)
