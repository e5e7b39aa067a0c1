"""Tests of benchctl.estimation.margins against python-control and hand-made cases."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import control as ct
import numpy as np
import pytest

from benchctl.errors import EstimationError
from benchctl.estimation import (
    Interval,
    PointEstimate,
    compute_margins,
    frequency_response,
    response_curve,
    unwrap_points,
)

EXAMPLE_TRUTH = Path(__file__).resolve().parents[1] / "examples" / "recordings" / \
    "closed_loop_pi.truth.json"


def point(omega, gain_db, phase_deg, ci_gain_db=0.0, ci_phase_deg=0.0):
    """A PointEstimate with a symmetric CI (phase wrapped as an estimator gives it)."""
    wrapped = math.remainder(phase_deg, 360.0)
    if wrapped == -180.0:
        wrapped = 180.0
    return PointEstimate(
        period_s=2 * math.pi / omega, omega_rad_s=omega, gain=10 ** (gain_db / 20),
        gain_db=gain_db, phase_deg=wrapped,
        gain_db_ci=Interval(gain_db - ci_gain_db, gain_db + ci_gain_db),
        phase_deg_ci=Interval(wrapped - ci_phase_deg, wrapped + ci_phase_deg),
        periods_used=10, samples_used=200, settled=True, t_start_s=0.0, t_end_s=1.0)


def points_of(response, omega, **ci):
    h = np.array([response(w) for w in omega])
    return [point(w, 20 * math.log10(abs(v)), math.degrees(np.angle(v)), **ci)
            for w, v in zip(omega, h)]


S = ct.tf("s")
TF_LOOPS = {
    "integrator, unstable": 4 / (S * (S + 1) * (0.5 * S + 1)),
    "integrator, stable": 0.8 / (S * (S + 1) * (0.5 * S + 1)),
    "conditionally stable": 30 * (S + 0.5) ** 2 / (S ** 3 * (S / 20 + 1) * (S / 40 + 1)),
    "PI and lag, no -180": 2 * (1 + 1 / (0.5 * S)) / ((0.2 * S + 1) * (0.05 * S + 1)),
    "double integrator with lead": 3 * (S + 1) / (S ** 2 * (0.1 * S + 1) * (0.02 * S + 1)),
}


def _reference(sys):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ct.stability_margins(sys), ct.stability_margins(sys, returnall=True)


@pytest.mark.parametrize("name", list(TF_LOOPS))
def test_margins_equal_python_control_on_a_dense_response(name):
    sys = TF_LOOPS[name]
    omega = np.geomspace(0.02, 2000.0, 2500)
    margins = compute_margins(points_of(lambda w: complex(sys(1j * w)), omega))
    (gm, pm, sm, wpc, wgc, wms), everything = _reference(sys)
    if math.isinf(gm):
        assert margins.gm is None and not margins.gm_bracketed
        assert any("gain margin not bracketed" in n for n in margins.notes)
    else:
        assert margins.gm_bracketed
        assert margins.gm == pytest.approx(gm, rel=1e-4)
        assert margins.gm_db == pytest.approx(20 * math.log10(gm), abs=1e-3)
        assert margins.omega_pc_rad_s == pytest.approx(wpc, rel=1e-4)
        all_wpc = sorted(everything[3])
        assert [c.omega_rad_s for c in margins.phase_crossings] == pytest.approx(all_wpc,
                                                                                 rel=1e-4)
    assert margins.pm_bracketed
    assert margins.pm_deg == pytest.approx(pm, abs=1e-3)
    assert margins.omega_gc_rad_s == pytest.approx(wgc, rel=1e-4)
    assert margins.modulus_margin == pytest.approx(sm, rel=1e-4)
    assert margins.omega_mm_rad_s == pytest.approx(wms, rel=1e-2)


DELAY_LOOPS = {
    "lag and delay": lambda s: 5 * np.exp(-0.1 * s) / ((s + 1) * (0.2 * s + 1)),
    "integrator and delay": lambda s: 2 * np.exp(-0.05 * s) / (s * (0.1 * s + 1)),
}


@pytest.mark.parametrize("name", list(DELAY_LOOPS))
@pytest.mark.parametrize("n_points, w_lo, w_hi", [(3000, 0.1, 300.0), (14, 0.5, 40.0)])
def test_margins_with_delay_equal_python_control_on_the_same_frd(name, n_points, w_lo, w_hi):
    """Same frequency response data; python-control interpolates with a spline, we
    log-linearly: on a coarse grid the difference is the interpolation's."""
    loop = DELAY_LOOPS[name]
    omega = np.geomspace(w_lo, w_hi, n_points)
    h = loop(1j * omega)
    margins = compute_margins(points_of(lambda w: loop(1j * w), omega))
    (gm, pm, sm, wpc, wgc, wms), _ = _reference(ct.frd(h, omega))
    dense = n_points > 100
    assert margins.gm == pytest.approx(gm, rel=1e-4 if dense else 0.03)
    assert margins.omega_pc_rad_s == pytest.approx(wpc, rel=1e-4 if dense else 0.03)
    assert margins.pm_deg == pytest.approx(pm, abs=1e-3 if dense else 1.5)
    assert margins.omega_gc_rad_s == pytest.approx(wgc, rel=1e-4 if dense else 0.03)
    assert margins.modulus_margin == pytest.approx(sm, rel=1e-4 if dense else 0.03)
    if dense:   # the delay makes -180, -540, ... crossings
        assert [c.phase_deg for c in margins.phase_crossings][:2] == [-180.0, -540.0]


