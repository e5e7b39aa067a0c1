"""A small valid plan as text, and helpers to edit it, for the plan and validate tests."""

from __future__ import annotations

from pathlib import Path

BASE_PLAN = """\
name: test-plan
description: a plan for the tests
ecu:
  transport: {type: can, interface: virtual, channel: test, can_id_master: 0x7E0, can_id_slave: 0x7E1}
  timeout_s: 0.5
  connect_retries: 1
  symbols:
    - {name: P, address: 0x1000, dtype: F32, kind: calibration, lower: 0, upper: 5}
    - {name: D, address: 0x1004, dtype: F32, kind: calibration}
    - {name: Sel, address: 0x1008, dtype: U8, kind: calibration}
    - {name: Per, address: 0x100C, dtype: F32, kind: calibration, lower: 0.01, upper: 100}
    - {name: Amp, address: 0x1010, dtype: F32, kind: calibration, upper: 10}
    - {name: Ena, address: 0x1014, dtype: U8, kind: calibration}
    - {name: Hw, address: 0x2000, dtype: F32, kind: measurement}
    - {name: Ch, address: 0x2004, dtype: F32, kind: measurement}
    - {name: PerNow, address: 0x2008, dtype: F32, kind: measurement}
    - {name: Angle, address: 0x200C, dtype: I16, kind: measurement, factor: 0.01, unit: "%"}
  limits:
    P: [0.0, 2.2]
signals:
  hw: Hw
  ch: Ch
  period: PerNow
  extra: [Angle]
  event: 10ms
oscillator:
  period: Per
  amplitude: Amp
  enable: Ena
setup:
  Sel: 1
tunings:
  - name: low
    calibration: {P: 0.2, D: 0}
  - name: high
    calibration: {P: 1.0, D: 0}
frequencies:
  periods_s: [2, 0.5]
  amplitude: 1.0
  settle:
    mode: adaptive
    min_periods: 5
stop:
  min_gain_margin_db: 1.0
  min_phase_margin_deg: 30
  watchdogs:
    - {signal: Angle, min: 5, max: 60}
output:
  dir: out/test
"""

SIM_ONLY_PLAN = BASE_PLAN[: BASE_PLAN.index("ecu:\n")] + BASE_PLAN[BASE_PLAN.index("signals:\n"):] + (
    "sim:\n  model: throttle\n  speed: 20\n"
)


def edit(text: str, old: str, new: str) -> str:
    """Replace the one occurrence of ``old`` in ``text`` (fails loudly if it is not there once)."""
    assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times in the base plan"
    return text.replace(old, new)


def line_of(text: str, marker: str, occurrence: int = 1) -> int:
    """1-based line of the ``occurrence``-th line containing ``marker``."""
    found = [n for n, line in enumerate(text.splitlines(), start=1) if marker in line]
    assert len(found) >= occurrence, f"{marker!r} not in the plan {occurrence} times"
    return found[occurrence - 1]


def write(directory: Path, text: str | bytes, name: str = "plan.yaml") -> Path:
    """Write a plan file and return its path."""
    path = directory / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path
