"""Packed float vectors shared by numpy code and compiled kernels: one layout per vector, defined once.

A :class:`PackedLayout` is an ordered list of named fields with their lengths; it assigns the
offsets and gives both what numba needs (plain ints, or a namedtuple of ints that a kernel takes as
an argument or reads as a frozen module-level constant) and what numpy needs (slices and reshaped
views). Used for the obstacle rows of the modulation (:mod:`pipeline.avoidance.layout`), the packed
SEDS model (:meth:`pipeline.seds.model.SedsModel.packed`) and the control tick's vectors
(:mod:`pipeline.controller.layout`); nothing in the pipeline writes an offset by hand.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pipeline import kernel_cache

__all__ = ["PackedLayout"]

kernel_cache.check_once()  # before any layout exists: drop cached kernels compiled from other sources


class PackedLayout:
    """Named fields of a flat float vector, laid out in the given order.

    ``fields``: ``(name, length)`` pairs. :meth:`offset`, :meth:`slice` and :meth:`view` address a
    field; :attr:`width` is the total length; :attr:`offsets` is a namedtuple of the offsets (and
    ``width``) when the layout was built with ``offsets_type``.
    """

    __slots__ = ("_offsets", "_sizes", "names", "offsets", "width")
    offsets: Any

    def __init__(self, fields: Sequence[tuple[str, int]], offsets_type: Any = None) -> None:
        self._offsets: dict[str, int] = {}
        self._sizes: dict[str, int] = {}
        i = 0
        for name, n in fields:
            if name in self._offsets or n < 1:
                raise ValueError(f"layout field {name!r} repeated or of length {n}")
            self._offsets[name] = i
            self._sizes[name] = int(n)
            i += int(n)
        self.names = tuple(self._offsets)
        self.width = i
        self.offsets = offsets_type(**self._offsets, width=i) if offsets_type is not None else None

    def offset(self, name: str) -> int:
        """First index of field ``name``."""
        return self._offsets[name]

    def size(self, name: str) -> int:
        """Length of field ``name``."""
        return self._sizes[name]

    def slice(self, name: str) -> slice:
        """``slice`` of field ``name`` in the vector."""
        o = self._offsets[name]
        return slice(o, o + self._sizes[name])

    def view(self, packed: np.ndarray, name: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
        """Field ``name`` of ``packed`` (..., width) as a view, its last axis reshaped to ``shape``
        (default: the field's length; a length-1 field gives a scalar per row)."""
        s = packed[..., self.slice(name)]
        if shape is None:
            return s[..., 0] if self._sizes[name] == 1 else s
        return s.reshape(*packed.shape[:-1], *shape)

    def zeros(self, *lead: int) -> np.ndarray:
        """A zero float64 array (*lead, width)."""
        return np.zeros((*lead, self.width))

    def __repr__(self) -> str:
        return f"PackedLayout({', '.join(f'{n}[{self._sizes[n]}]' for n in self.names)})"
