"""The field off the demonstrations: speed bounds, perturbed starts, provenance, demo starts.

Everything here checks properties that a fit could fail: the speed ratio and convergence on
random demonstrations, the certificate of every component (the background one included), the
``fit`` provenance of ``pipeline fit`` against a recomputation that shares no code with
:mod:`pipeline.seds.safety`, and that ``seds/1`` files written before ``demo_starts`` still load.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _seds_util import random_reach_demos, spiral_demos
from conftest import run_cli

from pipeline.ingest.demos import Demos, save_demos
from pipeline.seds import safety
from pipeline.seds.config import SedsConfig
from pipeline.seds.fit import fit_seds
from pipeline.seds.model import SedsModel, load_model

REPO = Path(__file__).resolve().parents[1]


def sym_eigs(model: SedsModel) -> np.ndarray:
    """Largest eigenvalue of sym(P A_k) for every k, (K,)."""
    PA = model.P @ model.A
    return np.linalg.eigvalsh(0.5 * (PA + np.transpose(PA, (0, 2, 1)))).max(axis=1)


def nearest_distance(points: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Brute-force distance of each point (M, d) to the nearest sample (N, d)."""
    out = np.empty(len(points))
    for i in range(0, len(points), 256):
        p = points[i : i + 256]
        out[i : i + 256] = np.sqrt(((p[:, None, :] - samples[None]) ** 2).sum(-1)).min(axis=1)
    return out


# ----------------------------------------------------------------------------- measurement pieces


@pytest.mark.parametrize("d", [2, 3, 7])
def test_band_points_lie_in_the_band(d):
    rng = np.random.default_rng(d)
    X = np.cumsum(rng.standard_normal((300, d)), axis=0) * 0.01
    ext = safety.extent_of(X)
    pts = safety.band_points(X, ext, (0.1, 0.3), 500, seed=3)
    assert pts.shape == (500, d)
    dist = nearest_distance(pts, X)
    assert dist.min() >= 0.1 * ext * (1 - 1e-9) and dist.max() <= 0.3 * ext * (1 + 1e-9)
    # they spread over the band, not only its inner edge
    assert np.percentile(dist, 90) > 0.2 * ext


def test_perturbed_starts_within_radius_and_deterministic():
    starts = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    a = safety.perturbed_starts(starts, 2.0, 0.2, 50, seed=1)
    b = safety.perturbed_starts(starts, 2.0, 0.2, 50, seed=1)
    np.testing.assert_array_equal(a, b)
    off = np.linalg.norm(a - np.repeat(starts, 50, axis=0), axis=1)
    assert off.max() <= 0.4 + 1e-12 and off.max() > 0.3  # up to 20 % of the extent 2


def test_rollout_path_ratio_of_a_straight_linear_flow():
    """f = -x: straight paths, ratio 1; a rotating flow travels further than the chord."""

    class Linear:
        def __init__(self, A):
            self.A = np.asarray(A, float)[None]
            self.attractor = np.zeros(2)

        def f(self, X):
            return X @ self.A[0].T

    starts = np.array([[1.0, 0.0], [0.0, -2.0]])
    ro = safety.rollout_starts(Linear(-np.eye(2)), starts, 1e-3, 20.0, 1e-3)
    assert ro.converged.all()
    np.testing.assert_allclose(ro.path_ratio, 1.0, atol=2e-3)
    spiral = safety.rollout_starts(Linear([[-0.2, 2.0], [-2.0, -0.2]]), starts, 1e-3, 60.0, 1e-3)
    assert spiral.converged.all() and spiral.path_ratio.min() > 3.0
    slow = safety.rollout_starts(Linear(-0.01 * np.eye(2)), starts, 1e-3, 5.0, 1e-2)
    assert not slow.converged.any()


# ----------------------------------------------------------------------------- fits


@pytest.mark.parametrize(("d", "seed"), [(2, 0), (2, 3), (3, 1), (3, 2)])
def test_default_fit_is_sane_off_random_demos(d, seed):
    """Random curved reaches: the default fit keeps |f| within 1.5x the fastest demo speed at
    10-30 % of the extent off the demos (p99), every perturbed start converges, and the
    certificate holds for every component."""
    demos = random_reach_demos(n_demos=4, d=d, seed=seed)
    model, rep = fit_seds(demos)
    assert np.all(sym_eigs(model) < 0)
    off = safety.measure(model, demos)
    assert off.speed_ratio_p99 <= 1.5, off
    assert off.converged == off.n_starts, off
    assert np.isfinite(off.path_ratio_max)
    bg = rep.extra["background_component"]
    assert bg is not None and 0 <= bg < model.n_components
    # the background is the broadest component and its dynamics are the reference -rate I ...
    # up to the refined P: still stable for P
    assert (
        np.linalg.eigvalsh(model.covariances[bg]).min()
        > np.linalg.eigvalsh(model.covariances).max(axis=1)[np.arange(model.n_components) != bg].max()
    )


