"""Ellipses: direct least-squares fit and the image of a circle under a homography.

- :func:`fit_ellipse_direct` is Fitzgibbon, Pilu and Fisher's ellipse-specific direct
  least-squares fit (the paper's ref. [21]), in the numerically stable form of Halir and
  Flusser (1998), on points centred and scaled first.
- :func:`circle_image_conic` maps a circle of the target plane into the image,
  ``C_img = H^-T C_face H^-1``. The centre of that conic is *not* the image of the circle's
  centre under perspective: :func:`eccentricity_px` is the difference, the eccentricity
  error of the paper's ref. [20] that ``holes.py`` removes from each fitted ellipse centre.

A conic is the symmetric 3x3 matrix ``C`` with ``[u, v, 1] C [u, v, 1]^T = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.engine.errors import InputError

FloatArray = NDArray[np.float64]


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
    p = np.asarray(points, dtype=float)
    if len(p) < 5:
        raise InputError(f"an ellipse needs at least 5 edge points, got {len(p)}", field)
    mean = p.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((p - mean) ** 2, axis=1))))
    if scale <= 0:
        raise InputError("edge points coincide", field)
    x = (p[:, 0] - mean[0]) / scale
    y = (p[:, 1] - mean[1]) / scale
    D1 = np.column_stack([x * x, x * y, y * y])
    D2 = np.column_stack([x, y, np.ones_like(x)])
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    try:
        T = -np.linalg.solve(S3, S2.T)
    except np.linalg.LinAlgError as exc:
        raise InputError("edge points are degenerate (collinear)", field) from exc
    M = S1 + S2 @ T
    # Premultiply by the inverse of the constraint matrix of 4ac - b^2 = 1.
    M = np.array([M[2] / 2.0, -M[1], M[0] / 2.0])
    _, vectors = np.linalg.eig(M)
    vectors = np.real(vectors)
    condition = 4.0 * vectors[0] * vectors[2] - vectors[1] ** 2
    if not np.any(condition > 0):
        raise InputError("edge points do not lie on an ellipse", field)
    a1 = vectors[:, int(np.argmax(condition))]
    A, B, Cq = a1
    Dq, Eq, Fq = T @ a1
    Cn = np.array([[A, B / 2, Dq / 2], [B / 2, Cq, Eq / 2], [Dq / 2, Eq / 2, Fq]])
    N = np.array([[1 / scale, 0, -mean[0] / scale], [0, 1 / scale, -mean[1] / scale], [0, 0, 1]])
    C = N.T @ Cn @ N
    return C / np.linalg.norm(C)


def conic_centre(C: FloatArray) -> FloatArray:
    """Centre ``(2,)`` of a central conic: where its gradient vanishes."""
    return np.asarray(np.linalg.solve(C[:2, :2], -C[:2, 2]), dtype=float)


def ellipse_from_conic(C: FloatArray, field: str = "points") -> Ellipse:
    """Centre, semi-axes and angle of the ellipse ``C``; :class:`InputError` if not one."""
    M = C[:2, :2]
    if np.linalg.det(M) <= 0:
        raise InputError("conic is not an ellipse", field)
    centre = conic_centre(C)
    k = float(centre @ C[:2, 2] + C[2, 2])
    values, vectors = np.linalg.eigh(M)
    if k * values[0] >= 0:
        raise InputError("conic is an imaginary ellipse", field)
    axes = np.sqrt(-k / values)
    major = int(np.argmax(axes))
    axes = axes[[major, 1 - major]]
    angle = float(np.degrees(np.arctan2(vectors[1, major], vectors[0, major])))
    if angle <= -90.0:
        angle += 180.0
    elif angle > 90.0:
        angle -= 180.0
    return Ellipse(centre_px=centre, semi_axes_px=axes, angle_deg=angle)


def sampson_distance(C: FloatArray, points: FloatArray) -> FloatArray:
    """First-order geometric distance ``(N,)`` of points ``(N, 2)`` from the conic, pixels."""
    p = np.column_stack([points, np.ones(len(points))])
    value = np.einsum("ij,jk,ik->i", p, C, p)
    gradient = 2.0 * p @ C[:, :2]
    return value / np.maximum(np.linalg.norm(gradient, axis=1), 1e-300)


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
    ellipse_centre = conic_centre(circle_image_conic(H, centre_xy, radius))
    q = H @ np.array([centre_xy[0], centre_xy[1], 1.0])
    return np.asarray(ellipse_centre - q[:2] / q[2], dtype=float)
