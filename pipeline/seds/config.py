"""SEDS fit settings (``configs/seds.toml`` mirrors these defaults exactly).

Length-like settings are relative (to the spread of the data), rates are in 1/s, so that one
configuration serves demos in metres and in millimetres alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pipeline.config import bounded, check_bounds, require


@dataclass(frozen=True)
class GatingConfig:
    """Gaussian-mixture gating (scikit-learn EM) in the shifted frame (attractor at the origin).

    ``n_components``: fixed K (the default, 10, did as well on LASA as BIC at a fraction of
    its cost); 0 selects K by BIC over ``k_min..k_max``. Either way K is refused or capped
    so that there is at least one sample per free parameter.
    ``reg_covar``: added to every covariance diagonal, as a fraction of the data's mean
    per-dimension variance. ``direction_weight``: the mixture is fitted on positions augmented
    with ``direction_weight * spread * xdot/|xdot|`` (directions of motion, PC-GMM-like) and
    then marginalised onto positions; 0 fits positions only. ``max_points``: EM runs on every
    n-th sample so that at most this many are used (BIC search cost).
    """

    n_components: int = bounded(14, ge=0, note="(0: choose K by BIC)")
    k_min: int = bounded(2, ge=1)
    k_max: int = bounded(12, le=64)
    reg_covar: float = bounded(3e-3, gt=0)
    direction_weight: float = bounded(0.0, ge=0)
    max_points: int = bounded(2000, ge=10)
    n_init: int = bounded(1, ge=1)
    max_iter: int = bounded(200, ge=1)
    seed: int = 0

    def __post_init__(self) -> None:
        check_bounds(self, "gating")
        require(self.k_min <= self.k_max, "gating.k_min must be <= gating.k_max")


@dataclass(frozen=True)
class DynamicsConfig:
    """The convex SDP for the ``A_k`` (cvxpy + Clarabel).

    ``lyapunov``: ``"learned"`` fits ``P`` first (P-QLF, LPV-DS) and imposes
    ``A_k^T P + P A_k <= -eps I``; ``"identity"`` is SEDS's ``P = I``, ``A_k + A_k^T <= -eps I``.
    ``eps`` [1/s]: stability margin. ``pqlf_weight``: reward for satisfied samples in the
    P-QLF objective. ``p_min_eig``: smallest eigenvalue of ``P`` (``tr P = d``), which bounds
    its condition number by ``(d - (d-1) p_min_eig) / p_min_eig``; smaller values let ``V``
    follow motions that first move away from the attractor. ``ridge``: Tikhonov weight on the ``A_k``, relative to the data term.
    ``min_rate``: with ``r = min_rate / (longest demo duration)`` every component that acts at the
    attractor (gating weight >= 1 % there) also satisfies ``A_k^T P + P A_k <= -r P``, so that
    ``V`` decays at least as ``exp(-r t)`` where only those act: the final approach keeps a
    guaranteed pace (0: only ``eps``).
    """

    lyapunov: Literal["learned", "identity"] = "learned"
    eps: float = bounded(0.05, gt=0, unit="1/s")
    pqlf_weight: float = bounded(1e-4, ge=0)
    p_min_eig: float = bounded(0.2, gt=0, le=1)
    ridge: float = bounded(1e-6, ge=0)
    min_rate: float = bounded(1.5, ge=0)

    def __post_init__(self) -> None:
        check_bounds(self, "dynamics")


@dataclass(frozen=True)
class RefineConfig:
    """Nonlinear refinement of gating and dynamics that keeps the certificate by construction.

    ``A_k = P^-1 (S_k - N_k)``, ``S_k`` skew, ``N_k >= eps/2 I``; priors, means and precision
    Cholesky factors free. ``max_iter``: L-BFGS iterations (0 disables the refinement).
    ``cosine_weight``: weight of the mean ``1 - cos(f, xdot)`` term beside the normalised
    squared error. ``prior_weight``: pull of the gating toward the EM solution.
    ``refine_P``: also refine the Lyapunov matrix.
    """

    max_iter: int = bounded(75, ge=0)
    cosine_weight: float = bounded(0.0, ge=0)
    prior_weight: float = bounded(0.1, ge=0)
    refine_P: bool = True

    def __post_init__(self) -> None:
        check_bounds(self, "refine")


@dataclass(frozen=True)
class OffDemoConfig:
    """How the field behaves away from the demonstrations (docs/seds.md, "Off the demonstrations").

    Reference DS ``A_0 (x - x*) = -alpha (x - x*)``: ``alpha`` the least-squares fit of the demos'
    velocities, at least ``pace`` / (median demo duration) (``pace`` 2: the reference closes 86 % of
    its distance to the target in one demo duration).

    ``background`` > 0 adds a component ``N(mean of the data, (background x extent)^2 I)`` whose
    dynamics are ``A_0`` and stay fixed in the refinement; its prior is set so that it outweighs
    the mixture at 90 % of the points ``background_reach x extent`` from the demos, so that beyond
    that distance, and at infinity by construction, the field is the reference DS. 0: none.

    ``n_points`` off-demo points at ``band x extent`` from the nearest demo sample. Their target
    velocities ``A_0 p + w (v_near - A_0 x_near)``, ``w = exp(-(dist / (decay x extent))^2)`` (the
    nearest demo's flow, fading into the reference) enter the least squares of the SDP and of the
    refinement with ``weight`` relative to the demos' mean squared error (0: off).
    ``speed_bound`` > 0: at those points ``|f| <= max(speed_bound x fastest demo speed,
    1.05 |A_0 p|)``, a hard second-order-cone constraint in the SDP and the penalty
    ``hinge_weight mean (|f| / bound - 1)_+^2`` in the refinement. ``seed``: of the points.
    """

    weight: float = bounded(0.05, ge=0)
    band: tuple[float, float] = bounded((0.05, 0.4), ge=0)
    n_points: int = bounded(1000, ge=1)
    decay: float = bounded(0.2, gt=0)
    seed: int = 1
    background: float = bounded(2.0, ge=0, note="(0: no background component)")
    background_reach: float = bounded(0.2, gt=0)
    speed_bound: float = bounded(1.0, ge=0, note="(0: no hard bound)")
    hinge_weight: float = bounded(30.0, ge=0)
    pace: float = bounded(2.0, gt=0)

    def __post_init__(self) -> None:
        check_bounds(self, "offdemo")
        require(
            self.band[0] < self.band[1], f"offdemo.band must be [lo, hi] with lo < hi, got {list(self.band)}"
        )


@dataclass(frozen=True)
class CheckConfig:
    """Post-fit checks: every demo start is rolled out and must converge.

    ``attractor_tol``: each demo must end within this fraction of the data's extent (bounding
    box diagonal) of the attractor. ``converge_tol``: rollouts must end within this fraction of
    the extent of the attractor. ``horizon``: rollout time as a multiple of the longest demo.
    """

    attractor_tol: float = bounded(0.05, gt=0, le=1)
    converge_tol: float = bounded(0.01, gt=0, le=1)
    horizon: float = bounded(10.0, ge=1)

    def __post_init__(self) -> None:
        check_bounds(self, "check")


@dataclass(frozen=True)
class SedsConfig:
    """Everything ``pipeline fit`` uses. ``max_points``: each demo is decimated by one common
    integer stride so that at most this many samples enter the fit (LASA, 4 x 1000 samples:
    stride 2, the ds-opt protocol)."""

    max_points: int = bounded(2000, ge=10)
    gating: GatingConfig = GatingConfig()
    dynamics: DynamicsConfig = DynamicsConfig()
    refine: RefineConfig = RefineConfig()
    offdemo: OffDemoConfig = OffDemoConfig()
    check: CheckConfig = CheckConfig()

    def __post_init__(self) -> None:
        check_bounds(self)
