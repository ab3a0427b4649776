"""Planar homography by the normalised direct linear transform (the paper's Eq. 17-18).

``s [u, v, 1]^T = H [x, y, 1]^T`` maps target-plane points to image points. Each
correspondence gives two rows of ``A h = 0``; ``h`` is the right singular vector of the
smallest singular value. Both point sets are first moved to their centroid and scaled to
a mean distance of sqrt(2) (Hartley, "In defence of the 8-point algorithm", the paper's
reference [19]), which keeps ``A`` well conditioned when pixels run into the thousands.
"""

from __future__ import annotations

import numpy as np

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray

#: A point set whose smaller spread is below this fraction of its larger one is collinear.
COLLINEAR_RATIO = 1e-3


def normalising_transform(points: FloatArray) -> FloatArray:
    """The 3x3 similarity moving ``points`` (N, 2) to centroid 0, mean distance sqrt(2)."""
    centroid = points.mean(axis=0)
    mean_distance = float(np.mean(np.linalg.norm(points - centroid, axis=1)))
    scale = np.sqrt(2.0) / mean_distance
    return np.array(
        [[scale, 0.0, -scale * centroid[0]], [0.0, scale, -scale * centroid[1]], [0.0, 0.0, 1.0]]
    )


def _check_spread(points: FloatArray, field: str) -> None:
    sv = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if sv[0] == 0.0 or sv[1] < COLLINEAR_RATIO * sv[0]:
        raise InputError("the points are collinear (or coincide): no homography", field)


def homography_from_points(
    src_xy: FloatArray, dst_uv: FloatArray, field: str = "hole_centres_px"
) -> FloatArray:
    """Homography ``H`` (3, 3) with ``dst ~ H @ [src, 1]``, normalised so ``|H| = 1``
    and ``H[2, 2] >= 0``.

    Parameters
    ----------
    src_xy : ndarray, shape (N, 2)
        Points on the target plane, mm (face frame, z = 0).
    dst_uv : ndarray, shape (N, 2)
        The same points in the image, pixels.
    field : str
        Contract field named by an :class:`InputError`.

    Raises
    ------
    InputError
        Fewer than 4 points, mismatched counts, non-finite or collinear points.
    """
    src = np.asarray(src_xy, dtype=float)
    dst = np.asarray(dst_uv, dtype=float)
    if src.ndim != 2 or src.shape[1] != 2 or dst.shape != src.shape:
        raise InputError(
            f"need matching (N, 2) point lists, got {src.shape} and {dst.shape}", field
        )
    if len(src) < 4:
        raise InputError(f"a homography needs at least 4 points, got {len(src)}", field)
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise InputError("NaN or infinite point", field)
    _check_spread(src, field)
    _check_spread(dst, field)
    N_src, N_dst = normalising_transform(src), normalising_transform(dst)
    s = src @ N_src[:2, :2].T + N_src[:2, 2]
    d = dst @ N_dst[:2, :2].T + N_dst[:2, 2]
    n = len(s)
    ones, zeros = np.ones(n), np.zeros((n, 3))
    sh = np.column_stack([s, ones])
    A = np.empty((2 * n, 9))
    A[0::2] = np.column_stack([sh, zeros, -d[:, :1] * sh])
    A[1::2] = np.column_stack([zeros, sh, -d[:, 1:] * sh])
    # Four points give 8 rows: the null vector is then the ninth row of a full V^T.
    _, sv, Vt = np.linalg.svd(A, full_matrices=len(A) < 9)
    # h is determined when A has rank 8 (its 8th singular value is not zero).
    if sv[7] < 1e-12 * sv[0]:
        raise InputError("the correspondences do not determine a homography", field)
    H = np.linalg.inv(N_dst) @ Vt[-1].reshape(3, 3) @ N_src
    H /= np.linalg.norm(H)
    return H if H[2, 2] >= 0 else -H


def apply_homography(H: FloatArray, xy: FloatArray) -> FloatArray:
    """``H`` applied to points (N, 2), returning (N, 2)."""
    p = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    return p[:, :2] / p[:, 2:]
