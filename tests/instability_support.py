"""Scenarios for the instability detector: the simulated ECU in-process, no XCP.

A scenario is a list of stages run one after the other on one ``SimulatedEcu``; each
stage writes its calibrations and oscillator settings at its start and tells the
detector what the sweep would (``tuning_written``, ``set_excitation``), then runs for
its duration feeding the detector block by block (50 ms blocks of 10 ms loop-task
samples). A stage may end with ``commit_baseline`` (the tuning was stable).
Used by tests/test_sweep_instability.py and benchmarks/safety_detector.py.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from benchctl.sweep.instability import InstabilityConfig, InstabilityDetector, InstabilityTrip
from benchctl.sweep.kick import KICK_SNR
from sim.config import SimConfig
from sim.ecu import CH, HW, OSC_AMPLITUDE_CAL, OSC_ENABLE_CAL, OSC_PERIOD_CAL, SimulatedEcu

P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"
LOOP_GAIN = "loop_gain"
# Table 4 of the thesis (configs/static-waves-2.yaml setup:)
THROTTLE_SETUP = {
    "cVcAesCt_B_ThrCtrlFbSel": 1.0,
    "cVcAesCt_tc_ImcCorrnCyl": 0.05,
    "cVcAesMo_t_CylPresPredAdj": 0.03,
    "tVcAesCt_Z_ThrCtrlDEst": 0.0,
    "tVcAesMo_rt_MafCorrnDynLvl": 1.0,
}
# the shipped plans' periods (static-waves-2*.yaml, example-plan.yaml) and the issue's 4.18879 s
PLAN_PERIODS_S = (5.0, 4.18879, 4.0, 0.5, 0.4, 0.3, 0.25, 0.23, 0.2)
KEEP = "keep"
LAST_PERIOD_S = 0.2  # the shipped plans end every tuning at 0.2 s
BLOCK_TASKS = 5  # 50 ms blocks at the 10 ms loop task


@dataclass(frozen=True)
class Stage:
    """One stretch of a scenario.

    ``period_s``: the oscillator's period from the stage's start (None: off, KEEP: as
    before). ``tuning``: the calibration write is a tuning write.
    """

    duration_s: float
    calibration: Mapping[str, float] = field(default_factory=dict)
    period_s: float | None | str = KEEP
    amplitude: float = 1.0
    tuning: bool = False
    commit_after: bool = False
    kick_closed_loop: float | None = None  # a kick: |L / (1 + L)| there, for its amplitude (benchctl.sweep.kick)


@dataclass(frozen=True)
class ScenarioRun:
    """What happened: the trip (if any) and Ch's level before and at it."""

    trip: InstabilityTrip | None
    landed_s: float  # ECU time of the last tuning write
    stable_pp: float  # Ch pp over the 2 s before the last tuning write
    trip_pp: float  # Ch pp over the 1 s before the trip (NaN without a trip)
    detector: InstabilityDetector
    onset_s: float  # first time after the landing Ch's 1 s pp exceeds 2x stable_pp (NaN: never)
    excited_pp: float = math.nan  # Ch's largest pp in a point of the tuning before the last write
    t_s: np.ndarray = field(default_factory=lambda: np.empty(0))  # every sample fed: ECU time
    ch: np.ndarray = field(default_factory=lambda: np.empty(0))  # and Ch

    @property
    def time_to_trip_s(self) -> float:
        return self.trip.t_s - self.landed_s if self.trip else math.inf

    @property
    def growth(self) -> float:
        return self.trip_pp / self.stable_pp if self.trip else math.nan

    @property
    def growth_excited(self) -> float:
        """Ch pp at the trip over its largest pp in a point of the last stable tuning."""
        return self.trip_pp / self.excited_pp if self.trip else math.nan


def sim_config(model: str, calibration: Mapping[str, float], seed: int = 1, **extra) -> SimConfig:
    """A simulator configuration (``model`` throttle with Table 4, or loop)."""
    boot = dict(THROTTLE_SETUP) if model == "throttle" else {}
    boot.update(calibration)
    return SimConfig.from_mapping({"model": model, "seed": seed, "calibration": boot, **extra})


