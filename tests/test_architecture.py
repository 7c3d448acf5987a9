"""The module map: every import of ``pipeline/`` follows the layers (docs/architecture.md).

Every module is parsed with ``ast`` and every import statement is checked, those inside functions
(lazy imports) included, plus ``importlib.import_module("pipeline....")`` calls. A module may
import its own package and packages of lower layers; a package of the same layer only where
:data:`SAME_LAYER` allows it; never a higher layer.
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest
from conftest import REPO

PKG = REPO / "pipeline"

ARCHITECTURE = REPO / "docs" / "architecture.md"


def _names(cell: str) -> list[str]:
    """The packages a cell of the module map names: the words in backticks outside parentheses
    (parentheses hold comments), a bare name standing for ``pipeline.NAME``."""
    text = re.sub(r"\([^()]*\)", "", cell)
    names = re.findall(r"`([A-Za-z_][\w.]*)`", text)
    return [n if n == "pipeline" or n.startswith("pipeline.") else f"pipeline.{n}" for n in names]


def read_module_map(text: str) -> tuple[list[tuple[str, ...]], dict[str, set[str]]]:
    """The layers (lowest first) and the same-layer edges of the module map in docs/architecture.md
    (``text``): each table row ``| Ln | packages | owns | may also import (same layer) |``."""
    rows = re.findall(r"^\| L(\d+) \|(.*)\|\s*$", text, flags=re.M)
    assert rows, "no module map rows (| Ln | packages | owns | may also import |) in docs/architecture.md"
    layers: dict[int, list[str]] = {}
    same: dict[str, set[str]] = {}
    for level, rest in rows:
        cells = [c.strip() for c in rest.split(" | ")]
        assert len(cells) == 3, f"module map row L{level} needs 4 cells, got {1 + len(cells)}: {rest[:60]}"
        pkgs = _names(cells[0])
        assert pkgs, f"module map row L{level} names no package"
        layers.setdefault(int(level), []).extend(pkgs)
        for pkg in pkgs:
            allowed = set(_names(cells[2])) - {pkg}
            if allowed:
                same[pkg] = allowed
    assert sorted(layers) == list(range(len(layers))), f"layers must be L0..Ln, got {sorted(layers)}"
    return [tuple(layers[i]) for i in sorted(layers)], same


#: Lowest first (the module map of docs/architecture.md). A "package" is ``pipeline`` itself (its
#: ``__init__``: the version), a top-level module (``pipeline.runs``) or a sub-package
#: (``pipeline.sim``). ``SAME_LAYER``: the imports allowed between two packages of the same layer
#: (importer -> imported).
LAYERS, SAME_LAYER = read_module_map(ARCHITECTURE.read_text(encoding="utf-8"))

LAYER_OF = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _package(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2])


def _exists(module: str) -> bool:
    rel = Path(*module.split("."))
    return (REPO / rel).with_suffix(".py").is_file() or (REPO / rel / "__init__.py").is_file()


def _imports(path: Path, module: str | None = None) -> list[tuple[int, str]]:
    """(line, imported pipeline module) of every import in the file of ``module`` (default: the
    module ``path`` is), nested ones included."""
    module = module or _module_name(path)
    is_pkg = path.name == "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base if is_pkg else base[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            subs = [f"{target}.{a.name}" for a in node.names if _exists(f"{target}.{a.name}")]
            out += [(node.lineno, s) for s in subs] or [(node.lineno, target)]
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
        ):
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                out.append((node.lineno, arg.value))
            elif isinstance(arg, ast.JoinedStr) and arg.values and isinstance(arg.values[0], ast.Constant):
                out.append((node.lineno, str(arg.values[0].value).rstrip(".")))
    return [(line, t) for line, t in out if t == "pipeline" or t.startswith("pipeline.")]


def _edges() -> list[tuple[str, int, str, str]]:
    """(file, line, importer package, imported package) of every cross-package import."""
    edges = []
    for path in sorted(PKG.rglob("*.py")):
        src = _package(_module_name(path))
        for line, target in _imports(path):
            dst = _package(target)
            if dst != src:
                edges.append((str(path.relative_to(REPO)), line, src, dst))
    return edges


def test_the_module_map_is_read_from_the_page() -> None:
    """The table's cells parse as documented: backticked names, comments in parentheses."""
    assert LAYERS[0][0] == "pipeline" and "pipeline.errors" in LAYERS[0]
    assert LAYERS[-1] == ("pipeline.cli",)
    assert SAME_LAYER["pipeline.seds"] == {"pipeline.ingest"}
    assert SAME_LAYER["pipeline.sil"] == {"pipeline.compose"}
    assert "pipeline" in SAME_LAYER["pipeline.errors"]
    assert "pipeline.errors" not in SAME_LAYER["pipeline.errors"]  # a package never lists itself
    assert "pipeline.sim" not in SAME_LAYER.get("pipeline.report", set())  # "(never `sim`)" is a comment
    table = (
        "| L0 | `pipeline` (version), `errors` | x (`y`) | `errors` (`z`) |\n| L1 | `pipeline.a` | o |  |\n"
    )
    assert read_module_map(table) == (
        [("pipeline", "pipeline.errors"), ("pipeline.a",)],
        {"pipeline": {"pipeline.errors"}},
    )


