"""Benchmark: does a ramp pre-sweep of the oscillator period buy bench time over the coarse pass?

The thesis's first approach (section 4.2.1, "Ramped sine waves"): the oscillator's period
swept continuously over the band in one pass, a rough frequency response read from it,
the crossings located, then static points placed there. Here the simulated throttle loop
(``sim.ecu.SimulatedEcu``, the default nonlinear model with its noise, the Table 4 setup of
``configs/static-waves-2.yaml``) is stepped in process, and the oscillator's period
calibration ``cVcAesCo_t_OscrPerd`` is written as a host would: every ``--step`` s of ECU
time, along a schedule of constant cycles per octave (the period then falls linearly in
time, ``T(t) = T0 - t ln2 / C``: the lower frequencies get more time), from the band's
lowest frequency to its highest, then the oscillator off and a tail recorded. Hw, Ch, the
oscillator's output and the period in effect are recorded at every loop task with the
ECU's time.

Two rough estimates of ``L(jw) = -Ch/Hw`` along the ramp:

``local``
    a sliding least-squares fit at the instantaneous frequency: over ``--window`` cycles
    around each point of the ramp, Hw and Ch fitted with the oscillator's phase (rebuilt
    from the period in effect, task by task) as ``a cos + b sin + c + d t``; the estimate
    is given the window's mean frequency. It assumes the loop answers the ramp as if the
    frequency stood still: the transient biases it when the ramp is fast.
``spectral``
    the ratio of the Fourier transforms of Ch and Hw over the whole record (from rest
    to rest, the tail included), each referred to the oscillator's (cross spectra
    ``Ch O*`` and ``Hw O*`` summed over 1/``--smooth`` octave): exact for a linear loop
    whatever the ramp rate, biased only by noise, the nonlinearities and leakage.

From each, the 0 dB and the -180 deg (mod 360) crossings in the band; the error of each
true crossing (``SimulatedEcu.truth()``, linear) is the distance in octaves to the
nearest estimated one (``miss`` if none within 0.5 octave); ``spur`` counts estimated
crossings not within 0.5 octave of a true one. The coarse pass of ``frequencies.auto``
(one point per octave) brackets a crossing to within 1 octave, costing 72 s of bench time
at P = 0.2 in the dry run; refinement needs a bracket within 0.5 octave, so a ramp that
seeds it must locate each crossing to well within +/-0.25 octave.

Printed: per ramp (cycles per octave C, its bench time) and tuning, over ``--seeds``
seeds, the worst crossing error of each estimate and the misses/spurious; then the
transient bias (noise-free, linear plant) of both estimates' gain and phase over the band
against the truth, by ramp rate.

    python benchmarks/presweep.py                       # 5 seeds, about 2 minutes here
    python benchmarks/presweep.py --seeds 8 --step 1.0 --cycles 2 3 4

Measured here (2 cpus, 8 seeds, writes every 0.6 s): the spectral reading locates every
crossing of P = 0.2, 1.0, 2.1 within 0.21 octave (worst) at 2 cycles/octave (19.6 s of
bench time), 0.17 at 3 (28.4 s), 0.12 at 4 (37.2 s), against the coarse pass's 72 s and
1 octave; the hard ones are P = 0.2's 5.5 and 9.1 rad/s, the two ends of a phase dip only
11 deg below -180 deg, 19-30 dB down. With writes every 1.0 s (the dry run's DAQ block, the
fastest a host writing on block arrival manages there) 0.24-0.26 octave at 2-3 cycles. The
sliding fit misses crossings (1-3 cycles/octave) or is 0.2-0.5 octave off, and its bias
without noise is 6-9 deg at 1-3 rad/s at 2-3 cycles/octave (2 deg at the thesis's 120 s
ramp, 8.3) and up to 90 deg near the lightly damped servo resonance at 15-30 rad/s: the
thesis's finding that the single ramp was too fast at the low frequencies belongs to a
reading at the instantaneous frequency; the spectral ratio has no such bias (0.3 deg
below 3 rad/s; 2-5 deg above, 5-9 deg with 1 s writes: the stepped period leaves the top
octaves thinly excited, and leakage takes over).

End to end it did not buy bench time. Built as ``frequencies.auto.presweep`` (the ramp run
by the engine with the watchers on, its rough response seeding the first tuning's bracket
points as a previous tuning's crossings would) and dry-run on
``configs/static-waves-2-auto.yaml``: the first tuning P = 0.2 cost 151/157/176/211 s with
the coarse pass, 224/212/206/221 s with a 3 cycles/octave ramp (29 s) and 152/267/176/197 s
with 2 cycles/octave (20 s), over sim seeds 1-4; the whole sweep 712 s (coarse) vs 784 s
(ramp, 3 cycles/octave), margin errors alike. The coarse pass's points are measured to
loose targets and serve again as bracket ends and as the 1.5-octave gap cover; after a
ramp the brackets are measured to the plan's targets and the gaps must be filled anyway,
so at most about 20-30 s (3-4 % of the sweep) is there to gain, and only with a planner
made for it. The option was therefore not kept.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from dataclasses import dataclass

import numpy as np

from sim.config import NoiseConfig, NonlinearConfig, SimConfig
from sim.ecu import CH, HW, OSC, OSC_AMPLITUDE_CAL, OSC_ENABLE_CAL, OSC_PERIOD, OSC_PERIOD_CAL, SimulatedEcu

TABLE_4 = {"cVcAesCt_B_ThrCtrlFbSel": 1, "cVcAesCt_tc_ImcCorrnCyl": 0.05,
           "cVcAesMo_t_CylPresPredAdj": 0.03, "tVcAesCt_Z_ThrCtrlDEst": 0,
           "tVcAesMo_rt_MafCorrnDynLvl": 1}
P_CAL = "tVcAesCt_fac_ThrCtrlPCmp"
BAND_RAD_S = (1.0, 35.0)
COARSE_BENCH_S = 72.0   # the coarse pass at P = 0.2 in this morning's dry run
NEAR_OCTAVES = 0.5
SPLIT_RAD_S = 3.0   # the transient bias printed below and above


@dataclass(frozen=True)
class Ramp:
    """A ramp of the oscillator period as a host writes it."""

    lo_rad_s: float
    hi_rad_s: float
    cycles_per_octave: float
    step_s: float
    amplitude: float
    pre_s: float = 0.5     # at rest before the oscillator starts
    tail_s: float = 2.0    # oscillator off, recorded (the transient's decay)

    @property
    def duration_s(self) -> float:
        """ECU time from the first period write to the oscillator off."""
        t0, t1 = 2 * math.pi / self.lo_rad_s, 2 * math.pi / self.hi_rad_s
        return (t0 - t1) * self.cycles_per_octave / math.log(2.0)

    @property
    def bench_s(self) -> float:
        """What the ramp costs: the sweep and its tail."""
        return self.duration_s + self.tail_s

    def period_at(self, t_s: float) -> float:
        """The period written at ``t_s`` after the start (held ``step_s``; mid-step value)."""
        t0 = 2 * math.pi / self.lo_rad_s
        t1 = 2 * math.pi / self.hi_rad_s
        mid = min(t_s + 0.5 * self.step_s, self.duration_s)
        return max(t0 - mid * math.log(2.0) / self.cycles_per_octave, t1)


@dataclass
class Record:
    """What the DAQ recorded at the loop tasks."""

    t_s: np.ndarray
    hw: np.ndarray
    ch: np.ndarray
    osc: np.ndarray
    period_s: np.ndarray


def make_ecu(p_gain: float, seed: int, *, linear: bool = False) -> SimulatedEcu:
    """The simulated throttle ECU with the Table 4 setup and P = ``p_gain``."""
    cfg = SimConfig.default().replace(seed=seed, calibration={**TABLE_4, P_CAL: p_gain})
    if linear:
        cfg = cfg.replace(nonlinear=NonlinearConfig(enabled=False), noise=NoiseConfig(scale=0.0))
    return SimulatedEcu(cfg)


def run_ramp(p_gain: float, seed: int, ramp: Ramp, *, linear: bool = False) -> tuple[Record, SimulatedEcu]:
    """Step the simulated ECU through the ramp; return the loop-task record."""
    ecu = make_ecu(p_gain, seed, linear=linear)
    mem = ecu.memory
    ecu.run(2.0)   # the quiet check before a tuning's first point
    rows: list[tuple[float, float, float, float, float]] = []
    ticks_step = int(round(ramp.step_s / ecu.base_tick_s))

    def record(n_ticks: int) -> None:
        for _ in range(n_ticks):
            if ecu.step()[0] == 0:
                rows.append((ecu.time_s, mem.get(HW), mem.get(CH), mem.get(OSC), mem.get(OSC_PERIOD)))

    record(int(round(ramp.pre_s / ecu.base_tick_s)))
    mem.set(OSC_PERIOD_CAL, ramp.period_at(0.0))
    mem.set(OSC_AMPLITUDE_CAL, ramp.amplitude)
    mem.set(OSC_ENABLE_CAL, 1.0)
    t = 0.0
    while t < ramp.duration_s:
        mem.set(OSC_PERIOD_CAL, ramp.period_at(t))
        record(ticks_step)
        t += ramp.step_s
    mem.set(OSC_ENABLE_CAL, 0.0)
    record(int(round(ramp.tail_s / ecu.base_tick_s)))
    arr = np.array(rows)
    return Record(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4]), ecu


def oscillator_phase(rec: Record) -> np.ndarray:
    """The oscillator's phase at each task (before its advance), from the period in effect."""
    dt = np.diff(rec.t_s, prepend=rec.t_s[0])
    on = rec.period_s > 0
    step = np.where(on, 2 * math.pi * np.r_[dt[1:], dt[-1]] / np.where(on, rec.period_s, 1.0), 0.0)
    return np.r_[0.0, np.cumsum(step)[:-1]]


