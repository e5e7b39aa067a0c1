"""The sweep's use of :mod:`benchctl.sweep.prediction`: stop before writing a tuning predicted unsafe.

After each tuning, its measured gain and phase margins join the fit; before the next
tuning is written, its margins are predicted, and when the predicted gain margin (or the
phase margin) is below the plan's threshold, the tuning is never written. The critical
value (predicted gain margin 0 dB) is kept up to date.

The rule is the prediction itself, not its upper 95 % bound as issue 8 first asked: near
the edge the margins a sweep measures are biased upwards by the plant's nonlinearities
(the throttle at P = 2.6: 1.61 dB measured at amplitude 1, 0.58 dB linear truth), so the
extrapolation is optimistic exactly where it matters, and with three or more tunings the
fit's scatter (the curvature that bias causes) widens the bound until it never stops:
P = 1.0, 1.8, 2.6 predicted P = 3.4 at -0.75 dB, upper bound 0.76 dB, and with a 0.3 dB
threshold the unstable P = 3.4 was written in 2 of 3 dry runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from benchctl.plan.model import Plan
from benchctl.sweep.prediction import (
    CriticalValue,
    MarginSample,
    Prediction,
    critical_value,
    predict,
    swept_calibration,
)


@dataclass(frozen=True)
class Forecast:
    """The next tuning's predicted margins, and why it must not be written (or None)."""

    gain: Prediction | None
    phase: Prediction | None
    stop_reason: str | None

    @property
    def gain_margin_db(self) -> float | None:
        """The predicted gain margin, dB (None without a prediction)."""
        return self.gain.margin if self.gain is not None else None

    @property
    def gain_margin_lo_db(self) -> float | None:
        """The predicted gain margin's lower 95 % bound, dB (None without a prediction)."""
        return self.gain.lo if self.gain is not None and math.isfinite(self.gain.lo) else None

    def to_dict(self) -> dict[str, Any]:
        return {"gain_margin_db": self.gain.to_dict() if self.gain else None,
                "phase_margin_deg": self.phase.to_dict() if self.phase else None,
                "stop_reason": self.stop_reason}


def _sample(value: float, margin: float | None, ci: Any) -> MarginSample | None:
    if margin is None or not math.isfinite(margin):
        return None
    lo, hi = (ci[0], ci[1]) if ci is not None else (None, None)
    return MarginSample(value, float(margin), lo, hi)


class TuningForecaster:
    """Margins across the tunings of a one-calibration sweep.

    Parameters
    ----------
    plan : Plan
    """

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.calibration = swept_calibration([dict(t.calibration) for t in plan.tunings]) if plan.stop.predict else None
        self._gain: list[MarginSample] = []
        self._phase: list[MarginSample] = []
        self.critical: CriticalValue | None = None

    def tuning_measured(self, index: int, margins: Any) -> CriticalValue | None:
        """Add a finished tuning's margins (``Margins``); returns the critical value so far."""
        if self.calibration is None or margins is None:
            return None
        value = self.plan.tunings[index].calibration[self.calibration]
        g = _sample(value, margins.gm_db, margins.gm_db_ci)
        p = _sample(value, margins.pm_deg, margins.pm_deg_ci)
        if g is not None:
            self._gain.append(g)
        if p is not None:
            self._phase.append(p)
        self.critical = critical_value(self.calibration, self._gain) if self._gain else None
        return self.critical

    def before(self, index: int) -> Forecast | None:
        """The forecast for tuning ``index`` (None when nothing can be said)."""
        if self.calibration is None or index == 0:
            return None
        value = self.plan.tunings[index].calibration[self.calibration]
        gain = predict(self._gain, value) if self._gain else None
        phase = predict(self._phase, value, gain=False) if self._phase else None
        stop = self.plan.stop
        reason = None
        name = self.plan.tunings[index].name
        # with the threshold off, a tuning predicted unstable (GM < 0 dB) is still never written
        gm_min = stop.min_gain_margin_db if stop.min_gain_margin_db is not None else 0.0
        if gain is not None and gain.margin < gm_min:
            reason = (f"tuning {name} not written: its gain margin is predicted at {gain.margin:.2f} dB "
                      f"(95% {gain.lo:.2f} ... {gain.hi:.2f} dB, from {gain.tunings_used} tunings), below "
                      f"{gm_min:g} dB")
        elif phase is not None and stop.min_phase_margin_deg is not None and phase.margin < stop.min_phase_margin_deg:
            reason = (f"tuning {name} not written: its phase margin is predicted at {phase.margin:.1f} deg "
                      f"(95% {phase.lo:.1f} ... {phase.hi:.1f} deg), below the threshold "
                      f"{stop.min_phase_margin_deg:g} deg")
        return Forecast(gain, phase, reason)


__all__ = ["Forecast", "TuningForecaster"]
