"""How long to measure one frequency point: :class:`SettleCriteria` and its defaults.

The rules themselves (settling, integrating, stopping) are applied by
:class:`benchctl.estimation.settling.PointTracker`; see that module for what each
criterion means in adaptive and fixed mode.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from benchctl.errors import EstimationError

MODES = ("adaptive", "fixed")
STOP_CONFIDENCE = 0.8
"""A point stops when the CI targets hold for its half-widths' upper bound at this
confidence (the variance estimate's chi-square law), not for the half-widths alone."""

MODELLED_STOP_CONFIDENCE = 0.6
""":data:`STOP_CONFIDENCE` for a point whose transient is modelled (2 s and longer): it
stops after 2 periods, where the scatter has 2 dof and the bound at 0.8 asks the
half-widths to be 2.1x under the targets (1.4x at 0.6). On the throttle loop's 0 dB pair
(benchmarks/stop_confidence.py, 1000 seeded near ends per tuning at the critical targets)
a point then costs 3.2-3.5 periods instead of 3.6-4.0, and its intervals cover better
(the selection correction holds them): gain 0.935-0.955 against 0.925-0.944, phase
0.922-0.963 against 0.906-0.953 (P = 2.0 and 2.1 are the low ends of both). Shorter
points keep 0.8: at 0.6 the 0.25 s and 0.5 s cases of benchmarks/settling.py fell to
0.92 (gain)."""

DEFAULT_TRANSIENT_TAUS_S = (0.1, 0.3, 1.0)
"""Time constants (s) of the decaying exponentials fitted as the transient after a
period switch (adaptive mode, default estimator)."""
class CriteriaError(EstimationError, ValueError):
    """A :class:`SettleCriteria` value is out of range."""


@dataclass(frozen=True)
class SettleCriteria:
    """How long to measure one frequency point.

    Attributes
    ----------
    mode : {"adaptive", "fixed"}
        See the module docstring.
    min_periods : int
        Adaptive: fewest measured periods (after the transient).
    max_periods : int or None
        Adaptive: most measured periods; ``None`` for no limit.
    max_time_s : float or None
        Longest time at this frequency, settling included, in s (ECU time from the
        first sample fed); ``None`` for no limit.
    ci_gain_db, ci_phase_deg : float
        Adaptive: target 95 % CI half-width of the gain (dB) and the phase (deg).
    settle_periods : int
        Fixed: periods discarded. Adaptive: the most periods discarded as transient.
    measure_periods : int
        Fixed: periods measured.
    stationarity_periods : int
        Adaptive: periods a candidate first period is compared against.
    stationarity_level : float
        Adaptive: level of the stationarity test (probability of rejecting a period
        that is already stationary).
    critical_ci_factor : float
        Adaptive: the CI targets are multiplied by this for a *critical* point, one
        whose estimate lies within ``critical_phase_deg`` of -180 deg (mod 360) or
        within ``critical_gain_db`` of 0 dB: the margins are read by interpolating
        between such points, so their errors become the margins' errors. 1 = off.
    critical_phase_deg, critical_gain_db : float
        Adaptive: what counts as near the -180 deg and the 0 dB crossing.
    transient_taus_s : tuple of float
        Adaptive, default estimator: time constants (s) of the decaying exponentials
        ``exp(-(t - t0) / tau)`` (``t0`` the first sample fed, right after the period
        switch) fitted with the sine, so that measuring starts at the switch instead
        of after whole discarded periods, at periods of at least twice the longest
        time constant (``sinefit.TRANSIENT_MIN_PERIOD_FACTOR``; 2 s by default);
        shorter periods, and ``()``, use the per-period detection. The split-half check
        drops what the terms do not capture.
    min_settle_periods : int
        Adaptive: the fewest periods discarded as transient after the switch, whatever
        the stationarity test says (0: none). A lightly damped loop's mode rings for
        several of its time constants after a switch near its frequency, as a slow beat
        the per-period test and the split-half check barely see (throttle P = 2.6 at
        20 rad/s: 0.45 dB low after 4 periods, 10 s to settle); the sweep's planner sets
        this from the mode's time constant (:mod:`benchctl.sweep.ringing`). Raises the
        most discarded (``settle_periods``) where it is higher.
    stop_when_clear : bool
        Adaptive: also stop, settled, as soon as the point lies clear of both levels the
        margins are read at: its phase more than ``critical_phase_deg`` plus the phase
        CI's upper bound (the stop rule's) away from -180 deg (mod 360), its gain more
        than ``critical_gain_db`` plus the gain CI's bound away from 0 dB, and the phase
        CI's bound at most ``settling.CLEAR_MAX_PHASE_CI_DEG`` (30 deg). For points that
        only look for crossings (the sweep's coarse and gap points): nothing is read
        there, and at a low loop gain the CI targets took their ``max_periods``.
    skip_s : float
        Adaptive: ECU seconds after the first sample that are not fed to the estimator,
        a part of a period (0: none). Where the transient is modelled, a switch from far
        away starts the closed loop's slow modes ringing near the excitation, which the
        exponentials do not fit: measured from the switch, period 0 is then dropped
        whole; measured from ``skip_s`` on (the exponentials counted from there), it is
        kept. The sweep's planner sets it (:func:`benchctl.sweep.ringing.switch_skip_s`).
    stop_confidence : float or None
        Adaptive: a point stops when the CI targets hold for the half-widths' upper
        bound at this confidence (default ``STOP_CONFIDENCE``, 0.8; see
        ``_width_bound_factor``); ``None`` stops on the half-widths themselves.
    modelled_stop_confidence : float or None
        The same where the transient is modelled (default
        ``MODELLED_STOP_CONFIDENCE``, 0.6).
    ci_method : {"periods", "auto", "white"}
        Adaptive, default estimator: how the intervals are obtained (see
        :mod:`benchctl.estimation.sinefit`). ``"periods"`` (per-period scatter) by
        default: the closed loop colours the noise, and the white-noise interval that
        ``"auto"`` picks below 10 periods covered 34-43 % in ``benchmarks/settling.py``.
    serial_correction : bool
        Adaptive: widen the final point's reported intervals for the lag-1
        autocorrelation of its periods' contributions
        (:func:`~benchctl.estimation.serialcorr.widen_for_serial_correlation`; from
        ``serialcorr.MIN_PERIODS_SERIAL`` periods on), and for a lightly damped mode's
        correlation of them when ``noise_tau_s`` is given. The stop decision never uses
        either.
    noise_tau_s : float or None
        Adaptive: the time constant of the closed loop's least damped mode near the
        point, which makes the noise there narrow-band and its periods' contributions
        correlated (:func:`~benchctl.estimation.serialcorr.mode_factor`); the sweep's
        planner sets it from the response measured so far. ``None``: none.
    """

    mode: str = "adaptive"
    min_periods: int = 5
    max_periods: int | None = 60
    max_time_s: float | None = 120.0
    ci_gain_db: float = 0.5
    ci_phase_deg: float = 3.0
    settle_periods: int = 3
    measure_periods: int = 20
    stationarity_periods: int = 3
    stationarity_level: float = 0.05
    critical_ci_factor: float = 1.0
    critical_phase_deg: float = 30.0
    critical_gain_db: float = 3.0
    transient_taus_s: tuple[float, ...] = DEFAULT_TRANSIENT_TAUS_S
    ci_method: str = "periods"
    stop_confidence: float | None = STOP_CONFIDENCE
    modelled_stop_confidence: float | None = MODELLED_STOP_CONFIDENCE
    min_settle_periods: int = 0
    serial_correction: bool = True
    skip_s: float = 0.0
    stop_when_clear: bool = False
    noise_tau_s: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise CriteriaError(f"mode must be one of {MODES}, not {self.mode!r}")
        for name in ("min_periods", "settle_periods", "measure_periods",
                     "stationarity_periods", "max_periods", "min_settle_periods"):
            value = getattr(self, name)
            if value is None and name == "max_periods":
                continue
            low = 0 if name in ("settle_periods", "min_settle_periods") else 1
            if (not isinstance(value, (int, np.integer)) or isinstance(value, bool)
                    or int(value) < low):
                raise CriteriaError(f"{name} must be an integer >= {low}, not {value!r}")
        for name in ("ci_gain_db", "ci_phase_deg", "max_time_s"):
            value = getattr(self, name)
            if value is None and name == "max_time_s":
                continue
            if (not isinstance(value, numbers.Real) or isinstance(value, bool)
                    or not float(value) > 0 or math.isnan(value)):
                raise CriteriaError(f"{name} must be a positive number, not {value!r}")
        if not (isinstance(self.critical_ci_factor, numbers.Real)
                and 0.0 < self.critical_ci_factor <= 1.0):
            raise CriteriaError(f"critical_ci_factor must lie in (0, 1], "
                                f"not {self.critical_ci_factor!r}")
        for name in ("critical_phase_deg", "critical_gain_db", "skip_s"):
            value = getattr(self, name)
            if not isinstance(value, numbers.Real) or not value >= 0:
                raise CriteriaError(f"{name} must be a number >= 0, not {value!r}")
        tau = self.noise_tau_s
        if tau is not None and (not isinstance(tau, numbers.Real) or isinstance(tau, bool)
                                or not (math.isfinite(tau) and tau > 0.0)):
            raise CriteriaError(f"noise_tau_s must be a positive number or None, not {tau!r}")
        if not isinstance(self.stop_when_clear, bool):
            raise CriteriaError(f"stop_when_clear must be true or false, not {self.stop_when_clear!r}")
        if not isinstance(self.serial_correction, bool):
            raise CriteriaError(f"serial_correction must be true or false, "
                                f"not {self.serial_correction!r}")
        if self.ci_method not in ("auto", "white", "periods"):
            raise CriteriaError(f"ci_method must be 'auto', 'white' or 'periods', "
                                f"not {self.ci_method!r}")
        for name in ("stop_confidence", "modelled_stop_confidence"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, numbers.Real) and 0.5 <= value < 1.0):
                raise CriteriaError(f"{name} must lie in [0.5, 1) or be None, not {value!r}")
        taus = self.transient_taus_s
        if (not isinstance(taus, tuple)
                or any(not isinstance(tau, numbers.Real) or isinstance(tau, bool)
                       or not (math.isfinite(tau) and tau > 0.0) for tau in taus)):
            raise CriteriaError(f"transient_taus_s must be a tuple of positive numbers, "
                                f"not {taus!r}")
        if not 0.0 < self.stationarity_level < 1.0:
            raise CriteriaError(f"stationarity_level must lie in (0, 1), "
                                f"not {self.stationarity_level!r}")
        if self.max_periods is not None and self.max_periods < self.min_periods:
            raise CriteriaError(f"max_periods ({self.max_periods}) is below min_periods "
                                f"({self.min_periods})")
