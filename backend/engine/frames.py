"""Rigid frames: homogeneous transforms, KUKA A/B/C angles, pose parsing.

Conventions (``docs/conventions.md``, ``../shared/CONTRACT.md``):

- ``T_a_b`` is a 4x4 homogeneous matrix mapping coordinates in frame ``b`` into frame
  ``a``: ``p_a = T_a_b @ p_b``. Names chain: ``T_base_sensor = T_base_flange @
  T_flange_sensor``. The paper writes the same matrix as :math:`T_b^a`, so its Eq. 6,
  ``[X_B; 1] = [R_0 T_0; 0 1][R_F T_F; 0 1][X_F; 1]``, reads
  ``X_base = T_base_flange @ T_flange_sensor @ X_sensor``.
- Lengths in millimetres; angles in degrees only where a name says ``deg``.
- KUKA ``xyzabc``: position ``(x, y, z)`` in mm and the rotation
  ``R = Rz(a) @ Ry(b) @ Rx(c)``, angles in degrees (intrinsic Z-Y'-X'').
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from backend.engine.errors import InputError

#: The engine's one array type: float64 arrays, millimetres and radians or degrees as named.
FloatArray = NDArray[np.float64]

#: A point's coordinate names, in the order of its columns (``x_mm``, ``y_mm``, ``z_mm``).
AXES = ("x", "y", "z")

#: Largest ``max|R^T R - I|`` accepted in an input rotation before it is refused.
#: Published or rounded matrices (the paper's section 4.2 hand-eye) sit near 1e-4; they are
#: accepted and projected onto SO(3).
ORTHONORMALITY_TOLERANCE = 1e-3


def transform_from_rt(R: FloatArray, t: FloatArray | Sequence[float]) -> FloatArray:
    """Homogeneous transform from a rotation and a translation.

    Parameters
    ----------
    R : ndarray, shape (3, 3)
        Rotation of frame ``b`` axes expressed in frame ``a``.
    t : array_like, shape (3,)
        Origin of frame ``b`` in frame ``a``, mm.

    Returns
    -------
    T_a_b : ndarray, shape (4, 4)
    """
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float)
    return T


def rt_from_transform(T_a_b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rotation ``(3, 3)`` and translation ``(3,)`` (mm) of a homogeneous transform."""
    return T_a_b[:3, :3].copy(), T_a_b[:3, 3].copy()


def invert(T_a_b: FloatArray) -> FloatArray:
    """``T_b_a`` from ``T_a_b``, using the rigid structure (no general matrix inverse)."""
    R = T_a_b[:3, :3]
    t = T_a_b[:3, 3]
    return transform_from_rt(R.T, -R.T @ t)


def transform_points(T_a_b: FloatArray, p_b: FloatArray) -> FloatArray:
    """Map points from frame ``b`` into frame ``a``.

    Parameters
    ----------
    T_a_b : ndarray, shape (4, 4)
    p_b : ndarray, shape (3,) or (N, 3)
        Points in frame ``b``, mm.

    Returns
    -------
    p_a : ndarray, same shape as ``p_b``
    """
    p = np.asarray(p_b, dtype=float)
    return p @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def rot_x(angle_deg: float) -> FloatArray:
    """Rotation about +x by ``angle_deg`` (right hand)."""
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_deg: float) -> FloatArray:
    """Rotation about +y by ``angle_deg`` (right hand)."""
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_deg: float) -> FloatArray:
    """Rotation about +z by ``angle_deg`` (right hand)."""
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_from_abc(a_deg: float, b_deg: float, c_deg: float) -> FloatArray:
    """KUKA A/B/C: ``R = Rz(a) @ Ry(b) @ Rx(c)``, angles in degrees."""
    return rot_z(a_deg) @ rot_y(b_deg) @ rot_x(c_deg)


def abc_from_rotation(R: FloatArray) -> FloatArray:
    """KUKA ``[a, b, c]`` in degrees from a rotation, with ``b`` in [-90, 90].

    At the gimbal lock (``|b| = 90``) only ``a - c`` (``b = +90``) or ``a + c``
    (``b = -90``) is defined; ``c = 0`` is chosen, as KUKA controllers do.
    """
    sb = -R[2, 0]
    b = np.degrees(np.arcsin(np.clip(sb, -1.0, 1.0)))
    if abs(R[2, 0]) < 1.0 - 1e-12:
        a = np.degrees(np.arctan2(R[1, 0], R[0, 0]))
        c = np.degrees(np.arctan2(R[2, 1], R[2, 2]))
    else:
        c = 0.0
        a = np.degrees(np.arctan2(-R[0, 1], R[1, 1]))
    return np.array([a, b, c])


def transform_from_xyzabc(xyzabc: Sequence[float] | FloatArray) -> FloatArray:
    """``T`` from KUKA ``[x, y, z, a, b, c]`` (mm, degrees)."""
    x, y, z, a, b, c = (float(v) for v in xyzabc)
    return transform_from_rt(rotation_from_abc(a, b, c), [x, y, z])


def xyzabc_from_transform(T: FloatArray) -> FloatArray:
    """KUKA ``[x, y, z, a, b, c]`` (mm, degrees) from ``T``."""
    return np.concatenate([T[:3, 3], abc_from_rotation(T[:3, :3])])


