"""Keeping a loop on the wall clock: sleep until shortly before a due time, then spin to it.

A 1 kHz loop in Python cannot trust ``time.sleep`` alone (it overshoots by tens to hundreds of
µs); :func:`wait_until` sleeps until ``spin`` before the due time and spins the rest, returning
how late it woke. The simulated robot driver (``pipeline plant``), the teaching hand and
``pipeline bench soak`` pace themselves with it. :func:`set_scheduling` asks Linux for what a
control loop gets on a lab's PC: real-time ``SCHED_FIFO`` priority and pinned CPUs.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Sequence

from pipeline.errors import ConfigError

__all__ = ["SPIN", "reset_scheduling", "set_scheduling", "wait_until"]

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


def set_scheduling(priority: int | None = None, cpus: Sequence[int] | None = None) -> str:
    """Give this process the CPU a 1 kHz loop needs: ``priority`` 1–99 sets Linux's real-time
    ``SCHED_FIFO`` policy (threads started afterwards, e.g. the transport's, inherit it: call it
    before opening the transport); ``cpus`` pins the process to those CPUs (e.g. one isolated
    with ``isolcpus``). Returns what was set, for the log (``""``: nothing asked). Raises
    :class:`~pipeline.errors.ConfigError` when the system refuses (no ``CAP_SYS_NICE`` / rtprio
    limit, a CPU that does not exist)."""
    done = []
    if cpus is not None:
        want = sorted({int(c) for c in cpus})
        try:
            os.sched_setaffinity(0, want)
        except (OSError, ValueError) as e:
            raise ConfigError(f"--cpu {','.join(map(str, want))}: cannot pin the node there ({e})") from None
        done.append(f"CPUs {','.join(map(str, want))}")
    if priority is not None:
        if not 1 <= int(priority) <= 99:
            raise ConfigError(f"--priority must be in [1, 99] (SCHED_FIFO), got {priority}")
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        except (OSError, AttributeError) as e:
            raise ConfigError(
                f"--priority {priority}: the system refused real-time scheduling ({e}); run as root, "
                "grant CAP_SYS_NICE, or allow it with an rtprio limit (/etc/security/limits.conf)"
            ) from None
        done.append(f"SCHED_FIFO priority {int(priority)}")
    return ", ".join(done)


def reset_scheduling() -> None:
    """Back to the default time-sharing policy (``SCHED_OTHER``) for this thread."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
