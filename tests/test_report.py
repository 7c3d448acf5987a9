"""The HTML report and its metrics.json, built from synthetic fixtures (tests/_report_util.py)."""

from __future__ import annotations

import base64
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from _report_util import (
    make_cloud,
    make_demos,
    make_lasa,
    make_model,
    make_multi_mode,
    make_run_folder,
    make_shape,
)
from conftest import assert_clean_error, run_cli

from pipeline.artifacts import load_json, save_json
from pipeline.compose import report as run_report
from pipeline.errors import ConfigError, DataError, SchemaError
from pipeline.geometry.superquadric import Superquadric, quaternion_to_matrix
from pipeline.report import figures as F
from pipeline.report.commands import ReportOptions  # the command, with the simulation's hooks
from pipeline.report.commands import run_report as bare_report  # without the simulation's hooks
from pipeline.report.html import esc, json_for_script, tag
from pipeline.report.keyframes import keyframe_indices
from pipeline.report.metrics import check_baseline

EVIL_DIR = "\"'><img src=x onerror=alert(1)>"
EVIL_FRAME = "<svg onload=alert(2)>"
EVIL_PARAM = "</script><script>alert(3)</script>"
EVIL_BODY = "<b onmouseover=alert(4)>link"


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("report")
    return {
        "run": make_multi_mode(root / "run", {"dynamic": [True, True, False], "none": [False, False, True]}),
        "model": make_model(root / "model.json"),
        "demos": make_demos(root / "demos.npz"),
        "shape": make_shape(root / "shape.json"),
        "cloud": make_cloud(root / "cloud.npy"),
        "lasa": make_lasa(root / "lasa.json"),
        "root": root,
    }


@pytest.fixture(scope="module")
def full_report(artifacts: dict[str, Path]) -> tuple[Path, list[str]]:
    out = artifacts["root"] / "out" / "report.html"
    lines = run_report(
        [artifacts["run"]],
        out,
        ReportOptions(
            check=None,
            lasa=artifacts["lasa"],
            model=artifacts["model"],
            demos=artifacts["demos"],
            shape=artifacts["shape"],
            cloud=str(artifacts["cloud"]),
        ),
    )
    return out, lines


def _figure_blob(html: str) -> dict:
    m = re.search(r'<script type="application/json" id="report-figures">(.*?)</script>', html, re.S)
    assert m, "figure data block missing"
    return json.loads(m.group(1))


def test_report_contents(full_report: tuple[Path, list[str]]) -> None:
    out, lines = full_report
    html = out.read_text(encoding="utf-8")
    assert lines[0].startswith(f"wrote {out}")
    # self-contained: the library once, nothing fetched
    assert html.count("Copyright 2012-2026, Plotly, Inc.") == 1
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)=\"?(https?:)?//", html)
    for sec in ("summary", "trials", "trajectories", "seds", "envelope", "lasa", "keyframes", "recordings"):
        assert f'<section id="{sec}">' in html, sec
    blob = _figure_blob(html)
    assert set(blob["figures"]) == {"summary", "seds0", "seds1", "seds2", "envelope", "envelope3d", "lasa"}
    # the 3D scenes besides the trial viewer's are drawn on demand; each has a 2D view drawn at once
    assert {k for k, f in blob["figures"].items() if f.get("lazy")} == {"seds2", "envelope3d"}
    assert all(("scene" in f["layout"]) == bool(f.get("lazy")) for f in blob["figures"].values())
    # the viewer offers failures and successes of both modes
    assert len(blob["viewer"]) == 6
    traces = {t["type"] for v in blob["viewer"].values() for t in v["fig3d"]["data"]}
    assert {"scatter3d", "mesh3d"} <= traces
    # every trace type is in the gl3d partial bundle
    used = {t["type"] for f in blob["figures"].values() for t in f["data"]} | traces
    assert used <= {"scatter", "scatter3d", "surface", "mesh3d"}