def test_the_smallest_margin_is_reported():
    sys = TF_LOOPS["conditionally stable"]
    omega = np.geomspace(0.02, 2000.0, 2500)
    margins = compute_margins(points_of(lambda w: complex(sys(1j * w)), omega))
    gms = [c.gm_db for c in margins.phase_crossings]
    assert len(gms) == 2 and gms[0] < -30 and 0 < gms[1] < 10
    assert margins.gm_db == pytest.approx(gms[1])


def test_crossings_outside_the_range_are_not_extrapolated():
    sys = TF_LOOPS["integrator, stable"]
    omega = np.geomspace(0.05, 0.8, 12)   # phase crossing at 1.41, gain crossing at 0.6
    margins = compute_margins(points_of(lambda w: complex(sys(1j * w)), omega))
    assert margins.gm is None and margins.gm_db is None and margins.omega_pc_rad_s is None
    assert not margins.gm_bracketed and margins.gm_db_ci is None
    assert margins.pm_bracketed
    assert margins.omega_range_rad_s == pytest.approx((0.05, 0.8))
    high = compute_margins(points_of(lambda w: complex(sys(1j * w)), np.geomspace(2, 20, 8)))
    assert not high.pm_bracketed and high.pm_deg is None
    assert any("no 0 dB crossing" in n for n in high.notes)


def test_unwrapping_rules():
    true_phase = [-100.0, -170.0, -200.0, -260.0, -300.0, -400.0]
    pts = [point(w, 0.0, p, ci_phase_deg=2.0) for w, p in zip([1, 2, 3, 4, 5, 6], true_phase)]
    shuffled = [pts[i] for i in (3, 0, 5, 1, 4, 2)]
    unwrapped = unwrap_points(shuffled)
    assert [p.omega_rad_s for p in unwrapped] == [1, 2, 3, 4, 5, 6]
    assert [p.phase_deg for p in unwrapped] == pytest.approx(true_phase)
    assert [p.phase_deg_ci.lo for p in unwrapped] == pytest.approx(np.array(true_phase) - 2)
    assert pts[2].phase_deg == pytest.approx(160.0)  # the estimator's wrapped value
    # the lowest point's phase goes into (-270, 90]
    for given, expected in ((120.0, -240.0), (90.0, 90.0), (-270.0, 90.0), (-269.0, -269.0)):
        assert unwrap_points([point(1.0, 0.0, given)])[0].phase_deg == pytest.approx(expected)


