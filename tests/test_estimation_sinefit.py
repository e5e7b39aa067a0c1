"""Tests of benchctl.estimation.sinefit (the default estimator) and the shared base."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchctl.estimation import SampleError, UnknownEstimatorError, base, make_estimator
from benchctl.estimation.sinefit import SineFitEstimator
from benchctl.estimation.synthetic import (
    DiscreteLoop,
    cramer_rao_std,
    simulate_closed_loop,
    sine_pair,
)

TS = 0.01


def clean_pair(gain: float, phase_deg: float, period_s: float, duration_s: float,
               drift_per_s: float = 0.0):
    """Noiseless Hw, Ch with L = gain * exp(j phase), offsets and an optional drift."""
    t = np.arange(int(round(duration_s / TS))) * TS
    w = 2 * math.pi / period_s
    loop = gain * np.exp(1j * math.radians(phase_deg))
    h = 0.8 * np.exp(0.4j)
    c = -loop * h
    hw = 19.0 + abs(h) * np.cos(w * t + np.angle(h)) + drift_per_s * t
    ch = 18.5 + abs(c) * np.cos(w * t + np.angle(c)) - 0.5 * drift_per_s * t
    return t, hw, ch


def estimate_once(t, hw, ch, period_s, **options):
    est = make_estimator("default", **options)
    est.feed(t, hw, ch, period_s)
    return est.estimate()


@pytest.mark.parametrize("gain, phase_deg, period_s", [
    (1.0, -180.0, 0.2),
    (0.05, -270.0 + 360.0, 0.25),
    (3.5, -95.0, 5.0),
    (0.7, 179.9, 0.3),
    (12.0, -20.0, 1.3),   # period not a whole number of samples
    (0.3, -179.9, 0.23),
])
def test_noiseless_sine_is_recovered_exactly(gain, phase_deg, period_s):
    t, hw, ch = clean_pair(gain, phase_deg, period_s, 10 * period_s)
    point = estimate_once(t, hw, ch, period_s)
    assert point.gain == pytest.approx(gain, rel=1e-9)
    expected = math.remainder(phase_deg, 360.0)
    assert math.remainder(point.phase_deg - expected, 360.0) == pytest.approx(0.0, abs=1e-7)
    assert point.omega_rad_s == pytest.approx(2 * math.pi / period_s)
    assert point.periods_used == 10
    assert -180.0 < point.phase_deg <= 180.0


@pytest.mark.parametrize("drift", [False, True])
def test_drift_term_removes_a_linear_drift(drift):
    t, hw, ch = clean_pair(0.5, -120.0, 0.5, 5.0, drift_per_s=0.4)
    point = estimate_once(t, hw, ch, 0.5, drift=drift)
    error_db = abs(point.gain_db - 20 * math.log10(0.5))
    if drift:
        assert error_db < 1e-8
    else:
        assert error_db > 1e-3  # a drift leaks into the sine without the drift term


@pytest.mark.parametrize("drift", [False, True])
def test_incremental_feeding_equals_one_block(drift):
    data = sine_pair(0.6 * np.exp(-2.0j), 0.4, 3000, TS, snr_db=5.0,
                     rng=np.random.default_rng(3))
    whole = estimate_once(data.t_s, data.hw, data.ch, 0.4, drift=drift)
    est = make_estimator("default", drift=drift)
    rng = np.random.default_rng(4)
    i = 0
    while i < data.t_s.size:
        n = int(rng.integers(1, 40))
        est.feed(data.t_s[i:i + n], data.hw[i:i + n], data.ch[i:i + n], 0.4)
        i += n
    parts = est.estimate()
    assert parts.gain_db == pytest.approx(whole.gain_db, abs=1e-9)
    assert parts.phase_deg == pytest.approx(whole.phase_deg, abs=1e-8)
    assert parts.gain_db_ci.lo == pytest.approx(whole.gain_db_ci.lo, abs=1e-8)
    assert parts.samples_used == whole.samples_used == 3000


def test_jitter_is_fine_and_gaps_are_flagged_not_bridged():
    rng = np.random.default_rng(5)
    t = np.arange(2000) * TS + rng.uniform(-0.2, 0.2, 2000) * TS
    w = 2 * math.pi / 0.5
    loop = 0.9 * np.exp(-2.2j)
    hw = np.cos(w * t)
    ch = np.real(-loop * np.exp(1j * w * t))
    keep = np.ones(t.size, dtype=bool)
    keep[700:760] = False  # a 0.6 s hole: more than a whole period
    jitter_only = estimate_once(t, hw, ch, 0.5)
    assert jitter_only.gaps == 0
    holed = estimate_once(t[keep], hw[keep], ch[keep], 0.5)
    assert holed.gaps == 1
    assert "gap" in holed.reason
    for point in (jitter_only, holed):
        assert point.gain == pytest.approx(0.9, rel=1e-9)
        assert point.phase_deg == pytest.approx(math.degrees(-2.2), abs=1e-7)
    est = make_estimator("default")
    est.feed(t[keep], hw[keep], ch[keep], 0.5)
    per_period = est.period_responses()
    assert np.isnan(per_period[14])          # the period swallowed by the gap
    assert np.abs(per_period[:10]) == pytest.approx(0.9, rel=1e-9)


def late_task_stamps(values_t_s: np.ndarray) -> np.ndarray:
    """Time stamps of a 10 ms task that is late twice, as the simulator's jitter fault.

    Sample 100 is stamped 20 ms late and the two missed cycles follow 30 us apart (their
    values are those of their own cycles: only the last of the burst is stamped right);
    sample 300 is stamped 7 ms late, alone (its value is that of its cycle).
    """
    stamps = values_t_s.copy()
    stamps[100:103] = values_t_s[102] + np.array([0.0, 30e-6, 60e-6])
    stamps[300] = values_t_s[300] + 0.007
    return stamps


@pytest.mark.parametrize("estimator", ["default", "thesis"])
def test_a_late_tasks_catch_up_burst_is_not_used(estimator: str, monkeypatch):
    t, hw, ch = clean_pair(0.9, -130.0, 0.5, 8.0)
    stamps = late_task_stamps(t)
    whole = make_estimator(estimator)
    whole.feed(stamps, hw, ch, 0.5)
    in_blocks = make_estimator(estimator)
    for start in range(0, t.size, 40):  # the bursts inside one DAQ block each
        in_blocks.feed(stamps[start:start + 40], hw[start:start + 40], ch[start:start + 40], 0.5)
    keep = np.ones(t.size, dtype=bool)
    keep[[100, 101, 300]] = False
    reference = make_estimator(estimator)
    reference.feed(stamps[keep], hw[keep], ch[keep], 0.5)
    ref = reference.estimate()
    for est in (whole, in_blocks):
        point = est.estimate()
        assert point.samples_used == ref.samples_used == t.size - 3
        assert point.gain_db == pytest.approx(ref.gain_db, abs=1e-9)
        assert point.phase_deg == pytest.approx(ref.phase_deg, abs=1e-7)
        assert "3 sample(s) of a late task's catch-up not used" in point.reason
    # one sample per block: the sample after an irregular step waits for the next one
    one_by_one = make_estimator(estimator)
    for i in range(t.size):
        one_by_one.feed(stamps[i:i + 1], hw[i:i + 1], ch[i:i + 1], 0.5)
    point = one_by_one.estimate()
    assert point.samples_used == ref.samples_used
    assert point.phase_deg == pytest.approx(ref.phase_deg, abs=1e-7)
    if estimator == "thesis":
        return  # its filters restart after the gap left: about as far off either way
    # used as stamped, the burst's two samples (20 and 10 ms off) cost far more than the rest
    clean = make_estimator(estimator)
    clean.feed(t, hw, ch, 0.5)
    truth = clean.estimate()
    monkeypatch.setattr(base, "CATCH_UP_FACTOR", 0.0)
    as_stamped = make_estimator(estimator)
    as_stamped.feed(stamps, hw, ch, 0.5)
    bad = as_stamped.estimate()
    assert "catch-up" not in bad.reason
    error_kept = abs(ref.phase_deg - truth.phase_deg)
    error_used = abs(bad.phase_deg - truth.phase_deg)
    assert error_used > 10 * error_kept, (error_used, error_kept)


def test_first_period_restricts_the_estimate():
    data = sine_pair(0.5 + 0.1j, 0.2, 400, TS, snr_db=20.0, rng=np.random.default_rng(6))
    est = make_estimator("default")
    est.feed(data.t_s, data.hw, data.ch, 0.2)
    assert est.periods_complete == 20
    point = est.estimate(first_period=5, stop_period=15)
    assert point.periods_used == 10
    assert point.samples_used == 200
    assert point.t_start_s == pytest.approx(data.t_s[100])
    assert point.t_end_s == pytest.approx(data.t_s[299])
    assert point.first_period == 5
    assert est.estimate(first_period=20) is None


def test_no_estimate_before_a_whole_period():
    est = make_estimator("default")
    assert est.estimate() is None
    t, hw, ch = clean_pair(1.0, -90.0, 1.0, 0.5)
    est.feed(t, hw, ch, 1.0)
    assert est.periods_complete == 0
    assert est.estimate() is None


def test_a_period_is_complete_with_its_last_sample():
    t, hw, ch = clean_pair(1.0, -90.0, 0.2, 0.2)   # exactly 20 samples
    est = make_estimator("default")
    est.feed(t, hw, ch, 0.2)
    assert est.periods_complete == 1
    assert est.estimate().periods_used == 1


@pytest.mark.parametrize("kwargs, message", [
    (dict(hw=np.ones(5)), "hw has 5 samples"),
    (dict(ch=np.r_[np.ones(9), np.nan]), r"ch\[9\] is not a finite number"),
    (dict(t_s=np.r_[np.arange(5), np.arange(5)] * TS), "time does not increase"),
    (dict(period_s=np.r_[np.full(5, 0.2), np.full(5, 0.3)]), "period changed"),
    (dict(period_s=0.0), "oscillator off"),
    (dict(period_s=np.ones(3)), "period_s has 3 samples"),
])
def test_bad_samples_raise_sample_error(kwargs, message):
    args = dict(t_s=np.arange(10) * TS, hw=np.ones(10), ch=np.ones(10), period_s=0.2)
    args.update(kwargs)
    est = make_estimator("default")
    with pytest.raises(SampleError, match=message):
        est.feed(**args)


def test_time_must_increase_across_blocks_and_osc_be_consistent():
    est = make_estimator("default")
    est.feed(np.arange(10) * TS, np.ones(10), np.ones(10), 0.2, osc=np.zeros(10))
    with pytest.raises(SampleError, match="across blocks"):
        est.feed([0.05], [1.0], [1.0], 0.2, osc=[0.0])
    with pytest.raises(SampleError, match="osc must be given"):
        est.feed([0.5], [1.0], [1.0], 0.2)


@pytest.mark.parametrize("name, options, message", [
    ("fancy", {}, "unknown estimator 'fancy'"),
    ("default", {"bogus": 1}, "bogus"),
])
def test_make_estimator_rejects_unknown_names_and_options(name, options, message):
    with pytest.raises(UnknownEstimatorError, match=message):
        make_estimator(name, **options)


def test_reset_forgets_everything():
    data = sine_pair(0.5, 0.2, 200, TS, snr_db=20.0)
    est = make_estimator("default")
    est.feed(data.t_s, data.hw, data.ch, 0.2)
    est.reset()
    assert est.samples_seen == 0 and est.estimate() is None
    est.feed(data.t_s, data.hw, data.ch, 0.3)  # a new period is fine after a reset
    assert est.period_s == 0.3


def test_hw_without_sine_gives_nan_not_a_crash():
    t = np.arange(200) * TS
    point = estimate_once(t, np.full(200, 3.0), np.sin(t), 0.2)
    assert math.isnan(point.gain_db) and point.gain_db_ci is None
    assert "no component" in point.reason


def test_reported_snr_matches_the_noise():
    data = sine_pair(0.25 * np.exp(-1j), 0.5, 5000, TS, snr_db=6.0, rng=np.random.default_rng(8))
    point = estimate_once(data.t_s, data.hw, data.ch, 0.5)
    assert point.snr_hw_db == pytest.approx(6.0, abs=0.3)
    assert point.snr_ch_db == pytest.approx(6.0, abs=0.3)


def _monte_carlo(data, period_s, **options):
    gains, phases, cover_g, cover_p, methods = [], [], [], [], []
    for hw, ch in zip(data.hw, data.ch):
        point = estimate_once(data.t_s, hw, ch, period_s, **options)
        gains.append(point.gain_db)
        phases.append(point.phase_deg)
        cover_g.append(point.gain_db_ci)
        cover_p.append(point.phase_deg_ci)
        methods.append(point.ci_method)
    return np.array(gains), np.array(phases), cover_g, cover_p, methods


@pytest.mark.parametrize("snr_db, periods", [(0.0, 5), (0.0, 20), (10.0, 5)])
def test_white_noise_efficiency_and_coverage(snr_db, periods):
    """Std within the Cramer-Rao bound's 1.1 (+ Monte Carlo error), coverage near 95 %."""
    trials, period_s = 400, 0.2
    n = int(round(periods * period_s / TS))
    truth = 0.5 * np.exp(-2.6j)
    data = sine_pair(truth, period_s, n, TS, snr_db=snr_db, trials=trials,
                     rng=np.random.default_rng(int(snr_db) * 100 + periods))
    gains, phases, ci_g, ci_p, _ = _monte_carlo(data, period_s)
    bound = cramer_rao_std(n, snr_db)
    mc = 3.0 / math.sqrt(2 * trials)   # 3 sigma of a std estimated from `trials` draws
    assert np.std(gains) / bound.gain_db < 1.1 + mc
    assert np.std(phases) / bound.phase_deg < 1.1 + mc
    true_db, true_deg = 20 * math.log10(abs(truth)), math.degrees(np.angle(truth))
    assert abs(np.mean(gains) - true_db) < 4 * bound.gain_db / math.sqrt(trials)
    assert abs(np.mean(phases) - true_deg) < 4 * bound.phase_deg / math.sqrt(trials)
    for cis, true in ((ci_g, true_db), (ci_p, true_deg)):
        coverage = np.mean([ci.contains(true) for ci in cis])
        assert 0.915 <= coverage <= 0.985   # 95 % +/- 3 binomial sigma at 400 trials