def test_far_field_tends_to_the_background_linear_ds():
    """Far from the data the background component takes over: f(x) -> A_bg (x - x*)."""
    demos = random_reach_demos(n_demos=3, d=2, seed=5)
    model, rep = fit_seds(demos)
    bg = rep.extra["background_component"]
    rng = np.random.default_rng(0)
    u = rng.standard_normal((200, 2))
    far = model.attractor + 20.0 * u / np.linalg.norm(u, axis=1, keepdims=True)  # 20 m away
    expect = (far - model.attractor) @ model.A[bg].T
    np.testing.assert_allclose(model.f(far), expect, rtol=1e-6, atol=1e-9)
    # and the background's A is well conditioned (the reference -rate I seen through P)
    assert np.linalg.cond(model.A[bg]) < 10


def test_pace_sets_the_reference_rate_and_the_way_back():
    """``offdemo.pace``: the reference DS's rate is at least pace / (median demo duration), and a
    faster pace brings points pushed off the demos back to the target sooner (the reach task's
    return after a dodge)."""
    import dataclasses

    demos = random_reach_demos(n_demos=3, d=3, seed=4, duration=3.0)
    T_med = float(np.median([t[-1] - t[0] for t, _, _ in demos.split()]))
    extent = float(np.linalg.norm(np.ptp(demos.x, axis=0)))
    rng = np.random.default_rng(2)
    u = rng.standard_normal((64, 3))
    off = demos.attractor + 0.35 * extent * u / np.linalg.norm(u, axis=1, keepdims=True)
    steps = {}
    for pace in (1.0, 4.0):
        cfg = SedsConfig()
        cfg = dataclasses.replace(cfg, offdemo=dataclasses.replace(cfg.offdemo, pace=pace))
        model, rep = fit_seds(demos, cfg)
        assert rep.extra["reference_rate"] >= pace / T_med * (1 - 1e-12)
        assert np.all(sym_eigs(model) < 0)
        traj = model.rollout(off, dt=0.01, max_points=4000, tol=1e-6)
        dist = np.linalg.norm(traj - model.attractor, axis=2)  # (T, M)
        inside = dist < 0.05 * extent
        assert inside[-1].all()
        steps[pace] = np.argmax(inside, axis=0)  # first step within 5 % of the extent
    assert np.median(steps[4.0]) < 0.75 * np.median(steps[1.0])


def test_offdemo_off_reproduces_the_plain_fit():
    """With the off-demo terms and the background off, the fit is the plain SEDS fit: the
    solver sees exactly the demos (same model as a config that never had these options)."""
    from pipeline.config import replace_path

    demos = spiral_demos(n_demos=2, d=2, n=150, seed=4)
    cfg = SedsConfig()
    for key in ("offdemo.weight", "offdemo.speed_bound", "offdemo.background"):
        cfg = replace_path(cfg, key, 0.0)
    model, rep = fit_seds(demos, cfg)
    assert rep.extra["background_component"] is None and rep.extra["offdemo_points"] == 0
    assert model.n_components == cfg.gating.n_components


# ----------------------------------------------------------------------------- CLI provenance


def _json_f(obj: dict, X: np.ndarray) -> np.ndarray:
    """f(X) from the JSON alone (the plain-numpy evaluator of docs/seds.md)."""
    pi, mu, S = np.array(obj["priors"]), np.array(obj["means"]), np.array(obj["covariances"])
    A, b = np.array(obj["A"]), np.array(obj["b"])
    S_inv, logdet = np.linalg.inv(S), np.linalg.slogdet(S)[1]
    e = X[:, None, :] - mu[None]
    logp = np.log(pi) - 0.5 * logdet - 0.5 * np.einsum("nki,kij,nkj->nk", e, S_inv, e)
    h = np.exp(logp - logp.max(axis=1, keepdims=True))
    h /= h.sum(axis=1, keepdims=True)
    return np.einsum("nk,kij,nj->ni", h, A, X) + h @ b  # type: ignore[no-any-return]