def local_estimate(rec: Record, window_cycles: float, grid_rad_s: np.ndarray) -> np.ndarray:
    """Sliding least squares at the instantaneous frequency; NaN where the ramp is not."""
    phi = oscillator_phase(rec)
    on = rec.period_s > 0
    w_inst = np.where(on, 2 * math.pi / np.where(on, rec.period_s, 1.0), np.nan)
    out = np.full(grid_rad_s.shape, np.nan + 0j)
    idx = np.flatnonzero(on)
    for i, w in enumerate(grid_rad_s):
        centre = idx[np.argmin(np.abs(w_inst[idx] - w))]
        if abs(math.log2(w_inst[centre] / w)) > 0.05:
            continue
        half = window_cycles * math.pi / w
        sel = on & (np.abs(rec.t_s - rec.t_s[centre]) <= half)
        if sel.sum() < 8:
            continue
        tt = rec.t_s[sel] - rec.t_s[centre]
        basis = np.column_stack((np.cos(phi[sel]), np.sin(phi[sel]), np.ones(sel.sum()), tt))
        coef, *_ = np.linalg.lstsq(basis, np.column_stack((rec.hw[sel], rec.ch[sel])), rcond=None)
        hw_c = coef[1, 0] + 1j * coef[0, 0]
        ch_c = coef[1, 1] + 1j * coef[0, 1]
        out[i] = -ch_c / hw_c
    return out