def test_gain_margin_interval_on_a_point():
    """phase = -90 - 90 log10(w) +/- 5 deg, gain = -10 log10(w) +/- 1 dB: the crossing is
    the point at 10 rad/s, and a phase error of 5 deg moves it by 5/90 decade, where the
    gain differs by 10 * 5/90 dB; the two errors are independent."""
    omega = [1.0, 10.0, 100.0]
    pts = [point(w, -10 * math.log10(w), -90 - 90 * math.log10(w), 1.0, 5.0) for w in omega]
    margins = compute_margins(pts)
    assert margins.gm_db == pytest.approx(10.0)
    assert margins.omega_pc_rad_s == pytest.approx(10.0)
    half = math.hypot(1.0, 10 * 5 / 90)
    assert margins.gm_db_ci.lo == pytest.approx(10 - half)
    assert margins.gm_db_ci.hi == pytest.approx(10 + half)
    assert half < 1 + 10 * 5 / 90  # narrower than the pointwise band's range
    wide = compute_margins([point(w, -10 * math.log10(w), -90 - 90 * math.log10(w), 1.0, 100.0)
                            for w in omega])
    assert wide.gm_db_ci is None  # the band reaches the end of the range: unbounded


def test_phase_margin_interval_on_a_point():
    omega = [1.0, 10.0, 100.0]
    pts = [point(w, 20 - 20 * math.log10(w), -120 - 30 * math.log10(w), 2.0, 3.0)
           for w in omega]
    margins = compute_margins(pts)
    assert margins.omega_gc_rad_s == pytest.approx(10.0)
    assert margins.pm_deg == pytest.approx(30.0)
    half = math.hypot(3.0, 30 / 20 * 2.0)  # 2 dB of gain moves the crossing 0.1 decade: 3 deg
    assert margins.pm_deg_ci.lo == pytest.approx(30 - half)
    assert margins.pm_deg_ci.hi == pytest.approx(30 + half)


def test_margin_interval_between_two_points_combines_their_errors():
    """A crossing a quarter of the way along a segment: the near point weighs 3/4, the
    far one 1/4, each with its gain error and its phase error times the slope ratio."""
    omega = [1.0, 4.0, 5.0, 32.0]
    phases = [-150.0, -170.0, -210.0, -250.0]  # -180 a quarter of the way from 4 to 5 rad/s
    gains = [-2.0, -6.0, -14.0, -20.0]
    cis = [(0.2, 1.0), (0.3, 2.0), (0.5, 1.0), (0.2, 1.0)]
    pts = [point(w, g, p, cg, cp) for w, g, p, (cg, cp) in zip(omega, gains, phases, cis)]
    margins = compute_margins(pts)
    assert margins.omega_pc_rad_s == pytest.approx(4.0 * 1.25 ** 0.25)
    assert margins.gm_db == pytest.approx(8.0)
    ratio = 8.0 / 40.0  # dB per deg along the segment
    var = (0.75 ** 2 * (0.3 ** 2 + (ratio * 2.0) ** 2)
           + 0.25 ** 2 * (0.5 ** 2 + (ratio * 1.0) ** 2))
    assert margins.gm_db_ci.hi - margins.gm_db == pytest.approx(math.sqrt(var))
    assert margins.gm_db - margins.gm_db_ci.lo == pytest.approx(math.sqrt(var))