def test_metrics_json_has_the_page_figures(full_report: tuple[Path, list[str]]) -> None:
    out, _ = full_report
    m = load_json(out.with_name("metrics.json"), "metrics")
    html = out.read_text(encoding="utf-8")
    assert set(m["modes"]) == {"dynamic", "none"}
    d = m["modes"]["dynamic"]
    assert (d["trials"], d["successes"]) == (3, 2)
    assert m["trials"] == 3 and m["successes"] == 2  # those of the first mode, as the contract says
    # the summary row shows exactly these numbers
    row = re.search(r"<tr><td>dynamic</td>(.*?)</tr>", html).group(1)
    cells = re.findall(r"<td>(.*?)</td>", row)
    lo, hi = d["success_ci95"]
    assert cells[0] == "2 / 3"
    assert cells[2] == f"[{100 * lo:.0f} %, {100 * hi:.0f} %]"
    assert cells[3] == f"{1000 * d['min_clearance']['min']:.1f}"
    assert len(m["trial_table"]) == 6
    assert (
        m["lasa"]["ours"]["test_rmse"]
        == load_json(out.parent.parent / "lasa.json")["summary"]["ours"]["test_rmse"]
    )
    assert m["seds"]["certified"] is True and m["seds"]["max_eig"] < 0
    assert m["envelope"]["cloud_points"] == 400
    assert m["page"]["bytes"] == out.stat().st_size


def test_keyframes_rendered_or_explained(full_report: tuple[Path, list[str]]) -> None:
    out, _ = full_report
    m = load_json(out.with_name("metrics.json"))
    html = out.read_text(encoding="utf-8")
    kinds = {k["kind"]: k for k in m["keyframes"]}
    assert set(kinds) == {"dodge", "failure"}
    for k in kinds.values():
        if not k["rendered"]:  # only allowed with a visible reason
            assert k["reason"] and "not rendered" in html
            continue
        assert len(k["times"]) == 4
    pngs = re.findall(r'<img src="data:image/png;base64,([^"]+)"', html)
    if all(k["rendered"] for k in kinds.values()):
        from PIL import Image

        assert len(pngs) == 8
        img = np.asarray(Image.open(io.BytesIO(base64.b64decode(pngs[0]))).convert("L"), float)
        assert img.shape == (240, 320) and img.std() > 5, "keyframe looks blank"


def test_inputs_are_escaped(tmp_path: Path) -> None:
    run = make_run_folder(tmp_path / EVIL_DIR, "dynamic", [True, False], shape_frame=EVIL_FRAME)
    p = run / "trials" / "001.json"
    obj = json.loads(p.read_text())
    obj["params"]["aim"] = EVIL_PARAM
    obj["contact_bodies"] = [EVIL_BODY]
    p.write_text(json.dumps(obj))
    shape = make_shape(tmp_path / "shape.json", frame=EVIL_FRAME)
    out = tmp_path / "evil.html"
    run_report(
        [run], out, ReportOptions(check=None, lasa=None, model=None, demos=None, shape=shape, cloud=None)
    )
    html = out.read_text(encoding="utf-8")
    for evil in (EVIL_DIR, EVIL_FRAME, EVIL_BODY, "<script>alert(3)"):
        assert evil not in html, evil
    assert esc(EVIL_BODY) in html  # shown, escaped
    assert esc(EVIL_DIR) in html
    # the JSON block cannot be closed from inside
    block = html.split('id="report-figures">', 1)[1].split("</script>", 1)[0]
    assert "<" not in block and ">" not in block
    blob = _figure_blob(html)
    assert any(
        EVIL_FRAME.replace("<", "&lt;").replace(">", "&gt;") in f["layout"]["title"]["text"]
        for f in blob["figures"].values()
    )


def test_html_helpers_escape() -> None:
    assert str(tag("td", "<b>")) == "<td>&lt;b&gt;</td>"
    assert str(tag("td", tag("b", "x"))) == "<td><b>x</b></td>"
    assert "&quot;" in tag("option", "x", value='"><script>')
    assert json_for_script({"a": "</script><!--"}) == '{"a":"\\u003c/script\\u003e\\u003c!--"}'
    assert json.loads(json_for_script({"a": "</script>&"})) == {"a": "</script>&"}


# --------------------------------------------------------------------------- numerics of the figures


def test_envelope_surface_is_on_gamma_one() -> None:
    sq = Superquadric(half_axes=(0.055, 0.165, 0.23), powers=(2, 2, 4))
    eta = np.array([3.5, 2.0, 1.5])
    S = F.envelope_surface(sq, eta, (20, 10)).reshape(-1, 3)
    assert np.allclose(sq.gamma(S, eta), 1.0, atol=1e-9)


