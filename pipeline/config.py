"""Configuration: TOML files -> frozen, validated dataclasses.

Each stage's settings are a frozen dataclass whose fields have defaults (the embedded
defaults) and whose ``__post_init__`` checks ranges. :func:`load_config` reads a TOML file
into such a dataclass: nested tables map to nested dataclass fields, lists to tuples, and an
unknown key is a :class:`~pipeline.errors.ConfigError` that names the key, the file and the
valid keys. The CLI only picks the file, the seed and the output; everything else lives here.

A numeric field declares its accepted range once, with its default: ``rate: float =
bounded(240.0, ge=1, le=10000, unit="Hz")``; the section's ``__post_init__`` calls
:func:`check_bounds` (one generic check and message, ``sensing.rate [Hz] must be in [1, 10000],
got 0.5``) and :func:`require` only for what a range cannot say (a relation between fields, a
choice of names).

Stage configurations are defined in their stage packages (``pipeline.seds.config`` ...) with
the helpers of this module, so that there is one place per concept.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar, cast

from pipeline.errors import ConfigError

T = TypeVar("T")


def load_config(cls: type[T], path: str | os.PathLike[str] | None, section: str | None = None) -> T:
    """Load ``cls`` from the TOML file at ``path`` (``None``: the embedded defaults).

    When ``section`` is given, only that top-level table of the file is used (missing table:
    defaults).
    """
    if path is None:
        return cls()
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such config file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: invalid TOML ({e})") from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot read ({e.strerror})") from None
    if section is not None:
        data = data.get(section, {})
    return from_dict(cls, data, where=str(p))


def from_dict(cls: type[T], data: Mapping[str, Any], where: str = "config") -> T:
    """Build dataclass ``cls`` from a mapping, rejecting unknown keys and wrong types."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    # tables of the same file that another stage reads (e.g. ``[node]``, read by ``pipeline serve``)
    others = set(getattr(cls, "OTHER_TABLES", ()))
    data = {k: v for k, v in data.items() if k not in others}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r}"
            + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else "")
            + f"; valid keys: {', '.join(sorted(set(fields) | others))}"
        )
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        kwargs[name] = _coerce(hints[name], value, f"{where}: {name}")
    try:
        return cls(**kwargs)
    except (ConfigError, TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e}") from None


def to_dict(obj: Any) -> Any:
    """Plain-data (JSON/TOML-able) view of a config dataclass, recursively."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    return obj


def replace_path(obj: T, dotted: str, value: Any) -> T:
    """Return a copy of config ``obj`` with the field at ``dotted`` (``"box.speed"``) replaced.

    The value is coerced and validated like a value read from TOML.
    """
    head, _, rest = dotted.partition(".")
    fields = {f.name for f in dataclasses.fields(obj)}  # type: ignore[arg-type]
    if head not in fields:
        raise ConfigError(f"unknown config key {dotted!r}; valid keys: {', '.join(sorted(fields))}")
    if rest:
        new = replace_path(getattr(obj, head), rest, value)
    else:
        hint = typing.get_type_hints(type(obj))[head]
        new = _coerce(hint, value, dotted)
    try:
        return dataclasses.replace(obj, **{head: new})  # type: ignore[type-var]
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{dotted}: {e}") from None


def _coerce(hint: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, where)  # type: ignore[arg-type]
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(a, value, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: invalid value {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not one of {', '.join(map(repr, args))}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, where) for v in value)
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(a, v, where) for a, v in zip(args, value, strict=True))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def require(cond: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``cond``; for ``__post_init__`` checks."""
    if not cond:
        raise ConfigError(message)


@dataclasses.dataclass(frozen=True)
class Bounds:
    """The accepted values of a numeric config field, or of every entry of a tuple field.

    ``ge``/``gt``: lower bound (inclusive/exclusive), ``le``/``lt``: upper bound (at most one of
    each pair); ``finite``: also
    refuse ±inf (NaN fails every bound anyway); ``unit`` and ``note`` only go into the message.
    A field whose value is None (an optional field left out) is not checked.
    """

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    finite: bool = False
    unit: str = ""
    note: str = ""

    def accepts(self, v: float) -> bool:
        """Whether the number ``v`` is inside the bounds."""
        return (
            (not self.finite or math.isfinite(v))
            and (self.ge is None or v >= self.ge)
            and (self.gt is None or v > self.gt)
            and (self.le is None or v <= self.le)
            and (self.lt is None or v < self.lt)
        )

    def describe(self) -> str:
        """The bounds in words: ``in [1, 100]``, ``in (0, 1)``, ``> 0``, ``>= 0 and finite``, ``finite``."""
        low = [(b, op, v) for b, op, v in (("(", ">", self.gt), ("[", ">=", self.ge)) if v is not None]
        high = [(b, op, v) for b, op, v in ((")", "<", self.lt), ("]", "<=", self.le)) if v is not None]
        if low and high:  # finite by itself
            return f"in {low[0][0]}{_num(low[0][2])}, {_num(high[0][2])}{high[0][0]}"
        text = " ".join(f"{op} {_num(v)}" for _, op, v in low + high)
        if self.finite:
            return f"{text} and finite" if text else "finite"
        return text


def _num(v: float) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


def bounded(
    default: T,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    finite: bool = False,
    unit: str = "",
    note: str = "",
) -> T:
    """A dataclass field with ``default`` whose value (each entry of a tuple) must lie within
    the given :class:`Bounds`; :func:`check_bounds` checks it."""
    bounds = Bounds(ge=ge, gt=gt, le=le, lt=lt, finite=finite, unit=unit, note=note)
    return cast(T, dataclasses.field(default=default, metadata={"bounds": bounds}))


def check_bounds(obj: Any, section: str = "") -> None:
    """Raise :class:`ConfigError` for the first field of dataclass ``obj`` outside its declared
    :func:`bounded` range; the message names it as ``section.field`` (plain ``field`` at the top)."""
    for f in dataclasses.fields(obj):
        b: Bounds | None = f.metadata.get("bounds")
        value = getattr(obj, f.name)
        if b is None or value is None:
            continue
        entries = value if isinstance(value, tuple) else (value,)
        if all(b.accepts(v) for v in entries):
            continue
        name = f"{section}.{f.name}" if section else f.name
        unit = f" [{b.unit}]" if b.unit else ""
        each = " (every entry)" if isinstance(value, tuple) else ""
        note = f" {b.note}" if b.note else ""
        shown = list(value) if isinstance(value, tuple) else value
        raise ConfigError(f"{name}{unit} must be {b.describe()}{each}{note}, got {shown}")
