"""The oscillator amplitude of each point, from what the loop has answered so far.

The oscillator adds ``osc`` to the controller's output, so in closed loop::

    Hw = osc / (1 + L),    Ch = L osc / (1 + L)

Near the -180 deg crossing ``|1 + L|`` is small (the loop's modulus margin) and a fixed
oscillator amplitude becomes a large excursion of the loop's input and of everything
downstream of it (the thesis's throttle at P = 2.1). Frequency-response analysers
regulate their output level for this reason; :class:`AmplitudeController` does the
same, a point ahead: it predicts the response per unit of oscillator amplitude at the
next frequency and chooses the amplitude that puts the response at
``target_fraction * response.max``, inside ``[amplitude.min, amplitude.max]`` and, when
the range allows, above ``response.min`` (the noise floor).

The prediction takes the worst case of the points of this tuning (interpolated in log
frequency, as the margins are, or the nearest one outside their range) and of the
previous tuning's at the same frequency, the latter times :data:`PRIOR_FACTOR` and at most
that of a loop twice as strong there (:data:`PRIOR_LOOP_GAIN_FACTOR`) or, when the tuning
before it was measured there too, of any loop whose gain and phase moved from the
previous tuning's as much as three times the last step moved them
(:func:`sector_response_bound`); at a frequency this
tuning has measured (:data:`SAME_FREQUENCY_OCTAVES`) the target keeps half the headroom. Only a
prediction from within :data:`TRUST_OCTAVES` of a measured point may raise the
amplitude above ``amplitude.start``; without one, a prediction from further away can
only lower it. For a recorded signal (the throttle angle),
the response is ``r(omega) / |1 + L|`` with ``r`` its amplitude per unit of Hw, learnt
from :class:`~benchctl.sweep.planner.ResponseObservation` s (``r`` belongs to the
plant downstream of Hw, so it carries over between tunings). With nothing to predict
from, the amplitude is ``amplitude.start``.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from benchctl.estimation.margins import frequency_response
from benchctl.estimation.types import PointEstimate
from benchctl.plan.model import AmplitudeRange, ResponseLimit
from benchctl.sweep.planner import ResponseObservation

TRUST_OCTAVES = 0.5
"""A prediction from points further away than this (octaves) may lower the amplitude
below ``amplitude.start`` (when no nearer one exists), never raise it above."""

PRIOR_FACTOR = 2.0
"""The previous tuning's response at a frequency, times this, stands for this tuning's
until this tuning has measured near it (a new tuning is often the more aggressive one)."""
SAME_FREQUENCY_OCTAVES = 0.03
"""Within this of a point this tuning measured (a re-measure), or between two of its points
at most :data:`KNOWN_BRACKET_OCTAVES` apart, the response is known, not predicted: the
headroom the target keeps under ``response.max`` is halved (0.5 -> 0.75 of it by
default). P = 0.2's re-measure at its shallow -180 deg crossing, where the gain margin
needs the phase to +/-0.4 deg, took 32-41 periods at 1.33 (Ch's SNR 15 dB), 13-23 at 2.0."""
KNOWN_BRACKET_OCTAVES = 0.15
"""See :data:`SAME_FREQUENCY_OCTAVES` (interpolated over 0.15 octave, ``1 / |1 + L|`` is
within a few % even at a 2.5 dB gain margin; the halved headroom is 33 %)."""
PRIOR_LOOP_GAIN_FACTOR = 2.0
"""... and at most the response of a loop whose gain there is this times the previous
one's, at the worst phase (``1 / (1 - k |L|)`` for Hw). Far from the crossings, where
``|L|`` is small, this bounds it much tighter than :data:`PRIOR_FACTOR` (``|L|`` = 0.1:
1.25x, not 2x; the throttle's P = 0.4 measured its 5.9 rad/s point at 0.68 instead of 1.2,
6 dB less signal in Ch); near them (``|L| >= 0.5``: inf) it does not bound it at all."""
DRIFT_FACTOR = 3.0
"""With two earlier tunings measured near a frequency, this tuning's ``L`` there is taken to
lie within this many times the last step's change of the previous one's: the phase within
``DRIFT_FACTOR`` times the step's phase change (at least :data:`MIN_PHASE_DRIFT_DEG`), the
gain within its gain ratio to this power (at least :data:`PRIOR_LOOP_GAIN_FACTOR`). Near the
0 dB crossing, where ``|L|`` is about 1 and the loop-gain bound says nothing, this is what
bounds ``1 / |1 + L|``: a later tuning's 0 dB pair (1.3-1.8 rad/s, 4.7 s and 3.4 s, ``L``
near 1 at -104 deg) ran at Hw 0.7 % against the 1.5 % aimed at, from ``PRIOR_FACTOR``
alone; a P step moved the phase there by 3-9 deg."""
MIN_PHASE_DRIFT_DEG = 10.0
"""See :data:`DRIFT_FACTOR`."""


@dataclass(frozen=True)
class AmplitudeChoice:
    """The amplitude chosen for one point, and why.

    Attributes
    ----------
    amplitude : float
        Oscillator amplitude to write.
    response_per_amplitude : float or None
        Predicted amplitude of the limited signal per unit of oscillator amplitude
        (``None``: nothing to predict from).
    predicted_response : float or None
        ``amplitude * response_per_amplitude``.
    limited_by : str
        ``"start"``, ``"target"``, ``"noise floor"``, ``"amplitude.max"``,
        ``"amplitude.min"``, ``"amplitude.min: the response is predicted over its
        limit"`` (the range does not allow keeping it), ``"start (far from any measured
        point)"`` or ``"target (far from any measured point)"``.
    """

    amplitude: float
    response_per_amplitude: float | None
    predicted_response: float | None
    limited_by: str


class AmplitudeController:
    """Chooses each point's oscillator amplitude (see the module docstring).

    Parameters
    ----------
    amplitude : AmplitudeRange
        The oscillator's range and first amplitude.
    response : ResponseLimit
        The signal limited, its maximum (and minimum), and the target fraction.
    """

    def __init__(self, amplitude: AmplitudeRange, response: ResponseLimit) -> None:
        self.range = amplitude
        self.limit = response
        self._observations: list[ResponseObservation] = []

    def observe(self, observation: ResponseObservation) -> None:
        """Record a measured excursion of the limited signal (kept across tunings)."""
        if (observation.hw_amplitude > 0 and observation.excursion >= 0
                and math.isfinite(observation.excursion) and observation.omega_rad_s > 0):
            self._observations.append(observation)

    def choose(self, omega_rad_s: float, measured: Sequence[PointEstimate],
               previous: Sequence[PointEstimate] | None = None,
               earlier: Sequence[PointEstimate] | None = None) -> AmplitudeChoice:
        """The amplitude for a point at ``omega_rad_s``.

        Parameters
        ----------
        omega_rad_s : float
            The next point's frequency, in rad/s.
        measured : sequence of PointEstimate
            This tuning's points so far.
        previous : sequence of PointEstimate, optional
            The previous tuning's points.
        earlier : sequence of PointEstimate, optional
            The points of the tuning before the previous one (the step between the two
            bounds how far this tuning may have moved from the previous one).

        Returns
        -------
        AmplitudeChoice
        """
        predictions = []  # (response per unit amplitude, trusted)
        same_frequency = False
        for points, factor in ((measured, 1.0), (previous or (), PRIOR_FACTOR)):
            pred = _prediction(omega_rad_s, points)
            if pred is None:
                continue
            same_frequency |= factor == 1.0 and (pred.distance_octaves <= SAME_FREQUENCY_OCTAVES
                                                 or pred.bracket_octaves <= KNOWN_BRACKET_OCTAVES)
            per_unit = self._response_per_unit(omega_rad_s, pred.response)
            if per_unit is not None:
                if factor != 1.0:  # the previous tuning's
                    per_unit = min(factor * per_unit, self._response_per_unit_bound(
                        omega_rad_s, PRIOR_LOOP_GAIN_FACTOR * abs(pred.response)),
                        self._drift_bound(omega_rad_s, pred, earlier))
                predictions.append((per_unit, pred.distance_octaves <= TRUST_OCTAVES))
            if predictions and predictions[0][1]:
                break  # this tuning has measured near: the previous one is not needed
        if not predictions:
            return AmplitudeChoice(self.range.start, None, None, "start")
        fraction = self.limit.target_fraction
        if same_frequency:
            fraction = 0.5 * (1.0 + fraction)
        target = fraction * self.limit.max
        if self.limit.min is not None and self.limit.min > target:
            target = self.limit.min
        trusted = [s for s, ok in predictions if ok]
        distant = [s for s, ok in predictions if not ok]
        s_all = max(s for s, _ in predictions)
        amplitude, limited_by = self.range.start, "start (far from any measured point)"
        if trusted:
            amplitude, limited_by = _ratio(target, max(trusted)), "target"
            if self.limit.min is not None and target == self.limit.min:
                limited_by = "noise floor"
        if distant and not trusted and _ratio(target, max(distant)) < amplitude:
            amplitude, limited_by = _ratio(target, max(distant)), "target (far from any measured point)"
        if amplitude > self.range.max:
            amplitude, limited_by = self.range.max, "amplitude.max"
        if amplitude < self.range.min:
            amplitude = self.range.min
            limited_by = ("amplitude.min: the response is predicted over its limit"
                          if amplitude * s_all > self.limit.max else "amplitude.min")
        return AmplitudeChoice(amplitude, s_all, amplitude * s_all, limited_by)

    def _drift_bound(self, omega_rad_s: float, pred: _Prediction,
                     earlier: Sequence[PointEstimate] | None) -> float:
        """The largest response per unit amplitude of a loop that moved from the previous
        tuning's ``L`` by at most :data:`DRIFT_FACTOR` times the last step (``inf`` without
        two tunings measured within :data:`TRUST_OCTAVES`, or for a recorded signal whose
        ratio to Hw is not known yet)."""
        before = _prediction(omega_rad_s, earlier or ())
        if (before is None or pred.distance_octaves > TRUST_OCTAVES
                or before.distance_octaves > TRUST_OCTAVES or pred.response == 0 or before.response == 0):
            return math.inf
        step_deg = abs(math.degrees(cmath.phase(pred.response / before.response)))
        step_ratio = max(abs(pred.response) / abs(before.response), abs(before.response) / abs(pred.response))
        half_angle_deg = max(MIN_PHASE_DRIFT_DEG, DRIFT_FACTOR * step_deg)
        gain_factor = max(PRIOR_LOOP_GAIN_FACTOR, math.exp(min(DRIFT_FACTOR * math.log(step_ratio), 50.0)))
        if self.limit.signal in ("hw", "ch"):
            return sector_response_bound(pred.response, gain_factor, half_angle_deg, self.limit.signal)
        ratio = self._signal_per_hw(omega_rad_s)
        if ratio is None:
            return math.inf
        return ratio * sector_response_bound(pred.response, gain_factor, half_angle_deg, "hw")

    def _response_per_unit(self, omega_rad_s: float, response: complex) -> float | None:
        """The limited signal's amplitude per unit oscillator amplitude for loop ``L``."""
        return self._per_unit(omega_rad_s, abs(response), abs(1.0 + response))

    def _response_per_unit_bound(self, omega_rad_s: float, loop_gain: float) -> float:
        """The largest response per unit oscillator amplitude of any loop ``|L| = loop_gain``
        (its phase at -180 deg); ``inf`` from ``loop_gain >= 1``."""
        value = self._per_unit(omega_rad_s, loop_gain, 1.0 - loop_gain)
        return math.inf if value is None else value

    def _per_unit(self, omega_rad_s: float, loop_gain: float, denominator: float) -> float | None:
        """The limited signal per unit oscillator amplitude: ``Hw = 1 / |1 + L|``,
        ``Ch = |L| / |1 + L|``, a recorded signal ``r(omega) / |1 + L|`` (``None`` while
        ``r`` is unknown), with ``denominator`` standing for ``|1 + L|``."""
        if denominator <= 0.0:
            return math.inf
        signal = self.limit.signal
        if signal == "hw":
            return 1.0 / denominator
        if signal == "ch":
            return loop_gain / denominator
        ratio = self._signal_per_hw(omega_rad_s)
        return None if ratio is None else ratio / denominator

    def _signal_per_hw(self, omega_rad_s: float) -> float | None:
        """``r(omega)``: the recorded signal's amplitude per unit of Hw (log-interpolated)."""
        rows = []
        for obs in self._observations:
            if obs.hw_amplitude <= 0:
                continue
            rows.append((math.log(obs.omega_rad_s), obs.excursion / obs.hw_amplitude))
        if not rows:
            return None
        rows.sort()
        u = np.array([r[0] for r in rows])
        r = np.array([r[1] for r in rows])
        return float(np.interp(math.log(omega_rad_s), u, r))


def sector_response_bound(loop: complex, gain_factor: float, half_angle_deg: float,
                          signal: str = "hw") -> float:
    """The largest closed-loop response per unit oscillator amplitude of any loop ``z``
    with ``|z| / |loop|`` within ``[1 / gain_factor, gain_factor]`` and ``arg z`` within
    ``half_angle_deg`` of ``arg loop``: ``max 1 / |1 + z|`` (``signal="hw"``) or
    ``max |z| / |1 + z|`` (``"ch"``), exactly (``inf`` when the sector holds ``-1``).

    Parameters
    ----------
    loop : complex
        The loop response the sector is centred on (nonzero).
    gain_factor : float
        At least 1.
    half_angle_deg : float
        Non-negative; 180 or more: any phase.
    signal : {"hw", "ch"}

    Returns
    -------
    float

    Examples
    --------
    >>> round(sector_response_bound(complex(-0.5, 0.0), 1.0, 0.0), 6)  # the loop itself
    2.0
    >>> sector_response_bound(complex(-0.25, 0.0), 2.0, 10.0) == 2.0  # |z| = 0.5 at -180 deg
    True
    >>> sector_response_bound(complex(0.0, -1.0), 2.0, 90.0)  # reaches -1
    inf
    """
    r0, phi0 = abs(loop), math.degrees(cmath.phase(loop))
    if not (r0 > 0 and math.isfinite(r0) and 1.0 <= gain_factor < 1e12):
        return math.inf
    if half_angle_deg >= 180.0:
        theta_deg = 180.0
    else:  # the sector's angle nearest 180 deg (where 1 + z is smallest for any |z|)
        off = abs(phi0 % 360.0 - 180.0)  # how far arg loop lies from 180 deg
        theta_deg = 180.0 - max(0.0, off - half_angle_deg)
    c = math.cos(math.radians(theta_deg))  # cos of the angle from +1's direction: -1 at 180 deg
    r_lo, r_hi = r0 / gain_factor, r0 * gain_factor
    if signal == "ch":  # |z| / |1 + z| = 1 / sqrt(s^2 + 2 c s + 1), s = 1 / |z|
        s_ = min(max(-c, 1.0 / r_hi), 1.0 / r_lo)
        squared = s_ * s_ + 2.0 * c * s_ + 1.0
    else:  # 1 / |1 + z| = 1 / sqrt(r^2 + 2 c r + 1)
        r = min(max(-c, r_lo), r_hi)
        squared = r * r + 2.0 * c * r + 1.0
    return math.inf if squared <= 1e-18 else 1.0 / math.sqrt(squared)


def _ratio(target: float, per_unit: float) -> float:
    return target / per_unit if per_unit > 0 else math.inf


@dataclass(frozen=True)
class _Prediction:
    response: complex
    distance_octaves: float
    bracket_octaves: float  # between the two points around omega (inf outside their range)


def _prediction(omega_rad_s: float, points: Sequence[PointEstimate]) -> _Prediction | None:
    """``L`` at ``omega`` from ``points``: interpolated inside their range, the nearest outside."""
    usable = [p for p in points if math.isfinite(p.gain_db) and math.isfinite(p.phase_deg)
              and math.isfinite(p.omega_rad_s) and p.omega_rad_s > 0]
    if not usable:
        return None
    fr = frequency_response(usable)
    u = fr.log_omega
    x = math.log(omega_rad_s)
    gain_db = float(np.interp(x, u, fr.gain_db))
    phase_deg = float(np.interp(x, u, fr.phase_deg))
    distance = float(np.min(np.abs(u - x))) / math.log(2.0)
    i = int(np.searchsorted(u, x))  # u sorted (frequency_response's Bode order)
    bracket = float(u[i] - u[i - 1]) / math.log(2.0) if 0 < i < u.size else math.inf
    response = 10.0 ** (gain_db / 20.0) * complex(math.cos(math.radians(phase_deg)),
                                                  math.sin(math.radians(phase_deg)))
    return _Prediction(response, distance, bracket)
