"""How long the closed loop rings after a period switch near its least damped mode.

Near the -180 deg crossing of a loop with a small gain margin, the closed loop has a
lightly damped pole ``p = -sigma + j omega_p`` close to the excitation's frequency. A
switch of the oscillator (period or amplitude) starts that mode, and it decays with
``exp(-sigma t)``: as a slow beat against the excitation, which the per-period
stationarity test and the split-half check barely see. Measured on the throttle model
at P = 2.6 (gain margin 0.58 dB), noise off: after a switch from 18.8 to 20.2 rad/s the
per-period gain went from -0.46 dB to -0.92 dB at periods 3-5 and back to -0.46 dB only
after about 40 periods (12 s); the sweep, which read the point after 4 periods, reported
the gain margin 0.44 dB above its describing-function truth.

Around the pole ``1 + L(s) ~ L'(p) (s - p)``, so on the frequency axis
``|1 + L(j omega)| >= |L'| sigma``: the loop's own response bounds the decay rate,
``sigma <= |1 + L(j omega)| / |dL/d omega|``, with equality at the frequency nearest the
pole. :func:`ring_time_constant_s` evaluates that bound at a point's frequency from the
response measured so far (this tuning's points within :data:`NEAR_OCTAVES`, else the
previous tuning's, with a margin), and :func:`ring_down` takes the longer of the new
point's and the last point's (the old forced response rings on as a free transient with
the modes near the old frequency: after a 4.7 s period at throttle P = 2.0 the next
point at 20.5 rad/s read 0.24 dB low for 3 s, the slow mode's drift);
:meth:`RingDown.settle_s` asks for :data:`SETTLE_TIME_CONSTANTS` of it before the
point's estimate starts (the mode down to 5 %). The growth watchdog waits as long
before it judges (a build-up from rest near the mode rises for that long), and the
instability detector lets the forced response it leaves at the next switch ring on as
long. Far from the pole ``|1 + L|`` is large and
the time is shorter than the settle rule's own discard.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from benchctl.errors import EstimationError
from benchctl.estimation.margins import frequency_response
from benchctl.estimation.types import PointEstimate
from benchctl.sweep.amplitude import PRIOR_FACTOR

SETTLE_TIME_CONSTANTS = 3.0
"""Time constants of the ringing discarded before a point's estimate starts: the mode's
start-up amplitude down to exp(-3) = 5 %."""

NEAR_OCTAVES = 0.5
"""This tuning's points must lie within this distance (octaves) of the point, on both
sides or two on one side, to estimate ``L`` and ``dL/d omega`` there; else the previous
tuning's points are used."""

NEIGHBOURHOOD_OCTAVES = 0.25
"""The bound is taken at the point's frequency and at every measured frequency (this
tuning's and the previous one's) this close to it, and the largest kept: the least damped
mode nearby rings after any switch near it, and the bound is tightest nearest its pole."""

SAME_POINT_OCTAVES = 0.03
"""Without two of this tuning's points around the frequency, its one point nearest gives
``L`` only this close to it (else the previous tuning's, with the prior factor)."""

MIN_ONE_PLUS_L = 1e-3
"""``|1 + L|`` floor: a loop predicted at -1 itself has no finite ring-down."""


def _responses(points: Sequence[PointEstimate], minimum: int = 2) -> tuple[np.ndarray, np.ndarray] | None:
    """Measured ``L`` by ascending frequency (:func:`frequency_response`: non-finite points
    left out; points within :data:`SAME_POINT_OCTAVES` merged); None with fewer than
    ``minimum`` frequencies."""
    try:
        fr = frequency_response(points)
    except EstimationError:  # no point with a finite response
        return None
    omegas = fr.omega_rad_s
    loop = 10.0 ** (fr.gain_db / 20.0) * np.exp(1j * np.radians(fr.phase_deg))
    # points closer than SAME_POINT_OCTAVES (a re-measure) are one: the slope between
    # them is their noise over next to no frequency (P = 0.2's two at 1.45 rad/s gave
    # the next tuning an 11.7 s ring-down there)
    groups = np.concatenate(([0], np.cumsum(np.diff(np.log2(omegas)) >= SAME_POINT_OCTAVES)))
    if groups[-1] + 1 < omegas.size:
        omegas = np.exp(np.array([np.mean(np.log(omegas[groups == g])) for g in range(groups[-1] + 1)]))
        loop = np.array([np.mean(loop[groups == g]) for g in range(groups[-1] + 1)])
    if omegas.size < minimum:
        return None
    return omegas, loop