def test_every_package_is_in_the_map() -> None:
    packages = {_package(_module_name(p)) for p in PKG.rglob("*.py")}
    assert packages - set(LAYER_OF) == set(), "add the new package to the module map of docs/architecture.md"


def test_imports_follow_the_layers() -> None:
    bad = []
    for where, line, src, dst in _edges():
        if dst not in LAYER_OF or src not in LAYER_OF:
            bad.append(f"{where}:{line}: {src} -> {dst} (not in the map)")
        elif LAYER_OF[dst] > LAYER_OF[src]:
            bad.append(f"{where}:{line}: {src} -> {dst} (a higher layer)")
        elif LAYER_OF[dst] == LAYER_OF[src] and dst not in SAME_LAYER.get(src, set()):
            bad.append(f"{where}:{line}: {src} -> {dst} (same layer, not allowed)")
    assert not bad, "imports against the module map:\n" + "\n".join(bad)


def test_the_walker_sees_lazy_and_relative_imports(tmp_path: Path) -> None:
    """The check would catch a back edge hidden in a function, a relative import or importlib."""
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import importlib\n"
        "from . import campaign\n"
        "def f():\n"
        "    from pipeline.report import html\n"
        "    from ..report import metrics\n"
        "    importlib.import_module('pipeline.cli')\n"
        "    importlib.import_module(f'pipeline.bench.{campaign}')\n"
        "    return html, metrics\n"
    )
    found = sorted(t for _, t in _imports(probe, "pipeline.sim.probe"))
    assert found == [
        "pipeline.bench",
        "pipeline.cli",
        "pipeline.report.html",
        "pipeline.report.metrics",
        "pipeline.sim.campaign",
    ]


def test_no_file_refers_to_documents_outside_the_repository() -> None:
    needles = ("DESIGN" + ".md", "../" + "shared")  # spelled apart so that this file passes
    try:
        files = subprocess.run(
            ["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError) as e:  # not a git checkout (an sdist)
        pytest.fail(f"git ls-files failed: {e}")
    bad = []
    for name in files:
        p = REPO / name
        if not p.is_file():
            continue
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # binary data
        for i, line in enumerate(text.splitlines(), 1):
            if any(n in line for n in needles):
                bad.append(f"{name}:{i}: {line.strip()[:100]}")
    assert not bad, "references to documents outside the repository:\n" + "\n".join(bad)


#: The longest function ``pipeline/`` may hold, in lines from ``def`` to its last line (numba
#: kernels included: a long kernel is split into ``inline="always"`` helpers, free at run time).
MAX_FUNCTION_LINES = 120


def _function_lengths(source: str) -> list[tuple[int, str, int]]:
    """(line of ``def``, name, lines from ``def`` to the last line) of every function and method."""
    return [
        (node.lineno, node.name, (node.end_lineno or node.lineno) - node.lineno + 1)
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
    ]


def test_no_function_is_longer_than_the_limit() -> None:
    files = sorted(PKG.rglob("*.py"))
    assert len(files) > 50  # the walk found the package
    long = [
        f"{f.relative_to(REPO)}:{line} {name} ({n} lines)"
        for f in files
        for line, name, n in _function_lengths(f.read_text(encoding="utf-8"))
        if n > MAX_FUNCTION_LINES
    ]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long)


def test_the_length_check_counts_from_def_to_the_last_line_nested_ones_included() -> None:
    source = (
        "@decorator\n"
        "def f():\n"
        "    x = 1\n"
        "\n"
        "    return x\n"
        "\n"
        "\n"
        "class C:\n"
        "    def g(self):\n"
        "        def h():\n"
        "            pass\n"
        "        return h\n"
    )
    assert sorted(_function_lengths(source)) == [(2, "f", 4), (9, "g", 4), (10, "h", 2)]
