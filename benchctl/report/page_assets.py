"""The report page's style sheet, its small script, and the inlined plotly.js.

plotly.js comes from the ``plotly`` Python package, which ships the minified bundle
(``plotly.offline.get_plotlyjs()``): the page inlines it, so the report opens without
network. The page's own script draws every figure from the JSON the page carries, hides
the static fallback image of a figure once it is drawn, and marks the figure's element
``data-rendered="1"`` (what the browser test waits for).
"""

from __future__ import annotations

from functools import lru_cache

CSS = """
:root { --fg: #1d1d1f; --muted: #666; --line: #d8d8d8; --bad: #b00020; --warn: #8a5a00; }
* { box-sizing: border-box; }
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: var(--fg);
       margin: 0 auto; padding: 16px 24px 48px; max-width: 1500px; }
h1 { font-size: 22px; margin: 4px 0 8px; } h2 { font-size: 18px; margin: 28px 0 8px;
     border-bottom: 1px solid var(--line); padding-bottom: 4px; }
h3 { font-size: 15px; margin: 20px 0 6px; } h4 { font-size: 14px; margin: 14px 0 4px; }
nav a { margin-right: 14px; } .muted, .na { color: var(--muted); }
.banner { padding: 10px 14px; border-radius: 6px; margin: 10px 0; font-weight: 600; }
.banner.running { background: #fff4d6; border: 1px solid #e0b84a; color: var(--warn); }
.banner.stopped_early, .banner.failed { background: #fde7ea; border: 1px solid #e8a0aa;
       color: var(--bad); }
table { border-collapse: collapse; margin: 6px 0 12px; font-variant-numeric: tabular-nums; }
caption { text-align: left; font-weight: 600; padding: 4px 0; }
th, td { border: 1px solid var(--line); padding: 3px 7px; vertical-align: top; }
th { background: #f3f4f6; font-weight: 600; text-align: center; }
td.num, td.ci { text-align: right; white-space: nowrap; }
td.unsettled { color: var(--warn); } td.settled { color: #1b6e20; }
td.verdict.significant { color: var(--bad); font-weight: 600; }
td.status.stopped_early, td.status.failed { color: var(--bad); font-weight: 600; }
td.status.running { color: var(--warn); font-weight: 600; }
table.summary td:first-child { font-weight: 600; background: #fafafa; }
table.events td.kind-write { color: #1f4e99; } table.events td.kind-watchdog,
table.events td.kind-stop { color: var(--bad); font-weight: 600; }
table.events td.kind-link { color: var(--warn); font-weight: 600; }
.plot { border: 1px solid var(--line); border-radius: 6px; margin: 8px 0 16px; padding: 4px;
        min-height: 200px; }
.plot img.fallback { max-width: 100%; height: auto; display: block; }
.traces { display: flex; flex-wrap: wrap; gap: 10px; }
figure.trace { margin: 0; border: 1px solid var(--line); border-radius: 4px; padding: 4px; }
figure.trace figcaption { font-size: 12px; color: var(--muted); }
svg.trace text { font-size: 9px; fill: #555; }
.legend span { margin-right: 12px; font-size: 12px; }
.legend i { display: inline-block; width: 16px; height: 3px; vertical-align: middle;
            margin-right: 4px; }
ul.notes { margin: 4px 0; color: var(--muted); font-size: 13px; }
details > summary { cursor: pointer; color: #1f4e99; }
.scroll { overflow-x: auto; }
"""

SCRIPT = """
(function () {
  "use strict";
  function draw(id) {
    var holder = document.getElementById(id);
    var spec = JSON.parse(document.getElementById("fig-" + id).textContent);
    var target = holder.querySelector(".plotly-target");
    var config = {responsive: true, displaylogo: false, scrollZoom: true};
    return Plotly.newPlot(target, spec.data, spec.layout, config).then(function () {
      var image = holder.querySelector("img.fallback");
      if (image) { image.style.display = "none"; }
      holder.setAttribute("data-rendered", "1");
    });
  }
  if (typeof Plotly === "undefined") { return; }  // the static images stay
  var plots = document.querySelectorAll(".plot[data-figure]");
  for (var i = 0; i < plots.length; i++) { draw(plots[i].id); }
})();
"""


@lru_cache(maxsize=1)
def plotly_js() -> str:
    """The minified plotly.js bundle the ``plotly`` package ships (about 4.8 MB)."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()


def inline_script(source: str) -> str:
    """``source`` made safe inside ``<script>``: no ``</script`` can end it early."""
    return source.replace("</script", "<\\/script").replace("</SCRIPT", "<\\/SCRIPT")
