"""Numba's on-disk cache of this package's kernels, kept in step with the sources it depends on.

Numba keys a cached kernel on the stamp of the source file that defines it, and nothing else: a
kernel that freezes the offsets of a packed layout (:mod:`pipeline.packed`,
:mod:`pipeline.avoidance.layout`, :mod:`pipeline.controller.layout`) as constants, or that calls
a kernel of another module (compiled into it: the control tick holds the modulation, the CBF
filter, the whole-arm QP), stays valid in numba's eyes after that other file changed, and wrong.
:func:`check` folds a fingerprint of those sources (:data:`SOURCES`) into the cache: it is kept
beside the cache (``pipeline/__pycache__/numba-sources.sha256``), and when the sources'
fingerprint differs every cached kernel of the package is deleted, so that they compile again
from the current code. :mod:`pipeline.packed` runs it once per process, on import, before any
layout (and so any kernel that reads one) exists. ``tests/test_kernel_cache.py`` checks that
:data:`SOURCES` holds every module whose kernels another module's kernels call.

Only files are read here (no numba import): a few small files hashed once per process. Numba's
default cache folders (``__pycache__`` beside the sources) are managed; a cache that
``NUMBA_CACHE_DIR`` moves elsewhere is not.
"""

from __future__ import annotations

import contextlib
import hashlib
from pathlib import Path

from pipeline.artifacts import write_bytes_atomic

__all__ = ["SOURCES", "check", "check_once", "fingerprint", "stale_files"]

PACKAGE = Path(__file__).resolve().parent
#: The sources other files' kernels depend on (relative to the package): the packed layouts their
#: offsets come from, then the modules whose kernels other modules' kernels call.
SOURCES = (
    "packed.py",
    "avoidance/layout.py",
    "controller/layout.py",
    "avoidance/kernels.py",
    "avoidance/cbf.py",
    "geometry/shapes.py",
    "controller/qp.py",
    "controller/tracking.py",
    "controller/wholearm.py",
    "so3.py",
)
#: Where the fingerprint of the sources the cache was compiled from is kept.
STAMP = PACKAGE / "__pycache__" / "numba-sources.sha256"

_checked = False


def fingerprint(package: Path = PACKAGE) -> str:
    """SHA-256 over :data:`SOURCES` (a missing one counts as empty)."""
    h = hashlib.sha256()
    for rel in SOURCES:
        h.update(rel.encode() + b"\0")
        with contextlib.suppress(OSError):
            h.update((package / rel).read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def stale_files(package: Path = PACKAGE) -> list[Path]:
    """Every cached kernel file (``.nbi`` index, ``.nbc`` code) in the package's ``__pycache__``
    folders (numba's default place; a cache elsewhere, ``NUMBA_CACHE_DIR``, is not managed)."""
    return sorted(p for pattern in ("*.nbi", "*.nbc") for p in package.rglob(f"__pycache__/{pattern}"))


def check(package: Path = PACKAGE, stamp: Path | None = None) -> list[Path]:
    """Delete the package's cached kernels when :data:`SOURCES` changed since they were compiled
    (or when no fingerprint was recorded beside them); record the current fingerprint. Returns the
    deleted files. Never raises for a cache it cannot read or write (numba then recompiles or
    uses another cache folder)."""
    stamp = stamp or package / "__pycache__" / STAMP.name
    now = fingerprint(package)
    try:
        old = stamp.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError):
        old = None
    if old == now:
        return []
    removed = []
    for p in stale_files(package):
        with contextlib.suppress(OSError):
            p.unlink()
            removed.append(p)
    with contextlib.suppress(OSError):
        write_bytes_atomic(stamp, (now + "\n").encode("ascii"))
    return removed


def check_once() -> None:
    """:func:`check` the first time it is called in a process."""
    global _checked
    if not _checked:
        _checked = True
        check()
