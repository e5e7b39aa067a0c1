"""Loss detection by counting: jitter of several cycles is no loss, every real loss is counted."""

from __future__ import annotations

import numpy as np
import pytest

from benchctl.ecu.loss import FINAL_LOOKAHEAD_SAMPLES, LOSS_WINDOW_SAMPLES, LossCounter

MS = 1_000_000
US = 1_000
CYCLE = 10 * MS


def grid(count: int, start_ns: int = 0) -> np.ndarray:
    return start_ns + CYCLE * np.arange(count, dtype=np.int64)


def jittered(count: int, seed: int, late_cycles: float = 5.0, bursts: int = 20) -> np.ndarray:
    """A 10 ms task that sometimes runs up to ``late_cycles`` late and then catches up."""
    rng = np.random.default_rng(seed)
    times = grid(count).astype(np.float64)
    starts = rng.choice(np.arange(5, count - 20), size=bursts, replace=False)
    for start in starts:
        delay = rng.uniform(0.3, late_cycles) * CYCLE
        covered = int(delay // CYCLE) + 1  # samples due while the task was late
        for k in range(covered):
            times[start + k] = max(times[start + k], times[start] + delay + k * 30 * US)
    times += rng.uniform(0, 200 * US, size=count)  # small jitter everywhere
    return np.maximum.accumulate(times).astype(np.int64)


def count(times: np.ndarray, chunk: int = 64, window: int = LOSS_WINDOW_SAMPLES) -> tuple[int, list]:
    counter = LossCounter(CYCLE, window)
    gaps = []
    for start in range(0, times.size, chunk):
        gaps += counter.feed(times[start:start + chunk], final=start + chunk >= times.size)
    return counter.lost_samples, gaps


@pytest.mark.parametrize(
    "times",
    [
        pytest.param(np.array([0, 10, 27, 30, 40, 50, 60, 70, 80, 90, 100, 110]) * MS, id="17ms-then-3ms"),
        pytest.param(np.concatenate([grid(20), [200 * MS + 48 * MS + k * 30 * US for k in range(5)],
                                     grid(30, 250 * MS)]), id="58ms-then-3-samples-30us-apart"),
        pytest.param(grid(500), id="on-time"),
    ],
)
def test_jitter_without_loss_is_never_a_loss(times):
    lost, gaps = count(np.asarray(times, dtype=np.int64), chunk=7)
    assert (lost, gaps) == (0, [])


@pytest.mark.parametrize("seed", range(8))
def test_bursty_jitter_of_up_to_5_cycles_is_no_loss(seed):
    assert count(jittered(3000, seed)) == (0, [])


@pytest.mark.parametrize(
    ("dropped", "expected_gaps"),
    [
        ([100], [(99, 101, 1)]),
        ([100, 101, 102], [(99, 103, 3)]),
        ([40, 300, 301], [(39, 41, 1), (299, 302, 2)]),
    ],
)
def test_real_drops_are_counted_where_they_happened(dropped, expected_gaps):
    times = np.delete(grid(400), dropped)
    lost, gaps = count(times)
    assert lost == len(dropped)
    assert [(round(g.after_ecu_time_s * 100), round(g.before_ecu_time_s * 100), g.lost_samples)
            for g in gaps] == expected_gaps


@pytest.mark.parametrize("seed", range(4))
def test_drops_inside_bursty_jitter_are_counted_exactly(seed):
    times = jittered(3000, seed)
    rng = np.random.default_rng(100 + seed)
    dropped = np.sort(rng.choice(np.arange(50, 2900), size=12, replace=False))
    assert count(np.delete(times, dropped))[0] == 12


def test_a_loss_is_counted_within_the_window():
    counter = LossCounter(CYCLE)
    times = np.delete(grid(200), [50])
    assert counter.feed(times[:50 + LOSS_WINDOW_SAMPLES - 1]) == []
    assert counter.lost_samples == 0  # not yet decided
    assert counter.feed(times[50 + LOSS_WINDOW_SAMPLES - 1:50 + LOSS_WINDOW_SAMPLES]) != []
    assert counter.lost_samples == 1


def test_at_the_end_a_loss_needs_a_short_look_ahead_only():
    times = np.delete(grid(100), [100 - FINAL_LOOKAHEAD_SAMPLES - 2])
    assert count(times, chunk=1000)[0] == 1


def test_a_slightly_wrong_cycle_does_not_accumulate_into_losses():
    times = (np.arange(20000) * (CYCLE * 1.0002)).astype(np.int64)  # 200 ppm slow: 4 cycles over the run
    assert count(times)[0] == 0


def test_a_clock_that_jumps_back_is_no_loss_and_is_noted():
    times = np.concatenate([grid(100, 5_000 * MS), grid(100)])
    counter = LossCounter(CYCLE)
    counter.feed(times, final=True)
    assert (counter.lost_samples, counter.clock_jumps) == (0, 1)
