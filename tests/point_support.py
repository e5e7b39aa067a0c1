"""A measured point with a given loop response, for the planner's and the sweep's unit tests."""

from __future__ import annotations

import math

import numpy as np

from benchctl.estimation.types import Interval, PointEstimate


def point_of(omega: float, response: complex) -> PointEstimate:
    """A settled 5-period point at ``omega`` (rad/s) measuring ``L = response`` (+/-0.1 dB, +/-1 deg)."""
    gain_db = 20 * math.log10(abs(response))
    phase = math.degrees(np.angle(response))
    return PointEstimate(period_s=2 * math.pi / omega, omega_rad_s=omega, gain=abs(response), gain_db=gain_db,
                         phase_deg=phase, gain_db_ci=Interval(gain_db - 0.1, gain_db + 0.1),
                         phase_deg_ci=Interval(phase - 1, phase + 1), periods_used=5, samples_used=500,
                         settled=True, t_start_s=0.0, t_end_s=1.0)
