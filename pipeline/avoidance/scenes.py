"""Scenes of the paper's figures and of the benchmark, and an integrator against true obstacle motion.

* :func:`fig1_obstacle`: Fig. 1 of Khansari-Zadeh & Billard (2012): a uniform flow ``f = [1, 0]``
  past one obstacle, to show the safety factor, the reactivity and the tail effect.
* :func:`fig2_obstacles`: Fig. 2: a uniform flow ``f = [2, 0]`` m/s past two moving, spinning
  obstacles (an oval, ω = −2 rad/s, σ = 2; a square-like superquadric, ω = 1 rad/s, σ = 10; both
  ``v = [−0.4, −0.2]`` m/s and η = 1.2), dynamic modulation against the quasi-static baseline.
* :func:`box_table_scene`: the 3D box + table scene of the dodge trials (the benchmark of
  ``pipeline bench modulation``; docs/avoidance.md).

The paper gives the figures' parameters but not every position and size; the ones chosen here
are stated in docs/avoidance.md.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.avoidance.modulation import SLIDE, Scene, modulate
from pipeline.avoidance.obstacle import Obstacle
from pipeline.geometry.superquadric import Superquadric

Field = Callable[[np.ndarray], np.ndarray]


def uniform_flow(velocity: Sequence[float]) -> Field:
    """``f(x) = velocity`` for (N, d) points."""
    v = np.asarray(velocity, dtype=float)

    def f(x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(v, np.shape(x)).copy()

    return f


def linear_attractor(target: Sequence[float], gain: float = 1.0) -> Field:
    """``f(x) = −gain (x − x*)``."""
    t = np.asarray(target, dtype=float)

    def f(x: np.ndarray) -> np.ndarray:
        return -gain * (np.asarray(x, float) - t)

    return f


@dataclass(frozen=True)
class Rollout:
    """Trajectories of an Euler rollout: ``x`` (T+1, N, d) [m], ``t`` (T+1,) [s], and the minimum over
    time of each trajectory's Γ of each obstacle without (``gamma_true``) and with the safety factor
    (``gamma_env``), both (K, N), evaluated against the obstacles' pose at the same instant."""

    t: np.ndarray
    x: np.ndarray
    gamma_true: np.ndarray
    gamma_env: np.ndarray

    def entered(self) -> np.ndarray:
        """(N,) True where a trajectory entered an obstacle's true shape (Γ < 1, η = 1)."""
        return np.any(self.gamma_true < 1.0, axis=0)


def rollout(
    field: Field,
    x0: np.ndarray,
    obstacles: Sequence[Obstacle],
    dt: float,
    steps: int,
    dynamic: bool = True,
    slide: float = SLIDE,
    avoid: bool = True,
) -> Rollout:
    """Forward-Euler rollout ``x ← x + dt · modulate(x, f(x), obstacles(t))``.

    The obstacles move with their constant twists (:func:`pose_at`, exact; the same motion as
    ``Obstacle.advanced``), so the modulation is tested against their true motion; ``dynamic=False`` only hides that motion
    from the modulation. ``avoid=False`` integrates the plain field.
    """
    x = np.array(x0, dtype=float)
    N, d = x.shape
    K = len(obstacles)
    xs = np.empty((steps + 1, N, d))
    xs[0] = x
    g_true = np.full((K, N), np.inf)
    g_env = np.full((K, N), np.inf)
    scene = Scene(obstacles, dynamic=dynamic, slide=slide)

    def record(xc: np.ndarray, t: float) -> None:
        for k, ob in enumerate(obstacles):
            c, R = pose_at(ob, t)
            if t > 0:
                scene.set_state(k, position=c, rotation=R)
            xt = (xc - c) @ R
            np.minimum(g_true[k], ob.local_gamma(xt, safety=False), out=g_true[k])
            np.minimum(g_env[k], ob.local_gamma(xt, safety=True), out=g_env[k])

    record(x, 0.0)
    for i in range(steps):
        f = field(x)
        v = modulate(x, f, scene) if avoid and K else f
        x = x + dt * v
        record(x, (i + 1) * dt)
        xs[i + 1] = x
    return Rollout(t=dt * np.arange(steps + 1), x=xs, gamma_true=g_true, gamma_env=g_env)


