"""pipeline.kernel_cache: numba's cached kernels are dropped when a layout or a called kernel changes."""

from __future__ import annotations

from pathlib import Path

from pipeline import kernel_cache
from pipeline.kernel_cache import SOURCES, check, fingerprint, stale_files


def _package(root: Path) -> Path:
    """A package tree with the layout modules and a cached kernel beside a kernel module."""
    for rel in SOURCES:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(f"# {rel}\nWIDTH = 3\n")
    cache = root / "avoidance" / "__pycache__"
    cache.mkdir(parents=True, exist_ok=True)
    for name in ("kernels.f-10.py312.nbi", "kernels.f-10.py312.1.nbc"):
        (cache / name).write_bytes(b"cached")
    (root / "avoidance" / "not_a_cache.nbi").write_bytes(b"kept")  # outside __pycache__
    return root


def test_a_changed_layout_drops_the_cached_kernels(tmp_path: Path) -> None:
    pkg = _package(tmp_path / "pipeline")
    stamp = pkg / "__pycache__" / "numba-sources.sha256"
    first = check(pkg, stamp)  # no fingerprint yet: the cache cannot be trusted
    assert sorted(p.name for p in first) == ["kernels.f-10.py312.1.nbc", "kernels.f-10.py312.nbi"]
    assert stamp.read_text().strip() == fingerprint(pkg)
    assert (pkg / "avoidance" / "not_a_cache.nbi").is_file()

    (pkg / "avoidance" / "__pycache__" / "kernels.f-10.py312.nbi").write_bytes(b"cached again")
    assert check(pkg, stamp) == []  # same layouts: the cache is kept
    assert stale_files(pkg) == [pkg / "avoidance" / "__pycache__" / "kernels.f-10.py312.nbi"]

    (pkg / "controller" / "layout.py").write_text("WIDTH = 4\n")  # a layout changes
    assert check(pkg, stamp) == [pkg / "avoidance" / "__pycache__" / "kernels.f-10.py312.nbi"]
    assert stale_files(pkg) == []
    assert stamp.read_text().strip() == fingerprint(pkg)


def test_the_fingerprint_covers_every_source(tmp_path: Path) -> None:
    pkg = _package(tmp_path / "pipeline")
    base = fingerprint(pkg)
    for rel in SOURCES:
        old = (pkg / rel).read_text()
        (pkg / rel).write_text(old + "# changed\n")
        assert fingerprint(pkg) != base, rel
        (pkg / rel).write_text(old)
    assert fingerprint(pkg) == base


def test_the_package_records_its_layouts_beside_the_cache() -> None:
    """Importing the packed layouts checked the real cache: its fingerprint is today's."""
    import pipeline.packed  # noqa: F401  (the check runs on import)

    stamp = kernel_cache.STAMP
    if stamp.parent.is_dir() and stamp.is_file():  # a read-only install keeps no stamp
        assert stamp.read_text().strip() == fingerprint()


def _kernel_modules() -> dict[str, str]:
    """Module name -> source path (relative to the package) of every module defining a numba kernel."""
    import re

    out = {}
    for p in kernel_cache.PACKAGE.rglob("*.py"):
        if re.search(r"^\s*@(numba\.)?njit|= (numba\.)?njit\(", p.read_text(encoding="utf-8"), flags=re.M):
            rel = p.relative_to(kernel_cache.PACKAGE)
            out["pipeline." + ".".join(rel.with_suffix("").parts)] = rel.as_posix()
    return out


def test_every_module_whose_kernels_other_kernels_call_is_a_source() -> None:
    """A kernel module imported by another kernel module compiles into its kernels: a change of it
    must drop the cache (numba would keep the caller's copy)."""
    import ast

    mods = _kernel_modules()
    assert "pipeline.controller.tick" in mods and "pipeline.avoidance.kernels" in mods
    called = set()
    for rel in mods.values():
        tree = ast.parse((kernel_cache.PACKAGE / rel).read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module in mods and mods[node.module] != rel:
                called.add(mods[node.module])
    assert called, "no kernel module imports another (the scan is broken)"
    assert called <= set(SOURCES), f"add to kernel_cache.SOURCES: {sorted(called - set(SOURCES))}"
