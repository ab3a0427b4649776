"""Rigid frames: homogeneous transforms, the robot makers' pose forms, pose parsing.

Conventions (``docs/conventions.md``, ``../shared/CONTRACT.md``):

- ``T_a_b`` is a 4x4 homogeneous matrix mapping coordinates in frame ``b`` into frame
  ``a``: ``p_a = T_a_b @ p_b``. Names chain: ``T_base_sensor = T_base_flange @
  T_flange_sensor``. The paper writes the same matrix as :math:`T_b^a`, so its Eq. 6,
  ``[X_B; 1] = [R_0 T_0; 0 1][R_F T_F; 0 1][X_F; 1]``, reads
  ``X_base = T_base_flange @ T_flange_sensor @ X_sensor``.
- Lengths in millimetres; angles in degrees only where a name says ``deg``.
- KUKA ``xyzabc``: position ``(x, y, z)`` in mm and the rotation
  ``R = Rz(a) @ Ry(b) @ Rx(c)``, angles in degrees (intrinsic Z-Y'-X'').
- FANUC ``xyzwpr``: position in mm and ``R = Rz(r) @ Ry(p) @ Rx(w)``, degrees: the same
  matrix as KUKA's with the angles listed the other way round (``w = c``, ``p = b``,
  ``r = a``), i.e. fixed-axis rotations about x by ``w``, then y by ``p``, then z by ``r``.
- ABB ``xyzq``: position in mm and the unit quaternion ``[q1, q2, q3, q4]`` scalar first
  (``q1 = w``); a quaternion off unit length by at most :data:`QUATERNION_NORM_TOLERANCE`
  is normalised, one further off is refused.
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

#: Largest ``| |q| - 1 |`` of an input quaternion (ABB ``xyzq``) that is normalised rather
#: than refused. A quaternion printed with 4 decimals is off by up to ~1e-4; the rotation
#: of ``q / |q|`` then differs from the one meant by well under a thousandth of a degree.
#: Same order as :data:`ORTHONORMALITY_TOLERANCE` (``R^T R - I`` of ``|q| = 1 + e`` is
#: about ``4 e``).
QUATERNION_NORM_TOLERANCE = 1e-3

#: The pose forms read beside a 4x4 list, with the number of values each holds.
POSE_FORMS = {"xyzabc": 6, "xyzwpr": 6, "xyzq": 7}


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

    ``b = atan2(-R[2, 0], hypot(R[0, 0], R[1, 0]))`` (accurate up to the lock, where an
    ``arcsin`` loses half the digits), ``a = atan2(R[1, 0], R[0, 0])``, and ``c`` from
    what is left, ``(Rz(a) Ry(b))^T R = Rx(c)``, so that the angles give ``R`` back to
    rounding however close to the lock (``a`` and ``c`` alone are ill-conditioned there,
    their combination is not). At the gimbal lock (``|b| = 90`` to 1e-12 rad) only
    ``a - c`` (``b = +90``) or ``a + c`` (``b = -90``) is defined; ``c = 0`` is chosen, as
    KUKA controllers do.
    """
    cos_b = math.hypot(float(R[0, 0]), float(R[1, 0]))
    b = math.atan2(-float(R[2, 0]), cos_b)
    if cos_b > 1e-12:
        a = math.atan2(float(R[1, 0]), float(R[0, 0]))
        M = (rot_z(math.degrees(a)) @ rot_y(math.degrees(b))).T @ R
        c = math.atan2(float(M[2, 1]), float(M[1, 1]))
    else:
        a = math.atan2(-float(R[0, 1]), float(R[1, 1]))
        c = 0.0
    return np.degrees(np.array([a, b, c]))


def transform_from_xyzabc(xyzabc: Sequence[float] | FloatArray) -> FloatArray:
    """``T`` from KUKA ``[x, y, z, a, b, c]`` (mm, degrees)."""
    x, y, z, a, b, c = (float(v) for v in xyzabc)
    return transform_from_rt(rotation_from_abc(a, b, c), [x, y, z])


def xyzabc_from_transform(T: FloatArray) -> FloatArray:
    """KUKA ``[x, y, z, a, b, c]`` (mm, degrees) from ``T``."""
    return np.concatenate([T[:3, 3], abc_from_rotation(T[:3, :3])])


def rotation_from_wpr(w_deg: float, p_deg: float, r_deg: float) -> FloatArray:
    """FANUC W/P/R: ``R = Rz(r) @ Ry(p) @ Rx(w)``, angles in degrees."""
    return rot_z(r_deg) @ rot_y(p_deg) @ rot_x(w_deg)


