"""``pipeline bench modulation``: the DS modulation on the dodge trials' box + table scene, both moving.

Times, in one process, against the straightforward per-point reference of Algorithm 1
(:func:`pipeline.avoidance.reference.modulate_reference`, explicit tangent basis, numpy):

- single-point latency (median per call over blocks of calls on varying points) of
  ``modulate_point(scene, x, f, out)`` (the 1 kHz entry, scene built once per tick), of the API call
  ``modulate(x, f, [box, table])`` (packing and input checks included), of the vectorised numpy
  path on one point, of building the ``Scene`` and of the reference;
- batched throughput on 100,000 points (``--quick``: 20,000) of ``modulate_batch``, of the
  vectorised numpy path, and of the reference (on a subset, per point);
- the largest difference between the fused kernel and the numpy path over the batch.

Goal (set when the fused kernels replaced the numpy path, commit bf8fb6a): <= 10 µs per
single-point call and >= 2M points/s batched.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from pipeline.bench.common import BenchRun, Measured, Progress


def _points(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points around the box and above the table, with the DS f = −3 (x − x*)."""
    from pipeline.avoidance.scenes import box_table_scene

    _, target = box_table_scene()
    X = np.empty((n, 3))
    X[:, 0] = rng.uniform(0.2, 1.2, n)
    X[:, 1] = rng.uniform(-0.5, 0.6, n)
    X[:, 2] = rng.uniform(0.0, 0.5, n)
    F = -3.0 * (X - target)
    return np.ascontiguousarray(X), np.ascontiguousarray(F)


def _median_per_call(fn: Callable[[int], object], n_points: int, blocks: int, per_block: int) -> float:
    """Median over ``blocks`` of the mean time [s] of ``per_block`` calls ``fn(i)``."""
    times = []
    i = 0
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(per_block):
            fn(i % n_points)
            i += 1
        times.append((time.perf_counter() - t0) / per_block)
    return statistics.median(times)


