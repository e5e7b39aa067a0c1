"""When a frequency point has settled and has been measured enough.

:class:`PointTracker` wraps one estimator for one oscillator frequency and moves
through ``"settling"`` (the transient after a period switch) -> ``"integrating"`` ->
``"done"``. Decisions are taken when a period completes, at block granularity: a large
block is used whole (offline analysis feeds a whole segment as one block).

Adaptive mode
    With the default estimator, at periods of at least twice the longest of
    ``transient_taus_s``, the transient is modelled: decaying exponentials
    ``exp(-(t - t0) / tau)`` (``t0`` = the first sample fed, i.e. the period switch)
    are fitted with the sine and the point is measured from period 0; the split-half
    check (below, with one-period halves allowed) drops what they miss.
    Otherwise the transient is over at the first period ``k`` (at least 1, at most
    ``settle_periods``) whose per-period response agrees with the mean of the next
    ``stationarity_periods`` periods: with ``v_j = ln L_j`` (complex: log-gain and
    phase), ``|v_k - mean(v_{k+1..k+w})|^2 / (s^2 (1 + 1/w))`` must stay below the
    chi-square (2 dof) quantile at ``1 - stationarity_level``. The noise scale ``s``
    comes from the successive differences of the periods after ``k``,
    ``s^2 = mean |v_{j+1} - v_j|^2 / 4``, floored at a tenth of the CI targets (a
    deviation that small does not matter). When no period passes, integration starts at
    ``settle_periods``. Then the
    estimate runs from that period until the 95 % CI half-widths, times the factor
    of their upper bound at ``STOP_CONFIDENCE`` (``MODELLED_STOP_CONFIDENCE`` where the
    transient is modelled; the per-period scatter's few degrees of freedom; see
    ``_width_bound_factor``), are below ``ci_gain_db`` AND
    ``ci_phase_deg`` with at least ``min_periods`` periods (``settled=True``), or
    ``max_periods`` measured periods or ``max_time_s`` at this frequency are reached
    (``settled=False``, ``reason`` names the limit). A point stopped on its targets
    reports intervals widened for the rule's selection of a low scatter
    (:mod:`benchctl.estimation.sequential`; ``PointEstimate.ci_selection_factor``,
    1.02-1.10 pooled), so that they cover 95 %; the stop decision is unchanged. Every
    final adaptive point (stopped, limited or cut) of 8 periods or more also reports
    its intervals widened for the serial correlation of its periods' contributions
    (:mod:`benchctl.estimation.serialcorr`, ``serial_correction``), again without
    changing when it stops.
Fixed mode (the thesis protocol)
    Discard ``settle_periods``, measure ``measure_periods`` (``settled=True``), unless
    ``max_time_s`` comes first.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy import special

from benchctl.errors import EstimationError
from benchctl.estimation.base import SineEstimator, make_estimator
from benchctl.estimation.sequential import bound_factor, widen_for_selection
from benchctl.estimation.serialcorr import widen_for_serial_correlation
from benchctl.estimation.settle_criteria import (  # noqa: F401 - re-exported: where they were
    DEFAULT_TRANSIENT_TAUS_S,
    MODES,
    STOP_CONFIDENCE,
    CriteriaError,
    SettleCriteria,
)
from benchctl.estimation.types import PointEstimate

MIN_HALF_PERIODS = 2
"""Fewest periods in each half for the split-half transient check; an adaptive point is
therefore accepted after 4 measured periods at the earliest (seen: 3 periods accepted a
slowly converging point 0.46 dB off with a CI of +/-0.08 dB)."""
MIN_HALF_PERIODS_MODELLED = 1
"""The same with the transient modelled (the exponentials absorb the slow additive
transient that needed two periods per half): a point may be accepted after 2 periods
from the switch; a one-period later half takes the whole's noise level."""
STATES = ("settling", "integrating", "done")
_DB_PER_NEPER = 20.0 / math.log(10.0)


FUTILITY_MIN_PERIODS = 20
"""Periods after which a point whose CI targets are clearly out of reach is given up."""
FUTILITY_FACTOR = 2.0
"""'Clearly': the CI's 1/sqrt(N) law projects more than this times max_periods."""


