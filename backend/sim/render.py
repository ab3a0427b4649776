"""Renderers with exact ground truth: target images and laser stripes on a sphere.

The simulator and the sensing tests build their inputs here, so that the hole-centre and
sphere-centre estimators of ``backend/engine/holes.py`` and ``backend/engine/sphere_fit.py``
are judged against a known truth.

Pixel convention (OpenCV's, the one the contract uses): pixel ``(row i, column j)`` has its
centre at ``(u, v) = (j, i)`` and covers ``[j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]``. A
point ``p_cam`` projects to the distorted pixel ``(u, v)`` of :func:`project_points`
(pinhole of the paper's Eq. 15 followed by OpenCV's ``[k1, k2, p1, p2, k3]`` model).

Images are rendered backwards: each sample position in the raw (distorted) image is
undistorted into a ray, the ray is intersected with the target face plane, and the face
point is classified as background, plate or hole. Pixels that an edge crosses are
supersampled on a regular ``s x s`` grid, so the grey level of an edge pixel is its area
coverage to ``1 / s^2``; the others take the level of their class. Blur (Gaussian), light
fall-off to the corners, sensor noise and 8-bit quantisation follow, in that order.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.engine.frames import FloatArray

#: Iterations and tolerance (px) of the iterative undistortion of sample positions.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def _dist5(dist: FloatArray | Sequence[float] | None) -> FloatArray:
    d = np.zeros(5)
    if dist is not None:
        arr = np.asarray(dist, dtype=float).ravel()
        d[: arr.size] = arr[:5]
    return d


def distort_normalised(xy: FloatArray, dist: FloatArray | Sequence[float] | None) -> FloatArray:
    """OpenCV's radial-tangential model on normalised image coordinates.

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
        Ideal normalised coordinates ``(X/Z, Y/Z)``.
    dist : array_like, shape (5,) or None
        ``[k1, k2, p1, p2, k3]``.

    Returns
    -------
    ndarray, shape (N, 2)
        Distorted normalised coordinates.
    """
    k1, k2, p1, p2, k3 = _dist5(dist)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def project_points(
    K: FloatArray, dist: FloatArray | Sequence[float] | None, p_cam: FloatArray
) -> FloatArray:
    """Raw (distorted) pixel coordinates of camera-frame points.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
    dist : array_like, shape (5,) or None
    p_cam : ndarray, shape (N, 3)
        Points in the camera frame, mm, ``z > 0``.

    Returns
    -------
    uv : ndarray, shape (N, 2)
        Pixels, OpenCV convention (pixel (0, 0)'s centre at (0, 0)).
    """
    p = np.asarray(p_cam, dtype=float).reshape(-1, 3)
    xy = distort_normalised(p[:, :2] / p[:, 2:3], dist)
    return xy @ K[:2, :2].T + K[:2, 2]


def normalised_from_pixels(
    K: FloatArray, dist: FloatArray | Sequence[float] | None, uv: FloatArray
) -> FloatArray:
    """Ideal normalised coordinates ``(X/Z, Y/Z)`` of raw pixels (inverse of the lens model)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    d = _dist5(dist)
    if not np.any(d):
        Kinv = np.linalg.inv(K)
        return uv @ Kinv[:2, :2].T + Kinv[:2, 2]
    out = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, d, criteria=_UNDISTORT_CRITERIA)
    return np.asarray(out, dtype=float).reshape(-1, 2)


def _points_in_polygon(xy: FloatArray, polygon: FloatArray) -> NDArray[np.bool_]:
    """Even-odd rule, vectorised over points; ``polygon`` (K, 2) is closed implicitly."""
    x, y = xy[:, 0], xy[:, 1]
    inside = np.zeros(len(xy), dtype=bool)
    n = len(polygon)
    for k in range(n):
        x0, y0 = polygon[k]
        x1, y1 = polygon[(k + 1) % n]
        crosses = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x < x_at)
    return inside