def run_scenario(
    config: SimConfig,
    stages: Sequence[Stage],
    detector_config: InstabilityConfig | None = None,
    stop_at_trip: bool = True,
    block_tasks: int = BLOCK_TASKS,
    excitation_lead_s: float = 0.0,
) -> ScenarioRun:
    """Run ``stages`` on a fresh simulated ECU, feeding a fresh detector in blocks of
    ``block_tasks`` loop tasks (a dry run's DAQ blocks hold about 90). The detector is
    told of an oscillator start ``excitation_lead_s`` before it lands (the engine stamps
    it with the period write; the amplitude lands a write or two later)."""
    ecu = SimulatedEcu(config)
    det = InstabilityDetector(detector_config or InstabilityConfig())
    mem = ecu.memory
    get_hw, get_ch = mem.getter(HW), mem.getter(CH)
    ticks = ecu.config.ticks_per_task
    task_s = ecu.config.task_period_s
    ts: list[np.ndarray] = []
    chs: list[np.ndarray] = []
    landed = 0.0
    trip: InstabilityTrip | None = None
    excited: list[tuple[float, float]] = []  # (start, end) of the stages with the oscillator on
    previous_landed = -math.inf
    osc_on = False
    for stage in stages:
        now = ecu.time_s
        for name, value in stage.calibration.items():
            mem.set(name, value)
        if stage.tuning:
            det.tuning_written(now)
            previous_landed, landed = landed, now
        if stage.period_s != KEEP:
            osc_on = stage.period_s is not None
            if stage.period_s is None:
                mem.set(OSC_ENABLE_CAL, 0.0)
                det.set_excitation(None, 0.0, now)
            else:
                period = float(stage.period_s)
                amplitude = stage.amplitude
                if stage.kick_closed_loop is not None and math.isfinite(det.quiet_baseline_amplitude):
                    amplitude = min(amplitude, KICK_SNR * det.quiet_baseline_amplitude / stage.kick_closed_loop)
                mem.set(OSC_PERIOD_CAL, period)
                mem.set(OSC_AMPLITUDE_CAL, amplitude)
                mem.set(OSC_ENABLE_CAL, 1.0)
                det.set_excitation(2.0 * math.pi / period, amplitude, now - excitation_lead_s)
        n_tasks = int(round(stage.duration_s / task_s))
        for first_task in range(0, n_tasks, block_tasks):
            size = min(block_tasks, n_tasks - first_task)
            t = np.empty(size)
            hw = np.empty(size)
            ch = np.empty(size)
            for i in range(size):
                for _ in range(ticks):
                    ecu.step()
                t[i], hw[i], ch[i] = ecu.time_s, get_hw(), get_ch()
            ts.append(t)
            chs.append(ch)
            result = det.feed(t, hw, ch)
            if result is not None and trip is None:
                trip = result
                if stop_at_trip:
                    break
        if osc_on:
            excited.append((now, ecu.time_s))
        if trip is not None and stop_at_trip:
            break
        if stage.commit_after:
            det.commit_baseline()
    t_all = np.concatenate(ts)
    ch_all = np.concatenate(chs)
    before = (t_all > landed - 2.0) & (t_all <= landed)
    stable_pp = float(np.ptp(ch_all[before])) if before.any() else math.nan
    trip_pp = math.nan
    if trip is not None:
        near = (t_all > trip.t_s - 1.0) & (t_all <= trip.t_s)
        trip_pp = float(np.ptp(ch_all[near]))
    pps = [float(np.ptp(ch_all[(t_all > t0) & (t_all <= t1)])) for t0, t1 in excited
           if previous_landed <= t0 and t1 <= landed and t1 > t0]
    return ScenarioRun(trip, landed, stable_pp, trip_pp, det, _onset(t_all, ch_all, landed, stable_pp),
                       max(pps) if pps else math.nan, t_all, ch_all)


def _onset(t: np.ndarray, ch: np.ndarray, landed: float, stable_pp: float) -> float:
    """First time after ``landed`` that Ch's pp over the last 1 s exceeds 2x ``stable_pp``."""
    after = np.flatnonzero(t > landed)
    for i in after[::5]:
        window = ch[(t > t[i] - 1.0) & (t <= t[i])]
        if np.ptp(window) > 2.0 * stable_pp:
            return float(t[i] - landed)
    return math.nan


