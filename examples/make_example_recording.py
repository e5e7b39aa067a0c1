"""Make the shipped example recording: a seeded synthetic closed loop with a known L.

The loop (continuous design, discretised with a zero-order hold at Ts = 0.01 s, the
ECU's 10 ms task, plus a 6-sample transport delay)::

    L(s) = Kp (1 + 1/(Ti s)) e^(-0.06 s) / ((0.3 s + 1)(0.05 s + 1)),  Kp = 2.5, Ti = 0.6 s

The oscillator is superimposed on the controller output, ``Hw = Ch + osc``, and the
controller closes the loop, ``Ch = -L Hw + v`` with ``v`` a low-pass filtered process
noise; the recorded Hw and Ch carry white measurement noise on top, and an operating
point offset. The oscillator steps through 16 periods from 5 s to 0.2 s, with 2 s
oscillator-off pauses in between (``period`` = 0).

Writes ``recordings/closed_loop_pi.csv`` (columns time, hw, ch, period, osc) and
``recordings/closed_loop_pi.truth.json``: the exact discrete-time response at each
period and the exact margins, plus the margins a perfect estimator would report from
these 16 frequencies (log-frequency interpolation between them).

Run: ``python examples/make_example_recording.py`` (about a second; deterministic).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from scipy import signal

from benchctl.estimation import Interval, PointEstimate, compute_margins
from benchctl.report.serialize import margins_to_dict

TS_S = 0.01
KP, TI_S, TAU1_S, TAU2_S, DELAY_SAMPLES = 2.5, 0.6, 0.3, 0.05, 6
PERIODS_S = (5.0, 3.0, 2.0, 1.5, 1.2, 1.0, 0.8, 0.7, 0.6, 0.5, 0.45, 0.4, 0.35, 0.3, 0.25,
             0.2)
SEGMENT_S = 18.0          # at least this long, and at least MIN_PERIODS periods
MIN_PERIODS = 6
PAUSE_S = 2.0
OSC_AMPLITUDE = 1.0
OFFSET = 19.0             # operating point, e.g. throttle 19 %
PROCESS_NOISE_STD = 0.08  # before the low-pass filter's gain
PROCESS_NOISE_TAU_S = 0.05
MEASUREMENT_NOISE_STD = 0.02
SEED = 20240611
NAME = "closed_loop_pi"


def loop_polynomials() -> tuple[np.ndarray, np.ndarray]:
    """``L(z) = B(z^-1) / A(z^-1)``, delay included, as coefficient arrays in z^-1."""
    num = KP * np.array([TI_S, 1.0])
    den = np.polymul([TI_S, 0.0], np.polymul([TAU1_S, 1.0], [TAU2_S, 1.0]))
    numd, dend, _ = signal.cont2discrete((num, den), TS_S, method="zoh")
    b = np.concatenate((np.zeros(DELAY_SAMPLES), np.trim_zeros(numd[0], "b")))
    return b, np.asarray(dend, dtype=float)


def loop_response(omega_rad_s: np.ndarray) -> np.ndarray:
    """Exact ``L(e^{j omega Ts})`` of the discrete loop."""
    b, a = loop_polynomials()
    _, h = signal.freqz(b, a, worN=np.asarray(omega_rad_s) * TS_S)
    return h


def oscillator_schedule() -> tuple[np.ndarray, np.ndarray]:
    """Period (0 when off) and oscillator output per sample."""
    periods, outputs = [np.zeros(int(PAUSE_S / TS_S))], [np.zeros(int(PAUSE_S / TS_S))]
    for period_s in PERIODS_S:
        n = int(round(max(SEGMENT_S, MIN_PERIODS * period_s) / TS_S))
        phase = 2.0 * math.pi * np.arange(n) * TS_S / period_s
        periods += [np.full(n, period_s), np.zeros(int(PAUSE_S / TS_S))]
        outputs += [OSC_AMPLITUDE * np.sin(phase), np.zeros(int(PAUSE_S / TS_S))]
    return np.concatenate(periods), np.concatenate(outputs)


def simulate(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The recorded signals of the closed loop."""
    period, osc = oscillator_schedule()
    n = period.size
    k = math.exp(-TS_S / PROCESS_NOISE_TAU_S)
    v = signal.lfilter([1.0 - k], [1.0, -k], PROCESS_NOISE_STD * rng.standard_normal(n)
                       * math.sqrt((1 + k) / (1 - k)))
    b, a = loop_polynomials()
    m = max(a.size, b.size)
    denominator = np.pad(a, (0, m - a.size)) + np.pad(b, (0, m - b.size))  # A + B in z^-1
    hw = signal.lfilter(a, denominator, osc + v)   # Hw = (osc + v) / (1 + L)
    ch = hw - osc
    noise = MEASUREMENT_NOISE_STD * rng.standard_normal((2, n))
    return {"time": np.arange(n) * TS_S, "hw": OFFSET + hw + noise[0],
            "ch": OFFSET + ch + noise[1], "period": period, "osc": osc}


def truth() -> dict:
    """Exact response at the oscillator frequencies and the margins."""
    omega = 2.0 * math.pi / np.array(PERIODS_S)
    h = loop_response(omega)
    points = [{"period_s": p, "omega_rad_s": float(w), "gain_db": float(20 * np.log10(abs(v))),
               "phase_deg": float(np.degrees(np.angle(v)))} for p, w, v in zip(PERIODS_S, omega, h)]
    dense = np.geomspace(0.2, 0.95 * math.pi / TS_S, 20000)
    return {
        "loop": ("discrete (ZOH, Ts = 0.01 s) of Kp (1 + 1/(Ti s)) e^(-0.06 s) / "
                 "((0.3 s + 1)(0.05 s + 1)), Kp = 2.5, Ti = 0.6 s"),
        "sample_interval_s": TS_S,
        "points": points,
        "margins": _margins_of(dense, loop_response(dense)),
        "margins_interpolated": _margins_of(omega, h),
    }


def _margins_of(omega: np.ndarray, h: np.ndarray) -> dict:
    pts = []
    for w, v in zip(omega, h):
        g, p = 20 * math.log10(abs(v)), math.degrees(math.atan2(v.imag, v.real))
        pts.append(PointEstimate(2 * math.pi / w, float(w), abs(v), g, p, Interval(g, g),
                                 Interval(p, p), 1, 1, True, 0.0, 0.0))
    m = margins_to_dict(compute_margins(pts))
    keep = ("gm", "gm_db", "omega_pc_rad_s", "pm_deg", "omega_gc_rad_s", "modulus_margin",
            "omega_mm_rad_s")
    return {k: m[k] for k in keep}


def main() -> None:
    """Write the recording and its truth next to this script."""
    out_dir = Path(__file__).resolve().parent / "recordings"
    out_dir.mkdir(exist_ok=True)
    data = simulate(np.random.default_rng(SEED))
    columns = np.column_stack([data[c] for c in ("time", "hw", "ch", "period", "osc")])
    np.savetxt(out_dir / f"{NAME}.csv", columns, delimiter=",",
               fmt=("%.2f", "%.5f", "%.5f", "%g", "%.5f"), header="time,hw,ch,period,osc",
               comments="")
    with open(out_dir / f"{NAME}.truth.json", "w", encoding="utf-8") as fh:
        json.dump(truth(), fh, indent=2)
        fh.write("\n")


if __name__ == "__main__":
    main()
