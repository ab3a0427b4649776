"""The paper's hand-eye (section 3.1, Eq. 9-14) and the conditions its scans must meet.

With the flange poses ``[R_i, t_i]`` and the sphere centres ``x_i`` (sensor frame) of the
scans, every scan maps the centre onto one base point (Eq. 7); the paper solves it in two
linear steps (with the ERRATA fixes):

1. R_F from the translation-only scans, which share one flange orientation ``R_0``
   (Eq. 9): the difference vectors ``P1`` of their centres and ``P0`` of their flange
   positions give ``K = (P0 - C0)(P1 - C1)^T = U S V^T`` and
   ``R_F = U diag(1, 1, det(U V^T)) V^T`` (Eq. 10-11, reflection guarded):
   :func:`paper_rotation`;
2. T_F by linear least squares over the rotation scans against the first of them
   (Eq. 12-14): :func:`paper_translation`.

:func:`paper_solution` is both steps (``method="paper"`` of
:func:`backend.engine.handeye.solve_flexible`); :func:`translation_rotation`, the
least-squares form of Eq. 9 over every translation scan, starts the default method.

The checks name what makes a scan set unfit for them: translation scans turned from one
orientation (Eq. 9), collinear or tiny translations (Eq. 10-11), rotations too small or all
about one axis (Eq. 12-14, and any hand-eye from these scans), duplicate scans.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray

#: A "translation" scan whose flange orientation differs from the set's by more than this
#: breaks Eq. 9 (R_01 = R_02).
TRANSLATION_ORIENTATION_TOLERANCE_DEG = 0.01
#: Translations whose second singular value is below this fraction of the first are
#: collinear: R_F about the line is not fixed by them.
COLLINEAR_RATIO = 0.05
#: Translation spans below this (mm) make R_F from Eq. 10-11 noise-dominated.
TINY_TRANSLATION_MM = 5.0
#: Relative rotations below this (deg) fix nothing; below the warning level, T_F is weak.
NO_ROTATION_DEG = 1.0
SMALL_ROTATION_DEG = 10.0
#: Rotation axes whose second singular value (of angle-weighted axes) is below this
#: fraction of the first are "all about one axis": T_F along it is unobservable.
ONE_AXIS_RATIO = 0.05
#: Two scans closer than this in pose (mm, deg) and centre (mm) are duplicates.
DUPLICATE_MM = 1e-6
DUPLICATE_DEG = 1e-6


def paper_rotation(
    R_0: FloatArray,
    t_translation: FloatArray,
    x_translation: FloatArray,
    spread: float | None = None,
):
    """R_F from translation-only scans (Eq. 10-11).

    ``P1 = [X_F1 - X_F2, ..., X_F1 - X_Fn]``, ``P0 = R_0^T [T_02 - T_01, ..., T_0n - T_01]``,
    ``K = (P0 - C0)(P1 - C1)^T = U S V^T``, ``R_F = U diag(1, 1, det(U V^T)) V^T``.

    Parameters
    ----------
    R_0 : ndarray, shape (3, 3)
        The flange orientation shared by the translation scans.
    t_translation : ndarray, shape (n, 3)
        Their flange positions, base frame, mm.
    x_translation : ndarray, shape (n, 3)
        Their sphere centres, sensor frame, mm.
    spread : float, optional
        :func:`eq11_spread` of ``x_translation``, if the caller has it.
    """
    P1 = (x_translation[0] - x_translation[1:]).T
    P0 = R_0.T @ (t_translation[1:] - t_translation[0]).T
    m = P1.shape[1]
    d0 = P0 - P0.sum(axis=1, keepdims=True) / m
    d1 = P1 - P1.sum(axis=1, keepdims=True) / m
    if (eq11_spread(x_translation) if spread is None else spread) < 1e-9:
        raise InputError(
            "Eq. 11's centred difference vectors are collinear, so R_F is not fixed (the "
            "centring removes scan 1: three translation scans leave one direction); use "
            "at least 4 non-collinear translation scans, or the default method",
            "scans",
        )
    U, _, Vt = np.linalg.svd(d0 @ d1.T)
    return _proper(U, Vt)


def _proper(U: FloatArray, Vt: FloatArray) -> FloatArray:
    """``U diag(1, 1, det(U V^T)) V^T``: the rotation nearest ``U S V^T``, no reflection."""
    return (U * [1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def eq11_spread(x_translation: FloatArray) -> float:
    """Second over first singular value of Eq. 11's centred ``P1`` (0 = collinear).

    The centring turns the columns into ``mean_{k>1} x_k - x_k``: scan 1 drops out, so
    three scans always give 0 and four give the spread of the last three.
    """
    P1 = (x_translation[0] - x_translation[1:]).T
    sv = np.linalg.svd(P1 - P1.sum(axis=1, keepdims=True) / P1.shape[1], compute_uv=False)
    return float(sv[1] / sv[0]) if sv[0] > 0 else 0.0


def translation_rotation(R_0: FloatArray, t_translation: FloatArray, x_translation: FloatArray):
    """R_F from translation-only scans by orthogonal Procrustes about their mean.

    The least-squares form of Eq. 9, ``R_F (x_i - x_mean) = -R_0^T (t_i - t_mean)`` over
    all n scans: unlike Eq. 10-11 it keeps scan 1 and works from 3 scans on. It starts the
    default method.
    """
    n = len(x_translation)
    d1 = x_translation - x_translation.sum(axis=0) / n
    d0 = -(t_translation - t_translation.sum(axis=0) / n) @ R_0
    U, _, Vt = np.linalg.svd(d0.T @ d1)
    return _proper(U, Vt)


def paper_translation(R: FloatArray, t: FloatArray, x: FloatArray, R_F: FloatArray):
    """T_F from scans with changing orientation (Eq. 12-14), the first as reference.

    Row block k: ``(R_0k - R_01) T_F = R_01 R_F X_F1 - R_0k R_F X_Fk + T_01 - T_0k``;
    ``T_F = (A^T A)^-1 A^T B``.
    """
    A = (R[1:] - R[0]).reshape(-1, 3)
    b = (R[0] @ R_F @ x[0] - np.einsum("nij,nj->ni", R[1:], x[1:] @ R_F.T) + t[0] - t[1:]).reshape(
        -1
    )
    if np.linalg.matrix_rank(A, tol=1e-9) < 3:
        raise InputError("Eq. 13 is singular: the rotation scans do not fix T_F", "scans")
    return np.linalg.solve(A.T @ A, A.T @ b)


def paper_solution(R, t, x, translation: list[int], rotation: list[int], checked: bool = False):
    """Eq. 9-14: (R_F, T_F, warnings). ``checked``: the translation set's shared orientation
    and its spread have passed already (the default method started from them)."""
    if len(translation) < 3:
        raise InputError(
            f"the paper's method needs at least 3 translation scans (Eq. 10), got "
            f"{len(translation)}",
            "scans",
        )
    if len(rotation) < 3:
        raise InputError(
            f"the paper's method needs at least 3 rotation scans (Eq. 13), got {len(rotation)}",
            "scans",
        )
    warnings: list[str] = []
    R_0 = R[translation[0]]
    if not checked:
        check_translation_orientation(R, translation, strict=True)
        translation_spread(t[translation], strict=True)  # raises, or finds nothing amiss
    spread = eq11_spread(x[translation])
    if 1e-9 <= spread < COLLINEAR_RATIO:
        warnings.append(
            f"Eq. 11's centred differences are nearly collinear (spread {spread:.2g}; scan "
            f"{translation[0]} drops out of them): R_F is weak about their line"
        )
    R_F = paper_rotation(R_0, t[translation], x[translation], spread)
    T_F = paper_translation(R[rotation], t[rotation], x[rotation], R_F)
    return R_F, T_F, warnings


def check_translation_orientation(R, translation: list[int], strict: bool) -> bool:
    R_0 = R[translation[0]]
    # The angle of R_0^T R_i from its trace (frames.rotation_between_deg), all at once.
    cos = (np.einsum("ji,nji->n", R_0, R[translation[1:]]) - 1.0) / 2.0
    angles = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    turned = np.flatnonzero(angles > TRANSLATION_ORIENTATION_TOLERANCE_DEG)
    if len(turned) == 0:
        return True
    if strict:
        i, angle = translation[1 + int(turned[0])], float(angles[turned[0]])
        raise InputError(
            f"'translation' scan {i} is turned {angle:.3g} deg from scan "
            f"{translation[0]} (more than {TRANSLATION_ORIENTATION_TOLERANCE_DEG} deg):"
            " Eq. 9 needs one flange orientation; mark it 'rotation' or use the "
            "default method",
            f"scans[{i}].T_base_flange",
        )
    return False


def translation_spread(t_translation: FloatArray, strict: bool) -> list[str]:
    """Collinear or tiny translations (Eq. 10 needs two independent directions)."""
    sv = np.linalg.svd(t_translation - t_translation.mean(axis=0), compute_uv=False)
    if sv[0] < TINY_TRANSLATION_MM or sv[1] < COLLINEAR_RATIO * sv[0]:
        cause = (
            f"tiny translations (span {sv[0]:.3g} mm < {TINY_TRANSLATION_MM} mm)"
            if sv[0] < TINY_TRANSLATION_MM
            else "collinear translations (they fix no rotation about their line)"
        )
        if strict:
            raise InputError(f"the translation scans cannot fix R_F: {cause}", "scans")
        return [f"translation scans not used for the start: {cause}"]
    return []


@lru_cache(maxsize=32)
def _pairs(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """``np.triu_indices(n, k=1)``, kept (its own cost exceeds the checks')."""
    a, b = np.triu_indices(n, k=1)
    a.flags.writeable = b.flags.writeable = False
    return a, b


def pair_rotvecs(R: FloatArray):
    """Every pair ``a < b`` of scans and the axis-angle vector of ``R_a^T R_b``."""
    a, b = _pairs(len(R))
    return a, b, _rotvecs(np.einsum("nji,njk->nik", R[a], R[b]))


def rotation_checks(R, indices, pairs=None) -> list[str]:
    """Rotations too small, or all about one axis: T_F (along it) is unobservable.

    ``pairs`` is :func:`pair_rotvecs` of all the scans, if already computed; the pairs
    within ``indices`` are taken from it.
    """
    idx = list(indices)
    if len(idx) < 2:
        return []
    a, b, rotvecs = pair_rotvecs(R) if pairs is None else pairs
    within = np.zeros(len(R), dtype=bool)
    within[idx] = True
    inside = within[a] & within[b]
    # Relative rotations between every pair, so a set turned about one axis is seen
    # whichever scan is taken as reference.
    pair = rotvecs[inside]
    first = (a[inside] == idx[0]) | (b[inside] == idx[0])
    largest = float(np.degrees(np.linalg.norm(pair[first], axis=1).max()))
    if largest < NO_ROTATION_DEG:
        raise InputError(
            f"rotations too small (largest {largest:.3g} deg < {NO_ROTATION_DEG} deg): "
            "T_F is not determined; turn the flange between scans",
            "scans",
        )
    sv = np.linalg.svd(pair, compute_uv=False)
    if len(sv) < 2 or sv[1] < ONE_AXIS_RATIO * sv[0]:
        raise InputError(
            "rotations all about one axis: T_F along that axis is not determined; "
            "turn the flange about a second axis",
            "scans",
        )
    if largest < SMALL_ROTATION_DEG:
        return [
            f"rotations small (largest {largest:.3g} deg < {SMALL_ROTATION_DEG} deg): "
            "T_F is poorly determined"
        ]
    return []


def _rotvecs(Rs: FloatArray) -> FloatArray:
    """Axis-angle vectors (M, 3) of rotations (M, 3, 3): ``theta / sin(theta)`` times the
    antisymmetric part, SciPy's quaternion route where that part vanishes (near 180 deg)."""
    v = 0.5 * np.stack(
        [Rs[:, 2, 1] - Rs[:, 1, 2], Rs[:, 0, 2] - Rs[:, 2, 0], Rs[:, 1, 0] - Rs[:, 0, 1]], axis=1
    )
    sin = np.linalg.norm(v, axis=1)
    cos = 0.5 * (np.trace(Rs, axis1=1, axis2=2) - 1.0)
    theta = np.arctan2(sin, cos)
    out = v * np.where(sin > 1e-12, theta / np.maximum(sin, 1e-300), 1.0)[:, None]
    near_pi = cos < -0.99
    if np.any(near_pi):
        out[near_pi] = Rotation.from_matrix(Rs[near_pi]).as_rotvec()
    return np.asarray(out, dtype=float)


def duplicate_warnings(R, t, x) -> list[str]:
    a, b = _pairs(len(x))
    d = t[a] - t[b]
    near = np.flatnonzero(np.sqrt(np.einsum("ni,ni->n", d, d)) < DUPLICATE_MM)
    a, b = a[near], b[near]  # the orientation and the centre only where the positions meet
    same = (np.linalg.norm(R[a] - R[b], axis=(1, 2)) < np.radians(DUPLICATE_DEG)) & (
        np.linalg.norm(x[a] - x[b], axis=1) < DUPLICATE_MM
    )
    return [
        f"scans {i} and {j} are duplicates: they add no information"
        for i, j in zip(a[same], b[same], strict=True)
    ]


__all__ = [
    "check_translation_orientation",
    "duplicate_warnings",
    "eq11_spread",
    "pair_rotvecs",
    "paper_rotation",
    "paper_solution",
    "paper_translation",
    "rotation_checks",
    "translation_rotation",
    "translation_spread",
]