LOOP = DiscreteLoop.from_continuous([1.5 * 0.5, 1.5], [0.5 * 0.2, 0.5, 0.0], TS,
                                    delay_samples=4)   # PI x first-order lag x delay


@pytest.mark.parametrize("period_s, noise", [
    (0.5, dict(measurement_noise_std=0.4)),
    (0.5, dict(process_noise_std=0.5, process_noise_tau_s=0.05)),
    (1.5, dict(process_noise_std=0.5, process_noise_tau_s=0.3)),
    (0.25, dict(process_noise_std=0.3, measurement_noise_std=0.1)),
])
def test_closed_loop_unbiased_and_covered(period_s, noise):
    """In the loop the noise of Hw and Ch is correlated (and coloured): still unbiased."""
    trials, periods = 300, 20
    n = int(round(periods * period_s / TS))
    skip = int(math.ceil(3.0 / period_s))   # the slowest closed-loop pole: tau = 0.7 s
    transient = int(round(skip * period_s / TS))
    data = simulate_closed_loop(LOOP, period_s, n + transient, trials=trials,
                                rng=np.random.default_rng(int(period_s * 100)), **noise)
    truth = LOOP.response(2 * math.pi / period_s)[0]
    est_g, est_p, ci_g, ci_p = [], [], [], []
    for hw, ch in zip(data.hw, data.ch):
        est = make_estimator("default")
        est.feed(data.t_s, hw, ch, period_s)
        point = est.estimate(first_period=skip)
        est_g.append(point.gain_db)
        est_p.append(point.phase_deg)
        ci_g.append(point.gain_db_ci)
        ci_p.append(point.phase_deg_ci)
    true_db, true_deg = 20 * math.log10(abs(truth)), math.degrees(np.angle(truth))
    se_g = np.std(est_g) / math.sqrt(trials)
    se_p = np.std(est_p) / math.sqrt(trials)
    assert abs(np.mean(est_g) - true_db) < 4 * se_g + 0.01
    assert abs(np.mean(est_p) - true_deg) < 4 * se_p + 0.05
    for cis, true in ((ci_g, true_db), (ci_p, true_deg)):
        coverage = np.mean([ci.contains(true) for ci in cis])
        assert 0.90 <= coverage <= 0.99


