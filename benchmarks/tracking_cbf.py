"""Per-call cost of the box tracker (predict / update) and of the CBF safety filter, and the
tracker's accuracy for a few process-noise settings. Not a test; run by hand:

    .venv/bin/python benchmarks/tracking_cbf.py [--quick]

Timings are the minimum over repeats of the mean CPU time per call (the machine is shared), in µs. The CBF
is compared with the same QP solved by cvxpy + Clarabel (problem built once, parameters updated).
"""

from __future__ import annotations

import argparse
import math
import time
import timeit

import numpy as np


def _best(f, number: int, repeat: int = 7) -> float:
    """Minimum over ``repeat`` runs of the mean CPU time (process time, so that other jobs on the
    shared cores do not count) per call of ``f``, in µs."""
    f()
    return min(timeit.repeat(f, number=number, repeat=repeat, timer=time.process_time)) / number * 1e6


def time_tracker(number: int) -> dict[str, float]:
    from pipeline.controller.tracking import BoxTracker
    from pipeline.so3 import quat_exp

    tr = BoxTracker()
    rng = np.random.default_rng(0)
    q = quat_exp(np.array([0.0, 0.0, 0.3]))
    for k in range(50):
        tr.update(k / 240, np.array([0.01 * k, 0.0, 0.1]) + rng.normal(0, 5e-4, 3), q)
    t = [tr.time]

    def upd() -> None:
        t[0] += 1 / 240
        tr.update(t[0], np.array([0.5, 0.0, 0.1]), q)

    now = tr.time + 0.01
    return {
        "predict_us": _best(lambda: tr.predict(now), number),
        "update_us": _best(upd, number),
        "estimate_us": _best(tr.estimate, number),
    }


def time_cbf(number: int) -> dict[str, float]:
    import cvxpy as cp

    from pipeline.avoidance import Obstacle, Scene
    from pipeline.avoidance.cbf import cbf_constraints, cbf_filter
    from pipeline.geometry import Superquadric

    box = Superquadric(half_axes=(0.055, 0.165, 0.23), powers=(2, 2, 4))
    table = Superquadric(half_axes=(3.0, 3.0, 0.01), powers=(6, 6, 4))
    ob = Obstacle(
        box,
        position=(0.75, 0.05, 0.0),
        orientation=(math.cos(0.2), 0.0, 0.0, math.sin(0.2)),
        linear_velocity=(-1.2, 0.0, 0.0),
        angular_velocity=(0.0, 0.0, 2.0),
        safety_factor=(3.5, 2.0, 1.5),
    )
    tb = Obstacle(table, position=(0.0, 0.0, -0.01), safety_factor=1.3)
    obs = [ob, tb]
    scene = Scene(obs)
    x_act = np.array([0.55, 0.0, 0.18])  # barrier active
    x_far = np.array([0.2, -0.5, 0.6])  # inactive
    u0 = np.array([0.05, 0.0, 0.0])
    out = {
        "cbf_active_scene_us": _best(lambda: cbf_filter(x_act, u0, scene), number),
        "cbf_active_list_us": _best(lambda: cbf_filter(x_act, u0, obs), number),
        "cbf_inactive_scene_us": _best(lambda: cbf_filter(x_far, u0, scene), number),
        "cbf_active_speed_bound_us": _best(lambda: cbf_filter(x_act, u0, scene, max_speed=0.5), number),
    }
    A, b, _ = cbf_constraints(x_act, scene)
    u = cp.Variable(3)
    Ap, bp, up = cp.Parameter((2, 3)), cp.Parameter(2), cp.Parameter(3)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(u - up)), [Ap @ u >= bp])
    Ap.value, bp.value, up.value = A, b, u0

    def ref() -> None:
        prob.solve(solver="CLARABEL")

    ref()
    assert np.allclose(u.value, cbf_filter(x_act, u0, scene), atol=1e-5)
    out["cvxpy_clarabel_qp_us"] = _best(ref, max(1, number // 100), repeat=3)
    return out


def accuracy_table(quick: bool) -> list[str]:
    """RMS errors (per axis, after 0.15 s) of the estimate at the filter time on a box sliding at
    1.5 m/s decelerating at 2 m/s², spinning at 240 deg/s decelerating at 3 rad/s²."""
    from pipeline.controller.tracking import BoxTracker, TrackerConfig
    from pipeline.sim.sensing import simulate_measurements
    from pipeline.so3 import quat_exp, quat_log, quat_multiply

    conj = np.array([1.0, -1.0, -1.0, -1.0])

    def truth(t: np.ndarray):  # type: ignore[no-untyped-def]
        u = np.array([1.0, 0.2, 0.0]) / math.hypot(1.0, 0.2)
        tau = np.minimum(t, 1.5 / 2.0)
        P = (1.5 * tau - tau**2)[..., None] * u
        V = np.maximum(1.5 - 2.0 * t, 0.0)[..., None] * u
        w0 = math.radians(240.0)
        tw = np.minimum(t, w0 / 3.0)
        th = w0 * tw - 1.5 * tw**2
        z = np.array([0.0, 0.0, 1.0])
        return P, V, quat_exp(th[..., None] * z), np.maximum(w0 - 3.0 * t, 0.0)[..., None] * z

    lines = ["accel_psd  angular_accel_psd   pos [mm]  vel [m/s]  orient [deg]  angvel [rad/s]"]
    seeds = 2 if quick else 4
    for qa, qw in ((0.1, 1.0), (0.5, 5.0), (1.0, 10.0), (10.0, 100.0), (10.0, 1000.0)):
        cfg = TrackerConfig(accel_psd=qa, angular_accel_psd=qw)
        acc = []
        for seed in range(seeds):
            t = np.arange(0.0, 1.2, 1e-3)
            P, _, Q, _ = truth(t)
            ms = simulate_measurements(t, P, Q, cfg, np.random.default_rng(seed))
            tr = BoxTracker(cfg)
            e = []
            for k in range(ms.t_capture.size):
                tr.update(ms.t_capture[k], ms.position[k], ms.orientation[k])
                if tr.time < 0.15:
                    continue
                est = tr.estimate()
                p, v, q, w = truth(np.array(est.time))
                e.append(
                    np.concatenate(
                        [
                            est.position - p,
                            est.linear_velocity - v,
                            quat_log(quat_multiply(q, est.orientation * conj)),
                            est.angular_velocity - w,
                        ]
                    )
                )
            E = np.array(e)
            acc.append([np.sqrt(np.mean(E[:, 3 * i : 3 * i + 3] ** 2)) for i in range(4)])
        r = np.mean(acc, axis=0)
        lines.append(
            f"{qa:9.1f}  {qw:17.1f}   {r[0] * 1e3:8.3f}  {r[1]:9.3f}  {math.degrees(r[2]):12.3f}  {r[3]:14.3f}"
        )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    n = 2000 if args.quick else 20000
    t0 = time.perf_counter()
    trk = time_tracker(n)
    cbf = time_cbf(n)
    print("tracker (per call, µs):", ", ".join(f"{k} {v:.2f}" for k, v in trk.items()))
    print("cbf (per call, µs):", ", ".join(f"{k} {v:.2f}" for k, v in cbf.items()))
    print(
        f"cbf_filter vs cvxpy+Clarabel on the same QP: {cbf['cvxpy_clarabel_qp_us']:.0f} µs / "
        f"{cbf['cbf_active_scene_us']:.2f} µs = {cbf['cvxpy_clarabel_qp_us'] / cbf['cbf_active_scene_us']:.0f}x"
    )
    print("\n".join(accuracy_table(args.quick)))
    print(f"(total {time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
