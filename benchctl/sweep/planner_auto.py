"""The adaptive planner: frequencies placed where the margins are read.

One planner serves ``refine: true`` (the plan's frequencies first) and
``frequencies.auto`` (a band). Each call to :meth:`AdaptivePlanner.next_point` reads the
tuning's points afresh (:func:`~benchctl.sweep.placement.read_response`) and answers
the first of, in this order (crossings are found before any is refined: the reported
margin is the smallest, so a refined crossing may turn out not to be the one that
matters):

1. **Seeds**, in order: the plan's own frequencies (refine); for auto, the coarse pass
   over the band (high frequencies first, so that the gain margin, the one that
   stops a sweep, is known early; its last point, the band's low end and its longest
   period, replaced by one just beyond the 0 dB crossing its lowest points approach,
   :mod:`~benchctl.sweep.coarse_end`), or, from the second tuning on, two points around
   each of the previous tuning's crossings (``bracket``; of a kind it found none of, the
   latest earlier tuning's; a -180 deg crossing whose margin may be the reported one
   also a third, for its local fit, unless the two show it gone), plus one extension
   point per crossing that moved out of its pair (at least the pair's offset beyond it). If a
   previous crossing is still not bracketed after that, the coarse pass is run after all,
   unless the crossing is gone rather than moved (the pair clear of the level on the side
   the response moved to, and the previous tuning there too where the line through the
   pair points: :func:`~benchctl.sweep.carry.crossing_gone`).
2. **Gaps** wider than ``max_gap_octaves`` (for auto, also to the band's ends; in later
   auto tunings only where the previous tuning came near a crossing or measured
   nothing), and adjacent points whose phases differ by more than
   ``max_phase_step_deg`` (the unwrapping between them is ambiguous).
3. **Near misses**: a measured extremum within ``near_phase_deg`` of -180 deg or
   ``near_gain_db`` of 0 dB: points either side until they are at most
   ``near_resolution_octaves`` away.
4. **Refinement** of each bracket, -180 deg crossings first (smallest gain margin
   first), then 0 dB crossings: a point at the crossing the local fit predicts
   (kept 20 % of the bracket away from its ends) until the bracket is at most
   ``max_bracket_octaves`` wide and the margin read on the straight line agrees with
   the local fit within the critical CI target (``critical_ci_factor`` times
   ``ci_gain_db`` / ``ci_phase_deg``); then, if the points' CIs leave the margin more
   uncertain than that target (a steep gain over a shallow phase), one or two points at
   the crossing with CI targets tightened to match. Crossings whose margin cannot be the
   reported one (more than ``refine_window_db`` / ``refine_window_deg`` above the
   smallest) are only bracketed.

After a point at a long period (``hold_ramp_period_s``) a bracket with an end there is
refined first, before the steps above: the first long-period point after short ones
pays the longest transient, so the long periods are measured together.

A point is never placed within ``min_spacing_octaves`` of one already measured in the
tuning; a tuning ends after ``max_points`` points (auto) or ``max_added`` added points
(refine), or when nothing is left to do. Seeds of the plan keep the plan's CI targets;
coarse and gap points get targets ``loose_ci_factor`` times the plan's and at most
``loose_max_periods`` periods (nothing is read there), as do the points around a
crossing whose margin cannot be the reported one, and they stop as soon as they lie
clear of 0 dB and -180 deg (``SettleCriteria.stop_when_clear``); bracket and refine points get the
plan's targets, which the settle rule tightens by ``critical_ci_factor`` when the
point's own estimate lies near a crossing (a bracket placed where the previous
tuning's crossing was is measured no longer than that if the crossing moved away);
a re-measure at a crossing gets the targets its margin needs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from benchctl.errors import EstimationError
from benchctl.estimation.margins import compute_margins
from benchctl.estimation.types import PointEstimate
from benchctl.plan.model import Plan
from benchctl.sweep.amplitude import PRIOR_FACTOR, AmplitudeController
from benchctl.sweep.carry import (
    brackets_to_carry,
    crossing_gone,
    crossing_left_pair,
    extension_omega,
    pair_ends,
    pair_radius_octaves,
    rebracketed,
)
from benchctl.sweep.coarse_end import band_end_replacement, crossed_zero_db
from benchctl.sweep.gap_watch import previous_came_near
from benchctl.sweep.placement import (
    Bracket,
    ResponseReading,
    clip_inside,
    gaps,
    geometric_mean,
    keep_off_ends,
    log_grid,
    octaves_between,
    read_response,
    relevant_brackets,
    shifted_octaves,
    too_close,
    what_crossing,
)
from benchctl.sweep.planner import PlannedPoint, PointRole, ResponseObservation
from benchctl.sweep.planner_settings import PlacementSettings
from benchctl.sweep.ringing import discard_prior_factor, ring_prior_factor, ring_time_constant_s, switch_waits

__all__ = ["AdaptivePlanner", "PlacementSettings"]

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class _Proposal:
    omega_rad_s: float
    role: PointRole
    reason: str
    plan_index: int | None = None
    ci_gain_db: float | None = None
    ci_phase_deg: float | None = None
    loose: bool = False  # nothing is read there: the coarse/gap targets
    far_end: bool = False  # the far end of a bracket read near its other end: the loose targets
    fit_of: Bracket | None = None  # the carried crossing whose local-fit point this is
    narrowing: bool = False  # placed inside a bracket wider than max_bracket_octaves


class AdaptivePlanner:
    """Refined static plans and ``frequencies.auto`` (see the module docstring).

    Parameters
    ----------
    settings : PlacementSettings
    amplitude : AmplitudeController, optional
        Chooses each point's amplitude; without it, plan points get the plan's
        amplitude and added points ``settings.added_amplitude``.
    """

    def __init__(self, settings: PlacementSettings, amplitude: AmplitudeController | None = None
                 ) -> None:
        self.settings = settings
        self.amplitude = amplitude
        self._previous: tuple[PointEstimate, ...] = ()
        self._seeds: tuple[_Proposal, ...] = ()
        self._carried: tuple[Bracket, ...] = ()
        self._measured: tuple[PointEstimate, ...] = ()  # this tuning's points, as last read
        self._planned_log: dict[int, PlannedPoint] = {}
        self._narrowing_omegas: list[float] = []  # this tuning's points placed to narrow a bracket
        self._ring_prior_factor = PRIOR_FACTOR  # the previous tuning's ring-down times this
        self._discard_prior_factor = PRIOR_FACTOR  # ... for the discard (the forecast's lower bound)
        self._history: list[tuple[PointEstimate, ...]] = []  # earlier tunings' points, oldest first
        self._coarse_pass = False  # this tuning's seeds are the coarse pass
        self._from_earlier: list[Bracket] = []  # carried crossings the previous tuning did not find

    @classmethod
    def from_plan(cls, plan: Plan) -> AdaptivePlanner:
        """The planner of a validated plan (with amplitude control if it asks for it)."""
        freq = plan.frequencies
        controller = None
        if freq.amplitude_range is not None and freq.response is not None:
            controller = AmplitudeController(freq.amplitude_range, freq.response)
        return cls(PlacementSettings.from_plan(plan), controller)

    @property
    def auto(self) -> bool:
        """Whether the planner chooses every frequency (``frequencies.auto``)."""
        return self.settings.band_rad_s is not None

    def start_tuning(self, index: int, previous: Sequence[PointEstimate] | None,
                     predicted_gm_db: float | None = None, predicted_gm_lo_db: float | None = None) -> None:
        """Seed the tuning: the plan's frequencies, the coarse pass, or the previous crossings
        (``predicted_gm_db`` and its lower 95 % bound ``predicted_gm_lo_db``: the forecast's
        gain margin for this tuning, which scales the previous tuning's ring-down)."""
        self._previous = tuple(previous or ())
        previous_gm_db = _gain_margin_db(self._previous)
        self._ring_prior_factor = ring_prior_factor(previous_gm_db, predicted_gm_db)
        self._discard_prior_factor = discard_prior_factor(previous_gm_db, predicted_gm_lo_db, predicted_gm_db)
        self._planned_log = {}
        self._narrowing_omegas = []
        if index == 0 or not self._previous:
            self._history = []
        if self._previous:
            self._history.append(self._previous)
        s = self.settings
        if not self.auto:
            self._seeds = tuple(_Proposal(_TWO_PI / p, "plan", "the plan's frequency", i)
                                for i, p in enumerate(s.plan_periods_s))
            self._carried = ()
            self._coarse_pass = False
            return
        brackets = self._brackets_to_carry()
        carried = tuple(b for b in relevant_brackets(brackets, s.carry_window_db, s.carry_window_deg)
                        if self._in_band(b.predicted_omega_rad_s))
        self._carried = carried
        self._coarse_pass = not carried
        if not carried:
            self._seeds = self._coarse_seeds()
            return
        self._seeds = tuple(self._carried_seeds(carried, brackets))

    def _brackets_to_carry(self) -> list[Bracket]:
        """:func:`~benchctl.sweep.carry.brackets_to_carry` of this tuning."""
        brackets, self._from_earlier = brackets_to_carry(self._previous, self._history[:-1])
        return brackets

    def _whose(self, carried: Bracket) -> str:
        """``"the previous tuning's"``, or ``"an earlier tuning's"`` for a crossing the
        previous tuning did not find (:meth:`_brackets_to_carry`)."""
        return "an earlier tuning's" if carried in self._from_earlier else "the previous tuning's"

    def _carried_seeds(self, carried: Sequence[Bracket], brackets: Sequence[Bracket]) -> list[_Proposal]:
        """Points around the previous tuning's crossings, -180 deg crossings first (the
        shortest periods, highest first), then 0 dB crossings: an amplitude change ramps
        over the old point's period, so the long periods come last. A -180 deg crossing
        whose margin may be the reported one gets a third point at its predicted
        frequency (the local fit it needs, measured while the periods are short), unless
        the pair shows the crossing gone (:func:`~benchctl.sweep.carry.crossing_left_pair`); one
        whose margin cannot be (outside ``refine_window_db`` / ``refine_window_deg``)
        gets the loose targets: nothing is read there."""
        s = self.settings
        candidates = set(relevant_brackets(brackets, s.refine_window_db, s.refine_window_deg))
        seeds: list[_Proposal] = []
        for b in sorted(carried, key=lambda b: (b.kind != "phase", -b.omega_rad_s)):
            what = what_crossing(b)
            relevant = b in candidates
            shifts = [s.bracket_half_octaves, -s.bracket_half_octaves]
            far = [False, False]
            if b.kind == "phase" and relevant:
                shifts.append(0.0)  # last: its amplitude is interpolated between the pair
                far.append(False)
            elif b.kind == "gain" and relevant and s.read_offset_octaves > 0:
                # read near one end, measured first: the first long point after the short
                # ones loses period 0 to the transient, and the points after it keep theirs;
                # the far end, a shorter period at the loose targets, last
                shifts, far = [-s.read_offset_octaves, s.far_end_octaves], [False, True]
            for shift, far_end in zip(shifts, far):
                omega = self._into_band(shifted_octaves(b.predicted_omega_rad_s, shift))
                if too_close(omega, [p.omega_rad_s for p in seeds], s.min_spacing_octaves):
                    continue
                why = (f"at {self._whose(b)} {what}" if shift == 0.0 else f"bracket {self._whose(b)} {what}")
                if not relevant:
                    why += " (its margin cannot be the reported one: loose targets)"
                elif far_end:
                    why += " (the far end: the margin is read near the other end)"
                seeds.append(_Proposal(omega, "bracket", why, loose=not relevant, far_end=far_end,
                                       fit_of=b if shift == 0.0 and b.kind == "phase" else None))
        return seeds

    def observe(self, observation: ResponseObservation) -> None:
        """Pass a measured excursion to the amplitude controller."""
        if self.amplitude is not None:
            self.amplitude.observe(observation)

    def next_point(self, measured: Sequence[PointEstimate]) -> PlannedPoint | None:
        """The next point of this tuning, or ``None`` when it is done (see the module docstring)."""
        s = self.settings
        n = len(measured)
        if self.auto and n >= s.max_points:
            return None
        if not self.auto and n >= len(s.plan_periods_s) + s.max_added:
            return None
        seed = self._pending_seed(measured)
        if seed is not None:
            return self._logged(n, self._planned(seed, measured))
        if not self.auto and not s.refine:
            return None
        proposal = self._next_proposal(measured)
        if proposal is None:
            return None
        if proposal.narrowing:
            self._narrowing_omegas.append(proposal.omega_rad_s)
        return self._logged(n, self._planned(proposal, measured))

    def _pending_seed(self, measured: Sequence[PointEstimate]) -> _Proposal | None:
        """The next seed not yet measured; a fit point whose pair shows its crossing gone
        is skipped, and the coarse pass's last point replaced by the 0 dB crossing its
        points approach (:mod:`benchctl.sweep.coarse_end`; both decided on the points
        before it: the same on a resumed tuning)."""
        s = self.settings
        k = 0
        for i, seed in enumerate(self._seeds):
            if seed.fit_of is not None and crossing_left_pair(seed.fit_of, measured[:k], pair_radius_octaves(s),
                                                              s.near_phase_deg):
                continue
            if self._coarse_pass and i == len(self._seeds) - 1:
                omega = band_end_replacement(measured[:k], seed.omega_rad_s, max_bracket_octaves=s.max_bracket_octaves,
                                             min_spacing_octaves=s.min_spacing_octaves)
                if omega is not None:
                    if k == len(measured):
                        return _Proposal(omega, "bracket", f"just beyond the 0 dB crossing the coarse pass approaches, "
                                         f"instead of the band's end {seed.omega_rad_s:.3g} rad/s (measured only "
                                         "if this point lies below 0 dB)")
                    k += 1
                    if crossed_zero_db(measured[k - 1], measured[:k - 1]):
                        continue  # bracketed: the band's end is not needed
            if k < len(measured):
                k += 1
                continue
            return seed
        return None

    def _logged(self, n: int, planned: PlannedPoint) -> PlannedPoint:
        self._planned_log[n] = planned
        return planned

    # -- what to measure ----------------------------------------------------------------

    def _next_proposal(self, measured: Sequence[PointEstimate]) -> _Proposal | None:
        s = self.settings
        taken = [p.omega_rad_s for p in measured if math.isfinite(p.omega_rad_s)]
        self._measured = tuple(measured)
        reading = read_response(measured, near_phase_deg=s.near_phase_deg, near_gain_db=s.near_gain_db)
        last = measured[-1] if measured else None
        if last is not None and last.period_s >= s.hold_ramp_period_s and math.isfinite(last.omega_rad_s):
            # at a long period: refine a crossing next to it before leaving (the first long
            # point after short ones pays the longest transient)
            near = self._refinement(reading, taken, near_rad_s=last.omega_rad_s)
            if near is not None:
                return near
        for step in (self._restart, self._gap, self._near_miss, self._refinement):
            proposal = step(reading, taken)
            if proposal is not None:
                return proposal
        return None

    def _restart(self, reading: ResponseReading, taken: list[float]) -> _Proposal | None:
        """Extension points and, if a previous crossing is still lost, the coarse pass."""
        if not self.auto or not self._carried:
            return None
        s = self.settings
        lost = [b for b in self._carried if not rebracketed(b, reading, s) and not self._gone(b, reading)]
        if not lost:
            return None
        for b in lost:
            extension = self._extension(b, reading, taken)
            if extension is not None:
                return extension
        for b in lost:
            for seed in self._coarse_seeds():
                if octaves_between(seed.omega_rad_s, b.predicted_omega_rad_s) > s.restart_octaves:
                    continue
                if not too_close(seed.omega_rad_s, taken, 0.5 * s.coarse_octaves):
                    return _Proposal(seed.omega_rad_s, "coarse",
                                     f"coarse pass: {self._whose(b)} {what_crossing(b)} is not bracketed")
        return None

    def _extension(self, carried: Bracket, reading: ResponseReading, taken: list[float]) -> _Proposal | None:
        """One point beyond the pair, where the line through the pair crosses the level."""
        s = self.settings
        centre = carried.predicted_omega_rad_s
        pair = pair_ends(carried, reading, s)
        if pair is None:
            return None
        lo, hi = pair
        beyond = [w for w in taken if (w < lo or w > hi) and octaves_between(w, centre) <= 1.0 + s.bracket_half_octaves]
        if beyond:
            return None  # one extension per crossing; then the coarse pass
        omega = extension_omega(carried, reading, s)
        if omega is None:
            return None
        omega = self._into_band(omega)
        if too_close(omega, taken, s.min_spacing_octaves):
            return None
        return _Proposal(omega, "bracket", f"{self._whose(carried)} {what_crossing(carried)} moved: extend the pair")

    def _gone(self, carried: Bracket, reading: ResponseReading) -> bool:
        """Whether a carried crossing is gone, not moved (:func:`~benchctl.sweep.carry.crossing_gone`):
        neither its extension point nor the coarse pass looks for it; the gap rules still
        cover the band around it."""
        beyond = extension_omega(carried, reading, self.settings)
        if beyond is None:
            return False
        return crossing_gone(carried, self._measured, self._previous, self._into_band(beyond),
                             pair_radius_octaves(self.settings), self.settings.near_phase_deg)

    def _tighter(self, b: Bracket, tolerance: float) -> _Proposal | None:
        """Re-measure at the crossing with tighter CIs when the points' CIs leave the margin
        more uncertain than ``tolerance`` (steep gain over a shallow phase, say)."""
        if b.margin_half_width <= tolerance or not math.isfinite(b.margin_half_width):
            return None
        # the re-measured point alone must bring the margin to the tolerance: it carries
        # the whole line at the crossing, its read error and its crossed error times the slope
        single = math.hypot(b.value_half_width, b.slope_ratio * b.level_half_width)
        factor = tolerance / max(b.margin_half_width, single if math.isfinite(single) else 0.0)
        level_ci = max(factor * b.level_half_width, 1e-3)
        value_ci = max(factor * b.value_half_width, 1e-3)
        ci_gain, ci_phase = (value_ci, level_ci) if b.kind == "phase" else (level_ci, value_ci)
        omega = b.predicted_omega_rad_s
        spacing = self.settings.min_spacing_octaves
        near = [(p.omega_rad_s, p.phase_ci_half_width_deg) for p in self._measured
                if math.isfinite(p.omega_rad_s) and octaves_between(p.omega_rad_s, omega) < spacing]
        # a point there as tight as wanted, or already re-measured once (the settle limits,
        # max_periods and max_time_s, may not allow more): nothing more to gain. A re-measure
        # is the one point placed within min_spacing of another; two points either side of
        # the crossing, each within it but not of each other, are a bracket (P = 0.2's
        # 5.25 and 5.38 rad/s around 5.35: it read the gain margin 0.5 dB off the truth)
        remeasured = any(octaves_between(w1, w2) < spacing for i, (w1, _) in enumerate(near)
                         for w2, _ in near[i + 1:])
        if remeasured or any(ci <= 1.01 * ci_phase for _, ci in near):
            return None
        return _Proposal(omega, "refine", f"read the {what_crossing(b)} closer: margin +/-{b.margin_half_width:.2f} "
                         f"from the points' CIs, {tolerance:g} wanted", ci_gain_db=ci_gain, ci_phase_deg=ci_phase)

    def _refinement(self, reading: ResponseReading, taken: list[float], near_rad_s: float | None = None
                    ) -> _Proposal | None:
        """The next point inside a bracket (``near_rad_s``: only a bracket with an end there)."""
        s = self.settings
        phase = sorted(reading.brackets_of("phase"), key=lambda b: b.margin)
        gain = sorted(reading.brackets_of("gain"), key=lambda b: abs(b.margin))
        candidates = set(relevant_brackets(reading.brackets, s.refine_window_db, s.refine_window_deg))
        # the smallest margin each kind reads across a bracket narrow enough for a margin
        read = {kind: min((abs(b.margin) for b in brackets if b.octaves <= s.max_bracket_octaves), default=None)
                for kind, brackets in (("phase", phase), ("gain", gain))}
        for b in phase + gain:
            if near_rad_s is not None and near_rad_s not in (b.omega_lo_rad_s, b.omega_hi_rad_s):
                continue
            tolerance = s.gm_tolerance_db if b.kind == "phase" else s.pm_tolerance_deg
            if b not in candidates:
                tolerance = math.inf  # cannot be the reported margin: bracketing is enough
            if b.octaves <= s.max_bracket_octaves and b.interpolation_error <= tolerance:
                if math.isfinite(tolerance):
                    tighter = self._tighter(b, tolerance)
                    if tighter is not None:
                        return tighter
                continue
            if b.kind == "gain" and b.margin_fit is None and b.octaves <= s.unfitted_gain_octaves:
                continue
            wide = b.octaves > s.max_bracket_octaves
            smaller = read[b.kind]
            outside = not math.isfinite(tolerance)  # only narrowed: nothing is read there
            beside = wide and smaller is not None and abs(b.margin) > smaller
            omega = clip_inside(b.predicted_omega_rad_s, b.omega_lo_rad_s, b.omega_hi_rad_s,
                                self._keep_off_ends(b, located_only=outside or beside))
            if too_close(omega, taken, s.min_spacing_octaves):
                if not wide and not outside:
                    # no room left to check the line inside: its points' CIs must still
                    # give the margin (P = 0.2's 5.25 and 5.46 rad/s, 0.05 octave apart,
                    # no fit crossing between them: the margin was left at +/-0.36 dB)
                    tighter = self._tighter(b, tolerance)
                    if tighter is not None:
                        return tighter
                continue
            if wide:
                why = f"{b.octaves:.2f} octave wide"
            elif b.margin_fit is None:
                why = "no local fit yet"
            else:
                why = f"margin {b.margin:.2f} on the line, {b.margin_fit:.2f} on the local fit"
            if outside:
                return _Proposal(omega, "bracket", f"narrow the bracket of the {what_crossing(b)} ({why}; its "
                                 "margin cannot be the reported one: loose targets)", loose=True, narrowing=wide)
            if beside:
                # a closely bracketed crossing reads a smaller margin: this one is only
                # located (P = 0.2's rise through -180 deg past 5.9 rad/s, 2-3 dB above
                # its reported one on the line, took 6-14 periods at the critical targets);
                # should the narrowed bracket come within the window, it is refined then
                return _Proposal(omega, "bracket", f"narrow the bracket of the {what_crossing(b)} ({why}; a "
                                 f"closely bracketed crossing reads a smaller margin: loose targets)",
                                 loose=True, narrowing=True)
            role: PointRole = "refine"
            return _Proposal(omega, role, f"refine the {what_crossing(b)} ({why})", narrowing=wide)
        return None

    def _keep_off_ends(self, b: Bracket, located_only: bool = False) -> float:
        """:func:`~benchctl.sweep.placement.keep_off_ends` with this tuning's narrowing points."""
        s = self.settings
        return keep_off_ends(b, self._narrowing_omegas, max_bracket_octaves=s.max_bracket_octaves,
                             min_spacing_octaves=s.min_spacing_octaves, located_only=located_only)

    def _near_miss(self, reading: ResponseReading, taken: list[float]) -> _Proposal | None:
        s = self.settings
        for miss in sorted(reading.near_misses, key=lambda m: m.distance):
            sides = [w for w in (miss.omega_left_rad_s, miss.omega_right_rad_s) if w is not None]
            sides.sort(key=lambda w: -octaves_between(w, miss.omega_rad_s))
            for side in sides:
                if octaves_between(side, miss.omega_rad_s) <= s.near_resolution_octaves:
                    continue
                omega = geometric_mean(side, miss.omega_rad_s)
                if too_close(omega, taken, s.min_spacing_octaves):
                    continue
                unit = "deg" if miss.kind == "phase" else "dB"
                level = f"{miss.level:g} deg" if miss.kind == "phase" else "0 dB"
                return _Proposal(omega, "bracket", f"the response comes within {miss.distance:.1f} "
                                 f"{unit} of {level} at {miss.omega_rad_s:.3g} rad/s: look either side")
        return None

    def _gap(self, reading: ResponseReading, taken: list[float]) -> _Proposal | None:
        s = self.settings
        frequencies = list(reading.omega_rad_s)
        if self.auto and frequencies:
            lo, hi = s.band_rad_s  # type: ignore[misc]
            frequencies = [lo, *frequencies, hi] if lo < frequencies[0] else [*frequencies, hi]
            frequencies = sorted(set(frequencies))
        widest = sorted(gaps(frequencies, s.max_gap_octaves), key=lambda g: -octaves_between(*g))
        if self.auto and self._carried:
            widest = [g for g in widest if previous_came_near(*g, reading, self._history or [self._previous],
                                                              self._previous, self._carried, s)]
        steps = reading.phase_steps(s.max_phase_step_deg)
        for a, b in steps:
            omega = geometric_mean(a, b)
            if octaves_between(a, b) > 2 * s.min_spacing_octaves and not too_close(omega, taken, s.min_spacing_octaves):
                return _Proposal(omega, "gap", f"the phase changes by more than {s.max_phase_step_deg:g} deg "
                                 f"between {a:.3g} and {b:.3g} rad/s")
        for a, b in widest:
            omega = geometric_mean(a, b)
            if too_close(omega, taken, s.min_spacing_octaves):
                continue
            return _Proposal(omega, "gap", f"{a:.3g} and {b:.3g} rad/s are "
                             f"{octaves_between(a, b):.1f} octaves apart")
        return None

    # -- helpers ------------------------------------------------------------------------

    def _held_amplitude(self, n: int, chosen: float) -> float | None:
        """The last point's amplitude instead of a higher ``chosen`` one, when the engine
        would ramp to it over the last point's period and that period is long
        (``hold_ramp_period_s``). A lower amplitude is never held: it keeps the response
        inside its limit."""
        last = self._planned_log.get(n - 1)
        if last is None or self.amplitude is None or last.period_s < self.settings.hold_ramp_period_s:
            return None
        if chosen <= last.amplitude or last.amplitude < self.amplitude.range.min:
            return None
        return last.amplitude

    def _coarse_seeds(self) -> tuple[_Proposal, ...]:
        lo, hi = self.settings.band_rad_s  # type: ignore[misc]
        grid = log_grid(lo, hi, self.settings.coarse_octaves)
        return tuple(_Proposal(w, "coarse", "coarse pass over the band") for w in reversed(grid))

    def _in_band(self, omega_rad_s: float) -> bool:
        lo, hi = self.settings.band_rad_s  # type: ignore[misc]
        return lo <= omega_rad_s <= hi

    def _into_band(self, omega_rad_s: float) -> float:
        if self.settings.band_rad_s is None:
            return omega_rad_s
        lo, hi = self.settings.band_rad_s
        return min(max(omega_rad_s, lo), hi)

    def _planned(self, proposal: _Proposal, measured: Sequence[PointEstimate]) -> PlannedPoint:
        s = self.settings
        omega = proposal.omega_rad_s
        if proposal.plan_index is not None:
            amplitude = s.plan_amplitudes[proposal.plan_index]
        else:
            amplitude = s.added_amplitude
        reason = proposal.reason
        if self.amplitude is not None:
            earlier = self._history[-2] if len(self._history) >= 2 else None  # bounds the step
            choice = self.amplitude.choose(omega, measured, self._previous, earlier)
            amplitude = choice.amplitude
            if choice.limited_by.startswith("amplitude.min:"):
                reason += f"; {choice.limited_by} ({choice.predicted_response:.3g})"
            held = self._held_amplitude(len(measured), amplitude)
            if held is not None:
                amplitude = held
                reason += f"; amplitude held at {held:.3g} (a ramp at the last period would take longer)"
        ci_gain = ci_phase = None
        max_periods = min_periods = None
        clear = False
        if proposal.far_end:  # it only has to lie beyond the crossing; the margin's CI is checked
            ci_gain, ci_phase = s.loose_ci_factor * s.ci_gain_db, s.loose_ci_factor * s.ci_phase_deg
            min_periods = s.loose_min_periods
        elif proposal.role in ("coarse", "gap") or proposal.loose:
            ci_gain, ci_phase = s.loose_ci_factor * s.ci_gain_db, s.loose_ci_factor * s.ci_phase_deg
            max_periods, min_periods = s.loose_max_periods, s.loose_min_periods
            clear = True  # it looks for crossings: done once it lies clear of both levels
        elif proposal.ci_gain_db is not None or proposal.ci_phase_deg is not None:
            # a re-measure at a crossing: the targets its margin needs, at most the critical ones
            ci_gain = min(s.critical_ci_factor * s.ci_gain_db, proposal.ci_gain_db or math.inf)
            ci_phase = min(s.critical_ci_factor * s.ci_phase_deg, proposal.ci_phase_deg or math.inf)
        # else (bracket, refine, plan): the plan's targets, tightened by critical_ci_factor
        # only if the point's own estimate lies near a crossing (the settle rule): a point
        # placed to bracket a crossing that has moved away is not measured as a bracket end
        period_s = _TWO_PI / omega
        waits = switch_waits(omega, measured, self._previous, prior_factor=self._ring_prior_factor,
                             discard_factor=self._discard_prior_factor,
                             settle_periods=s.settle_periods, max_settle_s=s.max_settle_s,
                             modelled_from_period_s=s.modelled_from_period_s)
        reason += waits.note
        settle_s, skip_s = waits.settle_s, waits.skip_s
        # the mode's time constant as best estimated (no prior factor): it correlates the
        # noise's periods there, and the reported intervals account for it
        noise_tau_s = ring_time_constant_s(omega, measured, self._previous, prior_factor=1.0)
        return PlannedPoint(period_s=period_s, amplitude=amplitude, role=proposal.role,
                            added=proposal.plan_index is None, ci_gain_db=ci_gain,
                            ci_phase_deg=ci_phase, max_periods=max_periods, reason=reason,
                            min_periods=min_periods, settle_s=settle_s, ring_tau_s=waits.ring_tau_s,
                            skip_s=skip_s, stop_when_clear=clear, noise_tau_s=noise_tau_s)


def _gain_margin_db(points: Sequence[PointEstimate]) -> float | None:
    """The gain margin the points give, or None (none read, or no points)."""
    if not points:
        return None
    try:
        return compute_margins(points).gm_db
    except EstimationError:
        return None
