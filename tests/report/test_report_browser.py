"""The report in a real browser: headless Chromium renders ``index.html`` made by the
report code from a tiny fake stage set and reports, from inside the page, whether it is
blank, whether every image decoded, whether any image is shown below its design width,
and any console error.  Skips (with the reason) when Chromium is absent."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

#: Runs first in <head>: collects console errors and uncaught errors.
_HEAD = """<script>window.__errors=[];(function(){var e=console.error;
console.error=function(){window.__errors.push(Array.from(arguments).join(' '));
e.apply(console,arguments);};window.addEventListener('error',function(ev){
window.__errors.push('error: '+(ev.message||(ev.target&&ev.target.src||'').slice(0,40)));},
true);})();</script>"""

#: Runs on load: writes the checks into the DOM for --dump-dom.
_TAIL = """<script>window.addEventListener('load',function(){var imgs=Array.from(
document.images).map(function(i){return {complete:i.complete,natural:i.naturalWidth,
shown:i.getBoundingClientRect().width,design:+(i.dataset.designWidth||i.naturalWidth)};});
var r={text:document.body.innerText.trim().length,height:document.body.scrollHeight,
images:imgs,errors:window.__errors};var p=document.createElement('pre');
p.id='__result';p.textContent=JSON.stringify(r);document.body.appendChild(p);});</script>"""


def _fake_report(out):
    from matplotlib.figure import Figure

    from magprobe.experiments.pipeline import DEFINITIONS, _fill_units_and_seed_notes, _m
    from magprobe.report.html import write_report
    wide = Figure(figsize=(11, 4))
    axs = wide.subplots(1, 3)
    for i, ax in enumerate(axs):
        ax.plot([0, 1, 2], [0, i, 2 * i], label=f"x: std {12.345 * (i + 1):.3g} nm")
        ax.set_xlabel("t (s)")
        ax.legend()
    small = Figure(figsize=(3, 2))
    small.subplots().plot([1, 2], [3, 4])
    metrics = _fill_units_and_seed_notes({
        "a.std_nm": _m([33.01, 32.9, 25.2], "nm", seed=[57.82, 43.81, 42.01]),
        "a.rel": _m(0.013177140979232727, ""),
        "a.flag": _m(True, "bool", seed_note="twin-only"),
    })
    return write_report(out, "fake", metrics,
                        [{"title": "A", "text": "two figures",
                          "figures": [(wide, "wide"), (small, "small")]}],
                        intro="fake stages", definitions=DEFINITIONS)


def _render(path, tmp_path):
    html = path.read_text(encoding="utf-8")
    html = html.replace("<head>", "<head>" + _HEAD, 1).replace("</body>", _TAIL + "</body>")
    page = tmp_path / "probe.html"
    page.write_text(html, encoding="utf-8")
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
           "--window-size=1500,1200", "--virtual-time-budget=5000", "--dump-dom",
           page.as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    m = re.search(r"<pre id=\"__result\">(.*?)</pre>", proc.stdout, re.S)
    assert m, f"no result in the page (rc {proc.returncode}): {proc.stderr[-2000:]}"
    import html as _html
    return json.loads(_html.unescape(m.group(1)))


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian package "
                                             "`chromium`; .ci/run installs it)")
def test_report_renders_in_headless_chromium(tmp_path):
    r = _render(_fake_report(tmp_path / "out"), tmp_path)
    assert r["text"] > 100 and r["height"] > 500, r            # not blank
    assert len(r["images"]) == 2, r
    for img in r["images"]:
        assert img["complete"] and img["natural"] > 0, img     # decoded
        assert img["shown"] >= img["design"] - 1, img          # not scaled below design
    assert r["errors"] == [], r["errors"]


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
def test_browser_check_catches_broken_and_shrunk_images(tmp_path):
    """The probe flags an undecodable image and one shown below its design width (the
    checks can fail)."""
    path = _fake_report(tmp_path / "out")
    text = path.read_text(encoding="utf-8")
    text = text.replace("src='data:image/png;base64,iVBOR", "src='data:image/png;base64,AAAAA",
                        1)
    text = text.replace("<img src=", "<img width=100 style='width:100px' src=", 2)
    path.write_text(text, encoding="utf-8")
    r = _render(path, tmp_path)
    assert r["images"][0]["natural"] == 0, r
    assert r["images"][1]["shown"] < r["images"][1]["design"] - 1, r
