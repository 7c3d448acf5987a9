"""A cold numba cache compiled in parallel: the trial loop's late kernels in helper processes.

On a cold cache (the first ``pipeline simulate`` after an install or a code change) the main
process compiles the whole trial loop while it prepares the scene
(:func:`pipeline.sim.trial.prepare`): the control tick first, whose call graph reaches the
whole-arm QP only after the modulation and the CBF filter, then the tracker's Kalman filter and
the contact checks. :func:`start` compiles, meanwhile, those late kernels in helper processes
with the argument types the trial loop passes (:data:`PLAN`); each writes numba's on-disk cache,
so that when the main process reaches one it loads it instead of compiling it again. The result
is the same cache as a serial compile (the compiled code does not depend on who compiled it);
only the wall time shrinks.

:data:`PLAN` names the kernels and their argument types; ``tests/test_precompile.py`` checks that
every planned signature is one the trial loop compiles (a planned signature that drifted from the
code would compile for nothing and gain nothing, never give a wrong result).
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["PLAN", "Precompile", "compile_group", "signature", "start"]

#: A kernel to compile: (module, function, argument types as ``numba.core.types`` expressions).
Planned = tuple[str, str, tuple[str, ...]]

_F = "float64"
_C1 = "Array(float64, 1, 'C')"
_C2 = "Array(float64, 2, 'C')"
_C3 = "Array(float64, 3, 'C')"
_A2 = "Array(float64, 2, 'A')"
_I1 = "Array(int64, 1, 'C')"
_I2 = "Array(int64, 2, 'C')"
_B1 = "Array(bool, 1, 'C')"

#: Groups of kernels, one helper process each, most useful first (a machine with few CPUs runs
#: the first ones only). First what the main process reaches last: the extra control points' and
#: the whole-arm QP's kernels (the tick reaches them after the modulation and the filter), the
#: tracker's Kalman update and the contact checks (after the ticks); then the modulation kernel,
#: which the tick reaches early (only worth a helper of its own).
PLAN: tuple[tuple[Planned, ...], ...] = (
    (
        ("pipeline.controller.tick", "_extra_points", (_A2, _C1, _C1, _C1, _C2, "int64", _C2, _C3, _C1)),
        (
            "pipeline.controller.wholearm",
            "wholearm_qdot",
            (_C1, _C1, _C1, _A2, _C2, _C2, _I1, _C2, _C2, _C2, _I2, _C2, _C1, _C1, _C1, _C2, _C1, _I1),
        ),
        (
            "pipeline.controller.tracking",
            "_update_kernel",
            (_C1, _C2, _F, _C1, _F, _F, _F, _F, _C2, _C2, _F, _F, _F),
        ),
        ("pipeline.sim.scene", "arm_contact", ("Array(int32, 2, 'C')", _B1, "int64", "int64", _B1)),
        ("pipeline.sim.scene", "obstacle_contact", ("Array(int32, 2, 'C')", _B1, _B1, _B1)),
        ("pipeline.sim.scene", "obstacle_contact", ("Array(int32, 2, 'A')", _B1, _B1, _B1)),
        ("pipeline.controller.tick", "advance_reference", (_C1, _C1, _F, _C1, _C1)),
        ("pipeline.sim.sensing", "_rotate_noise", (_C1, _C1, _C1)),
    ),
    (("pipeline.avoidance.kernels", "modulate_point3_kernel", (_C2, _C1, _C1, _F, _C1, _C1)),),
)


def signature(types_: Sequence[str]) -> tuple[Any, ...]:
    """The numba argument types of ``types_`` (expressions over ``numba.core.types``)."""
    from numba.core import types

    names = {k: getattr(types, k) for k in dir(types) if not k.startswith("_")}
    names["bool"] = types.boolean  # numba's name of the numpy bool dtype
    return tuple(eval(t, {"__builtins__": {}}, names) for t in types_)


def compile_group(group: Sequence[Planned]) -> None:
    """Compile each planned kernel of ``group`` for its argument types (into numba's cache)."""
    for module, name, args in group:
        getattr(importlib.import_module(module), name).compile(signature(args))


@dataclass
class Precompile:
    """The helper processes of :func:`start`."""

    processes: list[Any]

    def close(self, timeout: float = 60.0) -> None:
        """Wait up to ``timeout`` seconds for the helpers, then stop the ones still compiling (what
        they compile the main process has compiled by then; numba writes its cache atomically)."""
        for p in self.processes:
            p.join(timeout)
            if p.is_alive():
                p.terminate()
                p.join()


#: CPUs a machine needs for helpers: on 2 (shared) CPUs a helper's compile raced the main
#: process's and the cold ``pipeline simulate`` took as long (81 s against 82 s) for 50 % more CPU.
MIN_CPUS = 3


def start(cpus: int | None = None) -> Precompile:
    """Start one helper process per group of :data:`PLAN`, at most ``cpus − 2`` (default: this
    machine's CPUs; none below :data:`MIN_CPUS`), so that the main process keeps a CPU of its own;
    they run while the caller compiles the rest."""
    cpus = cpus or os.cpu_count() or 1
    n = min(len(PLAN), cpus - 2) if cpus >= MIN_CPUS else 0
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    ctx: Any = mp.get_context(method)  # a fork or spawn context (its Process is not in BaseContext's stub)
    procs = [ctx.Process(target=compile_group, args=(PLAN[i],), daemon=True) for i in range(n)]
    for p in procs:
        p.start()
    return Precompile(procs)