def _measure(quick: bool, shapes: str | None, say: Progress) -> Measured:
    """Time the kernels, the numpy path and the reference on the box + table scene (module docstring)."""
    from pipeline.avoidance import Scene, kernels, modulate, modulate_batch, modulate_point
    from pipeline.avoidance.reference import modulate_reference
    from pipeline.avoidance.scenes import box_table_scene

    steps = 6
    rng = np.random.default_rng(0)
    obstacles, _ = box_table_scene(moving=True)
    n_batch = 20_000 if quick else 100_000
    n_ref = 200 if quick else 1000
    blocks = 20 if quick else 200
    X, F = _points(n_batch, rng)

    say(0, steps, "compile")
    t0 = time.perf_counter()
    kernels.warmup(3)
    scene = Scene(obstacles, dynamic=True)
    modulate_batch(scene, X[:10], F[:10])
    t_warm = time.perf_counter() - t0

    say(1, steps, "single point")
    buf = np.empty(3)
    rows_x = [X[i].copy() for i in range(256)]
    rows_f = [F[i].copy() for i in range(256)]
    lat_point = _median_per_call(lambda i: modulate_point(scene, rows_x[i], rows_f[i], buf), 256, blocks, 100)
    lat_api = _median_per_call(lambda i: modulate(rows_x[i], rows_f[i], obstacles), 256, blocks, 50)
    lat_scene = _median_per_call(lambda i: Scene(obstacles), 256, blocks, 50)
    lat_numpy = _median_per_call(
        lambda i: modulate(rows_x[i], rows_f[i], obstacles, backend="numpy"), 256, max(blocks // 4, 10), 10
    )
    say(2, steps, "reference, single point")
    lat_ref = _median_per_call(
        lambda i: modulate_reference(rows_x[i], rows_f[i], obstacles), 256, max(blocks // 4, 10), 5
    )

    say(3, steps, "batch")
    res = np.empty_like(X)
    t_batch, c_batch = [], []
    for _ in range(5):
        t0, c0 = time.perf_counter(), time.process_time()
        modulate_batch(scene, X, F, res)
        t_batch.append(time.perf_counter() - t0)
        c_batch.append(time.process_time() - c0)
    say(4, steps, "numpy batch")
    t0 = time.perf_counter()
    res_np = modulate(X, F, scene, backend="numpy")
    t_np = time.perf_counter() - t0
    say(5, steps, "reference batch")
    t0 = time.perf_counter()
    res_ref = modulate_reference(X[:n_ref], F[:n_ref], obstacles)
    t_ref = (time.perf_counter() - t0) / n_ref * n_batch
    say(6, steps, "done")

    thr = n_batch / statistics.median(t_batch)
    thr_cpu = n_batch / statistics.median(c_batch)
    thr_np = n_batch / t_np
    thr_ref = n_batch / t_ref
    diff_np = float(np.max(np.abs(res - res_np)))
    diff_ref = float(np.median(np.abs(res[:n_ref] - res_ref)))
    figures: dict[str, Any] = {
        "scene": "box (a=(0.055,0.165,0.23), p=(2,2,4), eta=(3.5,2,1.5), rho=2, sigma=30) + table, both moving",
        "latency_point_us": lat_point * 1e6,
        "latency_modulate_api_us": lat_api * 1e6,
        "latency_scene_build_us": lat_scene * 1e6,
        "latency_numpy_us": lat_numpy * 1e6,
        "latency_reference_us": lat_ref * 1e6,
        "ratio_latency_reference_over_point": lat_ref / lat_point,
        "ratio_latency_reference_over_api": lat_ref / lat_api,
        "batch_points": n_batch,
        "throughput_points_per_s": thr,
        "throughput_cpu_time_points_per_s": thr_cpu,
        "throughput_numpy_points_per_s": thr_np,
        "throughput_reference_points_per_s": thr_ref,
        "ratio_throughput_over_reference": thr / thr_ref,
        "max_abs_diff_kernel_vs_numpy": diff_np,
        "median_abs_diff_kernel_vs_reference": diff_ref,
        "compile_or_cache_load_s": t_warm,
        "cpus": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    lines = [
        "scene: dodge box + table, both moving (K = 2, d = 3); f = -3 (x - x*)",
        f"single point  modulate_point(scene, x, f, out): {lat_point * 1e6:8.2f} µs   (goal <= 10 µs)",
        f"single point  modulate(x, f, [box, table]):     {lat_api * 1e6:8.2f} µs   (packing + checks included)",
        f"              Scene([box, table]) per tick:      {lat_scene * 1e6:8.2f} µs",
        f"              vectorised numpy path, 1 point:    {lat_numpy * 1e6:8.2f} µs",
        f"reference     per-point Algorithm 1 (E D E^-1):  {lat_ref * 1e6:8.2f} µs   "
        f"ratio {lat_ref / lat_point:.0f}x (point), {lat_ref / lat_api:.0f}x (API)",
        f"batch {n_batch}  modulate_batch:           {thr / 1e6:8.2f} M points/s   (goal >= 2 M/s; "
        f"{thr_cpu / 1e6:.2f} M/s by this process's CPU time)",
        f"              vectorised numpy path:             {thr_np / 1e6:8.2f} M points/s",
        f"reference     per point (on {n_ref}):            {thr_ref / 1e3:8.2f} k points/s   "
        f"ratio {thr / thr_ref:.0f}x",
        f"agreement: max |kernel - numpy| {diff_np:.1e}; median |kernel - reference| {diff_ref:.1e} m/s",
        f"compile/cache load {t_warm:.2f} s; {os.cpu_count()} CPUs, load average {figures['load_average_1min']}",
    ]
    return Measured(lines, params={"name": "modulation", "quick": quick}, fields={"figures": figures})


run = BenchRun(_measure)
