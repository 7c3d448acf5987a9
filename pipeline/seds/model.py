"""The SEDS model ``f(x) = sum_k h_k(x) (A_k x + b_k)`` and its ``seds/1`` JSON export.

Khansari-Zadeh & Billard (2011), eqs. (8)-(10): a Gaussian mixture gates K linear systems,

    h_k(x) = pi_k N(x; mu_k, S_k) / sum_j pi_j N(x; mu_j, S_j),    b_k = -A_k x*,

and the model is globally asymptotically stable at ``x*`` when every ``A_k^T P + P A_k`` is
negative definite for one symmetric positive definite ``P`` (Lyapunov function
``V(x) = (x - x*)^T P (x - x*)``; SEDS uses ``P = I``, LPV-DS learns ``P``). The gating is
evaluated with log-sum-exp, so ``h`` stays finite (a proper convex combination) far from
every Gaussian.

:class:`SedsModel` holds the parameters, evaluates ``f`` for ``(N, d)`` input, rolls it out,
checks its certificate and reads/writes ``seds/1`` (see ``docs/seds.md``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.artifacts import check_schema, dumps_json, load_json, make_header, save_json
from pipeline.errors import DataError, FitError, SchemaError
from pipeline.packed import PackedLayout

#: The array fields of ``seds/1``: JSON name -> :class:`SedsModel` attribute.
ARRAY_FIELDS: dict[str, str] = {
    "attractor": "attractor", "priors": "priors", "means": "means", "covariances": "covariances",
    "A": "A", "b": "b", "lyapunov_P": "P",
}  # fmt: skip
#: Fields every ``seds/1`` model JSON must carry.
REQUIRED_FIELDS: tuple[str, ...] = ("schema", "dim", *ARRAY_FIELDS, "units")


def packed_layout(d: int) -> PackedLayout:
    """Columns of one component in :meth:`SedsModel.packed` for dimension ``d``: ``log_weight``
    ``log π_k − ½ log det S_k`` (1) · ``mean`` μ_k (d) · ``precision`` S_k⁻¹ row major (d²) ·
    ``A`` A_k row major (d²) · ``b`` b_k (d)."""
    return PackedLayout([("log_weight", 1), ("mean", d), ("precision", d * d), ("A", d * d), ("b", d)])


@dataclass(frozen=True)
class Certificate:
    """Result of :meth:`SedsModel.certificate`.

    ``max_eig``: largest eigenvalue over k of ``(P A_k + A_k^T P) / 2`` [1/s] (must be < 0);
    ``f_at_attractor``: ``|f(x*)|`` [units/s]; ``ok``: both conditions hold.
    """

    max_eig: float
    f_at_attractor: float
    ok: bool


@dataclass(frozen=True)
class SedsModel:
    """Parameters of a SEDS model with K components in d dimensions.

    ``priors`` (K,), ``means`` (K, d), ``covariances`` (K, d, d) SPD, ``A`` (K, d, d) [1/s],
    ``b`` (K, d) [units/s], ``attractor`` (d,) [units], ``P`` (d, d) SPD Lyapunov matrix.
    ``demo_starts`` (D, d) [units] or None: the first sample of every training demo (``seds/1``
    field ``demo_starts``, optional: files written before it load with None).
    """

    priors: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    A: np.ndarray
    b: np.ndarray
    attractor: np.ndarray
    P: np.ndarray
    units: str = "m"
    info: dict[str, Any] = field(default_factory=dict, compare=False)
    demo_starts: np.ndarray | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        k, d = np.shape(self.means) if np.ndim(self.means) == 2 else (-1, -1)
        checks = (
            ("priors", (k,)),
            ("means", (k, d)),
            ("covariances", (k, d, d)),
            ("A", (k, d, d)),
            ("b", (k, d)),
            ("attractor", (d,)),
            ("lyapunov_P", (d, d)),
        )
        if k < 1 or d < 1:
            raise DataError(f"means must be (K, d) with K, d >= 1, got shape {np.shape(self.means)}")
        for name, shape in checks:
            a = np.asarray(self.P if name == "lyapunov_P" else getattr(self, name))
            if a.shape != shape:
                raise DataError(f"{name} must have shape {list(shape)} (K={k}, d={d}), got {list(a.shape)}")
            if not np.all(np.isfinite(a)):
                raise DataError(f"{name} contains NaN or inf")
        # Cholesky factors of the covariances, cached for evaluation (raises on non-SPD).
        chol = np.empty_like(np.asarray(self.covariances, float))
        for i, s in enumerate(np.asarray(self.covariances, float)):
            try:
                chol[i] = np.linalg.cholesky(0.5 * (s + s.T))
            except np.linalg.LinAlgError:
                raise DataError(f"covariances[{i}] is not symmetric positive definite") from None
        try:
            np.linalg.cholesky(0.5 * (self.P + self.P.T))
        except np.linalg.LinAlgError:
            raise DataError("lyapunov_P is not symmetric positive definite") from None
        if np.any(np.asarray(self.priors) <= 0):
            raise DataError("priors must be positive")
        if self.demo_starts is not None:
            st = np.asarray(self.demo_starts, float)
            if st.ndim != 2 or st.shape[1] != d or st.shape[0] < 1:
                raise DataError(f"demo_starts must have shape [D][{d}] with D >= 1, got {list(st.shape)}")
            if not np.all(np.isfinite(st)):
                raise DataError("demo_starts contains NaN or inf")
            object.__setattr__(self, "demo_starts", st)
        object.__setattr__(self, "_chol", chol)
        object.__setattr__(self, "_chol_inv", np.linalg.inv(chol))
        logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
        object.__setattr__(
            self,
            "_log_norm",
            np.log(np.asarray(self.priors, float)) - 0.5 * (logdet + d * math.log(2.0 * math.pi)),
        )

    # ------------------------------------------------------------------ evaluation

    @property
    def dim(self) -> int:
        return int(self.means.shape[1])

    @property
    def n_components(self) -> int:
        return int(self.means.shape[0])

    def gating(self, X: npt.ArrayLike) -> np.ndarray:
        """Mixing weights ``h_k(x)`` for ``X`` (N, d) or (d,); returns (N, K) or (K,).

        Log-sum-exp: ``log(pi_k N_k) - max_j log(pi_j N_j)``, so the weights are a convex
        combination for every finite ``x``, however far from all Gaussians.
        """
        X = np.asarray(X, float)
        single = X.ndim == 1
        X2 = np.atleast_2d(X)
        logw = self.log_weights(X2)
        logw -= logw.max(axis=1, keepdims=True)
        h = np.exp(logw)
        h /= h.sum(axis=1, keepdims=True)
        return h[0] if single else h

    def log_weights(self, X: np.ndarray) -> np.ndarray:
        """``log(pi_k N(x; mu_k, S_k))`` for ``X`` (N, d); returns (N, K)."""
        ci: np.ndarray = self._chol_inv  # type: ignore[attr-defined]
        diff = X[:, None, :] - self.means[None, :, :]  # (N, K, d)
        z = np.einsum("kij,nkj->nki", ci, diff)
        return self._log_norm[None, :] - 0.5 * np.einsum("nki,nki->nk", z, z)  # type: ignore[attr-defined,no-any-return]

    def f(self, X: npt.ArrayLike) -> np.ndarray:
        """Velocity ``f(x)`` [units/s] for ``X`` (N, d) or (d,) [units]; same shape out (eq. 8)."""
        X = np.asarray(X, float)
        single = X.ndim == 1
        X2 = np.atleast_2d(X)
        if X2.shape[1] != self.dim:
            raise ValueError(f"x must have {self.dim} columns, got shape {X.shape}")
        h = self.gating(X2)  # (N, K)
        lin = np.einsum("kij,nj->nki", self.A, X2) + self.b[None, :, :]  # (N, K, d)
        out = np.einsum("nk,nki->ni", h, lin)
        return out[0] if single else out

    __call__ = f

    def packed(self) -> np.ndarray:
        """The model as rows (K, width) for compiled evaluators, layout :func:`packed_layout`.

        ``f(x) = Σ_k h_k (A_k x + b_k)`` with ``h_k ∝ exp(log_weight_k − ½ (x − μ_k)ᵀ S_k⁻¹ (x − μ_k))``
        (the constant ``(2π)^(d/2)`` cancels in the normalisation); the 1 kHz controller evaluates
        it so (:mod:`pipeline.controller`).
        """
        d = self.dim
        lay = packed_layout(d)
        S = lay.zeros(self.n_components)
        for k in range(self.n_components):
            cov = self.covariances[k]
            _, logdet = np.linalg.slogdet(cov)
            S[k, lay.slice("log_weight")] = math.log(self.priors[k]) - 0.5 * logdet
            S[k, lay.slice("mean")] = self.means[k]
            S[k, lay.slice("precision")] = np.linalg.inv(cov).reshape(-1)
            S[k, lay.slice("A")] = self.A[k].reshape(-1)
            S[k, lay.slice("b")] = self.b[k]
        return S

    def rollout(
        self,
        x0: npt.ArrayLike,
        dt: float = 0.01,
        max_points: int = 2999,
        tol: float = 0.0,
        window: int = 4,
    ) -> np.ndarray:
        """Forward-Euler rollouts of all starts ``x0`` (M, d) together; returns (T, M, d).

        ``x_{t+1} = x_t + dt f(x_t)`` for at most ``max_points`` points (``x0`` included).
        With ``tol > 0`` it stops once every component of the last ``window`` velocities of
        every trajectory is below ``tol`` [units/s] (SEDS_lib's ``Simulation`` criterion).
        """
        x = np.atleast_2d(np.asarray(x0, float)).copy()
        traj = np.empty((max_points, *x.shape))
        small = np.zeros(max_points, dtype=bool)
        traj[0] = x
        n = 1
        for i in range(1, max_points):
            v = self.f(x)
            small[i - 1] = bool(np.all(np.abs(v) < tol))
            if tol > 0 and i >= window and np.all(small[i - window : i]):
                break
            x = x + dt * v
            traj[i] = x
            n = i + 1
        return traj[:n]

    # ------------------------------------------------------------------ certificate

    def certificate(self) -> Certificate:
        """Check ``P A_k + A_k^T P < 0`` for every k and ``f(x*) = 0`` (eqs. 10-11)."""
        PA = np.einsum("ij,kjl->kil", self.P, self.A)
        sym = 0.5 * (PA + np.transpose(PA, (0, 2, 1)))
        max_eig = float(np.max(np.linalg.eigvalsh(sym)))
        f_star = float(np.linalg.norm(self.f(self.attractor)))
        scale = float(np.max(np.abs(self.A))) * max(1.0, float(np.max(np.abs(self.attractor))))
        ok = max_eig < 0 and f_star <= 1e-9 * max(1.0, scale)
        return Certificate(max_eig, f_star, ok)

    def check_certificate(self, where: str = "model") -> Certificate:
        """:meth:`certificate`, raising :class:`FitError` with the reason when it fails."""
        cert = self.certificate()
        if cert.max_eig >= 0:
            PA = np.einsum("ij,kjl->kil", self.P, self.A)
            eig = np.linalg.eigvalsh(0.5 * (PA + np.transpose(PA, (0, 2, 1)))).max(axis=1)
            k = int(np.argmax(eig))
            raise FitError(
                f"{where}: A[{k}] is not stable: max eigenvalue of sym(P A_k) = {eig[k]:+.3g} >= 0 "
                "(needs A_k^T P + P A_k negative definite)"
            )
        if not cert.ok:
            raise FitError(f"{where}: f(x*) = {cert.f_at_attractor:.3g} != 0 (needs b_k = -A_k x*)")
        return cert

    # ------------------------------------------------------------------ JSON seds/1

    def to_json(
        self, params: Mapping[str, Any] | None = None, inputs: list[Any] | None = None
    ) -> dict[str, Any]:
        """The ``seds/1`` JSON object (header fields + parameters); see ``docs/seds.md``."""
        obj = make_header("seds", params=params, inputs=inputs)
        cert = self.certificate()
        obj.update(dim=self.dim, n_components=self.n_components, units=self.units)
        obj.update({name: getattr(self, attr) for name, attr in ARRAY_FIELDS.items()})
        obj["certificate"] = {"max_eig_sym_PA": cert.max_eig, "f_at_attractor": cert.f_at_attractor}
        if self.demo_starts is not None:
            obj["demo_starts"] = self.demo_starts
        for k, v in self.info.items():
            obj.setdefault(k, v)
        return json.loads(dumps_json(obj))  # type: ignore[no-any-return]

    def save(
        self,
        path: str | os.PathLike[str],
        params: Mapping[str, Any] | None = None,
        inputs: list[Any] | None = None,
    ) -> Path:
        """Write ``seds/1`` atomically; refuses (FitError) a model that fails its certificate."""
        self.check_certificate(str(path))
        return save_json(path, self.to_json(params, inputs))

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], where: str = "model") -> SedsModel:
        """Build from a ``seds/1`` object, validating fields, shapes, values and the certificate."""
        check_schema(obj, "seds", where)
        missing = [k for k in REQUIRED_FIELDS if k not in obj]
        if missing:
            raise SchemaError(
                f"{where}: missing field {missing[0]!r} (seds/1 needs {', '.join(REQUIRED_FIELDS)})"
            )
        arrays: dict[str, np.ndarray] = {}
        for name in ARRAY_FIELDS:
            try:
                arrays[name] = np.asarray(obj[name], dtype=float)
            except (TypeError, ValueError):
                raise DataError(f"{where}: field {name!r} is not a (nested) list of numbers") from None
        dim = obj["dim"]
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise DataError(f"{where}: 'dim' must be a positive integer, got {dim!r}")
        if arrays["means"].ndim != 2 or arrays["means"].shape[1] != dim:
            raise DataError(f"{where}: 'means' must have shape [K][{dim}], got {list(arrays['means'].shape)}")
        if not isinstance(obj["units"], str):
            raise DataError(f"{where}: 'units' must be a string")
        starts = None
        if obj.get("demo_starts") is not None:  # optional (files written before it lack it)
            try:
                starts = np.asarray(obj["demo_starts"], dtype=float)
            except (TypeError, ValueError):
                raise DataError(f"{where}: field 'demo_starts' is not a (nested) list of numbers") from None
        try:
            model = cls(
                arrays["priors"],
                arrays["means"],
                arrays["covariances"],
                arrays["A"],
                arrays["b"],
                arrays["attractor"],
                arrays["lyapunov_P"],
                obj["units"],
                demo_starts=starts,
            )
        except DataError as e:
            raise DataError(f"{where}: {e}") from None
        if abs(float(np.sum(model.priors)) - 1.0) > 1e-6:
            raise DataError(f"{where}: priors sum to {float(np.sum(model.priors)):.6g}, expected 1")
        try:
            model.check_certificate(where)
        except FitError as e:
            raise DataError(str(e)) from None
        return model

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SedsModel:
        """Read and validate a ``seds/1`` model JSON (see :meth:`from_json`)."""
        return cls.from_json(load_json(path), str(path))


def load_model(path: str | os.PathLike[str]) -> SedsModel:
    """Read and validate a ``seds/1`` model JSON file."""
    return SedsModel.load(path)
