"""The HTML report opened in a real browser (headless Chromium): math rendered, no raw LaTeX, plots shown.

The page gets a small probe script (appended to a copy) that records script errors and, once the
page has loaded, what a reader would see: raw LaTeX anywhere in the text, the number of images
and of decoded images, the number of MathML formulas.  Chromium prints the DOM with the probe's
findings (``--dump-dom``) and takes a screenshot, in one run.  Skipped, with the reason, where no Chromium is
installed (``.ci/run`` installs Debian's ``chromium``).
"""
import json
import re
import shutil
import subprocess

import pytest

import flatnr
from flatnr.analysis.report import report_data
from flatnr.artifacts.render import render_report

BROWSER = next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)
pytestmark = pytest.mark.skipif(BROWSER is None, reason="no Chromium on this machine (apt-get install chromium)")

PROBE = """
<script>
window.__errors = [];
window.addEventListener('error', function (e) { window.__errors.push(String(e.message)); });
window.addEventListener('load', function () {
  var text = '', walk = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT), node;
  while ((node = walk.nextNode())) {         // every text node, collapsed details included, scripts not
    if (!node.parentElement.closest('script, style')) { text += node.nodeValue + ' '; }
  }
  var raw = ['\\\\(', '\\\\[', '\\\\begin', '\\\\frac', '\\\\alpha', '$$'].filter(function (t) { return text.indexOf(t) >= 0; });
  var imgs = Array.prototype.slice.call(document.images);
  var shown = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  var maths = document.getElementsByTagName('math');
  var sized = Array.prototype.slice.call(maths).filter(function (m) { return m.getBoundingClientRect().width > 0; }).length;
  var first = document.querySelector('h2');
  document.body.setAttribute('data-check', JSON.stringify({raw: raw, images: imgs.length, shown: shown,
      maths: maths.length, sized: sized, first_section: first ? first.textContent : '', errors: window.__errors}));
});
</script>
"""


def _browser(*args, timeout=120):
    cmd = [BROWSER, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr", "--v=0",
           *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def _open(tmp_path, html: str, name: str):
    page = tmp_path / f"{name}.html"
    page.write_text(html.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    shot = tmp_path / f"{name}.png"
    # one browser start for both (about 2 s each): headless Chromium prints the DOM and writes the screenshot
    # of the same page once the virtual time budget has run out, after the load event (the probe has run)
    run = _browser("--virtual-time-budget=5000", "--window-size=1200,2400", "--dump-dom", f"--screenshot={shot}",
                   page.as_uri())
    match = re.search(r'data-check="([^"]*)"', run.stdout)
    assert match, f"the probe did not run:\n{run.stderr[-2000:]}"
    check = json.loads(match.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    return check, run.stderr, shot


def _assert_renders(check, stderr, shot, plots: int):
    assert check["errors"] == [] and "Uncaught" not in stderr, (check["errors"], stderr[-1500:])
    assert check["raw"] == [], f"raw LaTeX visible: {check['raw']}"
    assert check["maths"] > 10 and check["sized"] > 0          # MathML elements, laid out by the browser
    assert check["images"] == plots and check["shown"] == plots
    assert check["first_section"] == "Plots"                    # the verdict, then the plots
    assert shot.exists() and shot.stat().st_size > 20_000      # a page was drawn, not a blank one


@pytest.mark.slow
def test_double_integrator_report_renders_in_chromium(tmp_path):
    rep = report_data(flatnr.load_model("models/double_integrator.toml"), law="predictor")
    check, stderr, shot = _open(tmp_path, render_report(rep, "html"), "double_integrator")
    _assert_renders(check, stderr, shot, plots=3)


@pytest.mark.slow
def test_quadrotor_report_renders_in_chromium(tmp_path):
    rep = report_data(flatnr.load_model("models/quadrotor.toml"))
    check, stderr, shot = _open(tmp_path, render_report(rep, "html"), "quadrotor")
    _assert_renders(check, stderr, shot, plots=sum(v is not None for v in rep.plots.values()))


@pytest.mark.slow
def test_probe_sees_raw_latex(tmp_path):
    # the check can fail: a page with a LaTeX formula left as text is caught
    check, _, _ = _open(tmp_path, "<!DOCTYPE html><html><body><h2>Plots</h2><p>\\(\\alpha > 2\\)</p></body></html>",
                        "raw")
    assert "\\(" in check["raw"] and check["maths"] == 0