def _projected_periods(est: PointEstimate, c: SettleCriteria) -> float:
    """Periods the CI targets need if the half-widths shrink as 1/sqrt(N)."""
    ratio = max(est.gain_ci_half_width_db / c.ci_gain_db,
                est.phase_ci_half_width_deg / c.ci_phase_deg)
    return est.periods_used * ratio * ratio


def _width_bound_factor(est: PointEstimate, confidence: float | None) -> float:
    """Upper bound factor on the CI half-widths (from the per-period scatter's dof).

    Stopping at the first period whose interval happens to be narrow enough selects
    narrow intervals: with the few degrees of freedom of a few periods' scatter, points
    stopped after 4-8 periods covered 0.70 (gain) and 0.82 (phase) in
    benchmarks/settling.py. Asking the targets of the width's upper bound
    ``sqrt(dof / chi2_dof(1 - STOP_CONFIDENCE))`` (``PointEstimate.ci_dof``: 1.4 at 4
    periods pooled, 1.1 at 20) leaves
    the selection to points whose width is below the target anyway; what selection is
    left is corrected in the reported interval
    (:func:`~benchctl.estimation.sequential.widen_for_selection`). About 1
    for the white-noise interval (many dof).
    """
    dof = est.ci_dof if est.ci_dof is not None else est.periods_used - 1
    return bound_factor(dof, confidence)


CLEAR_MAX_PHASE_CI_DEG = 30.0
"""``stop_when_clear``: the phase CI's upper bound may be at most this (the unwrapping
between neighbouring points, and the phase-step rule of the sweep's planner, stay
unambiguous)."""


def _off_minus_180_deg(phase_deg: float) -> float:
    """How far ``phase_deg`` lies from -180 deg (mod 360), in deg."""
    return abs((phase_deg + 180.0 + 180.0) % 360.0 - 180.0)


def _clear_of_levels(est: PointEstimate, criteria: SettleCriteria, sure: float) -> bool:
    """Whether the point lies clear of -180 deg and of 0 dB (``SettleCriteria.stop_when_clear``)."""
    half_phase = sure * est.phase_ci_half_width_deg
    half_gain = sure * est.gain_ci_half_width_db
    if not (math.isfinite(half_phase) and math.isfinite(half_gain) and math.isfinite(est.gain_db)):
        return False
    return (half_phase <= CLEAR_MAX_PHASE_CI_DEG
            and _off_minus_180_deg(est.phase_deg) > criteria.critical_phase_deg + half_phase
            and abs(est.gain_db) > criteria.critical_gain_db + half_gain)


def is_critical(estimate: PointEstimate, criteria: SettleCriteria) -> bool:
    """Whether a point lies near the -180 deg or the 0 dB crossing (see SettleCriteria)."""
    if criteria.critical_ci_factor >= 1.0:
        return False
    return (_off_minus_180_deg(estimate.phase_deg) <= criteria.critical_phase_deg
            or abs(estimate.gain_db) <= criteria.critical_gain_db)


