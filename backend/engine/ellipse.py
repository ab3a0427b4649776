"""Ellipses: direct least-squares fit and the image of a circle under a homography.

- :func:`fit_ellipse_direct` is Fitzgibbon, Pilu and Fisher's ellipse-specific direct
  least-squares fit (the paper's ref. [21]), in the numerically stable form of Halir and
  Flusser (1998), on points centred and scaled first.
- :func:`circle_image_conic` maps a circle of the target plane into the image,
  ``C_img = H^-T C_face H^-1``. The centre of that conic is *not* the image of the circle's
  centre under perspective: :func:`eccentricity_px` is the difference, the eccentricity
  error of the paper's ref. [20] that ``holes.py`` removes from each fitted ellipse centre.

The ``*s`` functions (:func:`fit_ellipses_direct`, :func:`ellipses_from_conics`,
:func:`sampson_distances`, :func:`eccentricities_px`) do the same for many holes at once;
the single forms are their one-element cases. A conic is the symmetric 3x3 matrix ``C``
with ``[u, v, 1] C [u, v, 1]^T = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray


@dataclass(frozen=True)
class Ellipse:
    """An ellipse in pixel coordinates.

    Attributes
    ----------
    centre_px : ndarray, shape (2,)
        ``(u, v)``.
    semi_axes_px : ndarray, shape (2,)
        Semi-major then semi-minor axis.
    angle_deg : float
        Direction of the major axis from +u towards +v, degrees in (-90, 90].
    """

    centre_px: FloatArray
    semi_axes_px: FloatArray
    angle_deg: float

    @property
    def mean_radius_px(self) -> float:
        """``sqrt(a b)``: the radius of the circle of equal area."""
        return float(np.sqrt(self.semi_axes_px[0] * self.semi_axes_px[1]))


def fit_ellipse_direct(points: FloatArray, field: str = "points") -> FloatArray:
    """The conic of the direct least-squares ellipse through 2-D points.

    Parameters
    ----------
    points : ndarray, shape (N, 2)
        ``N >= 5`` points, pixels.
    field : str
        Contract field named by the error.

    Returns
    -------
    C : ndarray, shape (3, 3)
        Conic matrix, normalised to unit Frobenius norm.

    Raises
    ------
    InputError
        Fewer than 5 points, or points on no ellipse (collinear).
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(p) < 5:
        raise InputError(f"an ellipse needs at least 5 edge points, got {len(p)}", field)
    C, ok = fit_ellipses_direct(p, np.zeros(1, dtype=np.int64))
    if not ok[0]:
        raise InputError("edge points lie on no ellipse (coincident or collinear)", field)
    return np.asarray(C[0])


def conic_centre(C: FloatArray) -> FloatArray:
    """Centre ``(2,)`` of a central conic: where its gradient vanishes."""
    return np.asarray(np.linalg.solve(C[:2, :2], -C[:2, 2]), dtype=float)


def ellipse_from_conic(C: FloatArray, field: str = "points") -> Ellipse:
    """Centre, semi-axes and angle of the ellipse ``C``; :class:`InputError` if not one."""
    ellipses, ok = ellipses_from_conics(np.asarray(C, dtype=float)[None])
    if not ok[0]:
        raise InputError("conic is not a real ellipse", field)
    return ellipses[0]


def sampson_distance(C: FloatArray, points: FloatArray) -> FloatArray:
    """First-order geometric distance ``(N,)`` of points ``(N, 2)`` from the conic, pixels."""
    return sampson_distances(C[None], points, np.zeros(len(points), dtype=np.int64))


def circle_conic(centre_xy: FloatArray, radius: float) -> FloatArray:
    """Conic of the circle of ``radius`` about ``centre_xy`` (same units)."""
    x, y = float(centre_xy[0]), float(centre_xy[1])
    return np.array([[1.0, 0.0, -x], [0.0, 1.0, -y], [-x, -y, x * x + y * y - radius**2]])


def circle_image_conic(H: FloatArray, centre_xy: FloatArray, radius: float) -> FloatArray:
    """Image conic ``H^-T C H^-1`` of a plane circle under ``H`` (plane -> image)."""
    Hinv = np.linalg.inv(H)
    return Hinv.T @ circle_conic(centre_xy, radius) @ Hinv