def spectral_estimate(rec: Record, smooth_per_octave: float, grid_rad_s: np.ndarray) -> np.ndarray:
    """``-sum(Ch O*) / sum(Hw O*)`` over 1/``smooth_per_octave`` octave around each grid point."""
    hw = rec.hw - np.mean(rec.hw[: max(int(np.argmax(rec.period_s > 0)), 1)])
    ch = rec.ch - np.mean(rec.ch[: max(int(np.argmax(rec.period_s > 0)), 1)])
    span = rec.t_s[-1] - rec.t_s[0]
    octaves = math.log2(grid_rad_s[-1] / grid_rad_s[0]) + 2.0 / smooth_per_octave
    n_bins = int(math.ceil(octaves * grid_rad_s[-1] * span / (2 * math.pi) * 2)) + 64
    dense = np.geomspace(grid_rad_s[0] * 2 ** (-1 / smooth_per_octave),
                         grid_rad_s[-1] * 2 ** (1 / smooth_per_octave), min(n_bins, 6000))
    t = rec.t_s - rec.t_s[0]
    out = np.empty(grid_rad_s.shape, complex)
    e = np.exp(-1j * np.outer(dense, t))
    o_f, hw_f, ch_f = e @ rec.osc, e @ hw, e @ ch
    s_ho, s_co = hw_f * np.conj(o_f), ch_f * np.conj(o_f)
    logd = np.log2(dense)
    for i, w in enumerate(grid_rad_s):
        sel = np.abs(logd - math.log2(w)) <= 0.5 / smooth_per_octave
        out[i] = -np.sum(s_co[sel]) / np.sum(s_ho[sel])
    return out