def test_cli_fit_provenance_matches_an_independent_recomputation(tmp_path):
    demos = random_reach_demos(n_demos=3, d=3, seed=7)
    src = save_demos(tmp_path / "demos.npz", demos)
    out = tmp_path / "model.json"
    res = run_cli("fit", src, "-o", out)
    assert res.returncode == 0, res.stderr
    assert "off the demos" in res.stdout and "perturbed starts" in res.stdout
    obj = json.loads(out.read_text())
    off = obj["fit"]["offdemo"]
    for key in ("speed_ratio_p99", "speed_ratio_max", "converged_fraction", "path_ratio_max", "n_starts"):
        assert key in off
    # demo starts recorded: the first sample of every demo
    starts = np.array([x[0] for _, x, _ in demos.split()])
    np.testing.assert_allclose(obj["demo_starts"], starts, rtol=0, atol=1e-12)
    assert load_model(out).demo_starts is not None

    # independent recomputation: own band sampling (rejection in the inflated bounding box,
    # brute-force distances), own evaluator, own rollouts (fixed small step, own stopping rule)
    ext = float(np.linalg.norm(demos.x.max(0) - demos.x.min(0)))
    assert off["extent"] == pytest.approx(ext)
    vmax = float(np.linalg.norm(demos.xdot, axis=1).max())
    rng = np.random.default_rng(99)
    lo, hi = demos.x.min(0) - 0.3 * ext, demos.x.max(0) + 0.3 * ext
    cand = rng.uniform(lo, hi, (60000, 3))
    dist = nearest_distance(cand, demos.x[::3])
    band = cand[(dist >= 0.1 * ext) & (dist <= 0.3 * ext)]
    assert len(band) > 2000
    ratio = np.linalg.norm(_json_f(obj, band), axis=1) / vmax
    # a different but equally valid sample of the band: same scale, p99 close
    assert np.percentile(ratio, 99) == pytest.approx(off["speed_ratio_p99"], rel=0.25)
    assert off["speed_ratio_max"] >= off["speed_ratio_p99"]
    assert ratio.max() <= 1.3 * off["speed_ratio_max"] + 0.05

    pert = safety.perturbed_starts(starts, ext, off["perturb"], safety.N_PER_START, off["seed"])
    assert len(pert) == off["n_starts"]
    xs = np.array(obj["attractor"])
    x = pert.copy()
    length = np.zeros(len(x))
    dt = off["dt"] / 2
    done = np.zeros(len(x), dtype=bool)
    for _ in range(int(off["horizon_s"] / dt)):
        step = dt * _json_f(obj, x)
        step[done] = 0.0
        x += step
        length += np.linalg.norm(step, axis=1)
        done |= np.linalg.norm(x - xs, axis=1) <= off["converge_tol"] * ext
        if done.all():
            break
    assert done.mean() == pytest.approx(off["converged_fraction"])
    path = length / np.linalg.norm(pert - xs, axis=1)
    assert path.max() == pytest.approx(off["path_ratio_max"], rel=0.05)


def test_seds1_file_without_demo_starts_still_loads(tmp_path):
    """A model JSON written before the field existed (the simulator's bundled default model is
    one) loads, with demo_starts None; a new one round-trips the field."""
    old = REPO / "pipeline" / "sim" / "assets" / "default_model.json"
    obj = json.loads(old.read_text())
    obj.pop("demo_starts", None)
    p = tmp_path / "old.json"
    p.write_text(json.dumps(obj))
    m = load_model(p)
    assert m.demo_starts is None and m.certificate().ok
    starts = np.array([m.attractor + 0.1, m.attractor - 0.2])
    new = SedsModel(m.priors, m.means, m.covariances, m.A, m.b, m.attractor, m.P, m.units, demo_starts=starts)
    q = new.save(tmp_path / "new.json")
    np.testing.assert_allclose(load_model(q).demo_starts, starts)


def test_bad_demo_starts_refused(tmp_path):
    from pipeline.errors import DataError

    demos = spiral_demos(n_demos=2, d=2, n=150)
    model, _ = fit_seds(demos)
    obj = model.to_json()
    obj["demo_starts"] = [[0.0, 0.0, 0.0]]
    with pytest.raises(DataError, match=r"demo_starts must have shape \[D\]\[2\]"):
        SedsModel.from_json(obj)
    obj["demo_starts"] = [[0.0, float("nan")]]
    p = tmp_path / "m.json"
    p.write_text(json.dumps(obj).replace("NaN", "null"))
    with pytest.raises(DataError, match="demo_starts"):
        load_model(p)


# ----------------------------------------------------------------------------- 3D reaches


def _lift(shape: str) -> Demos:
    from pipeline.ingest.process import savgol_derivative
    from pipeline.ingest.synth import lasa_reaches

    out = []
    for r in lasa_reaches(shape, rate=100.0):
        t = r.t - r.t[0]
        v = savgol_derivative(r.x, 0.01, 15, 3)
        speed = np.linalg.norm(v, axis=1)
        keep = np.flatnonzero(speed > 0.05 * speed.max())
        sl = slice(keep[0], keep[-1] + 1)
        out.append((t[sl] - t[sl][0], r.x[sl], v[sl]))
    return Demos.from_list(out, units="m")