def test_box_outline_has_twelve_edges_of_box_lengths() -> None:
    R = quaternion_to_matrix([0.9, 0.1, -0.2, 0.3])
    half = np.array([0.055, 0.165, 0.115])
    P = F.box_outline(np.array([0.5, 0.1, 0.2]), R, half).reshape(12, 3, 3)
    assert np.all(np.isnan(P[:, 2]))
    lengths = np.sort(np.linalg.norm(P[:, 1] - P[:, 0], axis=1))
    assert np.allclose(lengths, np.sort(np.repeat(2 * half, 4)))


def test_angular_speed_from_quaternions() -> None:
    t = np.linspace(0, 1, 501)
    w = np.deg2rad(90.0)
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    q = np.column_stack([np.cos(w * t / 2), np.sin(w * t / 2)[:, None] * axis])
    q[::7] *= -1  # sign flips of the same rotations
    assert np.allclose(F.quat_angular_speed(t, q), w, rtol=1e-6)


def test_streamlines_step_along_the_model_field(artifacts: dict[str, Path]) -> None:
    from pipeline.seds.model import SedsModel

    obj = load_json(artifacts["model"], "seds")
    model = SedsModel.from_json(obj)
    xs = model.attractor
    lo, hi = xs[:2] - 0.2, xs[:2] + 0.2
    steps = 6
    sl = F.streamlines(obj, lo, hi, 4, steps, (0, 1), xs).reshape(16, steps + 2, 2)
    assert np.all(np.isnan(sl[:, -1]))  # one NaN row closes each line
    P, step = sl[:, :-2], np.diff(sl[:, :-1], axis=1)  # (16, steps, 2) points and their steps
    X = np.tile(xs, (P.size // 2, 1))
    X[:, :2] = P.reshape(-1, 2)
    f = model.f(X)[:, :2]
    moving = np.linalg.norm(f, axis=1) > 1e-9
    d = step.reshape(-1, 2)
    cos = np.sum(d * f, axis=1) / (np.linalg.norm(d, axis=1) * np.linalg.norm(f, axis=1) + 1e-300)
    assert np.all(cos[moving] > 1 - 1e-9)  # each step goes along f(x) at its start
    assert np.ptp(np.linalg.norm(d[moving], axis=1)) < 1e-12  # fixed-length steps


def _decode(spec: dict) -> np.ndarray:
    """The float32 values of a plotly.js typed-array spec."""
    return np.frombuffer(base64.b64decode(spec["bdata"]), dtype=np.float32)


def test_seds_rollout_figure_reaches_the_attractor(artifacts: dict[str, Path]) -> None:
    obj = load_json(artifacts["model"], "seds")
    figs = F.seds_figures(obj, None, rollout_steps=2000)
    assert len(figs) == 3  # a 3D model: streamlines, rollouts from the side (2D) and in 3D
    (trace,) = [t for t in figs[2]["data"] if t["name"] == "SEDS rollouts"]
    xyz = np.stack([_decode(trace[c]) for c in "xyz"], axis=1).reshape(len(obj["means"]), -1, 3)
    ends = xyz[:, -2]  # the row before each NaN separator
    assert np.all(np.linalg.norm(ends - np.asarray(obj["attractor"]), axis=1) < 1e-3)
    # the side view is the same rollouts' x and z
    (side,) = [t for t in figs[1]["data"] if t["name"] == "SEDS rollouts"]
    xz = np.stack([_decode(side["x"]), _decode(side["y"])], axis=1).reshape(len(obj["means"]), -1, 2)
    np.testing.assert_array_equal(xz, xyz[..., [0, 2]])


def test_envelope_views_outline_the_projection_of_gamma_one() -> None:
    """Each 2D view's outline is the projection of Γ = 1: points of the surface project inside
    it (up to the grid), and it is reached (the outline is not larger than the shape)."""
    sq = Superquadric(half_axes=(0.06, 0.18, 0.24), powers=(2, 4, 8))
    surf = F.envelope_surface(sq, 1.0, (60, 30)).reshape(-1, 3)  # local frame
    for i, j in F.PROJECTIONS:
        o = F.envelope_outline(sq, (i, j))
        a = np.array(sq.half_axes)[[i, j]]
        p = np.array(sq.powers)[[i, j]]
        np.testing.assert_allclose(np.sum((o / a) ** p, axis=1), 1.0, atol=1e-9)
        q = surf[:, [i, j]]
        g2 = np.sum(np.abs(q / a) ** p, axis=1)
        assert g2.max() <= 1 + 1e-9 and g2.max() > 0.99
    cloud = np.random.default_rng(0).uniform(-0.3, 0.3, (400, 3))
    fig = F.envelope_projection_figure(sq, cloud)
    inside = sq.gamma(cloud) <= 1 + 1e-9
    names = [t["name"] for t in fig["data"]]
    assert f"points inside ({inside.sum()})" in names and f"points outside ({(~inside).sum()})" in names
    assert {t["xaxis"] for t in fig["data"]} == {"x", "x2", "x3"}


def test_keyframe_indices_include_the_closest_approach() -> None:
    t = np.linspace(0, 1, 101)
    arrays = {
        "t": t,
        "ee": np.zeros((101, 3)),
        "box_position": np.zeros((101, 3)),
        "clearance": (t - 0.37) ** 2,
    }
    for n in (1, 2, 4, 6):
        idx = keyframe_indices(arrays, n)
        assert 37 in idx and len(idx) == n and idx == sorted(set(idx))


# --------------------------------------------------------------------------- CLI and gate


def _baseline_for(out_metrics: Path, path: Path, **overrides: float) -> Path:
    m = load_json(out_metrics)
    d = m["modes"]["dynamic"]
    checks = [
        {"metric": "modes.dynamic.successes", "better": "higher", "expected": d["successes"]},
        {
            "metric": "modes.dynamic.min_clearance.min",
            "better": "higher",
            "expected": d["min_clearance"]["min"],
            "abs_tol": 0.005,
        },
        {
            "metric": "lasa.ours.test_rmse",
            "better": "lower",
            "expected": m["lasa"]["ours"]["test_rmse"],
            "rel_tol": 0.2,
        },
        {
            "metric": "modes.dynamic.control_time_us.mean",
            "better": "lower",
            "expected": d["control_time_us"]["mean"],
            "factor": 3,
        },
    ]
    for c in checks:
        if c["metric"] in overrides:
            c["expected"] = overrides[c["metric"]]
    save_json(
        path,
        {
            "schema": "baseline/1",
            "profiles": [
                {"name": "fixture", "match": {"modes.dynamic.trials": d["trials"]}, "checks": checks}
            ],
        },
    )
    return path


def test_cli_report_and_gate(artifacts: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "r.html"
    metrics = out.with_name("metrics.json")
    cfg = tmp_path / "fast.toml"
    cfg.write_text("keyframes = 0\nviewer_trials_per_mode = 1\n")  # the gate does not need pictures
    run_report([artifacts["run"]], out, ReportOptions(lasa=artifacts["lasa"], config=cfg))
    base = _baseline_for(metrics, tmp_path / "baseline.json")
    args = (
        "report",
        str(artifacts["run"]),
        "-o",
        str(out),
        "--lasa",
        str(artifacts["lasa"]),
        "--config",
        str(cfg),
    )
    res = run_cli(*args, "--check", str(base))
    assert res.returncode == 0, res.stderr
    assert "dynamic" in res.stdout and "gate passed: 4 checks" in res.stdout
    # made worse on purpose: the baseline expects more than this run delivers
    m = load_json(metrics)
    worse = _baseline_for(
        metrics,
        tmp_path / "worse.json",
        **{
            "modes.dynamic.successes": m["modes"]["dynamic"]["successes"] + 1,
            "lasa.ours.test_rmse": m["lasa"]["ours"]["test_rmse"] / 2,
            "modes.dynamic.control_time_us.mean": m["modes"]["dynamic"]["control_time_us"]["mean"] / 4,
        },
    )
    res = run_cli(*args, "--check", str(worse))
    assert_clean_error(
        res,
        "3 metric(s) regressed",
        "modes.dynamic.successes",
        "lasa.ours.test_rmse",
        "modes.dynamic.control_time_us.mean",
    )
    assert "modes.dynamic.min_clearance.min" not in res.stderr
    assert load_json(metrics)["gate"]["passed"] is False  # the report of a regressed run is kept
    # accepting the new figures on purpose
    res = run_cli(*args, "--check", str(worse), "--update-baseline")
    assert res.returncode == 0, res.stderr
    assert "modes.dynamic.successes" in res.stdout
    assert check_baseline(load_json(metrics), worse).regressions == []


def test_cli_errors(artifacts: dict[str, Path], tmp_path: Path) -> None:
    assert_clean_error(
        run_cli("report", str(tmp_path / "nope"), "-o", str(tmp_path / "r.html")), "no such run folder"
    )
    out = tmp_path / "r.html"
    with pytest.raises(ConfigError, match="must be an .html"):
        run_report([artifacts["run"]], tmp_path / "r.pdf", ReportOptions())
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(DataError, match="bad.json: not valid JSON"):
        run_report([artifacts["run"]], out, ReportOptions(model=bad))
    assert not out.exists()  # no partial output
    with pytest.raises(SchemaError, match="expected 'bench/N'"):
        run_report([artifacts["run"]], out, ReportOptions(lasa=artifacts["model"]))
    with pytest.raises(
        ConfigError, match="--cloud needs --shape.*names none"
    ):  # no hooks: no embedded default
        bare_report([artifacts["run"]], out, ReportOptions(cloud=str(artifacts["cloud"])))
    with pytest.raises(ConfigError, match="needs --check"):
        run_report([artifacts["run"]], out, ReportOptions(update=True))
    cfg = tmp_path / "report.toml"
    cfg.write_text("viewer_trials = 3\n")
    with pytest.raises(ConfigError, match="unknown key 'viewer_trials'"):
        run_report([artifacts["run"]], out, ReportOptions(config=cfg))
    assert not out.exists()


def test_config_toml_mirrors_defaults() -> None:
    from pipeline.config import load_config, to_dict
    from pipeline.report.config import ReportConfig

    repo = Path(__file__).resolve().parents[1]
    assert to_dict(load_config(ReportConfig, repo / "configs" / "report.toml")) == to_dict(ReportConfig())


def test_bench_json_in_page_and_metrics(artifacts: dict[str, Path], tmp_path: Path) -> None:
    from pipeline.artifacts import make_header

    control = save_json(
        tmp_path / "control.json",
        make_header("bench", params={"bench": "control", "quick": True}, tick_median_us=9.5, mj_step_us=12.0),
    )
    cfg = tmp_path / "fast.toml"
    cfg.write_text("keyframes = 0\n")
    out = tmp_path / "r.html"
    run_report([artifacts["run"]], out, ReportOptions(bench=(control, artifacts["lasa"]), config=cfg))
    m = load_json(out.with_name("metrics.json"))
    assert m["control"] == {"tick_median_us": 9.5, "mj_step_us": 12.0}
    assert m["lasa"]["shapes"] == ["Angle", "CShape"]  # a LASA JSON given with --bench counts as --lasa
    html = out.read_text(encoding="utf-8")
    assert '<section id="benchmarks">' in html and "tick_median_us" in html
    with pytest.raises(ConfigError, match="given twice"):
        run_report([artifacts["run"]], out, ReportOptions(bench=(control, control), config=cfg))


def test_box_geometry_fallback_agrees_with_the_simulation(tmp_path: Path) -> None:
    """The report draws the envelope where the controller evaluates it, with or without the
    simulation's mapping (pipeline.compose gives it to the report)."""
    from pipeline.compose import map_envelope
    from pipeline.config import to_dict
    from pipeline.report.obstacle import box_geometry
    from pipeline.sim.config import DodgeConfig

    cfg = to_dict(DodgeConfig())
    cfg["avoidance"]["max_power"] = 0  # no power cap: the paper's envelope as it is
    h = cfg["box"]["size"][2]
    for reference, off_z in (("base", -h / 2),):
        shape = tmp_path / f"{reference}.json"
        obj = load_json(make_shape(shape, frame="box"))
        obj["reference"] = reference
        save_json(shape, obj)
        sim = box_geometry({"config": cfg, "shape": str(shape)}, mapper=map_envelope)
        assert "pipeline.sim" in sim.source
        # a config the simulation cannot read falls back to the report's own rules, as does no mapper
        fb = box_geometry({"config": {**cfg, "unknown_table": {}}, "shape": str(shape)}, mapper=map_envelope)
        assert "pipeline.sim" not in fb.source
        alone = box_geometry({"config": cfg, "shape": str(shape)})
        assert alone.source == str(shape)
        for g in (sim, fb, alone):
            assert np.allclose(g.offset, [0.0, 0.0, off_z]), (reference, g.source)
            assert np.allclose(g.eta, cfg["avoidance"]["eta"])
            assert np.allclose(g.half, np.asarray(cfg["box"]["size"]) / 2)
        assert sim.shape.half_axes == fb.shape.half_axes and sim.shape.powers == fb.shape.powers


def test_keyframes_in_a_child_process(artifacts: dict[str, Path]) -> None:
    from pipeline.compose import KEYFRAMES_COMMAND
    from pipeline.report.keyframes import KeyframeUnavailable, render_in_subprocess

    npz = artifacts["run"] / "dynamic" / "trials" / "000.npz"
    frames = render_in_subprocess(npz, command=KEYFRAMES_COMMAND, gl="egl", n=2, width=64, height=48)
    assert len(frames) == 2 and all(png.startswith(b"\x89PNG") for _, png in frames)
    with pytest.raises(KeyframeUnavailable, match="no command"):
        render_in_subprocess(npz, command=(), gl="egl", n=1)
    try:  # OSMesa may be absent: then a clean reason, never a crash
        render_in_subprocess(npz, command=KEYFRAMES_COMMAND, gl="osmesa", n=1, width=32, height=32)
    except KeyframeUnavailable as e:
        assert "MUJOCO_GL=osmesa" in str(e)


def test_keyframes_fall_back_to_osmesa(artifacts: dict[str, Path], tmp_path: Path, monkeypatch) -> None:
    import pipeline.report.sections as S
    from pipeline.report.keyframes import KeyframeUnavailable

    calls = []

    class NoEGL:
        def __init__(self, *a: object, **k: object) -> None:
            raise KeyframeUnavailable("no offscreen OpenGL (MUJOCO_GL=egl; try egl or osmesa): EGL missing")

    def child(npz: Path, *, command: tuple[str, ...], gl: str, n: int, width: int, height: int) -> list:
        assert command[-1] == "keyframes"  # `pipeline keyframes` in a fresh interpreter
        calls.append(gl)
        return [(0.5, b"\x89PNG fake")]

    monkeypatch.setattr(S, "KeyframeRenderer", NoEGL)
    monkeypatch.setattr(S, "render_in_subprocess", child)
    monkeypatch.setenv("MUJOCO_GL", "egl")
    out = tmp_path / "r.html"
    run_report([artifacts["run"]], out, ReportOptions())
    assert calls == ["osmesa", "osmesa"]  # the dodge and the failure
    kf = load_json(out.with_name("metrics.json"))["keyframes"]
    assert [k["rendered"] for k in kf] == [True, True]


# --------------------------------------------------------------------------- the run's own inputs


def _run_naming(tmp_path: Path, **names: str) -> Path:
    run = make_run_folder(tmp_path / "run")
    info = load_json(run / "run.json")
    info.update(names)
    save_json(run / "run.json", info)
    return run


def test_report_shows_the_model_and_envelope_the_run_used(artifacts: dict[str, Path], tmp_path: Path) -> None:
    from pipeline.sim.commands import default_model_path

    cfg = tmp_path / "fast.toml"
    cfg.write_text("keyframes = 0\nviewer_trials_per_mode = 1\n")
    # run.json names files that exist: those are shown, without --model / --shape
    run = _run_naming(tmp_path / "a", model=str(artifacts["model"]), shape=str(artifacts["shape"]))
    out = tmp_path / "a" / "r.html"
    run_report([run], out, ReportOptions(config=cfg))
    html, m = out.read_text(), load_json(out.with_name("metrics.json"))
    assert f"{artifacts['model']} (the run&#x27;s run.json): K = " in html
    assert m["seds"]["components"] == len(load_json(artifacts["model"])["priors"])
    assert m["envelope"]["half_axes"] == load_json(artifacts["shape"])["half_axes"]
    assert "No model to show" not in html and "No envelope to show" not in html
    # the embedded default of another install stands for this install's
    other = "/elsewhere/site-packages/pipeline/sim/assets/default_model.json"
    run = _run_naming(tmp_path / "b", model=other)
    out = tmp_path / "b" / "r.html"
    run_report([run], out, ReportOptions(config=cfg))
    html, m = out.read_text(), load_json(out.with_name("metrics.json"))
    assert f"the embedded default (run.json names {other})" in html
    assert m["seds"]["components"] == len(load_json(default_model_path())["priors"])
    assert m["seds"]["attractor"] == load_json(default_model_path())["attractor"]
    # a file that is not here: said so, no model panel
    run = _run_naming(tmp_path / "c", model="/nowhere/model.json")
    out = tmp_path / "c" / "r.html"
    run_report([run], out, ReportOptions(config=cfg))
    html = out.read_text()
    assert "No model to show (run.json names /nowhere/model.json, which is not found here)" in html
    assert "seds" not in load_json(out.with_name("metrics.json"))
