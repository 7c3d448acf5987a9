"""Per-link clearance of whole-arm trials through the run folders, metrics.json and the report;
run.json's robot label of the built-in arms."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from _report_util import make_run_folder

from pipeline.artifacts import load_json
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.errors import DataError
from pipeline.report.commands import ReportOptions
from pipeline.report.commands import run_report as bare_report
from pipeline.report.figures import closest_link_at, link_clearance_figure
from pipeline.runs import RunFolder, TrialSummary, aggregate, link_stats, run_metrics


def _info(index: int, links: dict[str, float] | None = None, **extra: object) -> dict:
    info: dict = {"index": index, "avoidance": "dynamic", "success": True, "min_clearance": 0.05, **extra}
    if links is not None:
        info["link_clearance"] = links
    return info


def _figures(html: str) -> dict:
    m = re.search(r'<script type="application/json" id="report-figures">(.*?)</script>', html, re.S)
    assert m, "figure data block missing"
    return json.loads(m.group(1))


# --------------------------------------------------------------------------- trial/1 and aggregate


def test_trial_summary_reads_link_fields_and_old_trials_lack_them():
    s = TrialSummary.from_json(_info(0, {"a": 0.2, "b": -0.01}, closest_link="b"))
    assert s.link_clearance == {"a": 0.2, "b": -0.01} and s.closest_link == "b"
    old = TrialSummary.from_json(_info(1))
    assert old.link_clearance is None and old.closest_link is None
    # a trial that records the clearances but not the closest link: the least one
    assert TrialSummary.from_json(_info(2, {"a": 0.3, "b": 0.1, "c": 0.2})).closest_link == "b"


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"link_clearance": [0.1]}, "'link_clearance' must map link names"),
        ({"link_clearance": {"a": "x"}}, "'link_clearance' must map link names"),
        ({"link_clearance": {"a": float("inf")}}, "'link_clearance' must map link names"),
        ({"link_clearance": {"a": 0.1}, "closest_link": 3}, "'closest_link' must be a link name"),
        ({"link_clearance": {"a": 0.1}, "closest_link": "z"}, "'closest_link' names 'z'"),
    ],
)
def test_bad_link_fields_are_refused_naming_the_file(change: dict, needle: str):
    with pytest.raises(DataError, match=f"t.json: .*{needle}"):
        TrialSummary.from_json({**_info(0), **change}, "t.json")


def test_link_stats_min_median_and_closest_counts():
    rows = [
        ({"l1": 0.30, "l2": 0.10, "l3": 0.20}, "l2"),
        ({"l1": 0.20, "l2": 0.05, "l3": -0.02}, "l3"),
        ({"l1": 0.10, "l2": 0.15, "l3": 0.40}, "l1"),
        ({"l1": 0.25, "l2": 0.01, "l3": 0.30}, "l2"),
    ]
    trials = [TrialSummary.from_json(_info(i, lc, closest_link=c)) for i, (lc, c) in enumerate(rows)]
    trials.append(TrialSummary.from_json(_info(9)))  # an old-format trial is left out of the links
    st = link_stats(trials)
    assert st is not None and st.trials == 4 and st.names == ("l1", "l2", "l3")
    assert st.min == {"l1": 0.10, "l2": 0.01, "l3": -0.02}
    assert st.median == pytest.approx({"l1": 0.225, "l2": 0.075, "l3": 0.25})
    assert st.closest == {"l1": 1, "l2": 2, "l3": 1}
    a = aggregate(trials)
    assert a.trials == 5 and a.links == st
    m = run_metrics(a, {})
    assert m["links"] == {
        "l1": {"min": 0.10, "median": pytest.approx(0.225), "closest": 1},
        "l2": {"min": 0.01, "median": pytest.approx(0.075), "closest": 2},
        "l3": {"min": -0.02, "median": pytest.approx(0.25), "closest": 1},
    }


def test_old_format_trials_give_no_links_and_the_same_metrics_keys():
    a = aggregate([TrialSummary.from_json(_info(i)) for i in range(3)])
    assert a.links is None and link_stats([]) is None
    assert "links" not in run_metrics(a, {})


# --------------------------------------------------------------------------- figure


def test_link_figure_is_2d_grouped_bars_in_mm_with_a_zero_line():
    modes = {
        "dynamic": {"avoidance": "dynamic", "links": {"a": {"min": 0.1, "median": 0.2, "closest": 0}}},
        "none": {
            "avoidance": "none",
            "links": {
                "a": {"min": -0.004, "median": 0.001, "closest": 2},
                "b": {"min": 0.3, "median": 0.4, "closest": 1},
            },
        },
        "old": {"avoidance": "cbf"},  # no links: no bars
    }
    fig = link_clearance_figure(modes)
    assert {tr["type"] for tr in fig["data"]} == {"scatter"} and "scene" not in fig["layout"]
    bars = [tr for tr in fig["data"] if tr["mode"] == "lines"]
    assert [b["name"] for b in bars] == ["dynamic", "none"]
    # each bar from 0 to the least clearance in mm, at the link's slot, the modes side by side
    dyn, none = bars
    assert dyn["y"] == [0.0, 100.0, None]
    assert none["y"] == [0.0, pytest.approx(-4.0), None, 0.0, pytest.approx(300.0), None]
    assert dyn["x"][0] < none["x"][0] < 0.5 < none["x"][3] < 1.5  # grouped around slots 0 and 1
    assert fig["layout"]["xaxis"]["ticktext"] == ["a", "b"]
    (zero,) = fig["layout"]["shapes"]
    assert (zero["y0"], zero["y1"]) == (0, 0)


def test_closest_link_at_the_closest_approach():
    t = np.arange(4.0)
    lc = np.array([[0.3, 0.2], [0.1, 0.15], [0.2, 0.05], [0.3, 0.3]])
    info = {"link_clearance": {"upper": 0.1, "lower": 0.05}, "closest_link": "lower"}
    assert closest_link_at({"t": t, "link_clearance": lc}, info, 1) == "upper"
    assert closest_link_at({"t": t, "link_clearance": lc}, info, 2) == "lower"
    assert closest_link_at({"t": t}, info, 1) == "lower"  # no per-sample array: the trial's
    assert closest_link_at({"t": t}, {}, 1) is None


# --------------------------------------------------------------------------- a real campaign


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from pipeline.sim.commands import SimulateOptions, run_simulate

    out = tmp_path_factory.mktemp("links") / "run"
    run_simulate(
        out, SimulateOptions(trials=3, seed=0, modes=(AvoidanceMode.DYNAMIC, AvoidanceMode.NONE), workers=1)
    )
    return out


def test_real_trials_aggregate_to_per_link_metrics(campaign: Path):
    top = load_json(campaign / "metrics.json", "metrics")
    for mode in ("dynamic", "none"):
        trials = RunFolder(campaign / mode).trials()
        infos = [load_json(t.json_path, "trial") for t in trials if t.json_path]
        links = top["modes"][mode]["links"]
        assert load_json(campaign / mode / "metrics.json", "metrics")["links"] == links
        assert list(links) == list(infos[0]["link_clearance"])  # base to flange, as the trials list them
        for name, v in links.items():
            per = [i["link_clearance"][name] for i in infos]
            assert v["min"] == min(per) and v["median"] == pytest.approx(float(np.median(per)))
            assert v["closest"] == sum(i["closest_link"] == name for i in infos)
        assert sum(v["closest"] for v in links.values()) == 3
        # the least link clearance is the trial's min clearance (the robot–obstacle distance)
        assert min(v["min"] for v in links.values()) == pytest.approx(
            top["modes"][mode]["min_clearance"]["min"], abs=1e-9
        )
    assert min(v["min"] for v in top["modes"]["none"]["links"].values()) < 0  # no avoidance: it hits


def test_report_shows_the_per_link_figure_and_counts(campaign: Path, tmp_path: Path):
    out = tmp_path / "report.html"
    cfg = tmp_path / "report.toml"
    cfg.write_text("keyframes = 0\nviewer_trials_per_mode = 1\n")
    bare_report([campaign], out, ReportOptions(config=cfg))
    html = out.read_text(encoding="utf-8")
    metrics = load_json(out.with_name("metrics.json"), "metrics")
    run_top = load_json(campaign / "metrics.json", "metrics")
    for mode in ("dynamic", "none"):
        assert metrics["modes"][mode]["links"] == run_top["modes"][mode]["links"]
    assert 'id="links"' in html and "closest link: counts" in html
    figs = _figures(html)
    fig = figs["figures"]["links"]
    assert "scene" not in fig["layout"] and all(tr["type"] == "scatter" for tr in fig["data"])
    # the counts table: one row per mode, the counts of the metrics, their sum = the trials
    sec = html[html.index('id="links"') : html.index("</section>", html.index('id="links"'))]
    names = list(metrics["modes"]["dynamic"]["links"])
    for mode in ("dynamic", "none"):
        counts = [str(metrics["modes"][mode]["links"][n]["closest"]) for n in names]
        row = "".join(f"<td>{c}</td>" for c in [mode, *counts, "3"])
        assert row in sec, (mode, row)
    # the viewer names the closest link at the closest approach
    entry = next(iter(figs["viewer"].values()))
    (ann,) = entry["speed"]["layout"]["annotations"]
    assert ann["text"].removeprefix("closest: ") in names
    assert "(link " in entry["caption"]


def test_report_of_old_format_trials_has_no_link_section(tmp_path: Path):
    run = make_run_folder(tmp_path / "run")
    out = tmp_path / "r" / "report.html"
    cfg = tmp_path / "report.toml"
    cfg.write_text("keyframes = 0\n")
    bare_report([run], out, ReportOptions(config=cfg))
    html = out.read_text(encoding="utf-8")
    assert 'id="links"' not in html and "links" not in _figures(html)["figures"]
    assert "links" not in load_json(out.with_name("metrics.json"), "metrics")["modes"]["dynamic"]
    entry = next(iter(_figures(html)["viewer"].values()))
    assert entry["speed"]["layout"]["annotations"] == []


# --------------------------------------------------------------------------- run.json robot


@pytest.mark.parametrize(("robot", "label"), [(None, "builtin:kuka_lwr4"), ("iiwa14", "builtin:iiwa14")])
def test_run_json_names_the_builtin_arm(tmp_path: Path, robot: str | None, label: str):
    from pipeline.sim.campaign import run_campaign
    from pipeline.sim.commands import load_inputs

    ctx = load_inputs(robot=robot)
    assert ctx.robot_name == (robot or "lwr4")
    run_campaign(tmp_path / "run", [], ctx, workers=1)
    assert load_json(tmp_path / "run" / "run.json", "run")["robot"] == label


def test_builtin_name_from_the_mjcf_and_the_labels():
    from pipeline.robots import builtin_robot
    from pipeline.sim.campaign import _robot_label
    from pipeline.sim.context import _builtin_name

    assert _builtin_name(builtin_robot("panda").mjcf) == "panda"
    assert _builtin_name(None) == "lwr4" and _builtin_name("<mujoco/>") is None
    assert _robot_label("panda") == "builtin:panda" and _robot_label(None) == "builtin:mjcf"
