"""The coarse pass's last point replaced by the 0 dB crossing its lowest points approach."""

from __future__ import annotations

import math

import pytest
from point_support import point_of
from throttle_loops import loop_of, throttle_truth

from benchctl.plan.model import SettleConfig
from benchctl.sweep.coarse_end import BEYOND_OCTAVES, band_end_replacement, crossed_zero_db
from benchctl.sweep.planner_auto import AdaptivePlanner, PlacementSettings
from benchctl.sweep.rehearsal import MeasurementModel, rehearse

BAND = (1.0, 35.0)
MODEL = MeasurementModel(SettleConfig(min_periods=4))


def _db(gain_db: float, phase_deg: float = -120.0) -> complex:
    return 10 ** (gain_db / 20) * complex(math.cos(math.radians(phase_deg)), math.sin(math.radians(phase_deg)))


def _replacement(points, band_end=1.0):
    return band_end_replacement(points, band_end, max_bracket_octaves=0.5, min_spacing_octaves=0.03)


def test_the_line_through_the_two_lowest_points_gives_the_point_beyond_the_crossing():
    # -10 dB at 4 rad/s, -2 dB at 2 rad/s: 8 dB per octave, 0 dB a quarter octave below 2
    points = [point_of(16.0, _db(-30.0)), point_of(4.0, _db(-10.0)), point_of(2.0, _db(-2.0))]
    crossing = 2.0 * 2 ** -0.25
    assert _replacement(points) == pytest.approx(crossing * 2 ** -BEYOND_OCTAVES)
    assert crossed_zero_db(point_of(1.6, _db(0.4)), points)
    assert not crossed_zero_db(point_of(1.6, _db(-0.4)), points)


@pytest.mark.parametrize("gains", [
    (-2.0, -10.0),   # falling toward the band's end: no crossing there
    (-10.0, 1.0),    # the lowest already above 0 dB (bracketed by the coarse pass itself)
    (-3.0, -2.9),    # nearly flat: the crossing far below, beyond a narrow bracket
])
def test_no_replacement_unless_the_gain_rises_toward_a_near_crossing(gains):
    upper, lower = gains
    points = [point_of(4.0, _db(upper)), point_of(2.0, _db(lower))]
    assert _replacement(points) is None


def test_no_replacement_at_or_below_the_band_end_nor_with_one_point():
    points = [point_of(4.0, _db(-10.0)), point_of(2.0, _db(-2.0))]
    assert _replacement(points, band_end=1.62) is None   # the point would lie at the band's end
    assert _replacement(points[1:]) is None


def test_the_throttle_coarse_pass_skips_the_band_end_and_reads_the_phase_margin_just_beyond_the_crossing():
    """P = 0.2's two lowest coarse points (3.27 and 1.81 rad/s) predict the 0 dB crossing
    near 1.45 rad/s: the point goes there instead of 1 rad/s (6.3 s), reads above 0 dB,
    and the band's end is never measured; the phase margin is read within 2 deg."""
    for seed in (0, 1, 2):
        run = rehearse(AdaptivePlanner(PlacementSettings(band_rad_s=BAND)), [loop_of(0.2)], MODEL, seed=seed)[0]
        omegas = [p.omega_rad_s for p in run.planned]
        assert min(omegas) > 1.2, omegas
        replacement = next(p for p in run.planned if "instead of the band's end" in p.reason)
        truth = throttle_truth(0.2)
        assert replacement.omega_rad_s < truth.omega_gc_rad_s
        assert math.log2(truth.omega_gc_rad_s / replacement.omega_rad_s) < 2 * BEYOND_OCTAVES
        assert abs(run.margins.pm_deg - truth.pm_deg) <= 2.0 and run.margins.pm_bracket_octaves <= 0.5


def test_a_replacement_below_0db_leaves_the_band_end_to_be_measured_next():
    """If the point reads below 0 dB the crossing is not bracketed: the band's end follows,
    and a replayed tuning (the same points) asks the same."""
    planner = AdaptivePlanner(PlacementSettings(band_rad_s=BAND))
    planner.start_tuning(0, None)
    grid = []
    measured = []
    while True:
        planned = planner.next_point(measured)
        assert planned is not None
        if "instead of the band's end" in planned.reason:
            break
        grid.append(planned.omega_rad_s)
        gain = -2.0 - 7.0 * math.log2(planned.omega_rad_s / 1.8)  # 0 dB near 1.48 rad/s
        measured.append(point_of(planned.omega_rad_s, _db(gain)))
    assert min(grid) > 1.7
    below = [*measured, point_of(planned.omega_rad_s, _db(-0.3))]
    nxt = planner.next_point(below)
    assert nxt is not None and nxt.omega_rad_s == pytest.approx(BAND[0]) and nxt.role == "coarse"
    again = AdaptivePlanner(PlacementSettings(band_rad_s=BAND))
    again.start_tuning(0, None)
    assert again.next_point(below).omega_rad_s == pytest.approx(BAND[0])
    above = [*measured, point_of(planned.omega_rad_s, _db(0.6))]
    after = planner.next_point(above)
    assert after is None or after.omega_rad_s > 1.05
