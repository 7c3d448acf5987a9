"""Numba's on-disk cache of this package's kernels, kept in step with the packed layouts.

Numba keys a cached kernel on the stamp of the source file that defines it. The kernels freeze the
offsets of the packed layouts (:mod:`pipeline.packed`, :mod:`pipeline.avoidance.layout`,
:mod:`pipeline.sim.control.layout`) into their code as constants, so a changed layout module
leaves every cache entry valid in numba's eyes and wrong. :func:`check` folds a fingerprint of
the layout modules' sources into the cache: it is stored beside the cache
(``pipeline/__pycache__/numba-layouts.sha256``), and when the layouts' fingerprint differs every
cached kernel of the package is deleted, so that they compile again from the current layouts.
:mod:`pipeline.packed` runs it once per process, on import, before any layout (and so any kernel
that reads one) exists.

Only files are read here (no numba import): three small files hashed once per process. Numba's
default cache folders (``__pycache__`` beside the sources) are managed; a cache that
``NUMBA_CACHE_DIR`` moves elsewhere is not.
"""

from __future__ import annotations

import contextlib
import hashlib
from pathlib import Path

from pipeline.artifacts import write_bytes_atomic

__all__ = ["LAYOUT_SOURCES", "check", "check_once", "fingerprint", "stale_files"]

PACKAGE = Path(__file__).resolve().parent
#: The modules whose layouts kernels freeze as constants (relative to the package).
LAYOUT_SOURCES = ("packed.py", "avoidance/layout.py", "sim/control/layout.py")
#: Where the fingerprint of the layouts the cache was compiled with is kept.
STAMP = PACKAGE / "__pycache__" / "numba-layouts.sha256"

_checked = False


def fingerprint(package: Path = PACKAGE) -> str:
    """SHA-256 over the layout modules' sources (a missing one counts as empty)."""
    h = hashlib.sha256()
    for rel in LAYOUT_SOURCES:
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
    """Delete the package's cached kernels when the layouts changed since they were compiled (or
    when no fingerprint was recorded beside them); record the current fingerprint. Returns the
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