def pose_at(ob: Obstacle, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre (d,) and rotation (d, d) of ``ob`` after ``t`` seconds at its constant twist (2D: exact
    angle; 3D: Rodrigues' formula about the world-frame ω; d > 3: translation only)."""
    c = ob.center + ob.velocity * t
    d = ob.dim
    if d == 2:
        th = float(ob.omega[0]) * t
        cs, sn = np.cos(th), np.sin(th)
        return c, np.array([[cs, -sn], [sn, cs]]) @ ob.rotation
    if d == 3:
        w = ob.omega
        angle = float(np.linalg.norm(w)) * t
        if angle == 0.0:
            return c, ob.rotation
        kx, ky, kz = w / np.linalg.norm(w)
        Kx = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
        Rw = np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * (Kx @ Kx)
        return c, Rw @ ob.rotation
    return c, ob.rotation


# --------------------------------------------------------------------------- Fig. 1


#: Fig. 1's obstacle: an ellipse with half axes (0.6, 1.0) m at the origin, tilted by 0.3 rad.
FIG1_SHAPE = Superquadric(half_axes=(0.6, 1.0))


def fig1_obstacle(safety_factor: float = 1.0, reactivity: float = 1.0, tail_effect: bool = False) -> Obstacle:
    """The static obstacle of Fig. 1 with the given η, ρ and tail effect."""
    return Obstacle(
        FIG1_SHAPE,
        position=(0.0, 0.0),
        orientation=0.3,
        safety_factor=safety_factor,
        reactivity=reactivity,
        tail_effect=tail_effect,
    )


def fig1_starts(n: int = 15) -> np.ndarray:
    """(n, 2) start points on the line x = −4 m, y in [−1.6, 1.6] m."""
    return np.stack([np.full(n, -4.0), np.linspace(-1.6, 1.6, n)], axis=1)


#: The four panels of Fig. 1: name -> (η, ρ, tail effect).
FIG1_PANELS: dict[str, tuple[float, float, bool]] = {
    "plain (η=1, ρ=1)": (1.0, 1.0, False),
    "safety factor η=1.5": (1.5, 1.0, False),
    "reactivity ρ=3": (1.0, 3.0, False),
    "tail effect on": (1.0, 1.0, True),
}


def fig1_rollout(
    safety_factor: float = 1.0,
    reactivity: float = 1.0,
    tail_effect: bool = False,
    n: int = 15,
    dt: float = 0.005,
    steps: int = 1600,
) -> Rollout:
    """Fig. 1: uniform flow [1, 0] from x = −4 m for ``steps · dt`` seconds past :func:`fig1_obstacle`."""
    ob = fig1_obstacle(safety_factor, reactivity, tail_effect)
    return rollout(uniform_flow((1.0, 0.0)), fig1_starts(n), [ob], dt, steps)


# --------------------------------------------------------------------------- Fig. 2

FIG2_FLOW = (2.0, 0.0)


def fig2_obstacles() -> list[Obstacle]:
    """The two moving obstacles of Fig. 2 at t = 0.

    An oval (half axes 0.9 × 0.3 m) at (1.2, 0.6) m spinning at ω = −2 rad/s with σ = 2, and a
    square-like superquadric (powers 6, half axes 0.45 m) at (2.6, −0.9) m spinning at ω = 1 rad/s
    with σ = 10; both move at v = [−0.4, −0.2] m/s with η = 1.2.
    """
    v = (-0.4, -0.2)
    oval = Obstacle(
        Superquadric(half_axes=(0.9, 0.3)),
        position=(1.2, 0.6),
        orientation=0.0,
        linear_velocity=v,
        angular_velocity=-2.0,
        safety_factor=1.2,
        sigma=2.0,
        reactivity=1.0,
    )
    square = Obstacle(
        Superquadric(half_axes=(0.45, 0.45), powers=(6, 6)),
        position=(2.6, -0.9),
        orientation=0.4,
        linear_velocity=v,
        angular_velocity=1.0,
        safety_factor=1.2,
        sigma=10.0,
        reactivity=1.0,
    )
    return [oval, square]


def fig2_starts(n: int = 60) -> np.ndarray:
    """(n, 2) start points on the line x = −2 m, y in [−2.5, 2.5] m."""
    return np.stack([np.full(n, -2.0), np.linspace(-2.5, 2.5, n)], axis=1)


def fig2_rollout(dynamic: bool = True, n: int = 60, dt: float = 0.001, steps: int = 3000) -> Rollout:
    """Fig. 2: uniform flow [2, 0] m/s for ``steps · dt`` s past :func:`fig2_obstacles` in true motion."""
    return rollout(uniform_flow(FIG2_FLOW), fig2_starts(n), fig2_obstacles(), dt, steps, dynamic=dynamic)


# --------------------------------------------------------------------------- the benchmark scene


def box_table_scene(moving: bool = True) -> tuple[list[Obstacle], np.ndarray]:
    """The benchmark's box + table (the dodge scene): the obstacles and the attractor ``x*`` (3,).

    Box: a = (0.055, 0.165, 0.23), p = (2, 2, 4), η = (3.5, 2.0, 1.5), ρ = 2, σ = 30, κ = 0, reference
    point on the table under the box, sliding at 1 m/s and spinning at 90 °/s. Table: a = (3, 3, 0.01),
    p = (6, 6, 4), η = 1.3 (moving slowly too when ``moving``, so both obstacles take the dynamic path).
    """
    yaw = 0.4
    box = Obstacle(
        Superquadric(half_axes=(0.055, 0.165, 0.23), powers=(2, 2, 4)),
        position=(0.75, 0.1, 0.0),
        orientation=(np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)),
        linear_velocity=(-1.0, -0.1, 0.0) if moving else None,
        angular_velocity=(0.0, 0.0, np.pi / 2) if moving else None,
        safety_factor=(3.5, 2.0, 1.5),
        reactivity=2.0,
        sigma=30.0,
    )
    table = Obstacle(
        Superquadric(half_axes=(3.0, 3.0, 0.01), powers=(6, 6, 4)),
        position=(0.5, 0.0, -0.01),
        linear_velocity=(0.0, 0.0, 0.001) if moving else None,
        angular_velocity=(0.0, 0.0, 0.001) if moving else None,
        safety_factor=1.3,
        reactivity=2.0,
        sigma=30.0,
    )
    return [box, table], np.array([0.55, 0.0, 0.12])
