"""Hole centres of the planar target from one 8-bit image (paper section 3.2.2).

The paper extracts "the image coordinates of the hole-centers ... by ellipse-fitting
methods [20, 21]" before the homographies of Eq. 20. Here, step by step:

1. **Candidates.** The plate is lit, the holes are dark, and so may be the background; the
   light may fall off towards the corners. A local brightness envelope (block maxima,
   smoothed) sets a threshold 70 % of the way from the darkest level to the local plate
   level; the candidates are the dark regions *enclosed* by a bright region (the inner
   contours of the bright mask), so the background around a plate that does not fill the
   frame is never a candidate. Regions that are not convex ellipse-like blobs are dropped.
2. **Sub-pixel edges.** On the image smoothed by a 1 px Gaussian, rays from each
   candidate's centre cross its edge; along each ray the grey profile is sampled by
   bilinear interpolation and the edge is where it crosses the mid-level between its own
   inner and outer ends (so a light gradient across a hole does not move it). A coarse
   pass recentres the rays, a fine pass measures; all holes go in one batch.
3. **Undistortion.** The edge points are undistorted with ``K`` and ``dist`` before the
   ellipse fit, so the fit sees the perspective image of a circle, which is an ellipse.
4. **Ellipse fit** by the direct least-squares method (ref. [21], ``ellipse.py``); edge
   points beyond 4 robust sigmas are dropped and the fit repeated.
5. **Matching.** The one larger hole of the face's hole list is found among the
   candidates; hypotheses pairing its two nearest list neighbours with image neighbours
   are grown outwards ring by ring under an affine, then projective, model. Both
   handednesses are tried, so a front face and a mirrored back face both match. Every
   hole must be found; two different complete matches mean the marker is ambiguous. A
   pattern symmetric about its marker (a square grid with the marker at a corner) fits
   its mirror image too, the face seen from its other side: ``face_toward_camera``
   (whether the face's +z axis points towards the camera, :func:`faces_camera`) keeps
   only the matches of that side.
6. **Eccentricity correction** (ref. [20]): the centre of the image of a circle is not
   the image of its centre. With the homography ``H`` (face mm -> undistorted pixels)
   from the matched centres, each hole's offset ``centre(H^-T C H^-1) - H c`` is removed
   from its ellipse centre; ``H`` is re-estimated from the corrected centres (3 rounds).
7. The corrected centres are distorted back: the answer is in the raw image, OpenCV's
   pixel convention (pixel (0, 0)'s centre at (0, 0)), hole-list order, the same meaning
   as a user's ``hole_centres_px``.

:func:`find_dot_grid` applies the same steps to printed dot grids (dark dots on paper,
one big dot at the origin), such as the real photographs in
``../shared/realdata/circlegrid-10x10/``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from backend.engine.ellipse import (
    Ellipse,
    eccentricities_px,
    ellipses_from_conics,
    fit_ellipses_direct,
    sampson_distances,
)
from backend.engine.errors import InputError
from backend.engine.frames import FloatArray

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)

#: Gaussian smoothing (px) before the edge profiles: bilinear profiles of sharp edges
#: become smooth, and a symmetric kernel moves no edge. Measured on the simulator's and
#: the real photographs' holes, 1 px is best for both.
_PRESMOOTH_PX = 1.0
#: Rays per pixel of circumference and samples per ray of the measuring pass; more change
#: the centres by < 0.001 px on the simulator's holes.
_RAYS_PER_PX = 1.0
_SAMPLES = 33


@dataclass(frozen=True)
class HoleOptions:
    """Thresholds of the hole finder (pixels unless named otherwise).

    Attributes
    ----------
    min_area_px : float
        Smallest dark region taken as a candidate hole.
    min_contrast : float
        Grey levels between plate and hole below which nothing is a hole.
    max_edge_width_px : float
        A hole whose edge (contrast / steepest slope) is wider than this, than its radius,
        or than twice the median hole's (and 2 px), is refused as blurred.
    max_edge_rms_px : float
        A matched hole whose edge points scatter about its ellipse by more than this
        (occluded, damaged, dirty) is refused.
    match_tolerance : float
        Largest distance between a predicted and a found centre, as a fraction of the
        local hole pitch.
    marker_ratio_margin : float
        A candidate is taken for the marker when its radius, relative to its neighbours',
        exceeds ``1 + margin * (D_marker / D_hole - 1)``.
    face_toward_camera : bool or None
        ``True``: the face's +z axis points towards the camera (a printed sheet seen from
        its printed side, x right, y up); ``False``: away from it; ``None``: either.
        Only a pattern that is symmetric about its marker needs it.
    """

    min_area_px: float = 10.0
    min_contrast: float = 15.0
    max_edge_width_px: float = 6.0
    max_edge_rms_px: float = 0.35
    match_tolerance: float = 0.3
    marker_ratio_margin: float = 0.5
    face_toward_camera: bool | None = None


@dataclass(frozen=True)
class HoleDetection:
    """Hole centres found in one image, in the order of the face's hole list.

    Attributes
    ----------
    centres_px : ndarray, shape (M, 2)
        Projections of the true hole centres in the raw (distorted) image, pixels, OpenCV
        convention (pixel (0, 0)'s centre at (0, 0)).
    ellipses : tuple of Ellipse
        Each hole's fitted edge ellipse in *undistorted* pixels (``K``, no distortion).
    edge_rms_px : ndarray, shape (M,)
        RMS distance of each hole's sub-pixel edge points from its ellipse, pixels.
    edge_width_px : ndarray, shape (M,)
        Each hole's edge width (contrast over steepest slope), pixels: the blur.
    eccentricity_px : ndarray, shape (M, 2)
        Ellipse centre minus projected circle centre (ref. [20]), undistorted pixels:
        what was removed from each ellipse centre.
    H_px_face : ndarray, shape (3, 3)
        Homography from the face plane (mm) to undistorted pixels.
    n_edge_points : ndarray, shape (M,)
        Edge points used per hole.
    n_candidates : int
        Dark enclosed blobs considered (holes plus clutter).
    warnings : tuple of str
        What the caller should know (a hole cut by the image border).
    """

    centres_px: FloatArray
    ellipses: tuple[Ellipse, ...]
    edge_rms_px: FloatArray
    edge_width_px: FloatArray
    eccentricity_px: FloatArray
    H_px_face: FloatArray
    n_edge_points: NDArray[np.int64]
    n_candidates: int
    warnings: tuple[str, ...] = dataclass_field(default_factory=tuple)


@dataclass(frozen=True)
class _Blob:
    """A candidate hole measured to sub-pixel precision."""

    centre: FloatArray  # ellipse centre in undistorted pixels
    ellipse: Ellipse  # in undistorted pixels
    radius: float  # mean radius, undistorted px
    edge_rms: float
    edge_width: float
    n_points: int
    cut: bool  # part of its edge lies beyond the image border


# ----------------------------------------------------------------------------- inputs


def _grey(image: Any, field: str) -> NDArray[np.uint8]:
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise InputError(f"image must be 8-bit (uint8), got {arr.dtype}", field)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    elif arr.ndim == 3 and arr.shape[2] in (3, 4):
        arr = cv2.cvtColor(np.ascontiguousarray(arr[:, :, :3]), cv2.COLOR_BGR2GRAY)
    if arr.ndim != 2 or min(arr.shape) < 16:
        raise InputError(
            f"image must be (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got shape {arr.shape}",
            field,
        )
    return np.ascontiguousarray(arr)


def _camera(K: Any, dist: Any, field: str) -> tuple[FloatArray, FloatArray]:
    Km = np.asarray(K, dtype=float)
    if Km.shape != (3, 3) or not np.all(np.isfinite(Km)) or Km[0, 0] <= 0 or Km[1, 1] <= 0:
        raise InputError("K must be a 3x3 camera matrix with positive focal lengths", field)
    d = np.zeros(5)
    if dist is not None:
        dv = np.asarray(dist, dtype=float).ravel()
        if dv.size not in (4, 5) or not np.all(np.isfinite(dv)):
            raise InputError("dist must be OpenCV's [k1, k2, p1, p2(, k3)]", field)
        d[: dv.size] = dv
    return Km, d


def _hole_list(holes_mm: Any, field: str) -> tuple[FloatArray, int]:
    holes = np.asarray(holes_mm, dtype=float)
    if holes.ndim != 2 or holes.shape[1] != 3 or len(holes) < 4:
        raise InputError("hole list must be at least 4 rows of [x, y, diameter] (mm)", field)
    if not np.all(np.isfinite(holes)) or np.any(holes[:, 2] <= 0):
        raise InputError("hole list has a non-finite value or a diameter <= 0", field)
    order = np.argsort(holes[:, 2])[::-1]
    if holes[order[0], 2] < 1.15 * holes[order[1], 2]:
        raise InputError(
            "hole list has no single larger hole (>= 1.15 x the others) to fix the orientation",
            field,
        )
    return holes, int(order[0])


def _hole_name(holes: FloatArray, k: int) -> str:
    return f"hole {k} (x={holes[k, 0]:g}, y={holes[k, 1]:g} mm)"


# ------------------------------------------------------------------------- candidates


def _bright_mask(grey: NDArray[np.uint8], min_contrast: float) -> NDArray[np.uint8]:
    """Pixels brighter than 70 % of the way from the darkest level to the local plate level."""
    h, w = grey.shape
    block = max(4, round(max(h, w) / 48))
    ph, pw = -h % block, -w % block
    padded = np.pad(grey, ((0, ph), (0, pw)), mode="edge")
    rows = padded.reshape(padded.shape[0] // block, block, padded.shape[1]).max(axis=1)
    envelope = rows.reshape(rows.shape[0], -1, block).max(axis=2).astype(np.float32)
    # Reach two blocks further, so the envelope over a hole sees the plate around it.
    envelope = cv2.blur(cv2.dilate(envelope, np.ones((5, 5), np.uint8)), (3, 3))
    dark, light = (float(v) for v in np.percentile(grey[::4, ::4], [1.0, 99.5]))
    # Well above half-way: a worn or glaring hole can be far lighter than the background.
    threshold = dark + 0.7 * (envelope - dark)
    # Noise in a dark background must not pass for a lit plate.
    threshold[envelope - dark <= max(min_contrast, 0.25 * (light - dark))] = 256.0
    full = cv2.resize(threshold, (padded.shape[1], padded.shape[0]), interpolation=cv2.INTER_LINEAR)
    return (grey > full[:h, :w]).astype(np.uint8)


def _candidates(grey: NDArray[np.uint8], options: HoleOptions) -> list[Ellipse]:
    """Inner contours of the bright mask that look like filled ellipses, as seed ellipses
    (pixels) for the sub-pixel measurement."""
    # A bright frame around the mask encloses a hole that the image border cuts, so it is
    # found too; its edge is then measured on the rays that stay inside the image.
    mask = cv2.copyMakeBorder(
        _bright_mask(grey, options.min_contrast), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=1
    )
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hierarchy is None:
        return []
    out: list[Ellipse] = []
    max_area = 0.25 * grey.size
    for contour, (_, _, _, parent) in zip(contours, hierarchy[0], strict=True):
        if parent < 0 or len(contour) < 6:
            continue
        area = cv2.contourArea(contour)
        if not options.min_area_px <= area <= max_area:
            continue
        hull_area = cv2.contourArea(cv2.convexHull(contour))
        if hull_area <= 0 or area / hull_area < 0.85:
            continue
        (cx, cy), (major, minor), angle = cv2.fitEllipse(contour)
        ellipse_area = np.pi * major * minor / 4.0
        # Inner contours run along the bright pixels around the hole: compare generously.
        if ellipse_area <= 0 or not 0.6 <= area / ellipse_area <= 1.25:
            continue
        # The contour traces the bright pixels just outside the hole: half a pixel too
        # big; and the mask has a one-pixel frame.
        out.append(
            Ellipse(
                centre_px=np.array([cx - 1.0, cy - 1.0]),
                semi_axes_px=np.array([max(major / 2 - 0.5, 1.0), max(minor / 2 - 0.5, 1.0)]),
                angle_deg=float(angle),
            )
        )
    return out


# ----------------------------------------------------------------------- sub-pixel edges


def _bilinear(image: NDArray[np.float32], u: FloatArray, v: FloatArray) -> FloatArray:
    """Bilinear interpolation of ``image`` at ``(u, v)`` (any shape), clamped to the image."""
    h, w = image.shape
    u = np.clip(u, 0.0, w - 1.0)
    v = np.clip(v, 0.0, h - 1.0)
    x0 = np.minimum(u.astype(np.int64), w - 2)
    y0 = np.minimum(v.astype(np.int64), h - 2)
    fx, fy = u - x0, v - y0
    flat = image.ravel()
    i = y0 * w + x0
    top = flat[i] * (1.0 - fx) + flat[i + 1] * fx
    bottom = flat[i + w] * (1.0 - fx) + flat[i + w + 1] * fx
    return np.asarray(top * (1.0 - fy) + bottom * fy, dtype=np.float64)


def _edge_points(
    grey_f: NDArray[np.float32],
    seeds: list[Ellipse],
    min_contrast: float,
    rays_per_px: float,
    n_samples: int,
) -> tuple[FloatArray, NDArray[np.int64], FloatArray, NDArray[np.bool_]]:
    """Sub-pixel crossings of the mid-level along rays from each seed ellipse's centre.

    All holes are measured in one batch: ``rays_per_px`` rays per pixel of circumference
    (at least 32), each sampled by bilinear interpolation over +-``half`` px about the
    seed's edge, ``half`` = a quarter of the radius within [3.5, 8] px (at most 3/4 of
    the semi-minor axis). A ray's edge is its crossing, nearest the seed edge, of the
    mid-level between its own two ends.

    Returns
    -------
    points : ndarray, shape (N, 2)
        Edge points, raw pixels, grouped by hole in seed order.
    group : ndarray of int, shape (N,)
        Seed index of each point.
    width : ndarray, shape (B,)
        Median edge width per seed (contrast over steepest slope, net of the
        pre-smoothing), px; inf where too few rays saw an edge.
    cut : ndarray of bool, shape (B,)
        Whether some of the seed's rays left the image (a hole the border cuts).
    """
    B = len(seeds)
    centre = np.array([e.centre_px for e in seeds])
    a = np.array([e.semi_axes_px[0] for e in seeds])
    b = np.array([e.semi_axes_px[1] for e in seeds])
    theta = np.radians([e.angle_deg for e in seeds])
    mean_r = np.sqrt(a * b)
    n_rays = np.clip(np.round(2.0 * np.pi * mean_r * rays_per_px), 32, 720).astype(np.int64)
    ray_starts = np.concatenate([[0], np.cumsum(n_rays)[:-1]])
    g = np.repeat(np.arange(B), n_rays)
    phi = 2.0 * np.pi * (np.arange(len(g)) - ray_starts[g]) / n_rays[g]
    direction = np.column_stack([np.cos(phi), np.sin(phi)])
    along_major = direction[:, 0] * np.cos(theta[g]) + direction[:, 1] * np.sin(theta[g])
    along_minor = -direction[:, 0] * np.sin(theta[g]) + direction[:, 1] * np.cos(theta[g])
    rho = 1.0 / np.sqrt((along_major / a[g]) ** 2 + (along_minor / b[g]) ** 2)
    half = np.minimum(np.clip(0.25 * mean_r, 3.5, 8.0), 0.75 * np.minimum(a, b))
    unit = np.linspace(-1.0, 1.0, n_samples)
    offsets = half[g][:, None] * unit[None, :]
    step = 2.0 * half[g] / (n_samples - 1)
    t = rho[:, None] + offsets
    u = centre[g, 0][:, None] + direction[:, :1] * t
    v = centre[g, 1][:, None] + direction[:, 1:] * t
    profile = _bilinear(grey_f, u, v)
    inner = profile[:, :3].mean(axis=1)
    outer = profile[:, -3:].mean(axis=1)
    contrast = outer - inner
    mid = 0.5 * (inner + outer)
    above = profile >= mid[:, None]
    rises = ~above[:, :-1] & above[:, 1:]
    p0, p1 = profile[:, :-1], profile[:, 1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = (mid[:, None] - p0) / (p1 - p0)
    crossing = offsets[:, :-1] + frac * step[:, None]
    # Of several crossings (noise), the one nearest the expected edge.
    score = np.where(rises, np.abs(crossing), np.inf)
    best = np.argmin(score, axis=1)
    rows = np.arange(len(g))
    h, w = grey_f.shape
    inside = (u.min(axis=1) >= 0) & (u.max(axis=1) <= w - 1)
    inside &= (v.min(axis=1) >= 0) & (v.max(axis=1) <= h - 1)
    # A hole that the image border cuts keeps the rays inside, if they are the majority.
    usable = (np.bincount(g, inside, B) >= 0.5 * n_rays) & (half >= 1.0)
    ok = inside & usable[g] & np.isfinite(score[rows, best]) & (contrast > min_contrast)
    t_edge = rho + np.where(ok, crossing[rows, best], 0.0)
    points = centre[g] + direction * t_edge[:, None]
    slope = np.max(np.diff(profile, axis=1), axis=1) / step
    with np.errstate(divide="ignore", invalid="ignore"):
        ray_width = np.where(ok & (slope > 0), contrast / slope, np.nan)
    width = np.full(B, np.inf)
    for k in np.flatnonzero(usable):
        w_k = ray_width[ray_starts[k] : ray_starts[k] + n_rays[k]]
        w_k = w_k[np.isfinite(w_k)]
        if w_k.size:
            # A Gaussian edge of sigma s is sqrt(2 pi) s wide; remove the smoothing's share.
            width[k] = np.sqrt(max(float(np.median(w_k)) ** 2 - 2.0 * np.pi * _PRESMOOTH_PX**2, 0))
    cut = np.bincount(g, inside, B) < n_rays
    return points[ok], g[ok], width, cut


def _undistort(K: FloatArray, dist: FloatArray, uv: FloatArray) -> FloatArray:
    if not np.any(dist):
        return uv.copy()
    out = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist, P=K, criteria=_UNDISTORT_CRITERIA)
    return np.asarray(out, dtype=float).reshape(-1, 2)


def _distort(K: FloatArray, dist: FloatArray, uv_ideal: FloatArray) -> FloatArray:
    if not np.any(dist):
        return uv_ideal.copy()
    Kinv = np.linalg.inv(K)
    xy = uv_ideal @ Kinv[:2, :2].T + Kinv[:2, 2]
    k1, k2, p1, p2, k3 = dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.column_stack([xd, yd]) @ K[:2, :2].T + K[:2, 2]


def _starts(group: NDArray[np.int64], n: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    counts = np.bincount(group, minlength=n)
    return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64), counts


def _fit_robust(
    points: FloatArray, group: NDArray[np.int64], n: int
) -> tuple[FloatArray, NDArray[np.bool_], FloatArray, NDArray[np.int64]]:
    """Direct fits of ``n`` point sets; per set, points beyond 4 robust sigmas are dropped
    and the set refitted (twice at most).

    Returns conics ``(n, 3, 3)``, success per set, and the distances (px) and groups of
    the points kept.
    """
    # The points come grouped, set after set: a set is a slice.
    starts, counts = _starts(group, n)
    C, ok = fit_ellipses_direct(points, starts)
    d = sampson_distances(C, points, group)
    for _ in range(2):
        keep = np.ones(len(points), dtype=bool)
        for k in np.flatnonzero(counts):
            dk = np.abs(d[starts[k] : starts[k] + counts[k]])
            bad = dk > max(4.0 * 1.4826 * float(np.median(dk)), 0.05)
            if bad.any() and dk.size - bad.sum() >= 8:
                keep[starts[k] : starts[k] + counts[k]] = ~bad
        if keep.all():
            break
        points, group = points[keep], group[keep]
        starts, counts = _starts(group, n)
        C, ok = fit_ellipses_direct(points, starts)
        d = sampson_distances(C, points, group)
    return C, ok, d, group


def _measure_blobs(
    grey: NDArray[np.uint8],
    seeds: list[Ellipse],
    K: FloatArray,
    dist: FloatArray,
    options: HoleOptions,
) -> list[_Blob]:
    """Sub-pixel ellipses of the candidates that can be measured, all in one batch."""
    if not seeds:
        return []
    grey_f = np.asarray(
        cv2.GaussianBlur(grey.astype(np.float32), (0, 0), _PRESMOOTH_PX), dtype=np.float32
    )
    # A coarse pass centres the rays on each hole; the fine pass measures.
    points, group, _, _ = _edge_points(grey_f, seeds, options.min_contrast, 0.5, 25)
    enough = np.bincount(group, minlength=len(seeds)) >= 12
    live = np.flatnonzero(enough)
    if live.size == 0:
        return []
    relabel = np.cumsum(enough) - 1
    mask = enough[group]
    starts, _ = _starts(relabel[group[mask]], live.size)
    C, ok = fit_ellipses_direct(points[mask], starts)
    coarse, ok2 = ellipses_from_conics(C)
    live, coarse = live[ok & ok2], [e for e, good in zip(coarse, ok & ok2, strict=True) if good]
    if live.size == 0:
        return []

    points, group, width, cut = _edge_points(
        grey_f, coarse, options.min_contrast, _RAYS_PER_PX, _SAMPLES
    )
    ideal = _undistort(K, dist, points)
    C, ok, d, group = _fit_robust(ideal, group, len(coarse))
    counts = np.bincount(group, minlength=len(coarse))
    ellipses, ok2 = ellipses_from_conics(C)
    blobs = []
    for k, ellipse in enumerate(ellipses):
        if not (ok[k] and ok2[k]) or counts[k] < 12 or not np.isfinite(width[k]):
            continue
        dk = d[group == k]
        blobs.append(
            _Blob(
                centre=ellipse.centre_px,
                ellipse=ellipse,
                radius=ellipse.mean_radius_px,
                edge_rms=float(np.sqrt(np.mean(dk**2))),
                edge_width=float(width[k]),
                n_points=int(counts[k]),
                cut=bool(cut[k]),
            )
        )
    return blobs


# --------------------------------------------------------------------------- matching


def _fit_model(src: FloatArray, dst: FloatArray) -> FloatArray:
    """Least-squares homography ``src -> dst`` from >= 5 pairs, else (or if that fails) the
    least-squares affine map, as a 3x3 matrix."""
    H = cv2.findHomography(src, dst, 0)[0] if len(src) >= 5 else None
    if H is not None:
        return np.asarray(H, dtype=float)
    A = np.column_stack([src, np.ones(len(src))])
    sol, *_ = np.linalg.lstsq(A, dst, rcond=None)
    return np.vstack([sol.T, [0.0, 0.0, 1.0]])


def _apply(H: FloatArray, xy: FloatArray) -> FloatArray:
    q = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    return q[:, :2] / q[:, 2:3]


def _local_scale(H: FloatArray, xy: FloatArray, step: float) -> FloatArray:
    """Pixels per mm of ``H`` at each of ``xy`` (mean of the two axis stretches)."""
    px = _apply(H, xy)
    sx = np.linalg.norm(_apply(H, xy + np.array([step, 0.0])) - px, axis=1) / step
    sy = np.linalg.norm(_apply(H, xy + np.array([0.0, step])) - px, axis=1) / step
    return np.asarray(0.5 * (sx + sy), dtype=float)


@dataclass(frozen=True)
class _Match:
    assignment: NDArray[np.int64]  # candidate index per hole, -1 = not found
    H: FloatArray
    rms_px: float

    @property
    def n_found(self) -> int:
        return int(np.sum(self.assignment >= 0))


def _grow(
    holes: FloatArray,
    pitch: float,
    centres: FloatArray,
    radii: FloatArray,
    tree: cKDTree,
    seed_pairs: list[tuple[int, int]],
    options: HoleOptions,
) -> _Match:
    """Grow a correspondence from seed pairs (hole, candidate) outwards, ring by ring."""
    xy = holes[:, :2]
    M = len(holes)
    assignment = np.full(M, -1, dtype=np.int64)
    for k, j in seed_pairs:
        assignment[k] = j
    origin = xy[seed_pairs[0][0]]
    reach = np.linalg.norm(xy - origin, axis=1)
    radius = 1.5 * pitch
    H = _fit_model(xy[[k for k, _ in seed_pairs]], centres[[j for _, j in seed_pairs]])
    while True:
        todo = np.flatnonzero((assignment < 0) & (reach <= radius))
        if todo.size:
            predicted = _apply(H, xy[todo])
            scale = _local_scale(H, xy[todo], pitch / 4.0)
            tol = options.match_tolerance * pitch * scale
            dist_found, nearest = tree.query(predicted)
            taken = set(assignment[assignment >= 0].tolist())
            expected_r = 0.5 * holes[todo, 2] * scale
            for hole, d, j, tk, er in zip(todo, dist_found, nearest, tol, expected_r, strict=True):
                if d <= tk and int(j) not in taken and 0.6 * er <= radii[j] <= 1.6 * er:
                    assignment[hole] = j
                    taken.add(int(j))
        found = np.flatnonzero(assignment >= 0)
        H = _fit_model(xy[found], centres[assignment[found]])
        if radius > reach.max():
            break
        if found.size < 0.7 * np.sum(reach <= radius):
            break  # a wrong hypothesis: it runs off the pattern; no need to grow it further
        # The projective model, refitted each ring, predicts well further out.
        radius += max(pitch, 0.5 * radius)
    found = np.flatnonzero(assignment >= 0)
    residual = _apply(H, xy[found]) - centres[assignment[found]]
    rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))) if found.size else np.inf
    return _Match(assignment=assignment, H=H, rms_px=rms)


def faces_camera(H_px_face: FloatArray, K: FloatArray) -> bool:
    """Whether the face's +z axis points towards the camera under ``H_px_face``.

    Parameters
    ----------
    H_px_face : ndarray, shape (3, 3)
        Homography from the face plane (mm) to undistorted pixels.
    K : ndarray, shape (3, 3)
        Camera matrix, pixels.

    Returns
    -------
    bool
        ``K^-1 H ~ [r1 r2 t]`` (Eq. 19, signed so that the face origin lies in front of
        the camera); the face's +z axis ``r3 = r1 x r2`` points towards the camera when
        the camera centre is on its side of the plane: ``r3 . (0 - t) > 0``.
    """
    G = np.linalg.inv(K) @ H_px_face
    G = G * np.sign(G[2, 2])
    r3 = np.cross(G[:, 0], G[:, 1])
    return bool(r3 @ G[:, 2] < 0)


def _match(
    holes: FloatArray,
    marker: int,
    blobs: list[_Blob],
    K: FloatArray,
    options: HoleOptions,
    field: str,
    side_field: str | None,
) -> _Match:
    centres = np.array([b.centre for b in blobs])
    radii = np.array([b.radius for b in blobs])
    xy = holes[:, :2]
    d_face = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    np.fill_diagonal(d_face, np.inf)
    pitch = float(np.median(d_face.min(axis=1)))
    small = float(np.median(holes[:, 2]))
    ratio_expected = holes[marker, 2] / small

    if len(blobs) < 3:
        raise InputError(
            f"only {len(blobs)} hole-like blobs in the image; {_hole_name(holes, marker)}, "
            "the marker, is not found",
            field,
        )
    tree = cKDTree(centres)
    k_near = min(7, len(blobs))
    _, neighbours = tree.query(centres, k=k_near)
    neighbour_r = np.median(radii[neighbours[:, 1:]], axis=1)
    relative = radii / neighbour_r
    is_marker = relative > 1.0 + options.marker_ratio_margin * (ratio_expected - 1.0)
    is_marker &= relative < 1.6 * ratio_expected
    marker_blobs = np.flatnonzero(is_marker)
    if marker_blobs.size == 0:
        raise InputError(
            f"{_hole_name(holes, marker)}, the larger marker hole, is not found in the image",
            field,
        )

    order = np.argsort(d_face[marker])
    f1 = int(order[0])
    v1 = xy[f1] - xy[marker]
    f2 = -1
    for k in order[1:]:
        v2 = xy[k] - xy[marker]
        if abs(v1[0] * v2[1] - v1[1] * v2[0]) > 0.3 * np.linalg.norm(v1) * np.linalg.norm(v2):
            f2 = int(k)
            break
    if f2 < 0:
        raise InputError("the holes of the list are collinear", field)
    near_face = np.argsort(d_face[marker])[: min(8, len(holes) - 1)]

    # Hypotheses: the marker and its two list neighbours f1, f2 on a marker-sized blob and
    # two of its image neighbours. A lattice admits many affine maps onto itself (shears,
    # the wrong diagonal), so each hypothesis is first scored by how many of the marker's
    # list neighbours it lands on blobs, and only the best-scoring ones are grown.
    hypotheses: list[tuple[float, list[tuple[int, int]]]] = []
    for b in marker_blobs:
        _, near = tree.query(centres[b], k=min(9, len(blobs)))
        near = [int(j) for j in np.atleast_1d(near) if j != b and not is_marker[j]]
        for j1 in near[:4]:
            for j2 in near:
                if j2 == j1:
                    continue
                A = _fit_model(xy[[marker, f1, f2]], centres[[b, j1, j2]])
                det = abs(np.linalg.det(A[:2, :2]))
                stretch = np.linalg.svd(A[:2, :2], compute_uv=False)
                # A plate tilted up to 70 deg foreshortens by 3; lattice shears stretch more.
                if det < 1e-9 or stretch[0] > 3.0 * stretch[1]:
                    continue
                d, _ = tree.query(_apply(A, xy[near_face]))
                landed = float(np.mean(d <= options.match_tolerance * pitch * np.sqrt(det) * 1.5))
                if landed >= 0.6:
                    hypotheses.append((landed, [(marker, int(b)), (f1, j1), (f2, j2)]))
    hypotheses.sort(key=lambda h: -h[0])
    top = hypotheses[0][0] if hypotheses else 0.0

    complete: list[_Match] = []
    grown: list[_Match] = []
    best: _Match | None = None
    other_side = False  # a complete match with the face the other way round was left out
    for landed, seeds in hypotheses:
        if landed < top - 1.0 / len(near_face) - 1e-9:
            break
        if any(all(m.assignment[k] == j for k, j in seeds) for m in grown):
            continue  # the same correspondence, already grown
        match = _grow(holes, pitch, centres, radii, tree, seeds, options)
        grown.append(match)
        side_known = options.face_toward_camera is not None and match.n_found >= 5
        if side_known and faces_camera(match.H, K) != options.face_toward_camera:
            other_side |= match.n_found == len(holes)
            continue
        if best is None or (match.n_found, -match.rms_px) > (best.n_found, -best.rms_px):
            best = match
        if match.n_found == len(holes) and not any(
            np.array_equal(match.assignment, c.assignment) for c in complete
        ):
            complete.append(match)
    if len(complete) > 1:
        mirrored = len(complete) == 2 and faces_camera(complete[0].H, K) != faces_camera(
            complete[1].H, K
        )
        hint = (
            "give face_toward_camera (whether the +z axis of the face points towards the "
            "camera): the pattern is symmetric about its marker, so the image fits it "
            "mirrored too"
            if mirrored and options.face_toward_camera is None
            else f"place {_hole_name(holes, marker)} off the pattern's symmetry axes, or "
            "check for clutter"
        )
        raise InputError(
            f"the marker is ambiguous: {len(complete)} different matches of the hole list "
            f"fit the image ({len(marker_blobs)} marker-sized holes); {hint}",
            field,
        )
    if complete:
        return complete[0]
    if other_side:
        said, seen = (
            ("towards", "away from") if options.face_toward_camera else ("away from", "towards")
        )
        raise InputError(
            f"the hole list fits the image only with the face's +z axis pointing {seen} the "
            f"camera, but face_toward_camera says {said} it: check which face this camera "
            "sees and the hole list's handedness",
            side_field or field,
        )
    if best is None:
        raise InputError(
            f"the hole pattern around {_hole_name(holes, marker)}, the marker, is not found "
            "in the image",
            field,
        )
    missing = np.flatnonzero(best.assignment < 0)
    names = ", ".join(_hole_name(holes, int(k)) for k in missing[:3])
    more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
    raise InputError(f"{names}{more} not found in the image (missing or occluded)", field)


# ------------------------------------------------------------------------------ public


def _detect_blobs(
    grey: NDArray[np.uint8], K: FloatArray, dist: FloatArray, options: HoleOptions
) -> list[_Blob]:
    return _measure_blobs(grey, _candidates(grey, options), K, dist, options)


def hole_centres_from_image(
    image: NDArray[np.uint8],
    K: FloatArray | Sequence[Sequence[float]],
    dist: FloatArray | Sequence[float] | None,
    holes_mm: FloatArray | Sequence[Sequence[float]],
    field: str = "image",
    options: HoleOptions | None = None,
    side_field: str | None = None,
) -> HoleDetection:
    """Find, measure and order the target's holes in one image.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3), uint8
        The capture (colour is taken as BGR).
    K : array_like, shape (3, 3)
        Camera matrix, pixels.
    dist : array_like, shape (5,) or None
        OpenCV ``[k1, k2, p1, p2, k3]``; None = no distortion.
    holes_mm : array_like, shape (M, 3)
        ``[x, y, diameter]`` of each hole in the face's frame, mm; exactly one hole larger
        than the others (the marker fixing the orientation).
    field : str
        Contract field named by errors (e.g. ``"flex.image"``).
    options : HoleOptions, optional
    side_field : str, optional
        Contract field of ``options.face_toward_camera`` (e.g.
        ``"flex.face_toward_camera"``), named when the holes fit only the other side;
        default ``field``.

    Returns
    -------
    HoleDetection

    Raises
    ------
    InputError
        Bad image, camera or hole list; a hole (named) missing, blurred or not elliptic;
        the marker not found or ambiguous (a pattern symmetric about its marker, with
        ``face_toward_camera`` not given); the holes fit only with the face the other way
        round than ``face_toward_camera`` says (``side_field``).
    """
    opts = options or HoleOptions()
    grey = _grey(image, field)
    Km, d = _camera(K, dist, field)
    holes, marker = _hole_list(holes_mm, field)
    blobs = _detect_blobs(grey, Km, d, opts)
    match = _match(holes, marker, blobs, Km, opts, field, side_field)
    chosen = [blobs[j] for j in match.assignment]

    typical_width = float(np.median([b.edge_width for b in chosen]))
    for k, blob in enumerate(chosen):
        limit = min(opts.max_edge_width_px, blob.radius, max(2.0 * typical_width, 2.0))
        if blob.edge_width > limit:
            raise InputError(
                f"{_hole_name(holes, k)} is blurred: edge width {blob.edge_width:.1f} px, "
                f"at most {limit:.1f} px (the least of {opts.max_edge_width_px:g} px, the "
                f"hole radius and 2 x the other holes' {typical_width:.1f} px)",
                field,
            )
        if blob.edge_rms > opts.max_edge_rms_px:
            raise InputError(
                f"{_hole_name(holes, k)}: its edge is not an ellipse (rms "
                f"{blob.edge_rms:.2f} px > {opts.max_edge_rms_px:g} px): occluded, damaged "
                "or dirty",
                field,
            )

    ellipse_centres = np.array([b.centre for b in chosen])
    corrected = ellipse_centres.copy()
    offsets = np.zeros_like(corrected)
    H = match.H
    for _ in range(3):
        H = _fit_model(holes[:, :2], corrected)
        offsets = eccentricities_px(H, holes[:, :2], holes[:, 2] / 2.0)
        corrected = ellipse_centres - offsets
    H = _fit_model(holes[:, :2], corrected)
    return HoleDetection(
        centres_px=_distort(Km, d, corrected),
        ellipses=tuple(b.ellipse for b in chosen),
        edge_rms_px=np.array([b.edge_rms for b in chosen]),
        edge_width_px=np.array([b.edge_width for b in chosen]),
        eccentricity_px=offsets,
        H_px_face=H,
        n_edge_points=np.array([b.n_points for b in chosen], dtype=np.int64),
        n_candidates=len(blobs),
        warnings=tuple(
            f"{_hole_name(holes, k)} is cut by the image border: measured on its visible "
            "arc, less precisely"
            for k, blob in enumerate(chosen)
            if blob.cut
        ),
    )


def dot_grid_holes_mm(
    rows: int,
    cols: int,
    pitch_mm: float,
    dot_diameter_mm: float,
    marker_diameter_mm: float,
    marker_rc: tuple[int, int] = (0, 0),
) -> FloatArray:
    """Hole list ``(rows * cols, 3)`` of a dot grid: row-major, ``x = col * pitch``,
    ``y = row * pitch`` (mm), the marker dot at ``marker_rc``."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    holes = np.column_stack(
        [c.ravel() * pitch_mm, r.ravel() * pitch_mm, np.full(rows * cols, dot_diameter_mm)]
    )
    holes[marker_rc[0] * cols + marker_rc[1], 2] = marker_diameter_mm
    return holes


def find_dot_grid(
    image: NDArray[np.uint8],
    rows: int,
    cols: int,
    pitch_mm: float,
    dot_diameter_mm: float,
    marker_diameter_mm: float,
    K: FloatArray | Sequence[Sequence[float]],
    dist: FloatArray | Sequence[float] | None = None,
    *,
    marker_rc: tuple[int, int] = (0, 0),
    face_toward_camera: bool | None = True,
    field: str = "image",
) -> HoleDetection:
    """Find and order a printed grid of dark dots with one big marker dot.

    The grid frame has ``x`` along the marker's row and ``y`` along its column (a sheet
    read with the marker bottom-left: x right, y up, so ``face_toward_camera=True``,
    which a square grid needs to tell x from y). ``centres_px`` is row-major:
    index ``row * cols + col``.
    """
    holes = dot_grid_holes_mm(rows, cols, pitch_mm, dot_diameter_mm, marker_diameter_mm, marker_rc)
    options = HoleOptions(face_toward_camera=face_toward_camera)
    return hole_centres_from_image(image, K, dist, holes, field=field, options=options)
