"""Unit quaternions and 3D rotations: the one SO(3) implementation of the pipeline.

Conventions: a quaternion is ``q = (w, x, y, z)`` (scalar first), products are Hamilton products
``a ⊗ b``, and a unit quaternion is an active world-from-body rotation ``R(q)``. A rotation vector
``φ`` [rad] maps to ``Exp(φ) = (cos(|φ|/2), sin(|φ|/2) φ/|φ|)``; ``Log`` is its inverse on the
hemisphere ``w >= 0`` (the shortest rotation, so ``q`` and ``−q`` give the same result).

Two layers over the same arithmetic:

* compiled scalar kernels (numba, ``inline="always"``, so they cost nothing inside other kernels
  and allocate nothing): :func:`qmul`, :func:`qexp`, :func:`qlog`, :func:`qnormalize` on scalars
  and tuples, :func:`rotation_from_quat` and :func:`exp_and_left_jacobian` writing into (3, 3)
  arrays; used by the controller tick (:mod:`pipeline.controller`), the box filter
  (:mod:`pipeline.controller.tracking`) and the sensor (:mod:`pipeline.sim.sensing`);
* thin numpy wrappers for one (4,) / (3,) value or a stack (N, 4) / (N, 3), looping over the same
  kernels: :func:`quat_multiply`, :func:`quat_exp`, :func:`quat_log`, :func:`quat_normalize`,
  :func:`quat_to_matrix`, :func:`matrix_to_quat`.

The small-angle branches use Taylor series below ``|φ| = 1e-8`` (``Exp``, ``Log``) and
``1e-6`` (the left Jacobian), where the closed forms lose precision; for angles that small the
series and the closed forms agree to the last bit of a double.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from pipeline.errors import DataError

__all__ = [
    "exp_and_left_jacobian",
    "matrix_to_quat",
    "qexp",
    "qlog",
    "qmul",
    "qnormalize",
    "quat_angular_speed",
    "quat_exp",
    "quat_log",
    "quat_multiply",
    "quat_normalize",
    "quat_to_matrix",
    "rotation_from_quat",
]

_SMALL_ANGLE = 1e-8


# --------------------------------------------------------------------------- compiled kernels
@numba.njit(cache=True, inline="always")
def qmul(aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float):  # type: ignore[no-untyped-def]
    """Hamilton product ``a ⊗ b`` of two quaternions given as scalars; returns ``(w, x, y, z)``."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@numba.njit(cache=True, inline="always")
def qexp(px: float, py: float, pz: float):  # type: ignore[no-untyped-def]
    """``Exp(φ)`` of the rotation vector ``φ = (px, py, pz)`` [rad]; returns ``(w, x, y, z)``
    (unit up to rounding; :func:`qnormalize` makes it unit to the last bit)."""
    a = math.sqrt(px * px + py * py + pz * pz)
    if a < _SMALL_ANGLE:
        s = 0.5 - a * a / 48.0
        w = 1.0 - a * a / 8.0
    else:
        s = math.sin(0.5 * a) / a
        w = math.cos(0.5 * a)
    return w, s * px, s * py, s * pz


@numba.njit(cache=True, inline="always")
def qlog(w: float, x: float, y: float, z: float):  # type: ignore[no-untyped-def]
    """``Log(q)`` of a unit quaternion: the rotation vector (3 scalars) [rad], ``|φ| <= π``."""
    if w < 0.0:  # q and -q are the same rotation: take the shortest one
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < _SMALL_ANGLE:
        f = 2.0 / w
    else:
        f = 2.0 * math.atan2(s, w) / s
    return f * x, f * y, f * z


@numba.njit(cache=True, inline="always")
def qnormalize(w: float, x: float, y: float, z: float):  # type: ignore[no-untyped-def]
    """``q / |q|`` of a non-zero quaternion given as scalars."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


@numba.njit(cache=True, inline="always")
def rotation_from_quat(q: np.ndarray, R: np.ndarray) -> None:  # pragma: no cover - compiled
    """``R(q)`` (3, 3) of a non-zero quaternion ``q`` (4,) (normalised here), written into ``R``."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@numba.njit(cache=True, inline="always")
