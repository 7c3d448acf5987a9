"""SEDS fit: gating, P-QLF, SDP, refinement, certificate + convergence, CLI and bad input."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
from _seds_util import spiral_demos
from conftest import assert_clean_error, run_cli

from pipeline.config import load_config
from pipeline.errors import DataError, FitError
from pipeline.ingest.demos import Demos, save_demos
from pipeline.seds.config import GatingConfig, RefineConfig, SedsConfig
from pipeline.seds.dynamics import build_regressor, learn_lyapunov, pqlf_objective, solve_A
from pipeline.seds.fit import fit_seds
from pipeline.seds.gating import fit_gating, responsibilities
from pipeline.seds.model import load_model
from pipeline.seds.refine import Layout, Mixture, Objective, refine

REPO = Path(__file__).resolve().parents[1]
FAST = SedsConfig(gating=GatingConfig(n_components=3), refine=RefineConfig(max_iter=40))


def test_toml_mirrors_defaults():
    assert load_config(SedsConfig, REPO / "configs" / "seds.toml") == SedsConfig()


def assert_certified_and_converging(model, demos: Demos, tol_frac: float = 0.01) -> None:
    cert = model.certificate()
    assert cert.ok and cert.max_eig < 0
    np.testing.assert_allclose(model.f(model.attractor), 0.0, atol=1e-9)
    starts = np.stack([x[0] for _, x, _ in demos.split()])
    extent = np.linalg.norm(demos.x.max(0) - demos.x.min(0))
    traj = model.rollout(starts, dt=0.005, max_points=6000)
    assert np.all(np.linalg.norm(traj[-1] - model.attractor, axis=1) < tol_frac * extent)


@pytest.mark.parametrize("d", [2, 3, 7])
def test_fit_any_dimension_certified_and_converges(d):
    demos = spiral_demos(n_demos=3, d=d, n=200, seed=d, attractor=np.linspace(0.3, 0.5, d))
    model, rep = fit_seds(demos, FAST)
    # K = 3 fitted components plus the background one (docs/seds.md, "Off the demonstrations")
    assert model.dim == d and model.n_components == 3 + 1 and rep.extra["background_component"] == 3
    assert_certified_and_converging(model, demos)
    assert rep.refine_cost is not None and rep.refine_cost[1] <= rep.refine_cost[0]
    # the data come from a stable linear system: the fit must reproduce its velocities closely
    err = np.linalg.norm(model.f(demos.x) - demos.xdot, axis=1).mean()
    assert err < 0.05 * np.linalg.norm(demos.xdot, axis=1).mean()


def test_lasa_shape_with_defaults_certified_and_converges():
    from pipeline.ingest.lasa import load_lasa

    lasa = load_lasa("Angle")  # metres
    demos = Demos.from_list([(d.t, d.pos, d.vel) for d in lasa[:4]])
    model, rep = fit_seds(demos)
    assert rep.stride == 2 and rep.n_samples == 2000  # ds-opt protocol: every 2nd sample
    assert_certified_and_converging(model, demos)
    # held-out demos 5-7 also converge to the attractor (within 1 mm)
    test_starts = np.stack([d.pos[38] for d in lasa[4:]])
    traj = model.rollout(test_starts, dt=0.01, max_points=2999, tol=1e-4)
    assert np.all(np.linalg.norm(traj[-1] - model.attractor, axis=1) < 1e-3)


def test_fit_is_unit_invariant():
    """Demos in mm give the same model as in m (relative settings): f_mm(1000 x) = 1000 f_m(x)."""
    d_m = spiral_demos(n_demos=2, d=2, n=150, seed=3, attractor=np.array([0.2, -0.1]))
    d_mm = Demos.from_list([(t, 1000 * x, 1000 * v) for t, x, v in d_m.split()], 1000 * d_m.attractor, "mm")
    m_m, _ = fit_seds(d_m, FAST)
    m_mm, _ = fit_seds(d_mm, FAST)
    X = d_m.x[::7]
    np.testing.assert_allclose(
        m_mm.f(1000 * X), 1000 * m_m.f(X), rtol=1e-3, atol=1e-3 * np.abs(d_mm.xdot).max()
    )


def test_learned_P_beats_identity_on_elongated_flow():
    # xdot = A x with A stable for P = diag(1, 10) but xdot.x > 0 in places (P = I violated)
    rng = np.random.default_rng(0)
    A = np.array([[-1.0, 8.0], [-0.9, -1.0]])
    X = rng.standard_normal((400, 2))
    V = X @ A.T
    P = learn_lyapunov(X, V)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    np.testing.assert_allclose(np.trace(P), 2.0)
    assert pqlf_objective(P, X, V, 1e-4) < pqlf_objective(np.eye(2), X, V, 1e-4) - 1e-3


def test_sdp_satisfies_constraint_and_recovers_stable_truth():
    rng = np.random.default_rng(1)
    d, K = 3, 2
    X = rng.standard_normal((300, d))
    H = responsibilities(
        X, np.array([0.5, 0.5]), np.array([[1.0, 0, 0], [-1.0, 0, 0]]), np.stack([np.eye(d)] * K)
    )
    S = rng.standard_normal((K, d, d))
    A_true = (
        S - np.transpose(S, (0, 2, 1)) - 2.0 * np.eye(d)
    )  # sym part -2 I: strictly feasible for eps = 0.1
    V = np.einsum("nk,kij,nj->ni", H, A_true, X)
    A = solve_A(build_regressor(X, V, H), np.eye(d), eps=0.1)
    np.testing.assert_allclose(A, A_true, atol=1e-4)
    # an unstable truth: the constraint must bind and hold
    V_bad = np.einsum("nk,kij,nj->ni", H, -A_true, X)
    A2 = solve_A(build_regressor(X, V_bad, H), np.eye(d), eps=0.1)
    sym = 0.5 * (A2 + np.transpose(A2, (0, 2, 1)))
    assert np.linalg.eigvalsh(sym).max() <= -0.05 + 1e-6


def test_sdp_non_optimal_status_is_fit_error(monkeypatch):
    def fake_solve(self, *a, **k):
        self._status = "infeasible"
        return np.inf

    monkeypatch.setattr(cp.Problem, "solve", fake_solve)
    monkeypatch.setattr(cp.Problem, "status", property(lambda self: self._status))
    rng = np.random.default_rng(0)
    X = rng.standard_normal((50, 2))
    reg = build_regressor(X, -X, np.ones((50, 1)))
    with pytest.raises(FitError, match=r"K=1, d=2, 4 variables.*status 'infeasible'"):
        solve_A(reg, np.eye(2), 0.1)


def test_refine_gradient_matches_finite_differences():
    rng = np.random.default_rng(2)
    for K, d, rp in ((3, 2, True), (2, 3, False)):
        X, V = rng.standard_normal((40, d)), rng.standard_normal((40, d))
        lay = Layout(K, d, rp)
        th = 0.3 * rng.standard_normal(lay.size)
        obj = Objective(X, V, lay, 0.1, 0.5, 1e-2, th + 0.1, np.eye(d) + 0.1, rate=0.3)
        _, g = obj(th)
        E = np.eye(lay.size) * 1e-6
        num = np.array([(obj(th + e)[0] - obj(th - e)[0]) / 2e-6 for e in E])
        np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-7 * np.abs(g).max())


def test_refine_keeps_certificate_and_lowers_cost():
    demos = spiral_demos(n_demos=2, d=2, n=150)
    X, V = demos.x - demos.attractor, demos.xdot
    gate = fit_gating(X, V, GatingConfig(n_components=3))
    H = responsibilities(X, gate.priors, gate.means, gate.covariances)
    P = np.array([[1.5, 0.3], [0.3, 0.5]])
    A = solve_A(build_regressor(X, V, H), P, eps=0.1)
    r = refine(X, V, Mixture(gate.priors, gate.means, gate.covariances, A, P), 0.1, max_iter=30)
    assert r.cost_after <= r.cost_before
    PA = r.mixture.P @ r.mixture.A
    assert np.linalg.eigvalsh(PA + np.transpose(PA, (0, 2, 1))).max() <= -0.1 + 1e-9
    np.testing.assert_allclose(r.mixture.priors.sum(), 1.0)
    assert np.all(np.linalg.eigvalsh(r.mixture.covariances) > 0)


def test_convergence_check_refuses_slow_model():
    from _seds_util import simple_model

    from pipeline.seds.fit import check_convergence

    demos = spiral_demos(n_demos=2, d=2, n=100, attractor=np.array([1.0, 2.0]))
    m = simple_model(d=2, K=2)
    slow = dataclasses.replace(m, A=m.A * 1e-4, b=m.b * 1e-4)  # certified, but far too slow
    assert slow.certificate().ok
    with pytest.raises(FitError, match="refusing to write the model"):
        check_convergence(slow, demos, 0.2, SedsConfig(), "demos.npz")
    assert max(check_convergence(m, demos, 0.2, SedsConfig(), "demos.npz")) <= 0.01 * 0.2


def test_fewer_samples_than_K_needs():
    demos = spiral_demos(n_demos=1, d=2, n=30)
    with pytest.raises(FitError, match=r"too few for K=5 components in 2D: need at least 50"):
        fit_seds(demos, SedsConfig(gating=GatingConfig(n_components=5)))


def test_demos_without_shared_attractor():
    good = spiral_demos(n_demos=2, d=2, n=100)
    parts = good.split()
    t, x, v = parts[1]
    shifted = Demos.from_list([parts[0], (t, x + np.array([0.05, 0.0]), v)], attractor=good.attractor)
    with pytest.raises(DataError, match="do not share an attractor: demo 2 ends"):
        fit_seds(shifted, FAST)


def test_single_demo_is_allowed():
    demos = spiral_demos(n_demos=1, d=2, n=200)
    model, _ = fit_seds(demos, FAST)
    assert_certified_and_converging(model, demos)


def test_one_dimensional_demos_refused():
    t = np.linspace(0, 1, 50)
    demos = Demos.from_list([(t, np.exp(-t)[:, None], -np.exp(-t)[:, None])], attractor=np.zeros(1))
    with pytest.raises(DataError, match="d >= 2"):
        fit_seds(demos, FAST)


# ----------------------------------------------------------------------------- CLI


def _write_demos(tmp_path: Path, demos: Demos, name: str = "demos.npz") -> Path:
    return save_demos(tmp_path / name, demos)


def _fast_toml(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "seds.toml"
    p.write_text("[gating]\nn_components = 3\n" + extra + "[refine]\nmax_iter = 40\n")
    return p


def test_cli_fit_writes_certified_model(tmp_path):
    demos = spiral_demos(n_demos=3, d=3, n=150, attractor=np.array([0.5, 0.0, 0.2]))
    src = _write_demos(tmp_path, demos)
    out = tmp_path / "model.json"
    res = run_cli("fit", src, "-o", out, "--config", _fast_toml(tmp_path))
    assert res.returncode == 0, res.stderr
    assert "certificate" in res.stdout
    model = load_model(out)  # validates fields, shapes and the certificate
    obj = json.loads(out.read_text())
    assert obj["schema"] == "seds/1" and obj["units"] == "m" and obj["dim"] == 3
    assert_certified_and_converging(model, demos)


def test_cli_bad_attractor(tmp_path):
    good = spiral_demos(n_demos=2, d=2, n=100)
    parts = good.split()
    t, x, v = parts[0]
    bad = Demos.from_list([(t, x + np.array([0.0, 0.08]), v), parts[1]], attractor=good.attractor)
    out = tmp_path / "m.json"
    res = run_cli("fit", _write_demos(tmp_path, bad), "-o", out, "--config", _fast_toml(tmp_path))
    assert_clean_error(res, "demos.npz", "do not share an attractor")
    assert not out.exists()


def test_cli_too_few_samples(tmp_path):
    demos = spiral_demos(n_demos=1, d=2, n=20)
    out = tmp_path / "m.json"
    cfg = tmp_path / "k.toml"
    cfg.write_text("[gating]\nn_components = 4\n")
    res = run_cli("fit", _write_demos(tmp_path, demos), "-o", out, "--config", cfg)
    assert_clean_error(res, "too few for K=4")
    assert not out.exists()


def test_cli_nan_in_demos(tmp_path):
    demos = spiral_demos(n_demos=2, d=2, n=50)
    src = _write_demos(tmp_path, demos)
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["x"][7, 1] = np.nan
    np.savez(src, **arrays)
    out = tmp_path / "m.json"
    res = run_cli("fit", src, "-o", out)
    assert_clean_error(res, "demos.npz", "NaN")
    assert not out.exists()


def test_cli_unknown_config_key(tmp_path):
    demos = spiral_demos(n_demos=1, d=2, n=50)
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[dynamics]\nepsilon = 0.1\n")
    out = tmp_path / "m.json"
    res = run_cli("fit", _write_demos(tmp_path, demos), "-o", out, "--config", cfg)
    assert_clean_error(res, "unknown key 'epsilon'")
    assert not out.exists()


def test_cli_missing_demos_file(tmp_path):
    res = run_cli("fit", tmp_path / "nope.npz", "-o", tmp_path / "m.json")
    assert_clean_error(res, "nope")
    assert not (tmp_path / "m.json").exists()