def _local(omega_rad_s: float, omegas: np.ndarray, loop: np.ndarray) -> tuple[complex, complex, float]:
    """``L``, ``dL/d omega`` at ``omega`` from the two measured points around it (or the
    two nearest on one side), and the farther one's distance in octaves."""
    i = int(np.searchsorted(omegas, omega_rad_s))
    i = min(max(i, 1), omegas.size - 1)
    w0, w1 = float(omegas[i - 1]), float(omegas[i])
    l0, l1 = complex(loop[i - 1]), complex(loop[i])
    slope = (l1 - l0) / (w1 - w0)
    # L interpolated in log frequency, as the margins are (gain in dB, phase in deg)
    x = (math.log(omega_rad_s) - math.log(w0)) / (math.log(w1) - math.log(w0))
    gain = (1 - x) * math.log(abs(l0)) + x * math.log(abs(l1))
    phase0 = cmath.phase(l0)
    phase1 = phase0 + math.remainder(cmath.phase(l1) - phase0, 2 * math.pi)
    value = cmath.rect(math.exp(gain), (1 - x) * phase0 + x * phase1)
    distance = max(abs(math.log2(omega_rad_s / w0)), abs(math.log2(omega_rad_s / w1)))
    return value, slope, distance


MAX_PRIOR_FACTOR = 20.0
"""The most :func:`ring_prior_factor` scales the previous tuning's ring-down by."""


def ring_prior_factor(previous_gm_db: float | None, predicted_gm_db: float | None) -> float:
    """How much longer than the previous tuning's this tuning's ring-down may be.

    Near the -180 deg crossing the least damped pole decays at ``sigma ~ |1 + L| / |L'|``
    and ``|1 + L|`` there is ``1 - 10 ** (-GM / 20)``: from the previous tuning's gain margin
    to the one the forecast predicts for this tuning, the time constant grows by their
    ratio. At least :data:`~benchctl.sweep.amplitude.PRIOR_FACTOR` (a new tuning is often the
    more aggressive one), at most :data:`MAX_PRIOR_FACTOR`. Throttle P = 2.1 -> 2.6 (2.3 dB
    -> 0.55 dB predicted, 0.58 dB true): 3.8, where the factor of 2 left the first point's
    growth watchdog judging the build-up after 4 s of a 9 s ring-down, and it tripped in
    about a third of the dry runs.
    """
    ratio = _time_constant_ratio(previous_gm_db, predicted_gm_db)
    return PRIOR_FACTOR if ratio is None else min(max(PRIOR_FACTOR, ratio), MAX_PRIOR_FACTOR)


def _time_constant_ratio(previous_gm_db: float | None, predicted_gm_db: float | None) -> float | None:
    """``|1 + L|`` at the -180 deg crossing, previous over predicted: how much longer the
    least damped mode rings (None without both margins; inf at a predicted 0 dB)."""
    if previous_gm_db is None or predicted_gm_db is None:
        return None
    if not (math.isfinite(previous_gm_db) and math.isfinite(predicted_gm_db) and previous_gm_db > 0.0):
        return None
    new = 1.0 - 10.0 ** (-max(predicted_gm_db, 0.0) / 20.0)
    old = 1.0 - 10.0 ** (-previous_gm_db / 20.0)
    return old / new if new > 0.0 else math.inf


