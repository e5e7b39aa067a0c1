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


@dataclass(frozen=True)
class ScenarioRun:
    """What happened: the trip (if any) and Ch's level before and at it."""

    trip: InstabilityTrip | None
    landed_s: float  # ECU time of the last tuning write
    stable_pp: float  # Ch pp over the 2 s before the last tuning write
    trip_pp: float  # Ch pp over the 1 s before the trip (NaN without a trip)
    detector: InstabilityDetector
    onset_s: float  # first time after the landing Ch's 1 s pp exceeds 2x stable_pp (NaN: never)

    @property
    def time_to_trip_s(self) -> float:
        return self.trip.t_s - self.landed_s if self.trip else math.inf

    @property
    def growth(self) -> float:
        return self.trip_pp / self.stable_pp if self.trip else math.nan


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
) -> ScenarioRun:
    """Run ``stages`` on a fresh simulated ECU, feeding a fresh detector."""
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
    for stage in stages:
        now = ecu.time_s
        for name, value in stage.calibration.items():
            mem.set(name, value)
        if stage.tuning:
            det.tuning_written(now)
            landed = now
        if stage.period_s != KEEP:
            if stage.period_s is None:
                mem.set(OSC_ENABLE_CAL, 0.0)
                det.set_excitation(None, 0.0, now)
            else:
                period = float(stage.period_s)
                mem.set(OSC_PERIOD_CAL, period)
                mem.set(OSC_AMPLITUDE_CAL, stage.amplitude)
                mem.set(OSC_ENABLE_CAL, 1.0)
                det.set_excitation(2.0 * math.pi / period, stage.amplitude, now)
        n_blocks = int(round(stage.duration_s / (BLOCK_TASKS * task_s)))
        for _ in range(n_blocks):
            t = np.empty(BLOCK_TASKS)
            hw = np.empty(BLOCK_TASKS)
            ch = np.empty(BLOCK_TASKS)
            for i in range(BLOCK_TASKS):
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
    return ScenarioRun(trip, landed, stable_pp, trip_pp, det, _onset(t_all, ch_all, landed, stable_pp))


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