def _peaked_noise_pair(rng, period_s, n, coloured):
    """Hw, Ch sines with noise concentrated near the oscillator frequency (or white)."""
    from scipy import signal
    t = np.arange(n) * TS
    w = 2 * math.pi / period_s
    noise = rng.standard_normal((2, n))
    if coloured:
        b, a = signal.iirpeak(w * TS / math.pi, Q=3.0)
        noise = signal.lfilter(b, a, noise, axis=1) * 3.0
    return t, np.cos(w * t) + 0.3 * noise[0], 0.5 * np.cos(w * t + 1.0) + 0.3 * noise[1]


@pytest.mark.parametrize("periods, coloured, expected, share", [
    (30, True, "periods", 1.0),    # from 10 periods on: always the per-period scatter
    (30, False, "periods", 1.0),
    (7, True, "periods", 0.8),     # fewer: the chi-square test catches gross colouring
    (7, False, "white", 0.9),      # ... and keeps the white-noise interval otherwise
])
def test_auto_ci_method_choice(periods, coloured, expected, share):
    period_s, trials = 0.5, 40
    rng = np.random.default_rng(11)
    n = int(round(periods * period_s / TS))
    methods, widths = [], []
    for _ in range(trials):
        t, hw, ch = _peaked_noise_pair(rng, period_s, n, coloured)
        auto = estimate_once(t, hw, ch, period_s)
        white = estimate_once(t, hw, ch, period_s, ci_method="white")
        methods.append(auto.ci_method.split("/")[0])  # the gain CI's method
        widths.append(auto.gain_ci_half_width_db / white.gain_ci_half_width_db)
    assert methods.count(expected) >= share * trials
    if coloured:
        assert np.median(widths) > 1.5   # the white-noise interval is far too narrow


def test_white_noise_interval_fails_in_the_loop():
    """Why "auto" uses the per-period scatter: coloured loop noise breaks the white CI."""
    period_s, trials, skip = 0.5, 200, 6
    n = int(round((20 + skip) * period_s / TS))
    data = simulate_closed_loop(LOOP, period_s, n, trials=trials, process_noise_std=0.5,
                                process_noise_tau_s=0.05, rng=np.random.default_rng(12))
    truth = math.degrees(np.angle(LOOP.response(2 * math.pi / period_s)[0]))
    cover = {"white": 0, "periods": 0}
    for hw, ch in zip(data.hw, data.ch):
        for method in cover:
            est = make_estimator("default", ci_method=method)
            est.feed(data.t_s, hw, ch, period_s)
            cover[method] += est.estimate(skip).phase_deg_ci.contains(truth)
    assert cover["white"] / trials < 0.75
    assert cover["periods"] / trials > 0.9


def test_options_are_validated():
    with pytest.raises(ValueError, match="ci_method"):
        SineFitEstimator(ci_method="magic")
    with pytest.raises(ValueError, match="ci_level"):
        SineFitEstimator(ci_level=1.5)