def exp_and_left_jacobian(
    px: float, py: float, pz: float, R: np.ndarray, J: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Rotation matrix of ``Exp(φ)`` into ``R`` and the SO(3) left Jacobian ``J_l(φ)`` into ``J``
    (both (3, 3)): ``R = I + A K + B K²``, ``J_l = I + B K + C K²`` with ``K = [φ]×``, ``a = |φ|``,
    ``A = sin a / a``, ``B = (1 − cos a)/a²``, ``C = (a − sin a)/a³`` (series below ``a = 1e-6``)."""
    a2 = px * px + py * py + pz * pz
    a = math.sqrt(a2)
    if a < 1e-6:
        A = 1.0 - a2 / 6.0  # sin a / a
        B = 0.5 - a2 / 24.0  # (1 - cos a) / a²
        C = 1.0 / 6.0 - a2 / 120.0  # (a - sin a) / a³
    else:
        A = math.sin(a) / a
        B = (1.0 - math.cos(a)) / a2
        C = (a - math.sin(a)) / (a2 * a)
    # K = [φ]×, K² = φφᵀ − a² I
    K = ((0.0, -pz, py), (pz, 0.0, -px), (-py, px, 0.0))
    ph = (px, py, pz)
    for i in range(3):
        for j in range(3):
            k2 = ph[i] * ph[j] - (a2 if i == j else 0.0)
            e = 1.0 if i == j else 0.0
            R[i, j] = e + A * K[i][j] + B * k2
            J[i, j] = e + B * K[i][j] + C * k2


# --------------------------------------------------------------------------- row loops (compiled)
@numba.njit(cache=True)
def _mul_rows(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in range(A.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = qmul(
            A[i, 0], A[i, 1], A[i, 2], A[i, 3], B[i, 0], B[i, 1], B[i, 2], B[i, 3]
        )


@numba.njit(cache=True)
def _exp_rows(P: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in range(P.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = qexp(P[i, 0], P[i, 1], P[i, 2])


@numba.njit(cache=True)
def _log_rows(Q: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in range(Q.shape[0]):
        w, x, y, z = qnormalize(Q[i, 0], Q[i, 1], Q[i, 2], Q[i, 3])
        out[i, 0], out[i, 1], out[i, 2] = qlog(w, x, y, z)


@numba.njit(cache=True)
def _normalize_rows(Q: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in range(Q.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = qnormalize(Q[i, 0], Q[i, 1], Q[i, 2], Q[i, 3])


@numba.njit(cache=True)
def _matrix_rows(Q: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in range(Q.shape[0]):
        rotation_from_quat(Q[i], out[i])


@numba.njit(cache=True)
def _quat_from_matrix(m: np.ndarray, q: np.ndarray) -> None:  # pragma: no cover - compiled
    """Shepperd's method: the largest of ``4w², 4x², 4y², 4z²`` picks the stable formula."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    k = 0
    best = tr
    for i in range(3):
        if m[i, i] > best:
            best = m[i, i]
            k = i + 1
    if k == 0:
        w = 0.5 * math.sqrt(max(1.0 + tr, 0.0))
        q[0] = w
        q[1] = (m[2, 1] - m[1, 2]) / (4 * w)
        q[2] = (m[0, 2] - m[2, 0]) / (4 * w)
        q[3] = (m[1, 0] - m[0, 1]) / (4 * w)
    else:
        i = k - 1
        j, l = (i + 1) % 3, (i + 2) % 3
        v = 0.5 * math.sqrt(max(1.0 + m[i, i] - m[j, j] - m[l, l], 0.0))
        q[1 + i] = v
        q[0] = (m[l, j] - m[j, l]) / (4 * v)
        q[1 + j] = (m[j, i] + m[i, j]) / (4 * v)
        q[1 + l] = (m[l, i] + m[i, l]) / (4 * v)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = -1.0 if q[0] < 0 else 1.0
    for i in range(4):
        q[i] = sign * (q[i] / n)


# --------------------------------------------------------------------------- numpy wrappers
def _rows(a: npt.ArrayLike, width: int, name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != width:
        raise DataError(f"{name} must have shape ({width},) or (N, {width}), got {arr.shape}")
    return np.ascontiguousarray(arr.reshape(-1, width)), arr.shape[:-1]


def quat_multiply(a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of quaternions ``(w, x, y, z)``: (4,) or broadcast (..., 4)."""
    A, B = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    A2, lead = _rows(A, 4, "a")
    B2, _ = _rows(B, 4, "b")
    out = np.empty_like(A2)
    _mul_rows(A2, B2, out)
    return out.reshape(*lead, 4)


def quat_exp(phi: npt.ArrayLike) -> np.ndarray:
    """Unit quaternion ``Exp(φ)`` of rotation vectors φ [rad]: (3,) -> (4,), (N, 3) -> (N, 4)."""
    P, lead = _rows(phi, 3, "phi")
    out = np.empty((P.shape[0], 4))
    _exp_rows(P, out)
    return out.reshape(*lead, 4)


def quat_log(q: npt.ArrayLike) -> np.ndarray:
    """Rotation vector ``Log(q)`` [rad] of quaternions (normalised here), shortest rotation (|φ| <= π):
    (4,) -> (3,), (N, 4) -> (N, 3); ``q`` and ``−q`` give the same result."""
    Q, lead = _rows(q, 4, "q")
    out = np.empty((Q.shape[0], 3))
    _log_rows(Q, out)
    return out.reshape(*lead, 3)


def quat_normalize(q: npt.ArrayLike) -> np.ndarray:
    """``q / |q|`` for (4,) or (N, 4) non-zero quaternions."""
    Q, lead = _rows(q, 4, "q")
    out = np.empty_like(Q)
    _normalize_rows(Q, out)
    return out.reshape(*lead, 4)


def quat_to_matrix(q: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix ``R(q)`` of quaternions ``(w, x, y, z)`` (normalised here): (4,) -> (3, 3),
    (N, 4) -> (N, 3, 3)."""
    Q, lead = _rows(q, 4, "q")
    if not (np.all(np.isfinite(Q)) and np.all(np.einsum("ni,ni->n", Q, Q) > 0)):
        raise DataError(f"quaternions must be finite and non-zero, got {np.asarray(q).tolist()}")
    out = np.empty((Q.shape[0], 3, 3))
    _matrix_rows(Q, out)
    return out.reshape(*lead, 3, 3)


def matrix_to_quat(R: npt.ArrayLike) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix (3, 3) (Shepperd's method).

    ``R`` must be a proper rotation (orthonormal, det +1) to 1e-8; raises :class:`DataError` otherwise.
    """
    m = np.asarray(R, dtype=float)
    if m.shape != (3, 3) or not np.allclose(m @ m.T, np.eye(3), atol=1e-8) or np.linalg.det(m) < 0:
        raise DataError("matrix_to_quat needs a proper 3x3 rotation matrix")
    q = np.zeros(4)
    _quat_from_matrix(np.ascontiguousarray(m), q)
    return q


def quat_angular_speed(t: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """|ω| [rad/s] (T,) from unit quaternions (T, 4) by finite differences (sign flips handled)."""
    q = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    q = q.copy()
    flip = np.sum(q[1:] * q[:-1], axis=1) < 0
    sign = np.cumprod(np.r_[1.0, np.where(flip, -1.0, 1.0)])
    q *= sign[:, None]
    dots = np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=1)), -1.0, 1.0)
    w = 2.0 * np.arccos(dots) / np.diff(t)
    return np.r_[w[0], 0.5 * (w[1:] + w[:-1]), w[-1]] if w.size > 1 else np.r_[w, w]
