"""Tests of benchctl.report.bode_plot: the overlaid Bode plot of a sweep."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.image import imread

from benchctl.errors import InputError
from benchctl.report.bode_plot import (
    DEFAULT_SIZE_PX,
    margins_text,
    plot_bode,
    render_bode,
    status_text,
)

P_VALUES = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 2.0, 2.1)
POLES_RAD_S = (3.0, 10.0, 40.0)


def loop_response(omega_rad_s: np.ndarray, p: float, delay_s: float = 0.02,
                  k0: float = 5.2) -> tuple[np.ndarray, np.ndarray]:
    """Gain [dB] and unwrapped phase [deg] of P*k0*exp(-s*T)/prod(1 + s/p_i)."""
    s = 1j * np.asarray(omega_rad_s, dtype=float)
    response = p * k0 * np.exp(-s * delay_s) / np.prod([1 + s / pole for pole in POLES_RAD_S],
                                                       axis=0)
    phase_deg = -np.degrees(sum(np.arctan(np.imag(s) / pole) for pole in POLES_RAD_S)
                            + np.imag(s) * delay_s)
    return 20 * np.log10(np.abs(response)), phase_deg


def crossing(omega: np.ndarray, values: np.ndarray, level: float) -> float | None:
    """First omega where ``values`` crosses ``level``, log-linear; None if it does not."""
    above = values - level
    for i in np.flatnonzero(np.sign(above[:-1]) != np.sign(above[1:])):
        f = above[i] / (above[i] - above[i + 1])
        return float(np.exp(np.log(omega[i]) + f * (np.log(omega[i + 1]) - np.log(omega[i]))))
    return None


def margins_of(omega: np.ndarray, gain_db: np.ndarray, phase_deg: np.ndarray) -> dict[str, Any]:
    """Margins from a sampled response, the way the analysis defines them."""
    omega_pc = crossing(omega, phase_deg, -180.0)
    omega_gc = crossing(omega, gain_db, 0.0)
    at = lambda w, values: float(np.interp(np.log(w), np.log(omega), values))  # noqa: E731
    gm_db = None if omega_pc is None else -at(omega_pc, gain_db)
    pm_deg = None if omega_gc is None else 180.0 + at(omega_gc, phase_deg)
    return {
        "gm": None if gm_db is None else 10 ** (gm_db / 20), "gm_db": gm_db,
        "omega_pc_rad_s": omega_pc, "pm_deg": pm_deg, "omega_gc_rad_s": omega_gc,
        "modulus_margin": None,
        "gm_db_ci": None if gm_db is None else [gm_db - 0.8, gm_db + 0.8],
        "pm_deg_ci": None if pm_deg is None else [pm_deg - 3.0, pm_deg + 3.0],
    }


def synthetic_results(p_values: tuple[float, ...] = P_VALUES, n_points: int = 8,
                      delay_s: float = 0.02, seed: int = 7, truth: bool = True,
                      status: str = "completed", stop_reason: str | None = None
                      ) -> dict[str, Any]:
    """A results document of a third-order loop with delay, measured with seeded noise."""
    rng = np.random.default_rng(seed)
    omega = np.geomspace(1.2, 32.0, n_points)
    dense = np.geomspace(1.0, 40.0, 200)
    tunings = []
    for p in p_values:
        gain_db, phase_deg = loop_response(omega, p, delay_s)
        sigma_gain_db = 0.15 + 0.02 * omega
        sigma_phase_deg = 1.0 + 0.1 * omega
        gain_db = gain_db + rng.normal(0, sigma_gain_db)
        phase_deg = phase_deg + rng.normal(0, sigma_phase_deg)
        settled = rng.random(n_points) > 0.15
        points = [{
            "period_s": 2 * math.pi / w, "omega_rad_s": w, "gain": 10 ** (g / 20), "gain_db": g,
            "phase_deg": ph, "gain_db_ci": [g - 1.96 * sg, g + 1.96 * sg],
            "phase_deg_ci": [ph - 1.96 * sp, ph + 1.96 * sp], "periods_used": 10,
            "samples_used": 1000, "settled": bool(st), "t_start_s": 0.0, "t_end_s": 10.0,
        } for w, g, ph, sg, sp, st in zip(omega, gain_db, phase_deg, sigma_gain_db,
                                          sigma_phase_deg, settled)]
        tuning = {"name": f"P={p:g}", "calibration": {"P": p}, "points": points,
                  "margins": margins_of(omega, gain_db, phase_deg)}
        if truth:
            true_gain, true_phase = loop_response(dense, p, delay_s)
            tuning["truth"] = {
                "points": [{"omega_rad_s": w, "gain_db": g, "phase_deg": ph}
                           for w, g, ph in zip(dense, true_gain, true_phase)],
                "margins": margins_of(dense, true_gain, true_phase),
            }
        tunings.append(tuning)
    return {"plan": "throttle servo: P sweep (static waves 2)", "status": status,
            "stop_reason": stop_reason, "bench_time_s": 812.4,
            "calibration_initial": {"P": 1.0}, "calibration_final": {"P": 1.0},
            "tunings": tunings}


# ----------------------------------------------------------------------------- helpers


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk; fails unless the signature is PNG's."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def artists(figure: Any, gid: str) -> list[Any]:
    return figure.findobj(lambda artist: artist.get_gid() == gid)


def one(figure: Any, gid: str) -> Any:
    found = artists(figure, gid)
    assert len(found) == 1, f"{gid}: {len(found)} artists"
    return found[0]


def legend_labels(figure: Any) -> list[str]:
    return [text.get_text() for text in figure.legends[0].get_texts()]


def tuning(name: str, points: list[dict[str, Any]], margins: dict[str, Any] | None = None,
           **extra: Any) -> dict[str, Any]:
    return {"name": name, "calibration": None, "points": points, "margins": margins, **extra}


def document(*tunings: dict[str, Any], status: str = "completed",
             stop_reason: str | None = None) -> dict[str, Any]:
    return {"plan": "edge plan", "status": status, "stop_reason": stop_reason,
            "bench_time_s": None, "calibration_initial": None, "calibration_final": None,
            "tunings": list(tunings)}


def point(omega_rad_s: float, gain_db: float | None, phase_deg: float | None,
          **extra: Any) -> dict[str, Any]:
    return {"omega_rad_s": omega_rad_s, "gain_db": gain_db, "phase_deg": phase_deg,
            "gain_db_ci": None, "phase_deg_ci": None, "settled": True, **extra}


# ----------------------------------------------------------------------------- the image


def test_realistic_sweep_writes_a_png_of_the_set_size(tmp_path: Path) -> None:
    path = plot_bode(synthetic_results(), tmp_path / "bode.png")
    assert path == tmp_path / "bode.png"
    assert png_size(path) == DEFAULT_SIZE_PX
    pixels = imread(path)
    assert pixels.shape[:2] == (DEFAULT_SIZE_PX[1], DEFAULT_SIZE_PX[0])
    assert pixels.std() > 0.05  # something was drawn, not a blank canvas
    assert list(tmp_path.iterdir()) == [path]  # no temp file left behind


@pytest.mark.parametrize(("suffix", "magic", "size_px"), [
    (".png", b"\x89PNG", (800, 600)),
    (".PNG", b"\x89PNG", (640, 480)),
    (".svg", b"<?xml", DEFAULT_SIZE_PX),
    (".pdf", b"%PDF", DEFAULT_SIZE_PX),
])
def test_the_suffix_chooses_the_format(tmp_path: Path, suffix: str, magic: bytes,
                                       size_px: tuple[int, int]) -> None:
    path = plot_bode(synthetic_results(p_values=(1.0,)), tmp_path / f"bode{suffix}",
                     size_px=size_px)
    assert path.read_bytes().startswith(magic)
    if magic == b"\x89PNG":
        assert png_size(path) == size_px


@pytest.mark.parametrize(("name", "results"), [
    ("no tunings", document()),
    ("a tuning with 0 points", document(tuning("P=1", []))),
    ("a single point", document(tuning("P=1", [point(5.0, -3.0, -120.0)]))),
    ("null margins and CIs", document(tuning("P=1", [point(2.0, 3.0, -90.0),
                                                      point(8.0, -6.0, -200.0)]))),
    ("margins all null fields", document(tuning("P=1", [point(2.0, 3.0, -90.0)],
                                                dict.fromkeys(("gm_db", "pm_deg"))))),
    ("unwrapped phase below -360", synthetic_results(p_values=(0.5, 1.9), delay_s=0.15)),
    ("failed points with a reason", document(tuning("P=1", [
        point(2.0, None, None, reason="did not settle"), point(4.0, 1.0, -150.0),
        point(8.0, -4.0, None), {"omega_rad_s": None, "reason": "timeout"}]))),
    ("every tuning empty, stopped early", document(
        tuning("P=1", []), tuning("P=2", []), status="stopped_early", stop_reason="watchdog")),
    ("more tunings than colours", synthetic_results(p_values=tuple(np.linspace(0.2, 2, 12)),
                                                    n_points=3, truth=False)),
])
def test_edge_cases_still_give_a_valid_png(tmp_path: Path, name: str,
                                           results: dict[str, Any]) -> None:
    path = plot_bode(results, tmp_path / "bode.png", size_px=(700, 500))
    assert png_size(path) == (700, 500), name
    assert len(legend_labels(render_bode(results))) == len(results["tunings"])


def test_plotting_uses_no_pyplot(tmp_path: Path) -> None:
    script = (
        "import sys\n"
        "from benchctl.report.bode_plot import plot_bode\n"
        f"plot_bode({{'status': 'running', 'tunings': []}}, {str(tmp_path / 'b.png')!r})\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot was imported'\n"
    )
    completed = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                               check=False)
    assert completed.returncode == 0, completed.stderr
    assert png_size(tmp_path / "b.png") == DEFAULT_SIZE_PX


# ----------------------------------------------------------------------------- the content


def test_every_tuning_has_a_curve_on_log_axes_and_a_legend_entry() -> None:
    results = synthetic_results()
    figure = render_bode(results)
    ax_gain, ax_phase = figure.axes
    assert ax_gain.get_xscale() == ax_phase.get_xscale() == "log"
    assert "dB" in ax_gain.get_ylabel() and "deg" in ax_phase.get_ylabel()
    assert "rad/s" in ax_phase.get_xlabel()
    for entry, label in zip(results["tunings"], legend_labels(figure)):
        assert label == f"{entry['name']}: {margins_text(entry['margins'])}"
        curve = one(figure, f"gain:{entry['name']}")
        assert np.all(np.diff(curve.get_xdata()) > 0)  # joined in order of omega
        assert len(curve.get_xdata()) == 8
        assert one(figure, f"truth-gain:{entry['name']}").get_linestyle() == "--"
        assert artists(figure, f"phase-ci:{entry['name']}")


def test_unsettled_points_are_hollow_and_settled_ones_filled() -> None:
    points = [point(2.0, 1.0, -100.0), point(4.0, 0.0, -150.0, settled=False),
              point(8.0, -5.0, -190.0, settled=None)]
    figure = render_bode(document(tuning("P=1", points)))
    settled = one(figure, "gain-settled:P=1")
    hollow = one(figure, "gain-unsettled:P=1")
    assert list(hollow.get_xdata()) == [4.0]
    assert list(settled.get_xdata()) == [2.0, 8.0]  # unknown counts as settled
    assert hollow.get_markerfacecolor() == "white"
    assert settled.get_markerfacecolor() == settled.get_color()


def test_error_bars_span_the_confidence_interval() -> None:
    p = point(5.0, -2.0, -120.0, gain_db_ci=[-3.0, -0.5], phase_deg_ci=[-125.0, -110.0])
    figure = render_bode(document(tuning("P=1", [p])))
    (segment,) = one(figure, "gain-ci:P=1").get_segments()
    assert segment[:, 1].tolist() == pytest.approx([-3.0, -0.5])
    (segment,) = one(figure, "phase-ci:P=1").get_segments()
    assert segment[:, 1].tolist() == pytest.approx([-125.0, -110.0])


@pytest.mark.parametrize(("phase_deg", "pm_deg", "expected_deg"), [
    ((-90.0, -200.0), 40.0, (-140.0, -180.0)),     # usual case
    ((-400.0, -520.0), 40.0, (-500.0, -540.0)),    # unwrapped: refers to the -540 line
    ((-90.0, -120.0), -30.0, (-210.0, -180.0)),    # omega_gc outside the points
])
def test_margin_segments_end_on_the_reference_lines(
    phase_deg: tuple[float, float], pm_deg: float, expected_deg: tuple[float, float]
) -> None:
    points = [point(2.0, 6.0, phase_deg[0]), point(8.0, -6.0, phase_deg[1])]
    margins = {"gm_db": 4.5, "omega_pc_rad_s": 6.0, "pm_deg": pm_deg,
               "omega_gc_rad_s": 4.0 if pm_deg > 0 else 20.0}
    figure = render_bode(document(tuning("P=1", points, margins)))
    gm = one(figure, "gm:P=1")
    assert list(gm.get_xdata()) == [6.0, 6.0]
    assert list(gm.get_ydata()) == pytest.approx([-4.5, 0.0])
    pm = one(figure, "pm:P=1")
    assert list(pm.get_xdata()) == [margins["omega_gc_rad_s"]] * 2
    assert list(pm.get_ydata()) == pytest.approx(list(expected_deg))


def test_null_margins_draw_no_segments() -> None:
    margins = {"gm_db": None, "omega_pc_rad_s": 5.0, "pm_deg": 50.0, "omega_gc_rad_s": None}
    figure = render_bode(document(tuning("P=1", [point(2.0, 1.0, -90.0)], margins)))
    assert artists(figure, "gm:P=1") == [] and artists(figure, "pm:P=1") == []


def test_reference_lines_repeat_every_360_deg_for_unwrapped_phase() -> None:
    figure = render_bode(synthetic_results(p_values=(1.0,), delay_s=0.15))
    assert one(figure, "reference:0dB").get_ydata()[0] == 0.0
    assert one(figure, "reference:-180deg").get_ydata()[0] == -180.0
    assert artists(figure, "reference:-540deg")
    assert min(one(figure, "phase:P=1").get_ydata()) < -360.0


@pytest.mark.parametrize(("truth", "key_labels"), [
    (True, ["measured (settled) ± CI", "not settled", "truth, linearised (dry run)", "GM / PM"]),
    (False, ["measured (settled) ± CI", "not settled", "GM / PM"]),
])
def test_the_key_explains_the_symbols_drawn(truth: bool, key_labels: list[str]) -> None:
    figure = render_bode(synthetic_results(p_values=(1.0,), truth=truth))
    assert [text.get_text() for text in figure.legends[1].get_texts()] == key_labels


def test_the_describing_function_truth_is_dotted_and_labelled_with_its_amplitude() -> None:
    truth = {"points": [point(w, 0.0, -90.0) for w in (1.0, 2.0, 4.0)],
             "describing_function": {"amplitude": 1.5, "points": [point(w, -0.5, -95.0) for w in (1.0, 2.0, 4.0)]}}
    entry = tuning("P=1", [point(1.0, 0.0, -90.0), point(4.0, 0.0, -90.0)], truth=truth)
    figure = render_bode(document(entry))
    assert one(figure, "truth-gain:P=1").get_linestyle() == "--"
    dotted = one(figure, "truth-df-gain:P=1")
    assert dotted.get_linestyle() == ":" and list(dotted.get_ydata()) == [-0.5, -0.5, -0.5]
    assert list(one(figure, "truth-df-phase:P=1").get_ydata()) == [-95.0, -95.0, -95.0]
    labels = [text.get_text() for text in figure.legends[1].get_texts()]
    assert labels[2:4] == ["truth, linearised (dry run)", "truth, describing function at A = 1.5"]


def test_truth_outside_the_measured_range_is_cut() -> None:
    truth = {"points": [point(w, 0.0, -90.0) for w in (0.01, 1.0, 2.0, 4.0, 1000.0)]}
    entry = tuning("P=1", [point(1.0, 0.0, -90.0), point(4.0, 0.0, -90.0)], truth=truth)
    line = one(render_bode(document(entry)), "truth-gain:P=1")
    assert list(line.get_xdata()) == [1.0, 2.0, 4.0]


@pytest.mark.parametrize(("results", "title", "heading", "status_fragment"), [
    (document(status="completed"), None, "edge plan", "completed"),
    (document(status="running"), "My title", "My title", "running (incomplete)"),
    (document(status="stopped_early", stop_reason="GM 2.1 dB < 3 dB"), None, "edge plan",
     "stopped early: GM 2.1 dB < 3 dB"),
    (document(status="failed", stop_reason="ECU timeout"), None, "edge plan",
     "failed: ECU timeout"),
    ({"status": "completed", "tunings": []}, None, "benchctl sweep", "completed"),
])
def test_title_names_the_plan_and_the_status(results: dict[str, Any], title: str | None,
                                             heading: str, status_fragment: str) -> None:
    figure = render_bode(results, title=title)
    assert figure.get_suptitle() == heading
    assert status_fragment in figure.axes[0].get_title(loc="left")


@pytest.mark.parametrize(("margins", "expected"), [
    ({"gm_db": 13.64, "pm_deg": 77.21}, "GM 13.6 dB / PM 77 deg"),
    ({"gm_db": -3.55, "pm_deg": -40.4}, "GM -3.5 dB / PM -40 deg"),
    ({"gm_db": None, "pm_deg": 83.77}, "GM n/a / PM 84 deg"),
    ({}, "GM n/a / PM n/a"),
    (None, "GM n/a / PM n/a"),
])
def test_margins_text(margins: dict[str, Any] | None, expected: str) -> None:
    assert margins_text(margins) == expected


@pytest.mark.parametrize(("results", "expected"), [
    ({"status": "completed", "stop_reason": None, "bench_time_s": 812.4},
     "completed | bench time 812 s"),
    ({"status": "stopped_early", "stop_reason": "PM 12 deg < 30 deg"},
     "stopped early: PM 12 deg < 30 deg"),
    ({"status": "running"}, "running (incomplete)"),
])
def test_status_text(results: dict[str, Any], expected: str) -> None:
    assert status_text(results) == expected


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(("results", "key"), [
    ({"status": "completed"}, "tunings"),
    ({"status": "done", "tunings": []}, "status"),
    (document(tuning("P=1", [point(1.0, "high", -90.0)])), "tunings[0].points[0].gain_db"),
])
def test_a_malformed_document_is_an_input_error(tmp_path: Path, results: dict[str, Any],
                                                key: str) -> None:
    with pytest.raises(InputError) as caught:
        plot_bode(results, tmp_path / "bode.png")
    assert caught.value.key == key
    assert not (tmp_path / "bode.png").exists()


def test_an_unknown_suffix_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="bode.jpeg"):
        plot_bode(document(), tmp_path / "bode.jpeg")
    assert list(tmp_path.iterdir()) == []
