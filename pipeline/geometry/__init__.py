"""Obstacle geometry: Γ-functions (superquadrics, ellipsoids, capsules; the shape model of
:mod:`pipeline.geometry.shapes`) and envelopes fitted to point clouds.

The names below are loaded on first use (PEP 562), so that importing one submodule (e.g. the
shape model or the body-frame mapping) does not import the cloud readers and the fitting stack.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pipeline.geometry.capsule import Capsule
    from pipeline.geometry.clouds import Cloud, read_cloud
    from pipeline.geometry.envelope import EnvelopeFit, fit_envelope
    from pipeline.geometry.io import load_envelope, save_envelope
    from pipeline.geometry.kinds import Shape, shape_from_json
    from pipeline.geometry.superquadric import (
        Ellipsoid,
        Superquadric,
        angle_to_matrix,
        matrix_to_quaternion,
        orientation_from_matrix,
        quaternion_to_matrix,
        rotation_matrix,
    )

_WHERE = {
    "Capsule": "capsule",
    "Cloud": "clouds",
    "read_cloud": "clouds",
    "EnvelopeFit": "envelope",
    "fit_envelope": "envelope",
    "load_envelope": "io",
    "save_envelope": "io",
    "Shape": "kinds",
    "shape_from_json": "kinds",
    "Ellipsoid": "superquadric",
    "Superquadric": "superquadric",
    "angle_to_matrix": "superquadric",
    "matrix_to_quaternion": "superquadric",
    "orientation_from_matrix": "superquadric",
    "quaternion_to_matrix": "superquadric",
    "rotation_matrix": "superquadric",
}

__all__ = [
    "Capsule",
    "Cloud",
    "Ellipsoid",
    "EnvelopeFit",
    "Shape",
    "Superquadric",
    "angle_to_matrix",
    "fit_envelope",
    "load_envelope",
    "matrix_to_quaternion",
    "orientation_from_matrix",
    "quaternion_to_matrix",
    "read_cloud",
    "rotation_matrix",
    "save_envelope",
    "shape_from_json",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(importlib.import_module(f"pipeline.geometry.{_WHERE[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'pipeline.geometry' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_WHERE])