def test_a_shallow_crossing_keeps_the_pointwise_interval():
    """The phase band holds -180 deg over three segments: the margin's interval is the
    gain band's range over them, not a first-order one."""
    omega = [1.0, 2.0, 3.0, 4.0, 5.0, 8.0]
    phases = [-150.0, -175.0, -179.0, -181.0, -185.0, -220.0]
    gains = [-5.0, -6.0, -7.0, -8.0, -9.0, -12.0]
    pts = [point(w, g, p, 0.5, 6.0) for w, g, p in zip(omega, gains, phases)]
    margins = compute_margins(pts)
    assert margins.gm_db == pytest.approx(7.5)
    # the band (+/-6 deg) holds -180 from 1.94 to 5.07 rad/s (phase -174 to -186), over
    # four segments
    lo_u = (24 / 25) * math.log(2.0)  # where the phase is -174
    hi_u = math.log(5.0) + (1 / 35) * math.log(8 / 5)  # where it is -186
    gain_at = lambda u: float(np.interp(u, np.log(omega), gains))  # noqa: E731
    assert margins.gm_db_ci.lo == pytest.approx(-gain_at(lo_u) - 0.5)
    assert margins.gm_db_ci.hi == pytest.approx(-gain_at(hi_u) + 0.5)


def test_no_bounds_without_cis():
    pts = [point(w, 20 - 20 * math.log10(w), -90 - 90 * math.log10(w)) for w in (1, 10, 100)]
    pts[1] = PointEstimate(**{**pts[1].__dict__, "gain_db_ci": None})
    margins = compute_margins(pts)
    assert margins.pm_deg is not None and margins.pm_deg_ci is None
    assert margins.gm_db_ci is None


def test_points_at_the_same_frequency_are_merged():
    pts = [point(2.0, -3.0, -100.0, 1.0, 2.0), point(2.0, -6.0, -110.0, 2.0, 4.0),
           point(1.0, 0.0, -90.0, 1.0, 1.0)]
    fr = frequency_response(pts)
    assert fr.omega_rad_s.tolist() == [1.0, 2.0]
    assert fr.gain_db[1] == pytest.approx((-3.0 / 1 + -6.0 / 4) / (1 + 1 / 4))
    assert fr.phase_deg[1] == pytest.approx((-100.0 / 4 + -110.0 / 16) / (1 / 4 + 1 / 16))
    assert fr.gain_db_hi[1] - fr.gain_db[1] == pytest.approx(1 / math.sqrt(1 + 1 / 4))


def test_degenerate_inputs():
    with pytest.raises(EstimationError, match="no measured point"):
        compute_margins([])
    nan_point = PointEstimate(**{**point(1.0, 0.0, -90.0).__dict__, "gain_db": math.nan})
    with pytest.raises(EstimationError):
        compute_margins([nan_point])
    single = compute_margins([point(3.0, -2.0, -150.0)])
    assert not single.gm_bracketed and not single.pm_bracketed
    lone = 10 ** (-2 / 20) * np.exp(1j * np.radians(-150.0))
    assert single.modulus_margin == pytest.approx(abs(1 + lone))


def test_response_curve_is_log_linear_through_the_points():
    pts = [point(1.0, 0.0, -90.0, 0.5, 2.0), point(100.0, -40.0, -180.0, 1.0, 4.0)]
    curve = response_curve(pts, points_per_decade=10)
    assert curve.omega_rad_s[0] == pytest.approx(1.0) and curve.omega_rad_s[-1] == \
        pytest.approx(100.0)
    mid = int(np.argmin(np.abs(curve.omega_rad_s - 10.0)))
    assert curve.omega_rad_s[mid] == pytest.approx(10.0)
    assert curve.gain_db[mid] == pytest.approx(-20.0)
    assert curve.phase_deg[mid] == pytest.approx(-135.0)
    assert curve.gain_db_hi[mid] == pytest.approx(-19.25)
    assert curve.omega_rad_s.size == 21


def test_example_truth_agrees_with_python_control():
    """The shipped example's exact margins, cross-checked on its discrete loop."""
    import sys
    sys.path.insert(0, str(EXAMPLE_TRUTH.parents[1]))
    try:
        import make_example_recording as example
    finally:
        sys.path.pop(0)
    b, a = example.loop_polynomials()
    n = max(a.size, b.size)
    loop = ct.tf(np.pad(b, (0, n - b.size)), np.pad(a, (0, n - a.size)), example.TS_S)
    (gm, pm, sm, wpc, wgc, _), _ = _reference(loop)
    truth = json.loads(EXAMPLE_TRUTH.read_text())["margins"]
    assert truth["gm"] == pytest.approx(gm, rel=1e-4)
    assert truth["pm_deg"] == pytest.approx(pm, abs=1e-3)
    assert truth["omega_pc_rad_s"] == pytest.approx(wpc, rel=1e-4)
    assert truth["omega_gc_rad_s"] == pytest.approx(wgc, rel=1e-4)
    assert truth["modulus_margin"] == pytest.approx(sm, rel=1e-4)