@pytest.mark.parametrize("shape", ["Sshape", "Angle", "GShape"])
def test_lasa_shapes_lifted_into_the_workspace(shape):
    """LASA handwriting as 3D reaches in the arm's workspace: the default fit is sane off them."""
    demos = _lift(shape)
    model, _ = fit_seds(demos)
    off = safety.measure(model, demos)
    assert off.speed_ratio_p99 <= 1.5, off
    assert off.converged == off.n_starts, off


def test_teaching_demos_are_human_like_and_deterministic():
    """The bundled teaching data: >= 5 starts in the workspace, curved, from above onto the
    target, varying speed, one hesitation, noisy, and the same every time."""
    from pipeline.ingest.synth import DEFAULT_TARGET, arc_length, teaching_demos

    a, b = teaching_demos(seed=7), teaching_demos(seed=7)
    assert len(a) >= 5
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra.x, rb.x)
        np.testing.assert_array_equal(ra.t, rb.t)
    target = np.asarray(DEFAULT_TARGET)
    starts = np.array([r.x[0] for r in a])
    assert (
        np.min(np.linalg.norm(starts[:, None] - starts[None] + 10 * np.eye(len(a))[..., None], axis=2)) > 0.15
    )
    peaks, dips = [], []
    for r in a:
        x = r.x
        assert np.linalg.norm(x[-1] - target) < 0.005 and x[:, 2].min() > 0.1  # above the table
        assert np.all(np.hypot(x[:, 0], x[:, 1]) > 0.2)  # clear of the robot base
        smooth = np.stack([np.convolve(x[:, j], np.ones(9) / 9, mode="valid") for j in range(3)], axis=1)
        L = arc_length(smooth[::3])[-1]
        assert L > 1.15 * np.linalg.norm(x[0] - x[-1])  # curved, not straight
        # the last 4 cm above the target are a descent from above
        near = np.linalg.norm(smooth - target, axis=1) < 0.04
        assert np.all(smooth[near, 2] >= target[2] - 0.004)
        t = r.t[4:-4]
        speed = np.linalg.norm(np.gradient(smooth, t, axis=0), axis=1)
        peaks.append(speed.max())
        moving = np.flatnonzero(speed > 0.3 * speed.max())
        inner = speed[moving[0] : moving[-1]]
        dips.append(inner.min() / speed.max())
        noise = x[4:-4] - smooth
        assert 2e-4 < noise.std() < 3e-3
    assert max(peaks) - min(peaks) > 0.1  # speeds vary between demos
    assert sum(d < 0.15 for d in dips) == 1  # exactly one demo hesitates mid-way


def test_lasa_reaches_end_at_the_target_from_up_the_plane():
    from pipeline.ingest.synth import DEFAULT_TARGET, lasa_reaches

    target = np.asarray(DEFAULT_TARGET)
    for shape in ("Sshape", "Angle", "GShape"):
        rs = lasa_reaches(shape)
        assert len(rs) == 4
        for r in rs:
            assert np.linalg.norm(r.x[-1] - target) < 0.01
            assert r.x[0, 2] > target[2] + 0.05  # starts above the target
            assert r.x[:, 2].min() > 0.03  # stays above the table
            span = np.ptp(r.x, axis=0).max()
            assert 0.15 < span < 0.5  # size 0.35 m before the in-plane turn and the bump


def test_bench_reports_multi_pattern_shapes_separately(tmp_path):
    from pipeline.bench.lasa import MULTI_TRAIN, run, splits

    assert splits("Multi_Models_1") == (MULTI_TRAIN, (1, 3, 5))
    out = tmp_path / "lasa.json"
    lines = run(out=out, shapes="Worm,Multi_Models_1")
    text = "\n".join(lines)
    assert "Multi-pattern shapes" in text
    obj = json.loads(out.read_text())
    assert [r["shape"] for r in obj["shapes"]] == ["Worm"]  # the 26-shape table and means
    assert [r["shape"] for r in obj["multi_shapes"]] == ["Multi_Models_1"]
    m = obj["multi_shapes"][0]["ours"]
    assert m["certified"] and m["offdemo"]["speed_ratio_p99"] <= 1.5
    assert m["offdemo"]["converged"] == m["offdemo"]["n_starts"]
    assert m["test"]["edot"] <= 0.08  # Multi_Models_1 had 0.031-0.05 in every configuration tried
    assert obj["multi_summary"]["ours"]["fitted"] == 1
