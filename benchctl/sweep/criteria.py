"""The plan's settle section as the estimation layer's :class:`SettleCriteria`."""

from __future__ import annotations

from benchctl.estimation import SettleCriteria
from benchctl.plan.model import SettleConfig


def settle_criteria(settle: SettleConfig) -> SettleCriteria:
    """Translate ``frequencies.settle`` of a plan.

    In adaptive mode ``settle_periods`` is the most periods the stationarity test may
    discard as transient (it usually needs fewer); in fixed mode exactly that many are
    discarded, as the thesis did.
    """
    return SettleCriteria(
        mode=settle.mode,
        min_periods=settle.min_periods,
        max_periods=settle.max_periods,
        max_time_s=settle.max_time_s,
        ci_gain_db=settle.ci_gain_db,
        ci_phase_deg=settle.ci_phase_deg,
        settle_periods=settle.settle_periods,
        measure_periods=settle.measure_periods,
        critical_ci_factor=settle.critical_ci_factor,
    )
