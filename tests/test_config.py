from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from pipeline.config import (
    Bounds,
    bounded,
    check_bounds,
    from_dict,
    load_config,
    replace_path,
    require,
    to_dict,
)
from pipeline.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    speed: float = 1.0
    powers: tuple[int, ...] = (2, 2, 4)

    def __post_init__(self) -> None:
        require(self.speed > 0, f"speed must be > 0, got {self.speed}")


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    mode: Literal["a", "b"] = "a"
    inner: Inner = field(default_factory=Inner)
    n: int | None = None


def test_defaults_when_no_file():
    assert load_config(Outer, None) == Outer()


def test_nested_toml(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('name = "y"\nmode = "b"\n[inner]\nspeed = 2\npowers = [2, 4, 6]\n')
    c = load_config(Outer, p)
    assert c == Outer(name="y", mode="b", inner=Inner(speed=2.0, powers=(2, 4, 6)))
    assert to_dict(c)["inner"]["powers"] == [2, 4, 6]


@pytest.mark.parametrize(
    "text, match",
    [
        ("nme = 'y'\n", "unknown key 'nme'.*valid keys: inner, mode, n, name"),
        ("[inner]\nsped = 2\n", "inner: unknown key 'sped'"),
        ("mode = 'c'\n", "mode: 'c' is not one of"),
        ("[inner]\nspeed = -1\n", "speed must be > 0"),
        ("[inner]\nspeed = 'fast'\n", "expected a number"),
        ("n = 1.5\n", "expected an integer"),
        ("name = [\n", "invalid TOML"),
    ],
)
def test_bad_config_names_the_problem(tmp_path, text, match):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match) as e:
        load_config(Outer, p)
    assert "c.toml" in str(e.value)


def test_missing_file():
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(Outer, "/nonexistent/c.toml")


def test_replace_path_validates():
    c = replace_path(Outer(), "inner.speed", 3)
    assert c.inner.speed == 3.0
    with pytest.raises(ConfigError, match="speed must be > 0"):
        replace_path(Outer(), "inner.speed", -3)
    with pytest.raises(ConfigError, match="unknown config key"):
        replace_path(Outer(), "inner.nope", 1)
    assert from_dict(Outer, {"n": None}).n is None


# --------------------------------------------------------------------------- declared bounds


@dataclass(frozen=True)
class Ranged:
    rate: float = bounded(240.0, ge=1, le=10000, unit="Hz")
    gain: float = bounded(1.0, gt=0, finite=True)
    share: float = bounded(0.0, ge=0, lt=1)
    sizes: tuple[float, ...] = bounded((0.1, 0.2), gt=0)
    limits: tuple[float, ...] | None = bounded(None, gt=0, note="(None: from the arm)")
    free: float = 3.0

    def __post_init__(self) -> None:
        check_bounds(self, "sec")


@pytest.mark.parametrize(
    "bounds, text",
    [
        (Bounds(ge=1, le=100), "in [1, 100]"),
        (Bounds(gt=0, le=1.0), "in (0, 1]"),
        (Bounds(ge=0.0, lt=1.0), "in [0, 1)"),
        (Bounds(gt=0), "> 0"),
        (Bounds(le=64), "<= 64"),
        (Bounds(ge=1, finite=True), ">= 1 and finite"),
        (Bounds(finite=True), "finite"),
        (Bounds(ge=0, le=0.5, finite=True), "in [0, 0.5]"),
    ],
)
def test_bounds_describe(bounds, text):
    assert bounds.describe() == text


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rate": 0.5}, r"^sec\.rate \[Hz\] must be in \[1, 10000\], got 0\.5$"),
        ({"rate": float("nan")}, r"sec\.rate \[Hz\] must be in"),
        ({"gain": float("inf")}, r"^sec\.gain must be > 0 and finite, got inf$"),
        ({"gain": 0.0}, r"sec\.gain must be > 0 and finite"),
        ({"share": 1.0}, r"sec\.share must be in \[0, 1\)"),
        ({"sizes": (0.1, -0.2)}, r"^sec\.sizes must be > 0 \(every entry\), got \[0\.1, -0\.2\]$"),
        ({"limits": (1.0, 0.0)}, r"sec\.limits must be > 0 \(every entry\) \(None: from the arm\)"),
    ],
)
def test_check_bounds_names_section_field_and_value(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        Ranged(**kwargs)


def test_check_bounds_accepts_the_edges():
    r = Ranged(rate=1, gain=1e300, share=0.0, sizes=(1e-9,), limits=None, free=-1.0)
    assert r.rate == 1 and r.limits is None
    assert Ranged(rate=10000.0, share=0.999, limits=(0.5,)).share == 0.999
    with pytest.raises(ConfigError, match="tbl.toml: sec.rate"):
        from_dict(Ranged, {"rate": 0}, where="tbl.toml")


@pytest.mark.parametrize(
    "section, key, good, bad",
    [
        ("sensing", "dropout", 0.999, 1.0),
        ("sensing", "position_noise", float("inf"), -1e-9),
        ("reach", "rest_clearance", float("inf"), -0.1),
        ("reach", "meet_height", -1.0, float("inf")),
        ("avoidance", "rho", 1e-9, float("inf")),
        ("avoidance", "eta", [1.0, 1.0, 1.0], [1.0, float("inf"), 1.0]),
        ("control", "speed_margin", 1.5, 0.0),
        ("physics", "timestep", 0.001, 0.0011),
        ("robot", "kv", [0.0] * 7, [0.0] * 6 + [-1.0]),
    ],
)
def test_dodge_config_bounds_at_the_edges(section, key, good, bad):
    from pipeline.sim.config import DodgeConfig

    assert from_dict(DodgeConfig, {section: {key: good}}) is not None
    with pytest.raises(ConfigError, match=rf"{section}\.{key}\b.* must be"):
        from_dict(DodgeConfig, {section: {key: bad}})


def test_the_node_table_is_read_by_serve_and_ignored_by_the_simulation() -> None:
    """The bundled config's ``[node]`` table (``pipeline serve --config``) lists the node's
    defaults; the simulation's config skips that table but still refuses a misspelt one."""
    from pathlib import Path

    from pipeline.config import from_dict, load_config
    from pipeline.runtime.node import NodeConfig
    from pipeline.sim.config import DodgeConfig

    toml = Path(__file__).resolve().parents[1] / "configs" / "dodge.toml"
    assert load_config(NodeConfig, toml, section="node") == NodeConfig()
    assert from_dict(DodgeConfig, {"node": {"state_timeout": "not read here"}}) == DodgeConfig()
    with pytest.raises(ConfigError, match="unknown key 'nodes'.*node"):
        from_dict(DodgeConfig, {"nodes": {}})
    with pytest.raises(ConfigError, match="stop_timeout"):
        from_dict(NodeConfig, {"tracker_timeout": 2.0, "stop_timeout": 1.0})