@dataclass(frozen=True)
class Crossings:
    """Crossing frequencies (rad/s) of a response on a grid."""

    gain: tuple[float, ...]
    phase: tuple[float, ...]


def crossings(grid_rad_s: np.ndarray, response: np.ndarray) -> Crossings:
    """0 dB and -180 deg (mod 360) crossings, interpolated in log frequency."""
    ok = np.isfinite(response)
    w, resp = grid_rad_s[ok], response[ok]
    logw = np.log2(w)
    gain = 20 * np.log10(np.abs(resp))
    phase = np.degrees(np.unwrap(np.angle(resp)))
    phase -= 360.0 * np.round((phase[0] - (-90.0)) / 360.0)   # first point near the truth's branch
    found_g = []
    for k in np.flatnonzero(np.sign(gain[:-1]) != np.sign(gain[1:])):
        f = gain[k] / (gain[k] - gain[k + 1])
        found_g.append(2 ** (logw[k] + f * (logw[k + 1] - logw[k])))
    shifted = (phase + 180.0) / 360.0
    found_p = []
    for k in np.flatnonzero(np.floor(shifted[:-1]) != np.floor(shifted[1:])):
        level = max(np.floor(shifted[k]), np.floor(shifted[k + 1]))
        f = (shifted[k] - level) / (shifted[k] - shifted[k + 1])
        found_p.append(2 ** (logw[k] + f * (logw[k + 1] - logw[k])))
    return Crossings(tuple(found_g), tuple(found_p))


@dataclass(frozen=True)
class Score:
    """Worst error of the true crossings (octaves), misses and spurious crossings."""

    worst_octaves: float
    misses: int
    spurious: int


def score(found: Crossings, truth_g: tuple[float, ...], truth_p: tuple[float, ...]) -> Score:
    """Distance of each true crossing to the nearest found one of its kind."""
    worst, misses, spurious = 0.0, 0, 0
    for est, true in ((found.gain, truth_g), (found.phase, truth_p)):
        for w in true:
            d = min((abs(math.log2(e / w)) for e in est), default=math.inf)
            if d > NEAR_OCTAVES:
                misses += 1
            else:
                worst = max(worst, d)
        spurious += sum(1 for e in est if all(abs(math.log2(e / w)) > NEAR_OCTAVES for w in true))
    return Score(worst, misses, spurious)