def landing(
    model: str,
    stable: Mapping[str, float],
    unstable: Mapping[str, float],
    period_s: float | None,
    *,
    amplitude: float = 1.0,
    after_s: float = 6.0,
    seed: int = 1,
) -> tuple[SimConfig, list[Stage]]:
    """The stable tuning measured (quiet, then the oscillator at ``period_s``), then the
    unstable one written with the oscillator running on (``period_s``), or (None) the
    oscillator stopped after the plans' last period and the unstable tuning written at
    once: its quiet check."""
    config = sim_config(model, stable, seed=seed)
    last = LAST_PERIOD_S if period_s is None else period_s
    stages = [
        Stage(3.0, period_s=None, tuning=True),
        Stage(max(8.0, 2.0 * last), period_s=last, amplitude=amplitude, commit_after=True),
        # as the sweep does: the oscillator stops at the end of the last point and the
        # next tuning is written (its quiet check), or the tuning lands mid-stream
        Stage(after_s, calibration=unstable, tuning=True, period_s=None if period_s is None else KEEP),
    ]
    return config, stages


def plan_sweep(
    tunings: Sequence[Mapping[str, float]],
    periods_s: Sequence[float],
    *,
    amplitude: float | Sequence[float] = 1.0,
    quiet_s: float = 2.0,
    min_dwell_s: float = 3.0,
    dwell_periods: float = 2.0,
) -> list[Stage]:
    """A compressed sweep: per tuning the write, the quiet check, then every period for
    ``max(min_dwell_s, dwell_periods * period)``; every tuning is committed as stable."""
    stages: list[Stage] = [Stage(quiet_s, period_s=None, commit_after=True)]  # before the sweep
    for calibration in tunings:
        stages.append(Stage(quiet_s, calibration=calibration, period_s=None, tuning=True))
        for i, period in enumerate(periods_s):
            last = i == len(periods_s) - 1
            amp = amplitude if isinstance(amplitude, float | int) else amplitude[i]
            stages.append(Stage(max(min_dwell_s, dwell_periods * period), period_s=period,
                                amplitude=float(amp), commit_after=last))
        stages.append(Stage(0.0, period_s=None))
    return stages


def transients(amplitude: float = 1.0) -> list[Stage]:
    """Period switches mid-stream (long to short and back), amplitude steps, on/off."""
    a = amplitude
    return [
        Stage(2.0, period_s=None, commit_after=True),  # the quiet baseline before the sweep
        Stage(2.0, period_s=None, tuning=True),
        Stage(3.0, period_s=5.0, amplitude=a),
        Stage(2.0, period_s=0.2, amplitude=a),
        Stage(2.0, period_s=0.3, amplitude=a),
        Stage(2.0, period_s=4.0, amplitude=a),
        Stage(2.0, period_s=0.25, amplitude=a),
        Stage(2.0, period_s=0.25, amplitude=2.0 * a),
        Stage(2.0, period_s=0.25, amplitude=0.5 * a),
        Stage(2.0, period_s=None),
        Stage(2.0, period_s=0.4, amplitude=a),
        Stage(2.0, period_s=None),
        Stage(2.0, period_s=0.5, amplitude=2.0 * a),
        Stage(3.0, period_s=5.0, amplitude=a, commit_after=True),
    ]