@pytest.mark.parametrize("omegas, gaps", [
    ([1.0, 2.0, 4.0, 8.0], 0),          # octave steps: no note
    ([1.26, 1.57, 12.6, 15.7], 1),      # the thesis's 4 s -> 0.5 s jump: 3 octaves
    ([1.0, 3.0, 9.0], 2),
])
def test_wide_gaps_between_points_are_noted(omegas, gaps):
    pts = [point(w, -6.0 - i, -100.0 - 30.0 * i) for i, w in enumerate(omegas)]
    notes = [n for n in compute_margins(pts).notes if "octaves apart" in n]
    assert len(notes) == gaps


# -- margins only from measured brackets (issue 11) -----------------------------------

def _phase_ramp(omegas, gain_of, phase_of):
    return [point(w, gain_of(w), phase_of(w)) for w in omegas]


@pytest.mark.parametrize("omegas, measured", [
    ([4.0, 5.0, 6.0, 7.0], True),        # the crossing at 5.5 between 5 and 6: 0.26 octave
    ([4.0, 5.5 * 2 ** -0.25, 5.5 * 2 ** 0.25, 7.0], True),   # exactly 0.5 octave
    ([2.0, 4.0, 8.0, 12.0], False),      # between 4 and 8: 1 octave
    ([1.26, 1.57, 12.6, 15.7], False),   # the thesis's 4 s -> 0.5 s jump
])
def test_gain_margin_is_measured_only_across_a_narrow_bracket(omegas, measured):
    """-180 deg at 5.5 rad/s; the gain margin there is 10 dB on the straight line."""
    def phase(w):
        return -180.0 - 30.0 * math.log2(w / 5.5)

    def gain(w):
        return -10.0 - 3.0 * math.log2(w / 5.5)

    m = compute_margins(_phase_ramp(omegas, gain, phase))
    assert m.gm_bracketed
    assert m.gm_db_interpolated == pytest.approx(-gain(m.omega_pc_rad_s), abs=1e-6)
    if measured:
        assert m.gm_bracket_octaves <= 0.5 + 1e-12
        assert m.gm_db == pytest.approx(m.gm_db_interpolated) and m.gm is not None
    else:
        assert m.gm_bracket_octaves > 0.5
        assert m.gm_db is None and m.gm is None and m.gm_db_ci is None
        assert any("gain margin not measured" in n for n in m.notes)


def test_a_wide_smallest_margin_is_not_replaced_by_a_narrow_larger_one():
    """Two -180 deg crossings: the one with the smaller margin is bracketed 1 octave wide;
    the narrow one (larger margin) must not be reported in its place."""
    pts = [point(2.0, -5.0, -170.0), point(4.0, -6.0, -190.0),          # GM ~5.5, 1 octave
           point(10.0, -20.0, -175.0), point(11.0, -20.0, -185.0)]      # GM 20, narrow
    m = compute_margins(pts)
    assert m.gm_db is None
    assert m.gm_db_interpolated == pytest.approx(5.5, abs=0.1)


def test_phase_margin_across_a_wide_bracket_is_not_measured():
    pts = [point(0.5, 10.0, -120.0), point(2.0, -10.0, -130.0), point(2.5, -12.0, -140.0)]
    m = compute_margins(pts)
    assert m.pm_bracketed and m.pm_deg is None and m.pm_deg_ci is None
    assert m.pm_deg_interpolated == pytest.approx(55.0, abs=0.01)
    assert m.pm_bracket_octaves == pytest.approx(2.0)