def eccentricity_px(H: FloatArray, centre_xy: FloatArray, radius: float) -> FloatArray:
    """Centre of a circle's image ellipse minus the image of its centre, pixels ``(2,)``.

    Parameters
    ----------
    H : ndarray, shape (3, 3)
        Homography from the target plane (mm) to undistorted pixels.
    centre_xy : ndarray, shape (2,)
        Circle centre in the plane, mm.
    radius : float
        Circle radius, mm.
    """
    return eccentricities_px(H, np.asarray(centre_xy, float)[None], np.array([radius]))[0]


def eccentricities_px(H: FloatArray, centres_xy: FloatArray, radii: FloatArray) -> FloatArray:
    """:func:`eccentricity_px` of many circles, ``(M, 2)`` pixels, from centres ``(M, 2)``
    and radii ``(M,)`` (mm)."""
    x, y = centres_xy[:, 0], centres_xy[:, 1]
    Q = np.zeros((len(x), 3, 3))
    Q[:, 0, 0] = Q[:, 1, 1] = 1.0
    Q[:, 0, 2] = Q[:, 2, 0] = -x
    Q[:, 1, 2] = Q[:, 2, 1] = -y
    Q[:, 2, 2] = x * x + y * y - radii**2
    Hinv = np.linalg.inv(H)
    image_conics = Hinv.T[None] @ Q @ Hinv[None]
    ellipse_centres, _ = conic_centres(image_conics)
    q = np.column_stack([centres_xy, np.ones(len(x))]) @ H.T
    return np.asarray(ellipse_centres - q[:, :2] / q[:, 2:3], dtype=float)


