"""The study report (analysis.write_report): layout, units, zeros, warnings, and a headless browser."""

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from jaxwind import analysis

CHROMIUM = Path("/usr/bin/chromium")
#: header cells that name things rather than quantities, so carry no unit
LABEL_HEADERS = {"Controller", "Fault kind", "Figure", "Baseline", "Input", "Output", "Study", "Controllers",
                 "Randomised inputs"}


def synthetic_study(out: Path, n: int = 40, seed: int = 0) -> Path:
    """A finished study's folder (results.parquet, study.json) with known features: one flagged
    run, and no run of 'ibc' over the max_overspeed threshold (a zero exceedance)."""
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for c, s in (("ibc", 1.0), ("ibc-soft", 1.3)):
        for i in range(n):
            flagged = c == "ibc-soft" and i == 3
            nan = np.nan if flagged else 1.0
            rows.append({"controller": c, "sample": i, "fault_kind": ["none", "PW"][i % 2],
                         "wind_speed": rng.uniform(15, 21), "bias_deg": rng.normal(), "turbulence": "B",
                         "flagged": flagged, "flag_code": 2 if flagged else 0,
                         "C1": nan * s * 1e-3 * rng.uniform(0.8, 1.2), "C2": nan * s * 0.01 * rng.uniform(0.5, 1),
                         "C3": nan * s * 2e4 * rng.uniform(0.5, 1.2),
                         "max_overspeed": nan * 0.005 * s * rng.uniform(0, 1) * (2.0 if c == "ibc-soft" else 1.0),
                         "del_shaft_torque": nan * 1e6 * rng.uniform(1, 2),
                         "del_tower_base_moment": nan * 3e6 * rng.uniform(1, 2)})
    pd.DataFrame(rows).to_parquet(out / "results.parquet")
    (out / "study.json").write_text(json.dumps({
        "name": "synthetic", "samples": n, "thresholds": {"max_overspeed": 0.006, "C3": 3e4},
        "randomised": ["wind_speed", "bias_deg", "turbulence"], "woehler_shaft": 4, "woehler_tower": 4}))
    return out


