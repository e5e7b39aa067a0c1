"""The report in a real browser: headless Chromium, driven over CDP (tests/browser_support.py).

The page must load with no console error, no uncaught exception and no request beyond
the file itself and its inlined data: images; its tables must render with their row
counts; both plotly figures must be drawn (their SVG holding the data, their pixels not
blank). A screenshot is saved (to ``$BENCHCTL_SCREENSHOT_DIR`` when set, else the
test's temporary directory).

When no Chromium can be started, the test FAILS in CI (``CI`` set, as ``.ci/run`` runs,
which installs Debian's ``chromium`` first) or when ``BENCHCTL_REQUIRE_BROWSER`` is set,
with the reason and the install line: a CI without a browser never passes without
opening the report. On a developer's machine without Chromium (the README's test command
on a fresh machine with only Python and pip) it is skipped with that same reason, shown in
pytest's summary.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from browser_support import Browser, BrowserUnavailable
from matplotlib.image import imread
from report_support import copy_sweep

from benchctl.report.figures import COLOURS
from benchctl.report.html import write_report


@pytest.fixture
def browser():
    try:
        instance = Browser(width=1400, height=1000)
    except BrowserUnavailable as exc:
        reason = f"no browser for the report test: {exc}"
        if os.environ.get("CI") or os.environ.get("BENCHCTL_REQUIRE_BROWSER"):
            pytest.fail(reason, pytrace=False)
        pytest.skip(reason)
    with instance:
        yield instance


def screenshot_dir(tmp_path: Path) -> Path:
    directory = Path(os.environ.get("BENCHCTL_SCREENSHOT_DIR") or tmp_path)
    directory.mkdir(parents=True, exist_ok=True)
    return directory


def plot_box(browser: Browser, plot_id: str) -> dict[str, float]:
    box = browser.evaluate(
        f"(() => {{ const r = document.querySelector('#{plot_id} .js-plotly-plot')"
        ".getBoundingClientRect(); return {x: r.left + window.scrollX, y: r.top + "
        "window.scrollY, width: r.width, height: r.height}; })()")
    assert box["width"] > 300 and box["height"] > 300, box
    return box


def colour_pixels(png: Path, colour: str, tolerance: float = 0.12) -> int:
    """Pixels within ``tolerance`` (per channel, 0..1) of the ``#rrggbb`` colour."""
    pixels = imread(png)[..., :3]
    rgb = np.array([int(colour[i:i + 2], 16) / 255.0 for i in (1, 3, 5)])
    return int(np.sum(np.all(np.abs(pixels - rgb) < tolerance, axis=-1)))


def ink_fraction(png: Path) -> float:
    """Share of pixels that are not (near) white."""
    pixels = imread(png)[..., :3]
    return float(np.mean(np.any(pixels < 0.92, axis=-1)))


def test_report_renders_in_chromium(short_sweep_dir, tmp_path, browser):
    report = write_report([short_sweep_dir], tmp_path / "report.html")
    doc = json.loads((short_sweep_dir / "results.json").read_text())
    browser.open(report.as_uri())
    browser.wait_for("document.querySelectorAll('.plot[data-rendered=\"1\"]').length === 2")

    assert browser.log.errors == []
    foreign = [url for url in browser.log.requests
               if url != report.as_uri() and not url.startswith("data:")]
    assert foreign == [], "the report fetched something: it must open without network"

    rows = browser.evaluate(
        "Array.from(document.querySelectorAll('table')).map(t => [t.className,"
        " t.tBodies[0].rows.length])")
    counts: dict[str, list[int]] = {}
    for css, n in rows:
        counts.setdefault(css, []).append(n)
    assert counts["margins"] == [len(doc["tunings"])]
    assert counts["points"] == [len(t["points"]) for t in doc["tunings"]]
    assert counts["events"][0] > 10
    shown = browser.evaluate("document.querySelector('table.margins span[data-key="
                             "\"0:tunings[0].margins.gm_db\"]').innerText")
    assert shown == f"{doc['tunings'][0]['margins']['gm_db']:.2f}"

    for plot_id, min_traces in (("bode", 4 * len(doc["tunings"])),
                                ("nyquist", 2 + len(doc["tunings"]))):
        traces = browser.evaluate(f"document.querySelectorAll('#{plot_id} .scatterlayer "
                                  "g.trace').length")
        assert traces >= min_traces, plot_id
        points = browser.evaluate(f"document.querySelectorAll('#{plot_id} .scatterlayer "
                                  "path.point').length")
        assert points >= sum(len(t["points"]) for t in doc["tunings"]), plot_id
        hidden = browser.evaluate(f"getComputedStyle(document.querySelector('#{plot_id} "
                                  "img.fallback')).display")
        assert hidden == "none"  # drawn, so the static image steps aside
        image = browser.screenshot(tmp_path / f"{plot_id}.png", clip=plot_box(browser, plot_id))
        for t, _ in enumerate(doc["tunings"]):  # every tuning's colour is on the plot
            drawn = colour_pixels(image, COLOURS[t])
            assert drawn > 300, f"{plot_id}: tuning {t} is not drawn ({drawn} pixels)"

    # the time traces: one SVG per point, drawn once the details are opened
    browser.evaluate("document.querySelectorAll('details').forEach(d => d.open = true)")
    lines = browser.evaluate("Array.from(document.querySelectorAll('svg.trace polyline'))"
                             ".filter(p => p.getBBox().width > 100).length")
    assert lines == 3 * sum(len(t["points"]) for t in doc["tunings"])

    shot = browser.screenshot(screenshot_dir(tmp_path) / "report.png", full_page=True)
    assert shot.stat().st_size > 50_000 and ink_fraction(shot) > 0.02
    assert browser.log.errors == []


def test_static_fallback_without_plotly(short_sweep_dir, tmp_path, browser):
    """With plotly.js missing the page still shows both plots, as images, and logs no error."""
    report = write_report([short_sweep_dir], tmp_path / "report.html")
    page = report.read_text(encoding="utf-8")
    start = page.index("<script>", page.index('id="fig-nyquist"'))
    end = page.index("</script>", start)
    stripped = tmp_path / "no-plotly.html"
    stripped.write_text(page[:start] + "<script>" + page[end:], encoding="utf-8")
    browser.open(stripped.as_uri())
    state = browser.evaluate(
        "Array.from(document.querySelectorAll('img.fallback')).map(i => [i.complete,"
        " i.naturalWidth, getComputedStyle(i).display])")
    assert [s[2] for s in state] == ["block", "block"]
    assert all(s[0] and s[1] > 500 for s in state)
    assert browser.evaluate("document.querySelectorAll('.plot[data-rendered]').length") == 0
    assert browser.log.errors == []


def test_cut_short_sweep_says_so_in_the_browser(short_sweep_dir, tmp_path, browser):
    directory = copy_sweep(short_sweep_dir, tmp_path / "cut", status="running")
    report = write_report([directory], tmp_path / "cut.html")
    browser.open(report.as_uri())
    browser.wait_for("document.querySelectorAll('.plot[data-rendered=\"1\"]').length === 2")
    banner = browser.evaluate("document.querySelector('.banner.running').innerText")
    assert "still running or was cut short" in banner
    assert browser.log.errors == []