def sweep_sequence(
    tunings: Sequence[Mapping[str, float]],
    periods_s: Sequence[float],
    *,
    amplitude: float | Sequence[float] = 1.0,
    quiet_s: float = 2.0,
    rest_s: float | None = None,
    dwell_periods: float = 4.0,
    min_dwell_s: float = 1.5,
    seed: int = 0,
    last_s: float | None = None,
    probe_s: float = 0.0,
    kicks: Sequence[tuple[float, float] | None] = (),
) -> list[Stage]:
    """The sweep's own sequence (``Sweep._run_sweep``), stage by stage.

    The quiet check before the first tuning (``quiet_s``, then ``commit_baseline``);
    per tuning: the calibration write and ``tuning_written`` at one ECU time, the quiet
    check (oscillator off, ``quiet_s`` from the write), every point for
    ``max(min_dwell_s, dwell_periods * period)`` plus a jitter of up to one period
    (``seed``: the settling time varies), amplitude 0 after the last point, then (not
    after the last tuning) a rest of ``rest_s`` (default ``quiet_s``, as the engine
    does; 0: the next tuning is written as the oscillator stops) and ``commit_baseline``. The last
    tuning runs for ``last_s`` from its write, if given (the time the detector is
    given), else through its points. ``probe_s`` > 0: the quiet check starts with the
    oscillator on at the last period for that long (not what the engine does).
    ``kicks[ti]``: the engine's kick (:mod:`benchctl.sweep.kick`) before tuning
    ``ti``'s write, ``(period_s, |L / (1 + L)| there)``: one period at that period, its
    amplitude as the engine sets it (None or missing: the rest as before).
    """
    rng = np.random.default_rng(seed)
    rest = quiet_s if rest_s is None else rest_s
    stages: list[Stage] = [Stage(quiet_s, period_s=None, tuning=True, commit_after=True)]
    for ti, calibration in enumerate(tunings):
        final = ti == len(tunings) - 1
        points: list[Stage] = []
        for i, period in enumerate(periods_s):
            amp = amplitude if isinstance(amplitude, float | int) else amplitude[i]
            dwell = max(min_dwell_s, dwell_periods * period) + float(rng.uniform(0.0, period))
            dwell = round(dwell / (BLOCK_TASKS * 0.01)) * BLOCK_TASKS * 0.01  # whole DAQ blocks
            points.append(Stage(dwell, period_s=period, amplitude=float(amp)))
        kick = kicks[ti] if ti < len(kicks) else None
        if kick is not None and ti > 0:  # the engine's kick replaced the rest before this write
            stages.append(Stage(0.01, period_s=None))  # from rest: the oscillator off for a task first
            stages.append(Stage(kick[0], period_s=kick[0], amplitude=_amplitude_at(periods_s, amplitude, kick[0]),
                                kick_closed_loop=kick[1]))
        if probe_s > 0.0:
            stages.append(Stage(probe_s, calibration=calibration, period_s=periods_s[-1], tuning=True))
            stages.append(Stage(quiet_s - probe_s, period_s=None))
        else:
            stages.append(Stage(quiet_s, calibration=calibration, period_s=None, tuning=True))
        if final and last_s is not None:
            left = last_s - quiet_s
            for point in points:
                if left <= 1e-9:
                    break
                stages.append(Stage(min(point.duration_s, left), period_s=point.period_s,
                                    amplitude=point.amplitude))
                left -= point.duration_s
            break
        stages.extend(points)
        kick_next = kicks[ti + 1] if ti + 1 < len(kicks) else None
        if kick_next is not None and not final:
            stages.append(Stage(0.0, period_s=KEEP, commit_after=True))  # the kick follows
        elif rest > 0.0 and not final:
            stages.append(Stage(rest, period_s=None, commit_after=True))
        else:
            stages.append(Stage(0.0, period_s=None, commit_after=not final))
    return stages


def _amplitude_at(periods_s: Sequence[float], amplitude: float | Sequence[float], period_s: float) -> float:
    if isinstance(amplitude, float | int):
        return float(amplitude)
    return float(amplitude[list(periods_s).index(period_s)])


def kick_periods(case: SequenceCase, seed: int = 1) -> list[tuple[float, float] | None]:
    """The engine's kick before each tuning of ``case``: the previous tuning's period
    (among the case's) where the linear truth's ``|1 + L|`` is smallest, with ``|L / (1 + L)|`` there."""
    out: list[tuple[float, float] | None] = [None]
    omegas = [2.0 * math.pi / p for p in case.periods_s]
    for calibration in case.tunings[:-1]:
        ecu = SimulatedEcu(sim_config(case.model, calibration, seed=seed, **dict(case.sim)))
        response = np.asarray(ecu.truth(omegas).at(omegas))
        i = int(np.argmin(np.abs(1.0 + response)))
        out.append((case.periods_s[i], float(abs(response[i]) / abs(1.0 + response[i]))))
    return out


# -- the sweep's sequence, case by case (tests/test_sweep_instability.py, benchmarks/safety_detector.py)
LOOP_EDGE_K = 3.16  # the default loop's gain margin is 0 dB here
LOOP_UNSTABLE_K = LOOP_EDGE_K * 10 ** (1.2 / 20)  # 1.2 dB past the edge: grows at 1.4/s
LIGHT_LOOP = {"loop": {"num": [1.0], "den": [0.0024, 0.11, 1.0, 0.0], "delay_s": 0.12}}  # K = 6: PM 20 deg
THROTTLE_PERIODS_S = (5.0, 0.5, 0.3, 0.2)
SW2_PERIODS_S = (5.0, 4.0, 0.5, 0.4, 0.3, 0.25, 0.23, 0.2)
EXAMPLE_PERIODS_S = (5.0, 0.5, 0.4, 0.3, 0.25, 0.2)


