"""The report reads well on any screen: checked in headless Chromium, figures by their artists.

At 1280 and 390 px the page must not scroll sideways (only a table may, inside its own box);
every figure keeps its legends off its panels, is written at 200 dpi, and the page prints no
Python repr nor a negative zero.
"""

import html
import json
import os
import re
import shutil
import subprocess

import pytest

import trusbot.report.figures as figures

#: The figures of trusbot.report.figures (tip_error.png is chain_html's own).
FIGURE_FILES = ("workspace.png", "informative.png", "stage_targeting.png", "calibration_methods.png",
                "pairs.png", "targeting.png", "verification_boxplots.png", "tip_error.png")


@pytest.fixture(scope="module")
def report(quick_demo):
    """The shared quick demo (tests/report/conftest.py): folder, results, legend overlaps."""
    return quick_demo.out, quick_demo.results, quick_demo.legend_overlaps


def test_legends_are_outside_every_panel(report):
    _, _, overlaps = report
    assert set(FIGURE_FILES) <= set(overlaps)
    for name in FIGURE_FILES:
        assert overlaps[name] == [], f"{name}: a legend covers the panel(s) {overlaps[name]}"


def test_figures_are_written_at_200_dpi(report):
    from PIL import Image
    out, _, _ = report
    for name in FIGURE_FILES:
        with Image.open(out / name) as im:
            assert im.info["dpi"] == pytest.approx((figures.DPI, figures.DPI), abs=0.5), name
    assert figures.DPI == 200


def _text(out) -> str:
    page = (out / "report.html").read_text(encoding="utf-8")
    page = re.sub(r"<(style|script)[^>]*>.*?</\1>", " ", page, flags=re.S)
    return html.unescape(re.sub(r"<[^>]+>", " ", re.sub(r"src='data:[^']*'", "", page)))


def test_no_python_repr_no_negative_zero_one_form_per_condition_number(report):
    out, _, _ = report
    text = _text(out)
    assert "[['" not in text and "['" not in text and "{'" not in text
    assert "total_before_report" not in text and "_before_" not in text
    assert not re.search(r"(?<![\w.])-0(\.0+)?(?![\d.])", text), re.search(r".{40}-0(\.0+)?(?![\d.]).{20}", text)
    assert "0.0000 rad" not in text
    # condition numbers: the library's messages write them with 3 significant digits, so the page does
    for value in re.findall(r"condition number(?: of the Jacobian)? ([\d.e+]+)", text):
        assert re.fullmatch(r"\d\.\d\de\+\d\d|\d{1,3}(\.\d+)?", value), value


def test_the_gif_caption_counts_the_files_frames(report):
    from PIL import Image
    out, _, _ = report
    with Image.open(out / "insertion.gif") as im:
        frames = im.n_frames
    assert f"({frames} frames playing" in _text(out)


def test_the_summary_has_the_whole_chain(report):
    out, results, _ = report
    page = (out / "report.html").read_text(encoding="utf-8")
    summary = page[page.index("<h2>Summary</h2>"):page.index("<h2>1.")]
    n = len(results["chain"]["targets"])
    inside = sum(t["inside_95"] for t in results["chain"]["targets"])
    assert f"whole chain, {n} targets picked in the registered image" in summary
    assert f"for {inside} of {n})" in summary and "FRE" in summary


# ---------------------------------------------------------------- the page in Chromium

_PROBE = """<!doctype html><html><body style="margin:0">
<iframe id="f" src="{page}" style="width:{width}px;height:900px;border:0"></iframe>
<pre id="layout">pending</pre>
<script>
document.getElementById('f').addEventListener('load', function () {{
  var d = this.contentDocument, de = d.documentElement, w = de.clientWidth, wide = [];
  d.querySelectorAll('body *').forEach(function (e) {{
    var r = e.getBoundingClientRect();
    if (r.right > w + 0.5 && !(e.parentElement && e.parentElement.closest('.scroll')))
      wide.push(e.tagName.toLowerCase() + (e.className ? '.' + e.className : '') + ' ' + Math.round(r.right));
  }});
  var imgs = Array.prototype.map.call(d.querySelectorAll('figure img'), function (i) {{
    return Math.round(i.getBoundingClientRect().width); }});
  document.getElementById('layout').textContent = JSON.stringify(
    {{scrollWidth: de.scrollWidth, clientWidth: w, wide: wide.slice(0, 20), images: imgs,
      viewport: !!d.querySelector('meta[name=viewport]')}});
}});
</script></body></html>"""


def _chromium():
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None:
        if os.environ.get("TRUSBOT_REQUIRE_CHROMIUM"):
            pytest.fail("chromium is required here (TRUSBOT_REQUIRE_CHROMIUM): apt-get install chromium")
        pytest.skip("chromium is not installed (CI installs it: .ci/run)")
    return found


def _layout(chromium, out, width, probe_dir):
    """The layout of ``out``/report.html in an iframe ``width`` px wide (the probe page in ``probe_dir``)."""
    probe = probe_dir / f"probe-{width}.html"
    probe.write_text(_PROBE.format(width=width, page=(out / "report.html").as_uri()))
    r = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                        "--allow-file-access-from-files", "--window-size=1400,1000",
                        f"--user-data-dir={probe_dir / 'chromium-profile'}", "--no-first-run",
                        "--run-all-compositor-stages-before-draw", "--virtual-time-budget=20000",
                        "--dump-dom", probe.as_uri()],
                       capture_output=True, text=True, timeout=120)
    m = re.search(r'<pre id="layout">(.*?)</pre>', r.stdout, re.S)
    assert m and m.group(1) != "pending", f"chromium gave no layout (exit {r.returncode}): {r.stderr[-500:]}"
    return json.loads(html.unescape(m.group(1)))


@pytest.mark.parametrize("width", [1280, 390])
def test_the_page_does_not_overflow_in_chromium(report, width, tmp_path):
    chromium = _chromium()
    out, _, _ = report
    layout = _layout(chromium, out, width, tmp_path)
    assert layout["viewport"]
    assert layout["clientWidth"] == width
    assert layout["scrollWidth"] <= width, f"the page scrolls sideways at {width} px: {layout['wide']}"
    assert layout["wide"] == []
    # figures take the full width of the text column (the body's padding aside)
    content = min(width, 1100) - 2 * 16
    assert layout["images"] and all(w >= content - 2 for w in layout["images"]), layout["images"]


def test_the_check_fails_on_a_page_that_overflows(report, tmp_path):
    chromium = _chromium()
    out, _, _ = report
    (tmp_path / "report.html").write_text("<!doctype html><meta name='viewport' content='width=device-width'>"
                                          "<table><tr>" + "<td>wide-cell-content</td>" * 40 + "</tr></table>")
    layout = _layout(chromium, tmp_path, 390, tmp_path)
    assert layout["scrollWidth"] > 390 and layout["wide"]
