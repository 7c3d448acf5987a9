"""Keeping a loop on the wall clock: sleep until shortly before a due time, then spin to it.

A 1 kHz loop in Python cannot trust ``time.sleep`` alone (it overshoots by tens to hundreds of
µs); :func:`wait_until` sleeps until ``spin`` before the due time and spins the rest, returning
how late it woke. The simulated robot driver (``pipeline plant``), the teaching hand and
``pipeline bench soak`` pace themselves with it.
"""

from __future__ import annotations

import time

__all__ = ["SPIN", "wait_until"]

#: [s] the last part of a wait spent spinning instead of sleeping
SPIN = 2e-4


def wait_until(due: float, spin: float = SPIN) -> float:
    """Return at ``time.perf_counter() >= due`` (sleeping until ``due - spin``, then spinning);
    the lateness [s] at return (≥ 0)."""
    now = time.perf_counter()
    if due - now > spin:
        time.sleep(due - now - spin)
    while (now := time.perf_counter()) < due:
        pass
    return now - due