def discard_prior_factor(previous_gm_db: float | None, predicted_gm_lo_db: float | None,
                         predicted_gm_db: float | None = None) -> float:
    """:func:`ring_prior_factor` for the ring-down *discarded* before a point's estimate: at
    most that, and less where even the forecast's lower 95 % bound on this tuning's gain
    margin says the mode rings little longer than the previous tuning's (the ratio from
    that bound, at least 1). The growth watchdog and the instability detector keep
    :func:`ring_prior_factor`'s. Throttle P = 2.0 -> 2.1 (2.75 dB, lower bound 1.75 dB):
    1.25 instead of 2. Near the edge the bound reaches 0 dB and says nothing: P = 2.1 ->
    2.6 keeps :func:`ring_prior_factor`'s (from the bound alone, 20, the first points
    discarded 28-41 s each). Without a bound, :func:`ring_prior_factor`'s.

    Parameters
    ----------
    previous_gm_db : float or None
        The previous tuning's gain margin.
    predicted_gm_lo_db, predicted_gm_db : float or None
        The forecast's lower bound and prediction for this tuning.
    """
    usual = ring_prior_factor(previous_gm_db, predicted_gm_db)
    ratio = _time_constant_ratio(previous_gm_db, predicted_gm_lo_db)
    return usual if ratio is None else min(max(1.0, ratio), usual)


def ring_time_constant_s(omega_rad_s: float, measured: Sequence[PointEstimate],
                         previous: Sequence[PointEstimate] | None = None,
                         prior_factor: float = PRIOR_FACTOR) -> float | None:
    """Upper bound on the decay rate's inverse, ``|dL/d omega| / |1 + L|``, at ``omega``.

    ``L`` is this tuning's where it measured within :data:`NEAR_OCTAVES` (interpolated
    between the two points around ``omega``, or one point's within
    :data:`SAME_POINT_OCTAVES`), and ``dL/d omega`` too where two of its points lie
    there; what this tuning lacks comes from the previous tuning's points, whose
    estimate is multiplied by ``prior_factor`` (a new tuning is often the more
    aggressive one: P = 2.0 -> 2.6 on the throttle took it from 0.6 s to 3 s). The bound
    is evaluated at ``omega`` and at every measured frequency within
    :data:`NEIGHBOURHOOD_OCTAVES`, and the largest returned.

    Parameters
    ----------
    omega_rad_s : float
        The point's frequency, rad/s.
    measured : sequence of PointEstimate
        This tuning's points so far.
    previous : sequence of PointEstimate, optional
        The previous tuning's points.
    prior_factor : float
        The previous tuning's estimate times this (:func:`ring_prior_factor`).

    Returns
    -------
    float or None
        Seconds; None when neither set gives ``L`` and its slope there.
    """
    own = _responses(measured, minimum=1)
    prior = _responses(previous or (), minimum=1)
    candidates = [omega_rad_s]
    for fr in (own, prior):
        if fr is not None:
            candidates += [float(w) for w in fr[0] if abs(math.log2(w / omega_rad_s)) <= NEIGHBOURHOOD_OCTAVES]
    if prior is not None and prior[0].size < 2:
        prior = None  # a slope needs two
    taus = [tau for tau in (_tau_at(w, own, prior, prior_factor) for w in candidates) if tau is not None]
    return max(taus) if taus else None


_Responses = tuple[np.ndarray, np.ndarray]


def _tau_at(omega_rad_s: float, own: _Responses | None, prior: _Responses | None,
            prior_factor: float) -> float | None:
    """:func:`ring_time_constant_s`'s bound evaluated at ``omega`` alone, from this
    tuning's and the previous tuning's responses (:func:`_responses`)."""
    value: complex | None = None
    slope: complex | None = None
    factor = 1.0
    if own is not None:
        omegas, loop = own
        if omegas.size >= 2:
            local, local_slope, distance = _local(omega_rad_s, omegas, loop)
            if distance <= NEAR_OCTAVES:
                value, slope = local, local_slope
        nearest = int(np.argmin(np.abs(np.log2(omegas / omega_rad_s))))
        # one point of this tuning stands for L only where it was measured: 0.1 octave
        # from a lightly damped pole, |1 + L| is several times the pole's
        if value is None and abs(math.log2(omegas[nearest] / omega_rad_s)) <= SAME_POINT_OCTAVES:
            value = complex(loop[nearest])
    if prior is not None and (value is None or slope is None):
        p_value, p_slope, _ = _local(omega_rad_s, *prior)
        if value is None:
            value, factor = p_value, prior_factor
        slope = p_slope
    if value is None or slope is None:
        return None
    return factor * abs(slope) / max(abs(1.0 + value), MIN_ONE_PLUS_L)