def in_band(values: tuple[float, ...], lo: float, hi: float) -> tuple[float, ...]:
    """The values inside [lo, hi]."""
    return tuple(v for v in values if lo <= v <= hi)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--cycles", type=float, nargs="+", default=[1.0, 2.0, 3.0, 4.0, 8.3],
                        help="cycles per octave of the ramps compared")
    parser.add_argument("--gains", type=float, nargs="+", default=[0.2, 1.0, 2.1], help="P-tunings")
    parser.add_argument("--step", type=float, default=0.6, help="s between period writes (0.6: the detector analyses every hold)")
    parser.add_argument("--amplitude", type=float, default=1.0, help="oscillator amplitude, %%")
    parser.add_argument("--window", type=float, default=2.0, help="local fit window, cycles")
    parser.add_argument("--smooth", type=float, default=8.0, help="spectral smoothing, 1/octaves")
    args = parser.parse_args()
    t_wall = time.monotonic()
    lo, hi = BAND_RAD_S
    grid = np.geomspace(lo * 2 ** 0.25, hi * 2 ** -0.1, 120)   # the ramp's ends excluded
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    print(f"throttle model (nonlinear, default noise), Table 4, band {lo:g}-{hi:g} rad/s, "
          f"amplitude {args.amplitude:g} %, period written every {args.step:g} s, "
          f"local window {args.window:g} cycles, spectral smoothing 1/{args.smooth:g} octave, "
          f"{args.seeds} seeds; estimates read on {grid[0]:.2f}-{grid[-1]:.1f} rad/s")
    print(f"coarse pass (1 point/octave): bench {COARSE_BENCH_S:g} s at P=0.2, crossings "
          f"bracketed within 1 octave (refinement needs 0.5)")
    truths = {}
    for p in args.gains:
        truth = make_ecu(p, 0).truth()
        truths[p] = (in_band(truth.gain_crossings_rad_s, grid[0], grid[-1]),
                     in_band(truth.phase_crossings_rad_s, grid[0], grid[-1]))
        print(f"  truth P={p:g}: 0 dB at {', '.join(f'{w:.2f}' for w in truths[p][0])} rad/s, "
              f"-180 deg at {', '.join(f'{w:.2f}' for w in truths[p][1])} rad/s")
    header = (f"{'C/oct':>5} {'bench s':>7} {'P':>4} | {'local worst oct':>15} {'miss':>4} {'spur':>4} | "
              f"{'spectral worst oct':>18} {'miss':>4} {'spur':>4} | {'Hw peak %':>9}")
    print(header)
    print("-" * len(header))
    for c in args.cycles:
        ramp = Ramp(lo, hi, c, args.step, args.amplitude)
        for p in args.gains:
            local_s, spec_s, peaks = [], [], []
            for seed in range(args.seeds):
                rec, _ = run_ramp(p, 1000 + seed, ramp)
                peaks.append(float(np.max(np.abs(rec.hw - np.median(rec.hw)))))
                local_s.append(score(crossings(grid, local_estimate(rec, args.window, grid)), *truths[p]))
                spec_s.append(score(crossings(grid, spectral_estimate(rec, args.smooth, grid)), *truths[p]))
            cells = []
            n_true = len(truths[p][0]) + len(truths[p][1])
            for scores in (local_s, spec_s):
                worst = [s.worst_octaves for s in scores if s.misses < n_true]  # something located
                text = f"{np.median(worst):.3f}/{max(worst):.3f}" if worst else "-"
                cells.append(f"{text} "
                             f"{sum(s.misses for s in scores):>4d} {sum(s.spurious for s in scores):>4d}")
            print(f"{c:5g} {ramp.bench_s:7.1f} {p:4g} | {cells[0]:>25s} | {cells[1]:>28s} | "
                  f"{max(peaks):9.2f}", flush=True)
    print("worst oct: median/worst over the seeds of the largest error of a located crossing (octaves; "
          "'-': none located); miss/spur: summed over the seeds")
    print()
    print(f"transient bias (linear plant, no noise): largest |error| against the truth, gain dB/phase deg, "
          f"below and above {SPLIT_RAD_S:g} rad/s, local then spectral, per P")
    print(f"{'C/oct':>5} {'ramp s':>7} {'dT/dt s/s':>9} | "
          + " | ".join(f"P={p:<4g} {'local <':>11} {'local >':>11} {'spectral <':>11} {'spectral >':>11}"[7:]
                       for p in args.gains))
    for c in args.cycles:
        ramp = Ramp(lo, hi, c, args.step, args.amplitude)
        cells = []
        for p in args.gains:
            rec, ecu = run_ramp(p, 0, ramp, linear=True)
            true = ecu.truth().at(grid)
            for est in (local_estimate(rec, args.window, grid), spectral_estimate(rec, args.smooth, grid)):
                err = est / true
                for part in (grid < SPLIT_RAD_S, grid >= SPLIT_RAD_S):
                    ok = part & np.isfinite(err)
                    g = np.max(np.abs(20 * np.log10(np.abs(err[ok]))))
                    ph = np.max(np.abs(np.degrees(np.angle(err[ok]))))
                    cells.append(f"{g:5.2f}/{ph:5.1f}")
        print(f"{c:5g} {ramp.duration_s:7.1f} {math.log(2) / c:9.3f} | "
              + " | ".join(" ".join(cells[i:i + 4]) for i in range(0, len(cells), 4)), flush=True)
    print(f"wall {time.monotonic() - t_wall:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
