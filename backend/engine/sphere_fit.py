"""Sphere centre from one laser stripe of known radius (the paper's ref. [17], section 3.1).

A laser-line sensor measures the intersection of its laser plane with the standard
sphere: an arc of a circle. With the sphere radius ``R`` known, one stripe gives the
centre (the paper's "sphere-center at one robot position by one laser shoot"):

1. **Plane.** The sensor's known laser plane ``n . p = d``, or the least-squares plane of
   the points (SVD; all points of a line sensor lie in its plane, stand and background
   included).
2. **Arc extraction.** ``null`` points (NaN rows) are dropped. In the plane, a sampled
   consensus over circles with radius at most ``R`` picks the arc out of points on the
   sphere's stand, on the background and from reflections: those lie on lines or
   elsewhere, not on a circle of the sphere's size.
3. **Circle.** An algebraic (Kasa) fit of the consensus points starts a geometric fit
   (distances to the circle) solved by iteratively reweighted Gauss-Newton with Tukey's
   biweight, its scale re-estimated from the residuals (MAD), so stray points have no
   pull at all.
4. **Offset.** The centre lies ``sqrt(R^2 - r^2)`` from the circle centre along the plane
   normal, on the side the caller gives (the contract's ``centre_side``); else on the far
   side of the plane from the sensor origin, when the plane is more than 1 mm from it (the
   camera sees the cap facing it); else on ``+normal`` with ``side_determined = False``,
   and the caller decides from the agreement of several scans.

A stripe is refused, with the reason, when its arc spans too small an angle, when the plane
cuts the sphere too near its rim (small ``r``: the offset barely depends on ``r`` but ``r``
is poorly measured) or too near its equator (``r`` close to ``R``: the offset
``sqrt(R^2 - r^2)`` is infinitely sensitive to ``r``), or when the fitted ``r`` exceeds ``R``;
near the equator the caller may instead take the in-plane centre
(``in_plane_near_equator``: the contract's default method does). A row partly NaN is
refused naming it (a missing point is a whole ``null`` row). Each fit gives its centre's
variance (the circle fit's covariance, the offset's through ``-r / offset``), by which the
default weights the scans.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray

#: Distance of the plane from the sensor origin (mm) above which the far side is taken.
SIDE_FROM_ORIGIN_MIN_MM = 1.0


@dataclass(frozen=True)
class SphereFitOptions:
    """Acceptance limits of a stripe.

    Attributes
    ----------
    min_points : int
        Fewest arc points.
    min_arc_deg : float
        Smallest angle the arc spans about the circle centre.
    min_offset_ratio : float
        Smallest ``sqrt(R^2 - r^2) / R``: nearer the equator the offset is ill-conditioned.
    max_offset_ratio : float
        Largest ``sqrt(R^2 - r^2) / R``: nearer the rim the circle is too small to measure.
    inlier_mm : float
        Consensus band of the arc extraction, mm (several times the sensor noise).
    radius_tolerance : float
        Relative excess of the fitted ``r`` over ``R`` tolerated as noise.
    max_off_plane_mm : float
        Largest median distance of the points from the (given or fitted) laser plane.
    """

    min_points: int = 12
    min_arc_deg: float = 60.0
    min_offset_ratio: float = 0.1
    max_offset_ratio: float = 0.95
    inlier_mm: float = 0.1
    radius_tolerance: float = 0.002
    max_off_plane_mm: float = 0.2


@dataclass(frozen=True)
class SphereFit:
    """The sphere centre found from one stripe, sensor frame, mm.

    Attributes
    ----------
    centre_mm : ndarray, shape (3,)
        Sphere centre on the chosen side.
    circle_centre_mm : ndarray, shape (3,)
        Centre of the stripe's circle, in the laser plane.
    circle_radius_mm : float
    plane_normal : ndarray, shape (3,)
        Unit normal of the laser plane.
    offset_mm : float
        ``sqrt(R^2 - r^2)``: distance of the sphere centre from the plane.
    fit_rms_mm : float
        RMS geometric residual of the arc points kept (the scan's fit residual).
    n_points_used : int
        Arc points kept.
    side_determined : bool
        False when the side is a guess (``+plane_normal``).
    arc_span_deg : float
        Angle the kept points span about the circle centre.
    centre_variance_mm2 : float
        Variance of the centre per direction it fixes, mm^2: the trace of its covariance
        (from the circle fit's, ``s^2 (J^T J)^-1`` over centre and radius, the offset's
        through ``d sqrt(R^2 - r^2) / dr = -r / offset``) over 3; for an in-plane centre
        (``offset_determined`` False) the in-plane part's over 2.
    centre_covariance_mm2 : ndarray, shape (3, 3)
        The centre's full covariance, sensor frame, mm^2 (its trace over 3 is
        ``centre_variance_mm2``): the circle fit's over (centre, radius) carried through
        the offset, so a stripe's anisotropy (the offset along the normal the noisiest,
        correlated with the circle's depth) is kept. For an in-plane centre the in-plane
        part only (zero along the normal, which that stripe does not fix).
    offset_determined : bool
        False for a stripe near the equator taken with ``in_plane_near_equator``: the
        centre is known only within the laser plane, on the line through
        ``circle_centre_mm`` along ``plane_normal`` (``centre_mm`` is then the circle
        centre, ``side_determined`` False).
    """

    centre_mm: FloatArray
    circle_centre_mm: FloatArray
    circle_radius_mm: float
    plane_normal: FloatArray
    offset_mm: float
    fit_rms_mm: float
    n_points_used: int
    side_determined: bool
    arc_span_deg: float
    offset_determined: bool = True
    centre_variance_mm2: float = 0.0
    centre_covariance_mm2: FloatArray | None = None

    def centre_on_side(self, direction: FloatArray) -> FloatArray:
        """The sphere centre on the side of the plane that ``direction`` (3,) points to."""
        side = float(np.sign(self.plane_normal @ np.asarray(direction, dtype=float))) or 1.0
        return np.asarray(self.circle_centre_mm + side * self.offset_mm * self.plane_normal)


def _points(points_mm: Any, field: str) -> FloatArray:
    try:
        if not isinstance(points_mm, np.ndarray):
            points_mm = [[np.nan] * 3 if p is None else p for p in points_mm]
        arr = np.asarray(points_mm, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError("profile must be a list of [x, y, z] points or null", field) from exc
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"profile must be (N, 3) points, got shape {arr.shape}", field)
    if np.any(np.isinf(arr)):
        raise InputError("profile has an infinite coordinate", field)
    finite = np.isfinite(arr)
    partly = np.flatnonzero(finite.any(axis=1) & ~finite.all(axis=1))
    if len(partly):
        k = int(partly[0])
        raise InputError(
            f"row {k} is partly missing (NaN or null coordinate): a missing point is a "
            "whole null row",
            f"{field}[{k}]",
        )
    return arr[finite.all(axis=1)]


def _plane(
    points: FloatArray, laser_plane: tuple[Any, float] | None, field: str
) -> tuple[FloatArray, float]:
    """Unit normal and offset ``d`` of ``n . p = d``; a fitted normal has its largest
    component positive, so scans of one sensor agree on its sign."""
    if laser_plane is not None:
        n = np.asarray(laser_plane[0], dtype=float)
        norm = float(np.linalg.norm(n))
        if n.shape != (3,) or not np.isfinite(norm) or norm == 0:
            raise InputError("laser plane normal must be a non-zero 3-vector", field)
        return n / norm, float(laser_plane[1]) / norm
    mean = points.mean(axis=0)
    _, s, Vt = np.linalg.svd(points - mean, full_matrices=False)
    if s[1] < 1e-9 * max(s[0], 1.0):
        raise InputError("profile points are collinear: no plane, no arc", field)
    n = Vt[2]
    n = n * (np.sign(n[int(np.argmax(np.abs(n)))]) or 1.0)
    return n, float(n @ mean)


def _circle_kasa(xy: FloatArray) -> tuple[FloatArray, float]:
    """Algebraic circle ``x^2 + y^2 + D x + E y + F = 0`` by linear least squares."""
    A = np.column_stack([xy, np.ones(len(xy))])
    b = -(xy**2).sum(axis=1)
    (D, E, F), *_ = np.linalg.lstsq(A, b, rcond=None)
    centre = np.array([-D / 2.0, -E / 2.0])
    return centre, float(np.sqrt(max(centre @ centre - F, 0.0)))


def _consensus(
    xy: FloatArray, radius_max: float, band: float, rng: np.random.Generator
) -> NDArray[np.bool_]:
    """Points of the circle (r <= radius_max) through three samples that most points fit."""
    n = len(xy)
    trials = 48
    idx = np.sort(rng.integers(0, n, size=(trials, 3)), axis=1)
    p1, p2, p3 = xy[idx[:, 0]], xy[idx[:, 1]], xy[idx[:, 2]]
    # Circumcentre of each triple, vectorised.
    ax, ay = p1[:, 0], p1[:, 1]
    bx, by = p2[:, 0], p2[:, 1]
    cx, cy = p3[:, 0], p3[:, 1]
    den = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
    ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / den
    uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / den
    r = np.hypot(ax - ux, ay - uy)
    ok &= r <= radius_max * 1.05
    if not np.any(ok):
        return np.ones(n, dtype=bool)
    ux, uy, r = ux[ok], uy[ok], r[ok]
    d = np.abs(np.hypot(xy[None, :, 0] - ux[:, None], xy[None, :, 1] - uy[:, None]) - r[:, None])
    cost = np.minimum(d, band).sum(axis=1)  # MSAC: inliers pay their residual
    return np.asarray(d[int(np.argmin(cost))] < band)


def _circle_geometric(
    xy: FloatArray, centre: FloatArray, radius: float, iterations: int = 12
) -> tuple[FloatArray, float, FloatArray, FloatArray]:
    """IRLS Gauss-Newton on ``|p - c| - r`` with Tukey's biweight; returns centre, radius,
    residuals (mm) and weights."""
    c, r = centre.copy(), float(radius)
    weights = np.ones(len(xy))
    residual = np.zeros(len(xy))
    sigma = 1.0
    for iteration in range(iterations):
        delta = xy - c
        dist = np.maximum(np.sqrt(delta[:, 0] ** 2 + delta[:, 1] ** 2), 1e-12)
        residual = dist - r
        if iteration < 3:  # the scale settles with the fit; then it is held
            sigma = max(1.4826 * float(np.median(np.abs(residual - np.median(residual)))), 1e-6)
        u = residual / (4.685 * sigma)
        weights = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
        J = np.column_stack([-delta / dist[:, None], -np.ones(len(xy))])
        Jw = J * weights[:, None]
        try:
            step = np.linalg.solve(Jw.T @ J, -Jw.T @ residual)
        except np.linalg.LinAlgError:
            break
        c, r = c + step[:2], r + float(step[2])
        if abs(step).max() < 1e-7:  # 0.1 nm: far below any sensor noise
            break
    delta = xy - c
    residual = np.linalg.norm(delta, axis=1) - r
    return c, r, residual, weights


def _fit_covariance(
    xy: FloatArray, centre: FloatArray, radius: float, residual: FloatArray
) -> FloatArray:
    """Covariance (3, 3) of the circle's (centre x, centre y, radius) in the plane from the
    geometric fit's Jacobian at the solution, ``s^2 (J^T J)^-1``,
    ``s^2 = sum(res^2) / (m - 3)`` (infinite where ``J`` is singular)."""
    delta = xy - centre
    dist = np.maximum(np.linalg.norm(delta, axis=1), 1e-12)
    J = np.column_stack([-delta / dist[:, None], -np.ones(len(xy))])
    s2 = float(residual @ residual) / max(len(xy) - 3, 1)
    try:
        return np.asarray(s2 * np.linalg.inv(J.T @ J), dtype=float)
    except np.linalg.LinAlgError:
        return np.full((3, 3), math.inf)


def _arc_span_deg(xy: FloatArray, centre: FloatArray) -> float:
    """Angle covered by the points about ``centre``: 360 minus the largest gap."""
    angles = np.sort(np.arctan2(xy[:, 1] - centre[1], xy[:, 0] - centre[0]))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2.0 * np.pi]))
    return float(np.degrees(2.0 * np.pi - gaps.max()))


def sphere_centre_from_profile(
    points_mm: FloatArray | Any,
    radius_mm: float,
    centre_side: FloatArray | None = None,
    laser_plane: tuple[FloatArray, float] | None = None,
    field: str = "profile_mm",
    options: SphereFitOptions | None = None,
    in_plane_near_equator: bool = False,
) -> SphereFit:
    """Sphere centre from one laser stripe of a sphere of known radius.

    Parameters
    ----------
    points_mm : array_like, shape (N, 3)
        The stripe in the sensor frame, mm; NaN rows (or ``None`` items) are the
        contract's ``null`` points.
    radius_mm : float
        Sphere radius ``R``, mm.
    centre_side : ndarray, shape (3,), optional
        Direction (sensor frame) pointing to the side of the laser plane the centre is on.
    laser_plane : (ndarray (3,), float), optional
        The sensor's laser plane ``{p : n . p = d}`` (sensor frame, ``d`` in mm for unit
        ``n``); fitted from the points when omitted.
    field : str
        Contract field named by errors, e.g. ``"scans[3].profile_mm"``.
    options : SphereFitOptions, optional
    in_plane_near_equator : bool
        A stripe too near the equator is returned with ``offset_determined = False`` (its
        circle centre: the sphere centre within the laser plane) instead of refused.

    Returns
    -------
    SphereFit

    Raises
    ------
    InputError
        Too few points, too short an arc, too near the rim or equator, fitted radius
        above ``R``, or ``centre_side`` lying in the plane.
    """
    opts = options or SphereFitOptions()
    R = float(radius_mm)
    if not np.isfinite(R) or R <= 0:
        raise InputError("sphere radius must be a positive number of mm", field)
    points = _points(points_mm, field)
    if len(points) < opts.min_points:
        raise InputError(
            f"stripe has {len(points)} measured points, at least {opts.min_points} needed",
            field,
        )
    n, d = _plane(points, laser_plane, field)
    off_plane = float(np.median(np.abs(points @ n - d)))
    if off_plane > opts.max_off_plane_mm:
        raise InputError(
            f"profile points lie {off_plane:.3f} mm (median) off the laser plane: wrong "
            "laser_plane, or not a line sensor's profile",
            field,
        )
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    origin = d * n
    xy = np.column_stack([(points - origin) @ e1, (points - origin) @ e2])

    # The seed makes the consensus, and so the answer, a pure function of the input.
    rng = np.random.default_rng(len(xy))
    arc = _consensus(xy, R * (1.0 + opts.radius_tolerance), opts.inlier_mm, rng)
    if arc.sum() < opts.min_points:
        raise InputError(
            f"no arc of the sphere in the stripe: only {int(arc.sum())} points lie on one circle",
            field,
        )
    c2, r = _circle_kasa(xy[arc])
    c2, r, residual, weights = _circle_geometric(xy[arc], c2, r)
    # Points outside the consensus that the fitted circle explains rejoin the fit.
    full_residual = np.linalg.norm(xy - c2, axis=1) - r
    sigma = max(1.4826 * float(np.median(np.abs(residual))), 1e-6)
    keep = np.abs(full_residual) < max(4.685 * sigma, 1e-4)
    if keep.sum() >= opts.min_points:
        c2, r, residual, weights = _circle_geometric(xy[keep], c2, r)
        used = xy[keep][weights > 0]
        residual = residual[weights > 0]
    else:
        used = xy[arc][weights > 0]
        residual = residual[weights > 0]
    if len(used) < opts.min_points:
        raise InputError(f"only {len(used)} points fit the arc", field)

    span = _arc_span_deg(used, c2)
    if span < opts.min_arc_deg:
        raise InputError(
            f"arc too short: it spans {span:.0f} deg of its circle, at least "
            f"{opts.min_arc_deg:g} deg needed",
            field,
        )
    if r > R * (1.0 + opts.radius_tolerance):
        raise InputError(
            f"fitted circle radius {r:.4f} mm exceeds the sphere radius {R:g} mm: wrong "
            "sphere radius, or the stripe is not on the sphere",
            field,
        )
    offset = float(np.sqrt(max(R * R - r * r, 0.0)))
    ratio = offset / R
    circle_centre = origin + c2[0] * e1 + c2[1] * e2
    cov_circle = _fit_covariance(used, c2, r, residual)
    in_plane_var = float(cov_circle[0, 0] + cov_circle[1, 1])
    basis = np.column_stack([e1, e2])  # plane coordinates -> sensor frame
    in_plane_cov = basis @ cov_circle[:2, :2] @ basis.T
    if ratio < opts.min_offset_ratio and in_plane_near_equator:
        return SphereFit(
            centre_mm=circle_centre,
            circle_centre_mm=circle_centre,
            circle_radius_mm=float(r),
            plane_normal=n,
            offset_mm=offset,
            fit_rms_mm=float(np.sqrt(np.mean(residual**2))),
            n_points_used=len(used),
            side_determined=False,
            arc_span_deg=span,
            offset_determined=False,
            centre_variance_mm2=in_plane_var / 2.0,
            centre_covariance_mm2=in_plane_cov,
        )
    if ratio < opts.min_offset_ratio:
        raise InputError(
            f"stripe too close to the sphere's equator (plane {offset:.3f} mm from the "
            f"centre, r = {r:.3f} mm): the offset sqrt(R^2 - r^2) is ill-conditioned; "
            "move the stripe towards the cap",
            field,
        )
    if ratio > opts.max_offset_ratio:
        raise InputError(
            f"stripe too close to the sphere's rim (circle radius {r:.3f} mm of "
            f"R = {R:g} mm): move the stripe towards the equator",
            field,
        )

    side_determined = True
    if centre_side is not None:
        direction = np.asarray(centre_side, dtype=float)
        if direction.shape != (3,) or not np.all(np.isfinite(direction)):
            raise InputError("centre_side must be a 3-vector", "centre_side")
        along = float(n @ direction)
        if abs(along) < 1e-6 * max(float(np.linalg.norm(direction)), 1e-300):
            raise InputError("centre_side lies in the laser plane: it gives no side", "centre_side")
        side = np.sign(along)
    elif abs(d) > SIDE_FROM_ORIGIN_MIN_MM:
        side = np.sign(d)  # the origin is on the -sign(d) side; the centre beyond the plane
    else:
        side = 1.0
        side_determined = False
    return SphereFit(
        centre_mm=circle_centre + side * offset * n,
        circle_centre_mm=circle_centre,
        circle_radius_mm=float(r),
        plane_normal=n,
        offset_mm=offset,
        fit_rms_mm=float(np.sqrt(np.mean(residual**2))),
        n_points_used=len(used),
        side_determined=side_determined,
        arc_span_deg=span,
        centre_variance_mm2=(in_plane_var + cov_circle[2, 2] * (r / offset) ** 2) / 3.0,
        centre_covariance_mm2=_centre_covariance(cov_circle, e1, e2, side * n, r / offset),
    )


def _centre_covariance(
    cov_circle: FloatArray, e1: FloatArray, e2: FloatArray, towards: FloatArray, slope: float
) -> FloatArray:
    """The sphere centre's covariance (3, 3), sensor frame: the circle fit's (centre x, y,
    radius) through ``centre = o + x e1 + y e2 + sqrt(R^2 - r^2) towards``, whose
    derivative in ``r`` is ``-(r / offset) towards``, so the offset's error is correlated
    with the circle centre's as the arc makes them (a short arc's strongly)."""
    G = np.column_stack([e1, e2, -slope * towards])
    return np.asarray(G @ cov_circle @ G.T, dtype=float)
