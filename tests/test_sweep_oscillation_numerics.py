"""The window numerics' shortcuts give what the numpy calls they replace give, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchctl.sweep.oscillation import _first_line_at, _median


@pytest.mark.parametrize("size", [1, 2, 3, 4, 7, 64, 257, 1000])
def test_median_is_numpy_median(size: int) -> None:
    rng = np.random.default_rng(size)
    values = np.abs(rng.standard_normal(size))
    assert _median(values) == float(np.median(values))
    values[size // 2] = values[0]  # ties
    assert _median(values) == float(np.median(values))
    values[-1] = math.nan
    assert math.isnan(_median(values)) and math.isnan(float(np.median(values)))


def test_first_line_is_searchsorted() -> None:
    rng = np.random.default_rng(2)
    for _ in range(2000):
        size = int(rng.integers(1, 600))
        span_s = float(rng.uniform(0.05, 50.0))
        lines = 2.0 * math.pi * np.arange(size) / span_s
        omega = float(rng.choice([rng.uniform(-1.0, 1.2 * lines[-1] + 1.0), lines[int(rng.integers(size))]]))
        assert _first_line_at(omega, span_s, size) == int(np.searchsorted(lines, omega))