def orthonormalize(M: FloatArray) -> FloatArray:
    """The rotation nearest to ``M`` in the Frobenius norm (SVD projection onto SO(3)).

    A reflection is never returned: ``U diag(1, 1, det(U V^T)) V^T``.
    """
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


def rotation_angle_deg(R: FloatArray) -> float:
    """Angle of the rotation ``R`` about its axis, degrees, in [0, 180]."""
    cos_angle = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos_angle)))


def rotation_between_deg(R_a: FloatArray, R_b: FloatArray) -> float:
    """Angle of ``R_a^T R_b``, degrees: how far apart two orientations are."""
    return rotation_angle_deg(R_a.T @ R_b)


def exp_so3(omega: FloatArray | Sequence[float]) -> FloatArray:
    """Rodrigues, ``Exp(omega) = I + sin(th)/th W + (1 - cos(th))/th^2 W^2`` with
    ``W = [omega]x``, ``th = |omega|`` (radians): the rotation of an axis-angle vector.

    Written with ``1 - cos(th) = 2 sin^2(th/2)``, which stays accurate for the tiny steps
    of a Gauss-Newton iteration near convergence, where ``1 - cos`` cancels; ``W^2`` is
    ``omega omega^T - th^2 I``. In scalars: the solvers call it once per step on a 3x3
    rotation, where NumPy's per-call cost would exceed the arithmetic.
    """
    x, y, z = omega.tolist() if isinstance(omega, np.ndarray) else (float(v) for v in omega)
    xx, yy, zz = x * x, y * y, z * z
    theta = math.sqrt(xx + yy + zz)
    if theta < 1e-15:
        a, b = 1.0, 0.5
    else:
        a = math.sin(theta) / theta
        b = 2.0 * (math.sin(0.5 * theta) / theta) ** 2
    xy, xz, yz = b * x * y, b * x * z, b * y * z
    ax, ay, az = a * x, a * y, a * z
    return np.array(
        [
            [1.0 - b * (yy + zz), xy - az, xz + ay],
            [xy + az, 1.0 - b * (xx + zz), yz - ax],
            [xz - ay, yz + ax, 1.0 - b * (xx + yy)],
        ]
    )


def rotation_from_rotvec(rotvec_rad: FloatArray | Sequence[float]) -> FloatArray:
    """Rotation (3, 3) from an axis-angle vector (radians): :func:`exp_so3`."""
    return exp_so3(rotvec_rad)


def rotvec_from_rotation(R: FloatArray) -> FloatArray:
    """Axis-angle vector (radians) of a rotation, angle in [0, pi].

    Through SciPy's quaternion extraction (Shepperd's method), which stays exact near
    180 deg, where the antisymmetric part of ``R`` vanishes.
    """
    return np.asarray(Rotation.from_matrix(R).as_rotvec(), dtype=float)


def skew(v: FloatArray | Sequence[float]) -> FloatArray:
    """The cross-product matrix ``[v]x`` with ``[v]x @ w == v x w``."""
    x, y, z = (float(c) for c in v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def wxyz_from_rotation(R: FloatArray) -> FloatArray:
    """Unit quaternion ``[w, x, y, z]`` (scalar first, as viser uses) with ``w >= 0``."""
    rotvec = rotvec_from_rotation(R)
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-15:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = rotvec / angle
    q = np.concatenate([[np.cos(angle / 2.0)], np.sin(angle / 2.0) * axis])
    return q if q[0] >= 0 else -q


def _finite_array(value: Any, shape: tuple[int, ...], field: str) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"expected numbers of shape {shape}", field) from exc
    if arr.shape != shape:
        raise InputError(f"expected shape {shape}, got {arr.shape}", field)
    if not np.all(np.isfinite(arr)):
        raise InputError("NaN or infinite value", field)
    return arr


def parse_vector(value: Any, field: str, length: int = 3) -> FloatArray:
    """A finite vector of ``length`` numbers, or an :class:`InputError` naming ``field``."""
    return _finite_array(value, (length,), field)


def parse_pose(value: Any, field: str) -> FloatArray:
    """A pose as the contract accepts it: a 4x4 nested list or ``{"xyzabc": [...]}``.

    The rotation block must be orthonormal to :data:`ORTHONORMALITY_TOLERANCE`; it is
    then projected exactly onto SO(3). The last row must be ``[0, 0, 0, 1]``.

    Raises
    ------
    InputError
        Naming ``field`` (or ``field + ".xyzabc"``) and what is wrong.
    """
    if isinstance(value, dict):
        if set(value) != {"xyzabc"}:
            raise InputError('a pose is a 4x4 list or {"xyzabc": [x, y, z, a, b, c]}', field)
        return transform_from_xyzabc(_finite_array(value["xyzabc"], (6,), f"{field}.xyzabc"))
    T = _finite_array(value, (4, 4), field)
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InputError("last row of a homogeneous transform must be [0, 0, 0, 1]", field)
    R = T[:3, :3]
    error = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if error > ORTHONORMALITY_TOLERANCE or np.linalg.det(R) <= 0:
        raise InputError(
            f"rotation block is not a rotation (max|R^T R - I| = {error:.2g}, "
            f"det = {np.linalg.det(R):.4g})",
            field,
        )
    return transform_from_rt(orthonormalize(R), T[:3, 3])


def as_nested_list(T: FloatArray) -> list[list[float]]:
    """A matrix as nested lists of floats, row by row, for JSON."""
    return [[float(v) for v in row] for row in np.asarray(T)]