@pytest.fixture
def axis_labels(monkeypatch):
    """Every axis label of every figure the report draws, by figure."""
    seen = []
    original = analysis._png

    def record(fig):
        seen.append([(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes if ax.get_visible()])
        return original(fig)

    monkeypatch.setattr(analysis, "_png", record)
    return seen


def headers(page: str):
    return [html.unescape(h) for h in re.findall(r"<th>(.*?)</th>", page)]


def test_report_layout_units_and_zeros(tmp_path, axis_labels):
    out = synthetic_study(tmp_path / "s")
    analysis.write_report(out, warnings=["a note for the reader"])
    page = (out / "report.html").read_text()
    # the warning, then the short summary, then the figures, then the long tables
    i_warn = page.index("class='warning'")
    i_summary, i_img, i_tables = page.index("<h2>Summary</h2>"), page.index("<img"), page.index("<h2>Tables</h2>")
    assert i_warn < i_summary < i_img < i_tables
    assert "a note for the reader" in page[i_warn:i_summary]
    assert page.rfind("<img") < i_tables
    assert "img{max-width:100%" in page.replace(" ", "")
    # self-contained: every image inline, nothing fetched
    assert not re.search(r"(src|href)\s*=\s*['\"]?\s*(https?:)?//", page)
    assert all(src.startswith("data:image/png;base64,") for src in re.findall(r"src='([^']*)'", page))
    # units in every header of a quantity, readable names instead of raw keys
    hs = headers(page)
    assert hs and all(h in LABEL_HEADERS or re.search(r"\(.+\)$", h) for h in hs), \
        [h for h in hs if h not in LABEL_HEADERS and not re.search(r"\(.+\)$", h)]
    for raw in ("max_overspeed", "del_shaft_torque", "fault_kind", "ci_low", "C3 ("):
        assert raw not in " ".join(hs + re.findall(r"<h[23]>(.*?)</h[23]>", page))
    assert "Max over-speed, fraction of rated (-)" in page and "1 Hz DEL, low-speed shaft torque (N m)" in page
    # zero printed as 0: ibc never exceeds the over-speed threshold, so P = 0 and the lower limit is 0
    exc = pd.read_csv(out / "exceedance.csv")
    row = exc[(exc.controller == "ibc") & (exc.fault_kind == "all") & (exc.figure == "max_overspeed")].iloc[0]
    assert row.exceed == 0 and row.ci_low == 0.0
    assert "e-17" not in page and "e-16" not in page
    tables = page[i_tables:]
    line = next(r for r in re.findall(r"<tr>(.*?)</tr>", tables) if "<td>ibc</td><td>all</td><td>Max over-speed" in r
                and "0.006" in r)
    cells = [html.unescape(c) for c in re.findall(r"<td>(.*?)</td>", line)]
    assert cells[4:7] == ["0", "40", "0"] and cells[7] == "0"  # exceeding, n, P, CI low
    # figures: Wilson-band exceedance and DEL exceedance curves; C2 and over-speed against each input
    assert "Wilson band" in page and "<h3>DEL exceedance curves</h3>" in page
    labels = [lab for fig in axis_labels for pair in fig for lab in pair if lab]
    categories = {"controller, fault kind"}  # a categorical axis names no unit
    assert labels and all(re.search(r"\(.+\)$", lab) or lab in categories for lab in labels), labels
    inputs = axis_labels[3]  # distributions, exceedance, DEL exceedance, inputs
    ys = {y for _, y in inputs}
    assert {"C2, RMS drivetrain torsion rate (rad/s)", "Max over-speed, fraction of rated (-)"} <= ys
    assert {x for x, _ in inputs} == {"Mean wind speed (m/s)", "Pitch sensor bias (deg)"}
    md = (out / "report.md").read_text()
    assert md.index("## Summary") < md.index("![") < md.index("## Tables") and "> - a note for the reader" in md


def test_exceedance_curve_has_the_wilson_band_and_counts_flagged_runs():
    x, p, lo, hi, n = analysis.exceedance_curve([1.0, 2.0, 2.0, 3.0, np.nan])
    np.testing.assert_array_equal(x, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(p, [4 / 5, 2 / 5, 1 / 5])  # the NaN (flagged) run exceeds every x
    wl, wh = analysis.wilson_interval(np.array([4, 2, 1]), 5)
    np.testing.assert_allclose(lo, wl) and np.testing.assert_allclose(hi, wh)
    _, p0, lo0, _, _ = analysis.exceedance_curve([1.0, 2.0])
    assert p0[-1] == 0 and lo0[-1] == 0.0


def test_small_sobol_runs_get_a_warning_box(tmp_path):
    out = synthetic_study(tmp_path / "s", n=10)
    pd.DataFrame({"controller": ["ibc"] * 2, "output": ["C1", "C1"], "input": ["wind_speed", "bias_deg"],
                  "S1": [0.7, 0.0], "S1_low": [0.5, -0.1], "S1_high": [0.9, 0.1], "ST": [0.8, 0.05],
                  "ST_low": [0.6, 0.0], "ST_high": [1.0, 0.2], "base_samples": [16, 16],
                  "flagged_runs": [0, 0]}).to_csv(out / "sobol.csv", index=False)
    analysis.write_report(out)
    page = (out / "report.html").read_text()
    box = page[page.index("class='warning'"):page.index("<h2>Summary</h2>")]
    assert "base_samples N = 16" in box
    assert "<h3>Sobol indices (95 % bootstrap intervals)</h3>" in page and "S1 95 % CI low (-)" in page
    with pytest.raises(TypeError, match="warnings must be a list of strings"):
        analysis.write_report(out, warnings="one string")


def _run_study(folder: Path) -> Path:
    """A tiny real study (8 samples x 2 controllers, 4 s) run to completion in ``folder``."""
    try:
        from jaxwind import study as st
    except ImportError:  # the package before jaxwind.study
        from jaxwind import montecarlo as st
    f = folder / "s.toml"
    f.write_text("""
[study]
name = "browser-check"
samples = 8
chunk_size = 8
duration_s = 4
eval_start_s = 1
seed = 3

[[controllers]]
kind = "ibc"

[[controllers]]
kind = "ibc"
label = "ibc-soft"
kp = 2.0
ki = 0.5

[inputs]
wind_speed = {dist = "uniform", low = 15, high = 21}
fault_kind = {dist = "choice", values = ["none", "PW"]}
fault_onset_s = {dist = "uniform", low = 1, high = 3}
fault_duration_s = 2
bias_deg = {dist = "normal", mean = 0, std = 1}

[thresholds]
max_overspeed = 0.01
C3 = 30000
""")
    st.run_study(st.load_study(f), folder / "o", progress=False)
    return folder / "o"


LAYOUT_PROBE = """<script>
window.addEventListener('load', function () {
  var de = document.documentElement;
  var images = Array.from(document.images).map(function (im) {
    var r = im.getBoundingClientRect();
    return {left: r.left, right: r.right, natural: im.naturalWidth};
  });
  var fetched = performance.getEntriesByType('resource').map(function (e) { return e.name; });
  var pre = document.createElement('pre');
  pre.id = 'layout-probe';
  pre.textContent = JSON.stringify({viewport: de.clientWidth, scroll: de.scrollWidth, images: images,
                                    fetched: fetched});
  document.body.appendChild(pre);
});
</script>"""


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium (.ci/run installs it)")
def test_report_fits_a_narrow_window_in_headless_chromium(tmp_path):
    out = _run_study(tmp_path)
    analysis.write_report(out)
    page = (out / "report.html").read_text()
    assert not re.search(r"(src|href)\s*=\s*['\"]?\s*(https?:)?//", page)
    probe = tmp_path / "probe.html"
    probe.write_text(page.replace("</body>", LAYOUT_PROBE + "</body>"))
    profile = tmp_path / "profile"
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={profile}", "--window-size=480,900", "--virtual-time-budget=10000", "--dump-dom",
           probe.as_uri()]
    try:
        dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    found = re.search(r'<pre id="layout-probe">(.*?)</pre>', dom, re.S)
    assert found, f"chromium printed no probe result: {dom[-500:]!r}"
    res = json.loads(html.unescape(found.group(1)))
    assert len(res["images"]) >= 4
    for im in res["images"]:
        assert im["natural"] > 0, "an image did not load"
        assert im["left"] >= 0 and im["right"] <= res["viewport"] + 0.5, (im, res["viewport"])
    assert any(im["natural"] > res["viewport"] for im in res["images"])  # the scaling was needed
    assert res["scroll"] <= res["viewport"], "the page scrolls sideways"
    assert res["fetched"] == [], f"the report fetched {res['fetched']}"