class _Scene:
    """Classifies raw-image sample positions: 0 background, 1 plate, 2 hole."""

    def __init__(
        self,
        K: FloatArray,
        dist: FloatArray | Sequence[float] | None,
        T_cam_face: FloatArray,
        holes_mm: FloatArray,
        plate_outline_mm: FloatArray,
    ) -> None:
        self.K = np.asarray(K, dtype=float)
        self.dist = dist
        self.R = np.asarray(T_cam_face, dtype=float)[:3, :3]
        self.t = np.asarray(T_cam_face, dtype=float)[:3, 3]
        self.holes = np.asarray(holes_mm, dtype=float).reshape(-1, 3)
        self.outline = np.asarray(plate_outline_mm, dtype=float).reshape(-1, 2)
        self._build_hole_grid()

    def _build_hole_grid(self) -> None:
        # A square grid over the face, cell = the largest diameter: each cell lists the
        # holes that reach into it, so a point is tested against a few holes only.
        radii = self.holes[:, 2] / 2.0
        self.cell = float(max(2.0 * radii.max(initial=0.0), 1e-6))
        self.origin = self.holes[:, :2].min(axis=0, initial=0.0) - self.cell
        span = self.holes[:, :2].max(axis=0, initial=0.0) - self.origin + 2.0 * self.cell
        self.shape = (int(span[0] // self.cell) + 1, int(span[1] // self.cell) + 1)
        members: dict[int, list[int]] = {}
        for k, (x, y, diameter) in enumerate(self.holes):
            lo = np.floor((np.array([x, y]) - diameter / 2.0 - self.origin) / self.cell).astype(int)
            hi = np.floor((np.array([x, y]) + diameter / 2.0 - self.origin) / self.cell).astype(int)
            for i in range(lo[0], hi[0] + 1):
                for j in range(lo[1], hi[1] + 1):
                    members.setdefault(i * self.shape[1] + j, []).append(k)
        depth = max((len(v) for v in members.values()), default=1)
        self.table = np.full((self.shape[0] * self.shape[1], depth), -1, dtype=np.int64)
        for key, ks in members.items():
            self.table[key, : len(ks)] = ks

    def _in_hole(self, xy: FloatArray) -> NDArray[np.bool_]:
        ij = np.floor((xy - self.origin) / self.cell).astype(np.int64)
        valid = (ij[:, 0] >= 0) & (ij[:, 0] < self.shape[0]) & (ij[:, 1] >= 0)
        valid &= ij[:, 1] < self.shape[1]
        result = np.zeros(len(xy), dtype=bool)
        idx = np.flatnonzero(valid)
        cand = self.table[ij[idx, 0] * self.shape[1] + ij[idx, 1]]
        for column in cand.T:
            ok = column >= 0
            h = self.holes[column[ok]]
            p = xy[idx[ok]]
            d2 = (p[:, 0] - h[:, 0]) ** 2 + (p[:, 1] - h[:, 1]) ** 2
            result[idx[ok]] |= d2 < (h[:, 2] / 2.0) ** 2
        return result

    def face_points(self, uv: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Face-frame ``(x, y)`` (mm) seen at raw pixels ``uv``, and whether the ray hits."""
        xy = normalised_from_pixels(self.K, self.dist, uv)
        x, y = xy[:, 0], xy[:, 1]
        R, t = self.R, self.t
        # Ray (x, y, 1) s meets the face plane n . (p - t) = 0, n = R[:, 2].
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (R[:, 2] @ t) / (R[0, 2] * x + R[1, 2] * y + R[2, 2])
        hits = np.isfinite(s) & (s > 0)
        s = np.where(hits, s, 0.0)
        dx, dy, dz = x * s - t[0], y * s - t[1], s - t[2]
        # Face point = R^T (p_cam - t); only its x and y are needed.
        face = np.column_stack(
            [R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz, R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz]
        )
        return face, hits

    def labels(
        self,
        face_xy: FloatArray,
        hits: NDArray[np.bool_],
        on_plate: NDArray[np.bool_] | None = None,
    ) -> NDArray[np.int8]:
        """0 background, 1 plate, 2 hole, for face points ``(N, 2)``.

        ``on_plate`` may say where the points are known to lie on the plate (away from
        its outline), which spares the polygon test there.
        """
        labels = np.zeros(len(face_xy), dtype=np.int8)
        if on_plate is None:
            on_plate = hits & _points_in_polygon(face_xy, self.outline)
        else:
            test = ~on_plate
            on_plate = on_plate.copy()
            on_plate[test] = hits[test] & _points_in_polygon(face_xy[test], self.outline)
        labels[on_plate] = 1
        idx = np.flatnonzero(on_plate)
        labels[idx[self._in_hole(face_xy[idx])]] = 2
        return labels


def render_target_image(
    K: FloatArray,
    dist: FloatArray | Sequence[float] | None,
    T_cam_face: FloatArray,
    holes_mm: FloatArray,
    size_wh: tuple[int, int],
    plate_outline_mm: FloatArray,
    seed: int,
    *,
    blur_px: float = 0.0,
    noise_sigma: float = 0.0,
    vignetting: float = 0.0,
    background: float = 20.0,
    plate_level: float = 210.0,
    hole_level: float | None = None,
    supersample: int = 16,
) -> NDArray[np.uint8]:
    """An 8-bit image of a planar plate with dark through-holes.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
        Camera matrix (pixels).
    dist : array_like, shape (5,) or None
        OpenCV ``[k1, k2, p1, p2, k3]``.
    T_cam_face : ndarray, shape (4, 4)
        Pose of the target face in the camera frame, mm; the holes lie in the face's
        ``z = 0`` plane.
    holes_mm : ndarray, shape (M, 3)
        ``[x, y, diameter]`` of each hole in the face frame, mm.
    size_wh : (int, int)
        Image width and height, pixels.
    plate_outline_mm : ndarray, shape (K, 2)
        Plate polygon in the face frame, mm; outside it the background shows.
    seed : int
        Seed of the sensor noise.
    blur_px : float
        Standard deviation of a Gaussian point-spread function, pixels (0 = none).
    noise_sigma : float
        Standard deviation of additive Gaussian noise, grey levels.
    vignetting : float
        Relative light loss at the image corners: the irradiance falls off as
        ``1 - vignetting * (r / r_corner)^2`` from the image centre.
    background, plate_level : float
        Grey levels of the background and of the lit plate.
    hole_level : float or None
        Grey level seen through a hole; ``None`` = the background's.
    supersample : int
        Samples per axis in pixels crossed by an edge.

    Returns
    -------
    image : ndarray, shape (H, W), uint8
    """
    width, height = int(size_wh[0]), int(size_wh[1])
    scene = _Scene(K, dist, T_cam_face, holes_mm, plate_outline_mm)
    levels = np.array(
        [background, plate_level, background if hole_level is None else hole_level], dtype=float
    )

    # Class at every pixel corner; a pixel whose four corners disagree is crossed by an edge.
    cu, cv = np.meshgrid(np.arange(width + 1) - 0.5, np.arange(height + 1) - 0.5)
    face, hits = scene.face_points(np.column_stack([cu.ravel(), cv.ravel()]))
    corners = scene.labels(face, hits).reshape(height + 1, width + 1)
    face = face.reshape(height + 1, width + 1, 2)
    hits = hits.reshape(height + 1, width + 1)
    c00, c01, c10, c11 = corners[:-1, :-1], corners[:-1, 1:], corners[1:, :-1], corners[1:, 1:]
    edge = (c00 != c01) | (c00 != c10) | (c00 != c11)
    # Grow by a pixel: an edge can enter and leave a pixel between two of its corners.
    edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    image = levels[c00].astype(float)

    rows, cols = np.nonzero(edge)
    # Pixels clear of the plate's outline (all corners and neighbours on the plate) need
    # only the hole test.
    plate_only = (np.minimum(np.minimum(c00, c01), np.minimum(c10, c11)) > 0).astype(np.uint8)
    plate_only = cv2.erode(plate_only, np.ones((3, 3), np.uint8)).astype(bool)
    s = int(supersample)
    # Sample positions as fractions of the pixel from its top-left corner.
    fractions = (np.arange(s) + 0.5) / s
    fu, fv = (f.ravel()[None, :, None] for f in np.meshgrid(fractions, fractions))
    chunk = max(1, 2_000_000 // (s * s))
    for start in range(0, len(rows), chunk):
        r, c = rows[start : start + chunk], cols[start : start + chunk]
        # Within one pixel the pixel-to-face map is bilinear to far below 1e-6 px, so the
        # samples interpolate the exact face points of the pixel's corners.
        f00, f01 = face[r, c][:, None, :], face[r, c + 1][:, None, :]
        f10, f11 = face[r + 1, c][:, None, :], face[r + 1, c + 1][:, None, :]
        top = f00 + (f01 - f00) * fu
        bottom = f10 + (f11 - f10) * fu
        samples_xy = (top + (bottom - top) * fv).reshape(-1, 2)
        hit = hits[r, c] & hits[r, c + 1] & hits[r + 1, c] & hits[r + 1, c + 1]
        samples = scene.labels(
            samples_xy, np.repeat(hit, s * s), np.repeat(plate_only[r, c] & hit, s * s)
        )
        image[r, c] = levels[samples].reshape(len(r), s * s).mean(axis=1)

    if blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), sigmaX=blur_px, sigmaY=blur_px)
    if vignetting:
        u, v = np.meshgrid(np.arange(width), np.arange(height))
        cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
        r2 = ((u - cx) ** 2 + (v - cy) ** 2) / (cx**2 + cy**2)
        image = image * (1.0 - vignetting * r2)
    if noise_sigma > 0:
        image = image + np.random.default_rng(seed).normal(0.0, noise_sigma, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def true_hole_centres_px(
    K: FloatArray,
    dist: FloatArray | Sequence[float] | None,
    T_cam_face: FloatArray,
    holes_mm: FloatArray,
) -> FloatArray:
    """Raw-image projections of the hole centres, pixels ``(M, 2)``: the exact answer."""
    holes = np.asarray(holes_mm, dtype=float).reshape(-1, 3)
    p_face = np.column_stack([holes[:, :2], np.zeros(len(holes))])
    T = np.asarray(T_cam_face, dtype=float)
    return project_points(K, dist, p_face @ T[:3, :3].T + T[:3, 3])


def _plane_basis(normal: FloatArray) -> tuple[FloatArray, FloatArray]:
    """In-plane unit axes ``e1`` (closest to the camera's +x) and ``e2 = n x e1``."""
    e1 = np.array([1.0, 0.0, 0.0]) - normal * normal[0]
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.array([0.0, 1.0, 0.0]) - normal * normal[1]
    e1 = e1 / np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def laser_stripe_on_sphere(
    centre_sensor_mm: FloatArray | Sequence[float],
    radius_mm: float,
    laser_plane: tuple[FloatArray | Sequence[float], float],
    K: FloatArray,
    image_size: tuple[int, int],
    n_points: int,
    noise_mm: float,
    outlier_rate: float,
    seed: int,
    *,
    laser_origin_mm: FloatArray | Sequence[float] | None = None,
) -> FloatArray:
    """The profile a laser-line sensor returns from a sphere: the visible, lit arc.

    The laser plane ``{p : n . p = d}`` cuts the sphere in a circle of radius
    ``sqrt(R^2 - h^2)``, ``h = n . c - d``. The sensor reports ``n_points`` rows, evenly
    spaced across the plane (along its axis nearest the camera's +x) over 1.2 times the
    circle's width. A row holds the near intersection of its line of sight with the circle
    when that point faces both the camera (the sensor origin) and the laser emitter, and
    projects inside the image; otherwise NaN, as a sensor reports ``null``.

    Parameters
    ----------
    centre_sensor_mm : array_like, shape (3,)
        Sphere centre in the sensor (camera) frame, mm.
    radius_mm : float
        Sphere radius, mm.
    laser_plane : (ndarray (3,), float)
        Unit normal ``n`` and offset ``d`` (mm) of the plane ``n . p = d``, sensor frame.
    K : ndarray, shape (3, 3)
        Camera matrix of the sensor (visibility in the image only).
    image_size : (int, int)
        Width and height, pixels.
    n_points : int
        Rows in the profile.
    noise_mm : float
        Standard deviation of in-plane Gaussian noise on each point, mm.
    outlier_rate : float
        Fraction of the seen points replaced by reflections: moved in the plane by 0.2 to
        3 mm in a random direction.
    seed : int
        Seed of noise and outliers.
    laser_origin_mm : array_like, shape (3,), optional
        Laser emitter position; defaults to the point of the plane nearest the sensor origin.

    Returns
    -------
    profile : ndarray, shape (n_points, 3)
        Points in the sensor frame, mm; NaN rows where the sensor saw nothing.
    """
    rng = np.random.default_rng(seed)
    c = np.asarray(centre_sensor_mm, dtype=float)
    n = np.asarray(laser_plane[0], dtype=float)
    n = n / np.linalg.norm(n)
    d = float(laser_plane[1])
    h = float(n @ c - d)
    out = np.full((n_points, 3), np.nan)
    if abs(h) >= radius_mm:
        return out
    r = np.sqrt(radius_mm**2 - h**2)
    c0 = c - h * n
    e1, e2 = _plane_basis(n)
    emitter = d * n if laser_origin_mm is None else np.asarray(laser_origin_mm, dtype=float)

    s = np.linspace(-0.6, 0.6, n_points) * 2.0 * r
    inside = np.abs(s) < r
    t = np.sqrt(np.clip(r * r - s * s, 0.0, None))
    candidates = [c0 + s[:, None] * e1 + sign * t[:, None] * e2 for sign in (1.0, -1.0)]
    near = np.where(
        (np.linalg.norm(candidates[0], axis=1) <= np.linalg.norm(candidates[1], axis=1))[:, None],
        candidates[0],
        candidates[1],
    )
    outward = near - c
    seen = inside & (np.einsum("ij,ij->i", outward, -near) > 0)
    seen &= np.einsum("ij,ij->i", outward, emitter - near) > 0
    seen &= near[:, 2] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = near[:, :2] / near[:, 2:3] @ K[:2, :2].T + K[:2, 2]
    width, height = image_size
    seen &= (uv[:, 0] >= -0.5) & (uv[:, 0] <= width - 0.5)
    seen &= (uv[:, 1] >= -0.5) & (uv[:, 1] <= height - 0.5)

    idx = np.flatnonzero(seen)
    noise = rng.normal(0.0, noise_mm, (len(idx), 2))
    points = near[idx] + noise[:, :1] * e1 + noise[:, 1:] * e2
    is_outlier = rng.random(len(idx)) < outlier_rate
    angle = rng.uniform(0.0, 2.0 * np.pi, len(idx))
    jump = rng.uniform(0.2, 3.0, len(idx))
    shift = jump[:, None] * (np.cos(angle)[:, None] * e1 + np.sin(angle)[:, None] * e2)
    points[is_outlier] += shift[is_outlier]
    out[idx] = points
    return out