@dataclass(frozen=True)
class RingDown:
    """The ring-down at a switch from the last point to the next.

    Attributes
    ----------
    new_tau_s, old_tau_s : float or None
        :func:`ring_time_constant_s` at the next point's frequency (its forced response
        builds up with it) and at the last point's (the old forced response rings on with
        it as a free transient); None where it cannot be estimated.
    """

    new_tau_s: float | None
    old_tau_s: float | None

    @property
    def tau_s(self) -> float | None:
        """The longer of the two (None when neither is known)."""
        return max((t for t in (self.new_tau_s, self.old_tau_s) if t is not None), default=None)

    def settle_s(self, max_s: float | None = None) -> float | None:
        """:data:`SETTLE_TIME_CONSTANTS` times :attr:`tau_s`, at most ``max_s``."""
        tau = self.tau_s
        if tau is None:
            return None
        settle = SETTLE_TIME_CONSTANTS * tau
        return settle if max_s is None else min(settle, max_s)


def ring_down(omega_rad_s: float, last_omega_rad_s: float | None, measured: Sequence[PointEstimate],
              previous: Sequence[PointEstimate] | None = None, prior_factor: float = PRIOR_FACTOR) -> RingDown:
    """The ring-down of a switch to ``omega`` from ``last_omega`` (None: from rest)."""
    new = ring_time_constant_s(omega_rad_s, measured, previous, prior_factor)
    old = None
    if last_omega_rad_s is not None and math.isfinite(last_omega_rad_s) and last_omega_rad_s > 0:
        old = ring_time_constant_s(last_omega_rad_s, measured, previous, prior_factor)
    return RingDown(new, old)


SWITCH_FAR_OCTAVES = 1.5
"""A switch from at least this far (octaves) starts the slow modes from rest."""

SWITCH_SKIP_PERIODS = 0.375
"""The part of a period :func:`switch_skip_s` leaves out after such a switch."""


def switch_skip_s(period_s: float, last_omega_rad_s: float | None,
                  modelled_from_period_s: float | None) -> float | None:
    """ECU seconds left out of a point's estimate after its switch (None: none).

    A point measured from the switch with the transient modelled (decaying exponentials,
    periods of at least ``modelled_from_period_s``) fits a transient that decays without
    ringing. After a switch from far away (:data:`SWITCH_FAR_OCTAVES`, or from rest) the
    closed loop's slow pair starts from rest and rings near the new frequency: the
    throttle loop's -1.4 +/- 1.5j rad/s at its 0 dB crossing (1.35 rad/s, 4.7 s), which a
    later tuning's point there reaches from the -180 deg crossing's 20 rad/s. In earlier
    dry runs period 0 was then dropped whole in 200 of 246 points after a switch of 1.75
    octaves or more to a lower frequency, and in 4 of 192 after one of at most 1.25. Left
    out for :data:`SWITCH_SKIP_PERIODS` of a period, the
    ringing is down to what the exponentials fit: offline on the throttle loop (P = 0.4,
    1.0, 2.1; 200 seeded noisy runs each, the critical CI targets) the point cost
    3.5-4.0 periods instead of 4.0-4.5, period 0 was dropped in 12-17 % instead of
    90-100 %, the gain bias stayed within 0.02 dB and the intervals covered 0.92-0.96.
    A quarter period left more ringing (period 0 dropped in 14-27 %, a bias of 0.03 dB).

    Parameters
    ----------
    period_s : float
        The point's period.
    last_omega_rad_s : float or None
        The last point's frequency (None: the oscillator was off).
    modelled_from_period_s : float or None
        The shortest period whose transient is modelled (None: none is).
    """
    if modelled_from_period_s is None or period_s < modelled_from_period_s:
        return None
    omega_rad_s = 2.0 * math.pi / period_s
    if (last_omega_rad_s is not None and last_omega_rad_s > 0
            and abs(math.log2(last_omega_rad_s / omega_rad_s)) < SWITCH_FAR_OCTAVES):
        return None
    return SWITCH_SKIP_PERIODS * period_s