def wpr_from_rotation(R: FloatArray) -> FloatArray:
    """FANUC ``[w, p, r]`` in degrees from a rotation, with ``p`` in [-90, 90].

    KUKA's ``[a, b, c]`` reversed (:func:`abc_from_rotation`); at the gimbal lock
    (``|p| = 90``) ``w = 0`` is chosen.
    """
    return abc_from_rotation(R)[::-1].copy()


def transform_from_xyzwpr(xyzwpr: Sequence[float] | FloatArray) -> FloatArray:
    """``T`` from FANUC ``[x, y, z, w, p, r]`` (mm, degrees)."""
    x, y, z, w, p, r = (float(v) for v in xyzwpr)
    return transform_from_rt(rotation_from_wpr(w, p, r), [x, y, z])


def xyzwpr_from_transform(T: FloatArray) -> FloatArray:
    """FANUC ``[x, y, z, w, p, r]`` (mm, degrees) from ``T``."""
    return np.concatenate([T[:3, 3], wpr_from_rotation(T[:3, :3])])


def rotation_from_wxyz(q: Sequence[float] | FloatArray, field: str = "q") -> FloatArray:
    """Rotation of a quaternion ``[w, x, y, z]`` (scalar first, ABB's ``q1..q4``).

    ``q`` and ``-q`` give the same rotation. A quaternion within
    :data:`QUATERNION_NORM_TOLERANCE` of unit length is normalised first.

    Raises
    ------
    InputError
        Naming ``field``: ``| |q| - 1 |`` over the tolerance.
    """
    w, x, y, z = (float(v) for v in q)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:
        raise InputError(
            f"the quaternion [q1, q2, q3, q4] must be of unit length: |q| = {norm:.6g} "
            f"(accepted within {QUATERNION_NORM_TOLERANCE:g} of 1, then normalised)",
            field,
        )
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.array(
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    )


def transform_from_xyzq(xyzq: Sequence[float] | FloatArray, field: str = "xyzq") -> FloatArray:
    """``T`` from ABB ``[x, y, z, q1, q2, q3, q4]`` (mm; unit quaternion, ``q1 = w``).

    Raises
    ------
    InputError
        Naming ``field``: the quaternion is not of unit length (:func:`rotation_from_wxyz`).
    """
    values = [float(v) for v in xyzq]
    return transform_from_rt(rotation_from_wxyz(values[3:], field), values[:3])


def xyzq_from_transform(T: FloatArray) -> FloatArray:
    """ABB ``[x, y, z, q1, q2, q3, q4]`` from ``T``: the unit quaternion with ``q1 >= 0``."""
    return np.concatenate([T[:3, 3], wxyz_from_rotation(T[:3, :3])])


def transform_from_form(form: str, values: Sequence[float] | FloatArray, field: str) -> FloatArray:
    """``T`` from the values of one of :data:`POSE_FORMS` (``"xyzabc"``, ``"xyzwpr"``,
    ``"xyzq"``), checked as :func:`parse_pose` checks them; refusals name ``field``."""
    if form not in POSE_FORMS:
        raise InputError(f"unknown pose form {form!r}: one of {', '.join(POSE_FORMS)}", field)
    arr = _finite_array(values, (POSE_FORMS[form],), field)
    if form == "xyzabc":
        return transform_from_xyzabc(arr)
    if form == "xyzwpr":
        return transform_from_xyzwpr(arr)
    return transform_from_xyzq(arr, field)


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
    """A pose as the contract accepts it: a 4x4 nested list, ``{"xyzabc": [x, y, z, a, b,
    c]}`` (KUKA), ``{"xyzwpr": [x, y, z, w, p, r]}`` (FANUC) or ``{"xyzq": [x, y, z, q1,
    q2, q3, q4]}`` (ABB, scalar first).

    The rotation block must be orthonormal to :data:`ORTHONORMALITY_TOLERANCE`; it is
    then projected exactly onto SO(3). The last row must be ``[0, 0, 0, 1]``. A
    quaternion must be of unit length to :data:`QUATERNION_NORM_TOLERANCE`; it is then
    normalised.

    Raises
    ------
    InputError
        Naming ``field`` (or ``field + ".xyzabc"`` ...) and what is wrong; a mapping with
        two forms at once, or with an unknown key, names ``field``.
    """
    if isinstance(value, dict):
        forms = [key for key in value if key in POSE_FORMS]
        if len(forms) > 1:
            raise InputError(
                f"a pose is given in one form, not {' and '.join(forms)} at once", field
            )
        if len(value) != 1 or not forms:
            raise InputError(
                'a pose is a 4x4 list or one of {"xyzabc": [x, y, z, a, b, c]}, '
                '{"xyzwpr": [x, y, z, w, p, r]}, {"xyzq": [x, y, z, q1, q2, q3, q4]}',
                field,
            )
        return transform_from_form(forms[0], value[forms[0]], f"{field}.{forms[0]}")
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
