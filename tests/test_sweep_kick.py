"""The kick before a tuning write (benchctl.sweep.kick): where, how strong, how long."""

from __future__ import annotations

import math

import pytest

from benchctl.estimation.types import Interval, PointEstimate
from benchctl.sweep.kick import Kick, choose_kick, distance_to_critical


def point(period_s: float, gain_db: float, phase_deg: float) -> PointEstimate:
    return PointEstimate(
        period_s=period_s, omega_rad_s=2 * math.pi / period_s, gain=10 ** (gain_db / 20), gain_db=gain_db,
        phase_deg=phase_deg, gain_db_ci=Interval(gain_db - 0.1, gain_db + 0.1),
        phase_deg_ci=Interval(phase_deg - 1, phase_deg + 1), periods_used=10, samples_used=200, settled=True,
        t_start_s=0.0, t_end_s=1.0)


# a throttle-like tuning: the phase crosses -180 deg near 0.3 s at -9 dB
POINTS = [point(5.0, 1.0, -108.0), point(0.5, -10.9, -100.6), point(0.33, -9.1, -163.6),
          point(0.3, -8.9, -188.3), point(0.2, -15.9, -309.1)]


def test_distance_to_critical():
    assert distance_to_critical(0.0, -180.0) == pytest.approx(0.0, abs=1e-12)
    assert distance_to_critical(-6.0206, 180.0) == pytest.approx(0.5, rel=1e-4)
    assert distance_to_critical(0.0, -90.0) == pytest.approx(math.sqrt(2.0))


def test_the_point_closest_to_minus_one_at_its_own_amplitude():
    kick = choose_kick(POINTS, [2.0, 1.5, 1.0, 0.8, 1.0])
    assert isinstance(kick, Kick)
    expected = min(range(len(POINTS)), key=lambda i: distance_to_critical(POINTS[i].gain_db, POINTS[i].phase_deg))
    assert kick.period_s == POINTS[expected].period_s == 0.3
    assert kick.amplitude == 0.8
    assert kick.duration_s == pytest.approx(0.3)
    assert kick.to_dict()["distance_to_minus_1"] == pytest.approx(kick.distance)


def test_points_without_an_amplitude_or_a_response_are_not_kicked_at():
    nan_point = point(0.3, math.nan, -188.3)
    kick = choose_kick([POINTS[0], nan_point, POINTS[2]], [1.0, 1.0, None])
    assert kick is not None and kick.period_s == 5.0
    assert choose_kick(POINTS, [None] * len(POINTS)) is None
    assert choose_kick([], []) is None


def test_zero_periods_turns_it_off_and_periods_set_the_duration():
    assert choose_kick(POINTS, [1.0] * 5, periods=0.0) is None
    kick = choose_kick(POINTS, [1.0] * 5, periods=2.0)
    assert kick is not None and kick.duration_s == pytest.approx(0.6)


def test_amplitude_held_to_the_snr_over_the_noise():
    noise = 0.01
    kick = choose_kick(POINTS, [1.0] * 5, noise_amplitude=noise, snr=30.0)
    assert kick is not None
    p = POINTS[3]
    closed_loop = 10 ** (p.gain_db / 20) / distance_to_critical(p.gain_db, p.phase_deg)
    assert kick.amplitude == pytest.approx(30.0 * noise / closed_loop)
    assert kick.amplitude < 1.0
    # loud noise: never more than the point's own amplitude
    loud = choose_kick(POINTS, [1.0] * 5, noise_amplitude=10.0, snr=30.0)
    assert loud is not None and loud.amplitude == 1.0
    # noise unknown: the point's amplitude
    unknown = choose_kick(POINTS, [1.0] * 5, noise_amplitude=math.nan)
    assert unknown is not None and unknown.amplitude == 1.0