def fit_ellipses_direct(
    points: FloatArray, starts: NDArray[np.int64]
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Direct least-squares ellipses (ref. [21], Halir-Flusser form) of many point sets.

    Each set is centred and scaled first; the scatter matrices of all sets are summed in
    one pass and their 3x3 eigenproblems solved as a batch.

    Parameters
    ----------
    points : ndarray, shape (N, 2)
        The sets one after another, pixels.
    starts : ndarray of int, shape (B,)
        Index in ``points`` where each set begins (increasing; a set runs to the next
        start); each set needs at least 5 points.

    Returns
    -------
    C : ndarray, shape (B, 3, 3)
        Conics, unit Frobenius norm (identity where the fit failed).
    ok : ndarray of bool, shape (B,)
        Whether the set lies on an ellipse.
    """
    B = len(starts)
    counts = np.diff(np.append(starts, len(points)))
    group = np.repeat(np.arange(B), counts)
    mean = (
        np.column_stack([np.bincount(group, points[:, 0], B), np.bincount(group, points[:, 1], B)])
        / np.maximum(counts, 1)[:, None]
    )
    centred = points - mean[group]
    scale = np.sqrt(np.bincount(group, (centred**2).sum(axis=1), B) / np.maximum(counts, 1))
    ok = (counts >= 5) & (scale > 0)
    scale = np.where(ok, scale, 1.0)
    x = centred[:, 0] / scale[group]
    y = centred[:, 1] / scale[group]
    D = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    if len(points) == 0:
        return np.broadcast_to(np.eye(3), (B, 3, 3)).copy(), np.zeros(B, dtype=bool)
    # Empty sets (marked failed above) would index past the end.
    S = np.add.reduceat(D[:, :, None] * D[:, None, :], np.minimum(starts, len(points) - 1), axis=0)
    S1, S2, S3 = S[:, :3, :3], S[:, :3, 3:], S[:, 3:, 3:]
    # Degenerate sets get an identity S3 so that the batch solves; they are marked failed.
    bad = np.abs(np.linalg.det(S3)) < 1e-12 * np.maximum(np.abs(S3).max(axis=(1, 2)) ** 3, 1e-300)
    ok &= ~bad
    S3 = np.where(bad[:, None, None], np.eye(3), S3)
    T = -np.linalg.solve(S3, np.transpose(S2, (0, 2, 1)))
    M = S1 + S2 @ T
    M = np.stack([M[:, 2] / 2.0, -M[:, 1], M[:, 0] / 2.0], axis=1)
    _, vectors = np.linalg.eig(M)
    vectors = np.real(vectors)
    condition = 4.0 * vectors[:, 0] * vectors[:, 2] - vectors[:, 1] ** 2
    ok &= np.any(condition > 0, axis=1)
    a1 = np.take_along_axis(vectors, np.argmax(condition, axis=1)[:, None, None], axis=2)[..., 0]
    a2 = (T @ a1[:, :, None])[..., 0]
    A, Bq, Cq = a1[:, 0], a1[:, 1], a1[:, 2]
    Dq, Eq, Fq = a2[:, 0], a2[:, 1], a2[:, 2]
    Cn = np.stack(
        [
            np.stack([A, Bq / 2, Dq / 2], axis=1),
            np.stack([Bq / 2, Cq, Eq / 2], axis=1),
            np.stack([Dq / 2, Eq / 2, Fq], axis=1),
        ],
        axis=1,
    )
    N = np.zeros((B, 3, 3))
    N[:, 0, 0] = N[:, 1, 1] = 1.0 / scale
    N[:, 0, 2] = -mean[:, 0] / scale
    N[:, 1, 2] = -mean[:, 1] / scale
    N[:, 2, 2] = 1.0
    C = np.transpose(N, (0, 2, 1)) @ Cn @ N
    C = C / np.linalg.norm(C, axis=(1, 2))[:, None, None]
    C[~ok] = np.eye(3)
    return C, ok


def conic_centres(C: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Centres ``(B, 2)`` of conics ``(B, 3, 3)`` and whether each is a real ellipse."""
    M = C[:, :2, :2]
    det = np.linalg.det(M)
    ok = det > 0
    M = np.where(ok[:, None, None], M, np.eye(2))
    centre = np.linalg.solve(M, -C[:, :2, 2:3])[..., 0]
    k = np.einsum("bi,bi->b", centre, C[:, :2, 2]) + C[:, 2, 2]
    trace = M[:, 0, 0] + M[:, 1, 1]
    ok &= k * trace < 0
    return np.asarray(centre, dtype=np.float64), np.asarray(ok, dtype=bool)


def sampson_distances(C: FloatArray, points: FloatArray, group: NDArray[np.int64]) -> FloatArray:
    """:func:`sampson_distance` of each point ``(N, 2)`` from its own conic ``C[group]``."""
    p = np.column_stack([points, np.ones(len(points))])
    Cp = np.einsum("nij,nj->ni", C[group], p)
    value = np.einsum("ni,ni->n", p, Cp)
    gradient = 2.0 * Cp[:, :2]
    return value / np.maximum(np.linalg.norm(gradient, axis=1), 1e-300)


def ellipses_from_conics(C: FloatArray) -> tuple[list[Ellipse], NDArray[np.bool_]]:
    """:func:`ellipse_from_conic` on conics ``(B, 3, 3)``; failed ones are marked."""
    centre, ok = conic_centres(C)
    k = np.einsum("bi,bi->b", centre, C[:, :2, 2]) + C[:, 2, 2]
    values, vectors = np.linalg.eigh(C[:, :2, :2])
    with np.errstate(divide="ignore", invalid="ignore"):
        axes = np.sqrt(-k[:, None] / values)
    ok &= np.all(np.isfinite(axes), axis=1)
    out = []
    for b in range(len(C)):
        if not ok[b]:
            out.append(Ellipse(centre_px=centre[b], semi_axes_px=np.ones(2), angle_deg=0.0))
            continue
        major = int(np.argmax(axes[b]))
        angle = float(np.degrees(np.arctan2(vectors[b, 1, major], vectors[b, 0, major])))
        angle = angle + 180.0 if angle <= -90.0 else angle - 180.0 if angle > 90.0 else angle
        out.append(
            Ellipse(centre_px=centre[b], semi_axes_px=axes[b, [major, 1 - major]], angle_deg=angle)
        )
    return out, ok
