"""The report as a person sees it: loaded in headless Chromium (Debian's ``chromium``).

Skipped only when no Chromium is installed (``.ci/run`` installs it on CI).
"""

from __future__ import annotations

import io
import json
import re
from html import escape as html_escape

import numpy as np
import pytest
from _report_util import make_cloud, make_demos, make_lasa, make_model, make_multi_mode, make_shape

from pipeline.compose import report as run_report
from pipeline.report.browser import DRAW_ON_DEMAND, find_chromium, load_page
from pipeline.report.commands import ReportOptions

pytestmark = pytest.mark.skipif(
    find_chromium() is None, reason="chromium is not installed (apt-get install chromium; .ci/run does it)"
)

SWITCH = """new Promise(resolve => {
  const sel = document.getElementById('trial-select');
  sel.selectedIndex = sel.options.length - 1;
  sel.dispatchEvent(new Event('change'));
  setTimeout(() => resolve(JSON.stringify({caption: document.getElementById('trial-caption').textContent,
    n: document.getElementById('trial-3d').data.length})), 800);
})"""

#: The trial viewer switched (SWITCH), then every on-demand 3D view drawn (DRAW_ON_DEMAND).
SCRIPT = f"""(async () => {{
  const sw = JSON.parse(await {SWITCH});
  const buttons = document.querySelectorAll('button.draw3d').length;
  const lazy = JSON.parse(await {DRAW_ON_DEMAND});
  const drawn = {{}};
  for (const id of Object.keys(lazy)) {{
    const d = document.getElementById('fig-' + id);
    drawn[id] = {{n: (d.data || []).length, gl: d.querySelectorAll('canvas').length}};
  }}
  return JSON.stringify({{...sw, buttons, lazy, drawn, left: document.querySelectorAll('button.draw3d').length}});
}})()"""


def _png(data: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=float)


def _not_blank(img: np.ndarray, min_std: float = 10.0, min_busy: float = 0.02) -> None:
    assert img.size, "empty screenshot"
    assert img.std() > min_std, f"screenshot looks blank (std {img.std():.1f})"
    background = np.median(img.reshape(-1, 3), axis=0)
    busy = np.mean(np.abs(img - background).sum(axis=2) > 30)
    assert busy > min_busy, f"only {100 * busy:.1f} % of the pixels differ from the background"


EVIL = "\"'><img src=x onerror=alert(1)>"


@pytest.fixture(scope="module")
def page(tmp_path_factory: pytest.TempPathFactory):
    """One Chromium load of a full report whose inputs carry script-injection attempts."""
    root = tmp_path_factory.mktemp("browser")
    run = make_multi_mode(root / EVIL / "run", {"dynamic": [True, False], "none": [False, True]})
    t = run / "none" / "trials" / "000.json"
    obj = json.loads(t.read_text())
    obj["contact_bodies"] = ["<b onmouseover=alert(3)>x"]
    obj["params"]["aim"] = "<svg onload=alert(5)>"
    t.write_text(json.dumps(obj))
    out = root / "report.html"
    run_report(
        [run],
        out,
        ReportOptions(
            check=None,
            lasa=make_lasa(root / "lasa.json"),
            model=make_model(root / "model.json"),
            demos=make_demos(root / "demos.npz"),
            shape=make_shape(root / "shape.json", frame="<svg onload=alert(4)>"),
            cloud=str(make_cloud(root / "cloud.npy")),
        ),
    )
    return out, load_page(out, clip_selector="#summary", script=SCRIPT)


def test_loads_without_errors_or_network(page) -> None:
    out, res = page
    assert res.ready == "1", (res.ready, res.errors)
    assert res.errors == []
    assert res.requests == [], "the report fetched something from the network"


def test_every_plot_rendered(page) -> None:
    out, res = page
    html = out.read_text(encoding="utf-8")
    blob = json.loads(re.search(r'id="report-figures">(.*?)</script>', html, re.S).group(1))
    at_load = {k: f for k, f in blob["figures"].items() if not f.get("lazy")}
    expected = len(at_load) + 2  # figures drawn at load + the trial viewer's 3D and speed plots
    assert res.dom["plots"] == expected == 7
    assert res.dom["gl"] >= 1, "the trial viewer's WebGL scene did not create its canvas"
    drawn = {d["id"]: d["n"] for d in res.dom["traces"]}
    for fid, f in at_load.items():
        assert drawn[f"fig-{fid}"] == len(f["data"]), fid
    # the on-demand 3D views: a button each at load, drawn with all their traces once clicked
    lazy = {k: f for k, f in blob["figures"].items() if f.get("lazy")}
    got = json.loads(res.script_result)
    assert got["buttons"] == len(lazy) == 2 and got["left"] == 0
    for fid, f in lazy.items():
        assert got["drawn"][fid]["n"] == len(f["data"]) and got["drawn"][fid]["gl"] >= 1, fid
    assert drawn["trial-3d"] >= 8
    assert res.dom["options"] == len(blob["viewer"]) == 4
    kf = [k for k in json.loads(out.with_name("metrics.json").read_text())["keyframes"] if k["rendered"]]
    assert res.dom["imgs"] == sum(len(k["times"]) for k in kf)


def test_screenshots_not_blank(page) -> None:
    _, res = page
    _not_blank(_png(res.screenshot))
    summary = _png(res.clip_png)
    assert summary.shape[0] > 200 and summary.shape[1] > 600
    _not_blank(summary)


def test_trial_viewer_switches(page) -> None:
    _, res = page
    got = json.loads(res.script_result)
    assert got["n"] >= 8
    assert "trial" in got["caption"]


def test_malicious_names_stay_text(page) -> None:
    out, res = page
    html = out.read_text(encoding="utf-8")
    assert EVIL not in html and html_escape(EVIL) in html  # the hostile run folder name is shown as text
    assert not any(e.startswith("dialog") for e in res.errors)  # no alert() ran
    assert res.dom["injected"] == 0  # no element came from an input string