@dataclass(frozen=True)
class SequenceCase:
    """A plan run in the sweep's sequence: the last tuning is the one judged."""

    name: str
    model: str
    tunings: tuple[Mapping[str, float], ...]
    periods_s: tuple[float, ...]
    unstable: bool
    sim: Mapping[str, object] = field(default_factory=dict)
    amplitude: float | tuple[float, ...] = 1.0
    dwell_periods: float = 4.0


SEQUENCE_CASES: dict[str, SequenceCase] = {
    c.name: c
    for c in (
        SequenceCase("loop K=1 -> 3.63 (1.2 dB past the edge)", "loop",
                     ({LOOP_GAIN: 1.0}, {LOOP_GAIN: LOOP_UNSTABLE_K}), (1.0, 0.5, 0.3), True),
        SequenceCase("throttle P=2.1 -> 3.0", "throttle", ({P_GAIN: 2.1}, {P_GAIN: 3.0}), THROTTLE_PERIODS_S, True),
        SequenceCase("throttle P=2.1 -> 3.2", "throttle", ({P_GAIN: 2.1}, {P_GAIN: 3.2}), THROTTLE_PERIODS_S, True),
        SequenceCase("throttle P=2.1 -> 3.4", "throttle", ({P_GAIN: 2.1}, {P_GAIN: 3.4}), THROTTLE_PERIODS_S, True),
        SequenceCase("loop K=1 -> 2.6 (PM 19 deg)", "loop", ({LOOP_GAIN: 1.0}, {LOOP_GAIN: 2.6}),
                     (1.0, 0.5, 0.3), False),
        SequenceCase("light loop K=1 -> 6 (PM 20 deg)", "loop", ({LOOP_GAIN: 1.0}, {LOOP_GAIN: 6.0}),
                     (3.0, 1.5, 1.16, 0.89, 0.6), False, sim=LIGHT_LOOP),
        SequenceCase("throttle P=2.1 -> 2.6 (GM 0.6 dB)", "throttle", ({P_GAIN: 2.1}, {P_GAIN: 2.6}),
                     THROTTLE_PERIODS_S, False),
        SequenceCase("throttle P=2.6 -> 2.6", "throttle", ({P_GAIN: 2.6}, {P_GAIN: 2.6}), THROTTLE_PERIODS_S, False),
        SequenceCase("static-waves-2 P=1.4, 2.0, 2.1", "throttle", ({P_GAIN: 1.4}, {P_GAIN: 2.0}, {P_GAIN: 2.1}),
                     SW2_PERIODS_S, False, dwell_periods=2.0),
        SequenceCase("example-plan", "throttle",
                     ({P_GAIN: 0.8, "tVcAesCt_Z_ThrCtrlDEst": 0.0}, {P_GAIN: 1.2, "tVcAesCt_Z_ThrCtrlDEst": 0.1}),
                     EXAMPLE_PERIODS_S, False, amplitude=(2.0, 2.0, 1.5, 1.5, 1.0, 1.0), dwell_periods=2.0),
    )
}


def run_sequence_case(
    case: SequenceCase,
    seed: int,
    *,
    rest_s: float | None = None,
    last_s: float | None = 6.0,
    detector_config: InstabilityConfig | None = None,
    block_tasks: int = BLOCK_TASKS,
    kick: bool = False,
) -> ScenarioRun:
    """Run ``case`` in the sweep's sequence (:func:`sweep_sequence`); ``seed`` sets the
    noise and the points' lengths. The last tuning runs ``last_s`` from its write (None:
    through its points). ``kick``: the engine's kick before each later write
    (:func:`kick_periods`) instead of the rest."""
    config = sim_config(case.model, case.tunings[0], seed=seed + 1, **dict(case.sim))
    amplitude = case.amplitude if isinstance(case.amplitude, float | int) else list(case.amplitude)
    stages = sweep_sequence(list(case.tunings), case.periods_s, amplitude=amplitude, rest_s=rest_s,
                            dwell_periods=case.dwell_periods, seed=seed, last_s=last_s,
                            kicks=kick_periods(case) if kick else ())
    return run_scenario(config, stages, detector_config, block_tasks=block_tasks)