class PointTracker:
    """Feeds one frequency point's samples to an estimator and judges settling.

    Parameters
    ----------
    criteria : SettleCriteria, optional
        Default ``SettleCriteria()``.
    estimator : str or SineEstimator
        A name for :func:`~benchctl.estimation.base.make_estimator` (``"default"``,
        ``"thesis"``) or an estimator instance (fresh).
    **estimator_options
        Options of the named estimator.
    """

    def __init__(self, criteria: SettleCriteria | None = None,
                 estimator: str | SineEstimator = "default", **estimator_options) -> None:
        self.criteria = criteria if criteria is not None else SettleCriteria()
        if isinstance(estimator, SineEstimator):
            if estimator_options:
                raise TypeError("estimator options given with an estimator instance")
            self.estimator = estimator
        else:
            if estimator == "default" and self.criteria.mode == "adaptive":
                estimator_options.setdefault("transient_taus_s", self.criteria.transient_taus_s)
                # closed-loop noise is coloured: the white-noise interval (chosen by "auto"
                # below 10 periods) is too narrow, and stopping on it accepts points early
                estimator_options.setdefault("ci_method", self.criteria.ci_method)
            self.estimator = make_estimator(estimator, **estimator_options)
        self._state = "settling"
        self._first_period: int | None = None
        self._seen_complete = 0
        self._final: PointEstimate | None = None
        self._current: PointEstimate | None = None
        self.transient_drops = 0         # split-half checks that dropped the early half
        self.period_zero_dropped = False  # period 0 dropped (transient modelled)
        self._looks = 0                  # judgements with enough periods to stop
        self._first_look_periods = 0
        self._unmet_check_periods = 0    # next split-half check while the CI is not met
        self._live: PointEstimate | None = None
        self._live_key = -1
        self._skip_until_s: float | None = None  # criteria.skip_s after the first sample

    # ------------------------------------------------------------------ state

    @property
    def _models_transient(self) -> bool:
        """Whether the estimator models the transient at this point's period."""
        return bool(getattr(self.estimator, "models_transient", False))

    @property
    def _stop_confidence(self) -> float | None:
        """The stop rule's confidence at this point's period (see ``SettleCriteria``)."""
        c = self.criteria
        return c.modelled_stop_confidence if self._models_transient else c.stop_confidence

    @property
    def _min_half_periods(self) -> int:
        return MIN_HALF_PERIODS_MODELLED if self._models_transient else MIN_HALF_PERIODS

    @property
    def state(self) -> str:
        """``"settling"``, ``"integrating"`` or ``"done"``."""
        return self._state

    @property
    def done(self) -> bool:
        """Whether the point is finished; :meth:`point` then holds the result."""
        return self._state == "done"

    @property
    def first_period(self) -> int | None:
        """First period after the transient (``None`` while settling)."""
        return self._first_period

    @property
    def periods_collected(self) -> int:
        """Whole periods collected for the estimate after the transient (0 while settling)."""
        if self._first_period is None:
            return 0
        return max(self.estimator.periods_complete - self._first_period, 0)

    # ------------------------------------------------------------------ feeding

    def feed(self, t_s, hw, ch, period_s, osc=None) -> None:
        """Add a block of samples (see :meth:`SineEstimator.feed`); ignored once done."""
        if self.done:
            return
        if self.criteria.skip_s > 0.0:
            t_s, hw, ch, period_s, osc = self._after_skip(t_s, hw, ch, period_s, osc)
            if t_s is None:
                return
        self.estimator.feed(t_s, hw, ch, period_s, osc)
        complete = self.estimator.periods_complete
        if complete == self._seen_complete:
            return
        self._seen_complete = complete
        if self._state == "settling":
            self._first_period = self._find_first_period(complete)
            if self._first_period is not None:
                self._state = "integrating"
        if self._state == "integrating" and self._first_period is not None:
            self._current = self.estimator.estimate(self._first_period)
            self._judge()
        if self._state == "settling" and self._time_up():
            first = self._fallback_first_period(complete)
            est = self.estimator.estimate(first)
            if est is not None:
                self._first_period, self._current = first, est
                self._finish(False, f"max_time_s ({self.criteria.max_time_s:g} s) reached "
                                    "while settling")

    def _after_skip(self, t_s, hw, ch, period_s, osc):
        """The block without its samples inside ``criteria.skip_s`` of the first one
        (all None when nothing is left)."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        if t.size == 0:
            return None, None, None, None, None
        if self._skip_until_s is None:
            self._skip_until_s = float(t[0]) + self.criteria.skip_s
        if t[0] >= self._skip_until_s:
            return t_s, hw, ch, period_s, osc
        keep = t >= self._skip_until_s
        if not keep.any():
            return None, None, None, None, None

        def cut(values):
            a = np.asarray(values, dtype=float)
            return a if a.ndim == 0 or a.size != t.size else a.reshape(-1)[keep]
        return t[keep], cut(hw), cut(ch), cut(period_s), None if osc is None else cut(osc)

    def live(self) -> PointEstimate | None:
        """The estimate so far (``None`` before a whole period)."""
        if self._final is not None:
            return self._final
        if self._first_period is not None:
            return self._current
        key = self.estimator.samples_seen
        if self._live_key != key:
            self._live_key = key
            self._live = self.estimator.estimate(self._fallback_first_period(self._seen_complete))
        return self._live

    def point(self) -> PointEstimate:
        """The point's result: final once :attr:`done`, else the estimate so far.

        Returns
        -------
        PointEstimate
            With ``settled`` and ``reason`` set.

        Raises
        ------
        EstimationError
            Not a single whole period was fed.
        """
        if self._final is not None:
            return self._final
        first = self._first_period
        if first is None:
            first = self._fallback_first_period(self.estimator.periods_complete)
        est = self.estimator.estimate(first)
        if est is None:
            raise EstimationError("no whole oscillator period in the data")
        if self._first_period is None:
            why = "data ended while settling (transient not confirmed over)"
        elif self.criteria.mode == "fixed":
            why = (f"data ended after {est.periods_used} of {self.criteria.measure_periods} "
                   "measured periods")
        else:
            why = f"data ended before the CI targets were met ({_ci_text(est)})"
        return _with_outcome(self._reported(est), False, why)

    # ------------------------------------------------------------------ decisions

    def _transient_left(self, est: PointEstimate) -> bool:
        """Split-half check before a point is accepted (adaptive mode).

        A lightly damped loop's transient can decay over many periods, too slowly for
        the stationarity test to see period by period. If the estimate from the later
        half of the measured periods differs from the whole by more than the later
        half's own 95 % CI, the earlier half is dropped as transient and integration
        goes on. Under stationarity this fires in about 0.6 % of points.
        """
        used = est.periods_used
        if used < 2 * self._min_half_periods or self._first_period is None:
            return False
        late_first = self._first_period + used // 2
        late = self.estimator.estimate(late_first)
        if late is None or late.periods_used == 0:
            return False
        # a later half too short for its own interval (one period) takes the whole's
        # noise level, scaled to its length
        widen = math.sqrt(used / late.periods_used)
        # (a single period's interval is the white-noise one, too narrow for the coloured
        # noise the whole's per-period scatter sees)
        own = late.periods_used > 1 or est.ci_method != "periods"
        half_gain = (late.gain_ci_half_width_db if own and late.gain_db_ci is not None
                     else widen * est.gain_ci_half_width_db)
        half_phase = (late.phase_ci_half_width_deg if own and late.phase_deg_ci is not None
                      else widen * est.phase_ci_half_width_deg)
        if not (math.isfinite(half_gain) and math.isfinite(half_phase)):
            return False
        # measured from the switch with the transient modelled, period 0's transient-corrected
        # phasor is the noisiest by far: the later half is compared with the periods after it
        # (at a 4 s point after short ones, comparing with the whole dropped two stationary
        # periods in 8 of 12 seeded segments; a slow transient of L itself still differs)
        ref = est
        if self._models_transient and self._first_period == 0 and used >= 3:
            ref = self.estimator.estimate(1) or est
        d_gain = abs(late.gain_db - ref.gain_db)
        d_phase = abs((late.phase_deg - ref.phase_deg + 180.0) % 360.0 - 180.0)
        if d_gain <= half_gain and d_phase <= half_phase:
            return False
        self._first_period = late_first
        self._current = late
        self.transient_drops += 1
        return True

    def _judge(self) -> None:
        c, est = self.criteria, self._current
        if est is None:
            return
        used = est.periods_used
        if c.mode == "fixed":
            if used >= c.measure_periods:
                self._finish(True, f"fixed protocol: {c.settle_periods} periods discarded, "
                                   f"{used} measured ({_ci_text(est)})")
            elif self._time_up():
                self._finish(False, f"max_time_s ({c.max_time_s:g} s) reached after {used} of "
                                    f"{c.measure_periods} periods")
            return
        scale = c.critical_ci_factor if is_critical(est, c) else 1.0
        enough = max(c.min_periods, 2 * self._min_half_periods)  # the split-half check
        sure = _width_bound_factor(est, self._stop_confidence)
        if used >= enough:
            self._looks += 1
            if self._looks == 1:
                self._first_look_periods = used
        if (used >= enough and sure * est.gain_ci_half_width_db <= scale * c.ci_gain_db
                and sure * est.phase_ci_half_width_deg <= scale * c.ci_phase_deg):
            what = "tightened CI targets (near a crossing)" if scale < 1.0 else "CI targets"
            self._accept(est, f"{what} met after {used} periods")
            return
        if used >= enough and c.stop_when_clear and _clear_of_levels(est, c, sure):
            self._accept(est, f"clear of 0 dB and -180 deg after {used} periods")
            return
        if used >= enough and self._period_zero_left(used):
            self._judge()  # period 0 kept what the exponentials did not model: dropped
            return
        if used >= enough and self._split_half_due(used, enough) and self._transient_left(est):
            return  # a transient taken for stationary kept the CI wide: dropped, go on
        if (c.max_periods is not None and scale == 1.0 and used >= FUTILITY_MIN_PERIODS
              and _projected_periods(est, c) > FUTILITY_FACTOR * c.max_periods):
            self._finish(False, f"CI targets out of reach: after {used} periods "
                                f"({_ci_text(est)}) they would need about "
                                f"{_projected_periods(est, c):.0f}, max_periods is "
                                f"{c.max_periods}")
        elif c.max_periods is not None and used >= c.max_periods:
            self._finish(False, f"max_periods ({c.max_periods}) reached before the CI targets "
                                f"({_ci_text(est)}; {_targets_text(c, scale, sure)})")
        elif self._time_up():
            self._finish(False, f"max_time_s ({c.max_time_s:g} s) reached before the CI "
                                f"targets ({_ci_text(est)}; {_targets_text(c, scale, sure)})")

    def _accept(self, est: PointEstimate, why: str) -> None:
        """Finish, settled, unless the split-half check drops the early half (then go on)."""
        if self._transient_left(est):
            return  # the early half still carried the transient: dropped, go on
        final = est
        if self._looks > 1:  # a single look (a whole segment at once) selects nothing
            final = widen_for_selection(est, first_look=self._first_look_periods,
                                        last_look=self.criteria.max_periods,
                                        confidence=self._stop_confidence)
        self._current = final
        self._finish(True, f"{why} ({_ci_text(final)})")

    def _period_zero_left(self, used: int) -> bool:
        """Drop period 0 of a point measured from the switch if its transient-corrected
        response still stands out (checked while the CI targets are not met).

        The exponentials model a transient that decays without ringing; a loop mode that
        rings near the excitation (the throttle loop's slow pair, about -1.4 +/- 1.5j rad/s,
        at a 4 s point right after short ones) leaves period 0 a few dB off. Kept in, it
        widens the per-period scatter, and the split-half check that would drop it comes
        only at twice the fewest periods. The test is the settling test of the
        unmodelled path applied to period 0 against all later periods: the deviation
        from their mean over their successive-difference noise scale, against the
        chi-square (2 dof) quantile at ``1 - stationarity_level``.
        """
        if not self._models_transient or self._first_period != 0 or used < 3:
            return False
        v = _log_responses(self.estimator.period_responses()[:used])
        later = v[1:][np.isfinite(v[1:])]
        if not np.isfinite(v[0]) or later.size < 2 or self._agrees(v[0], later, later):
            return False
        est = self.estimator.estimate(1)
        if est is None:
            return False
        self._first_period, self._current = 1, est
        self.period_zero_dropped = True
        return True

    def _split_half_due(self, used: int, enough: int) -> bool:
        """Whether to run the split-half check on a point whose CI is not met yet.

        Periods taken for stationary that still carried the transient widen the CI for
        good, and the check before acceptance is never reached: it runs at twice the
        fewest periods, then at every doubling of the periods used. Under stationarity
        a check drops half the periods in about 0.6 % of points: mostly time, and a
        slight selection (benchmarks/settling.py: coverage 0.937-0.969 with it,
        0.942-0.969 without).
        """
        if self._unmet_check_periods == 0:
            self._unmet_check_periods = 2 * enough
        if used < self._unmet_check_periods:
            return False
        self._unmet_check_periods = 2 * used
        return True

    def _finish(self, settled: bool, why: str) -> None:
        assert self._current is not None  # only called with an estimate in hand
        self._final = _with_outcome(self._reported(self._current), settled, why)
        self._state = "done"

    def _reported(self, est: PointEstimate) -> PointEstimate:
        """``est`` as reported: widened for serial correlation in adaptive mode."""
        c = self.criteria
        if c.mode != "adaptive" or not c.serial_correction:
            return est
        return widen_for_serial_correlation(est, noise_tau_s=c.noise_tau_s)

    def _time_up(self) -> bool:
        limit = self.criteria.max_time_s
        start_s, last_s = self.estimator.start_time_s, self.estimator.last_time_s
        if limit is None or start_s is None or last_s is None:
            return False
        return last_s - start_s >= limit

    def _fallback_first_period(self, complete: int) -> int:
        """First period to use when the transient was not decided: skip what we can."""
        floor = self.criteria.min_settle_periods
        if self._models_transient:
            return max(min(floor, complete - 1), 0)
        cap = max(self.criteria.settle_periods, floor)
        return max(min(cap, complete - 1), 0)

    def _find_first_period(self, complete: int) -> int | None:
        c = self.criteria
        cap = c.settle_periods
        if c.mode == "fixed":
            return cap if complete >= cap else None
        floor = c.min_settle_periods
        if self._models_transient:
            # measured from the switch: the exponentials carry the transient and the
            # split-half check drops what they miss (the per-period test below rejected
            # period 0 too often: its transient-corrected response is noisier)
            return floor if complete > floor else None
        cap = max(cap, floor)
        low = max(min(1, cap), floor)
        w = c.stationarity_periods
        if complete < low + 1 + w and complete < cap:
            return None
        v = _log_responses(self.estimator.period_responses()[:complete])
        for k in range(low, cap):
            window = v[k + 1:k + 1 + w]
            if window.size < w:
                return None  # not enough data to judge this candidate yet
            window = window[np.isfinite(window)]
            if not np.isfinite(v[k]) or window.size == 0:
                continue
            if self._agrees(v[k], window, v[k + 1:]):
                return k
        return cap if complete >= cap else None

    def _agrees(self, value: complex, window: np.ndarray, later: np.ndarray) -> bool:
        """The settling test: ``|value - mean(window)|^2 / (s^2 (1 + 1/w))`` below the
        chi-square (2 dof) quantile at ``1 - stationarity_level``, ``s`` from ``later``."""
        threshold = float(special.chdtri(2, self.criteria.stationarity_level))
        dev2 = abs(value - window.mean()) ** 2
        return bool(dev2 <= threshold * self._noise_scale2(later) * (1.0 + 1.0 / window.size))

    def _noise_scale2(self, later: np.ndarray) -> float:
        """Per-period noise variance of each of log-gain and phase, from the periods after
        the candidate (successive differences: robust to a slow residual trend)."""
        c = self.criteria
        floor = 0.1 * min(c.ci_gain_db / _DB_PER_NEPER, math.radians(c.ci_phase_deg))
        steps = np.diff(later[np.isfinite(later)])
        if steps.size == 0:
            return floor ** 2
        return max(float(np.mean(np.abs(steps) ** 2)) / 4.0, floor ** 2)


def _log_responses(responses: np.ndarray) -> np.ndarray:
    """``ln L`` per period with the phase unwrapped around the median phase."""
    with np.errstate(divide="ignore", invalid="ignore"):
        log_gain = np.log(np.abs(responses))
        phase = np.angle(responses)
    finite = np.isfinite(log_gain) & np.isfinite(phase)
    if np.any(finite):
        ref = float(np.median(phase[finite]))
        phase = ref + np.remainder(phase - ref + math.pi, 2.0 * math.pi) - math.pi
    out = log_gain + 1j * phase
    out[~finite] = np.nan
    return out


def _ci_text(est: PointEstimate) -> str:
    def fmt(value: float) -> str:
        return "n/a" if math.isinf(value) else f"{value:.3g}"
    return (f"CI +/-{fmt(est.gain_ci_half_width_db)} dB, "
            f"+/-{fmt(est.phase_ci_half_width_deg)} deg")


def _targets_text(c: SettleCriteria, scale: float, sure: float) -> str:
    """The targets a point was held to: tightened near a crossing, and the CI that had to
    be ``sure`` times narrower than them (the stop rule's upper bound of the width)."""
    text = f"targets +/-{scale * c.ci_gain_db:g} dB, +/-{scale * c.ci_phase_deg:g} deg"
    if scale < 1.0:
        text += f" (x{scale:g}, near a crossing)"
    if sure > 1.0:
        text += f", met by the CI x{sure:.2f}"
    return text


def _with_outcome(est: PointEstimate, settled: bool, why: str) -> PointEstimate:
    reason = why if not est.reason else f"{why}; {est.reason}"
    return replace(est, settled=settled, reason=reason)