@dataclass(frozen=True)
class SwitchWaits:
    """What a point waits out after its switch (:func:`switch_waits`).

    Attributes
    ----------
    settle_s : float or None
        The ring-down discarded first (whole periods), where it is longer than the settle
        rule's own discard; None: the settle rule's.
    skip_s : float or None
        :func:`switch_skip_s`, where ``settle_s`` is None.
    ring_tau_s : float or None
        The ring-down time constant at the point (:attr:`RingDown.new_tau_s`).
    note : str
        What the point's reason says about them ("" for nothing).
    """

    settle_s: float | None
    skip_s: float | None
    ring_tau_s: float | None
    note: str


def switch_waits(omega_rad_s: float, measured: Sequence[PointEstimate], previous: Sequence[PointEstimate] | None, *,
                 prior_factor: float, settle_periods: int, max_settle_s: float | None,
                 modelled_from_period_s: float | None, discard_factor: float | None = None) -> SwitchWaits:
    """The ring-down and the skip of a switch from this tuning's last point to ``omega``.

    The new forced response builds up with the modes near ``omega``, and the old one rings
    on with the modes near the last point's frequency (after a long period a slow mode's
    drift biased the next short point 0.2 dB for 3 s): :func:`ring_down`, discarded first
    where it is longer than ``settle_periods`` of the point's periods. Otherwise a point
    whose transient is modelled gets :func:`switch_skip_s`. The discard takes the previous
    tuning's estimates times ``discard_factor`` (:func:`discard_prior_factor`; default
    ``prior_factor``), the time constant passed on (:attr:`SwitchWaits.ring_tau_s`, for the
    watchdog and the detector) times ``prior_factor``.
    """
    period_s = 2.0 * math.pi / omega_rad_s
    last_omega = measured[-1].omega_rad_s if measured else None
    ring = ring_down(omega_rad_s, last_omega, measured, previous, prior_factor=prior_factor)
    waited = ring if discard_factor is None or discard_factor == prior_factor else ring_down(
        omega_rad_s, last_omega, measured, previous, prior_factor=discard_factor)
    settle_s = waited.settle_s(max_settle_s)
    if settle_s is not None and settle_s > settle_periods * period_s:
        where = "here" if waited.tau_s == waited.new_tau_s else "at the last point"
        note = f"; {settle_s:.3g} s discarded first (the loop rings with a {waited.tau_s:.3g} s time constant {where})"
        return SwitchWaits(settle_s, None, ring.new_tau_s, note)
    skip_s = switch_skip_s(period_s, last_omega, modelled_from_period_s)
    note = ""
    if skip_s is not None:
        note = f"; the first {skip_s:.3g} s left out (the slow modes ring after the switch from " + (
            "rest)" if last_omega is None else f"{last_omega:.3g} rad/s)")
    return SwitchWaits(None, skip_s, ring.new_tau_s, note)


__all__ = ["MAX_PRIOR_FACTOR", "NEAR_OCTAVES", "NEIGHBOURHOOD_OCTAVES", "SETTLE_TIME_CONSTANTS",
           "SWITCH_FAR_OCTAVES", "SWITCH_SKIP_PERIODS", "discard_prior_factor", "ring_down",
           "ring_prior_factor", "ring_time_constant_s", "RingDown", "switch_skip_s", "switch_waits",
           "SwitchWaits"]
