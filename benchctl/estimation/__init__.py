"""Estimation: pure numerics (numpy/scipy, no I/O).

- sine estimators fed online or offline (:func:`make_estimator`: ``"default"`` least
  squares sine fit, ``"thesis"`` the thesis's zero-crossing / absolute-value method),
- settling of a frequency point (:class:`SettleCriteria`, :class:`PointTracker`),
- frequency response and stability margins (:func:`compute_margins`),
- segments of a recording (:func:`estimate_segments`).
"""

from benchctl.estimation.base import (
    ESTIMATORS,
    SampleError,
    SineEstimator,
    UnknownEstimatorError,
    make_estimator,
)
from benchctl.estimation.margins import (
    FrequencyResponse,
    ResponseCurve,
    bode_order,
    compute_margins,
    frequency_response,
    response_curve,
    unwrap_points,
)
from benchctl.estimation.segments import (
    OFFLINE_CRITERIA,
    NoSegmentError,
    Segment,
    SegmentResult,
    SegmentTooShortError,
    estimate_segments,
    find_segments,
)
from benchctl.estimation.settling import CriteriaError, PointTracker, SettleCriteria
from benchctl.estimation.types import Crossing, Interval, Margins, PointEstimate, wrap_deg

__all__ = [
    "ESTIMATORS",
    "OFFLINE_CRITERIA",
    "CriteriaError",
    "Crossing",
    "FrequencyResponse",
    "Interval",
    "Margins",
    "NoSegmentError",
    "PointEstimate",
    "PointTracker",
    "ResponseCurve",
    "SampleError",
    "Segment",
    "SegmentResult",
    "SegmentTooShortError",
    "SettleCriteria",
    "SineEstimator",
    "UnknownEstimatorError",
    "bode_order",
    "compute_margins",
    "estimate_segments",
    "find_segments",
    "frequency_response",
    "make_estimator",
    "response_curve",
    "unwrap_points",
    "wrap_deg",
]
