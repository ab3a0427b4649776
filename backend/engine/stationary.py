"""Stationary sensor global calibration from one target capture (section 3.2, Eq. 15-23).

The robot holds a two-sided planar hole target in front of the flexible sensor (front
face) and a stationary sensor (back face). Each camera's pose of its face comes from the
hole centres it sees:

1. undistort the hole centres with the camera's lens model (the paper's pinhole model,
   Eq. 15, assumes ideal pixels);
2. homography ``H = A [r1 r2 t]`` from the face plane to the image by normalised DLT
   (Eq. 17-18, :mod:`backend.engine.homography`);
3. extrinsics by Eq. 19: ``r1 = g A^-1 h1``, ``r2 = g A^-1 h2``, ``r3 = r1 x r2``,
   ``t = g A^-1 h3``, with ``g = +-1 / |A^-1 h1|`` signed so that ``t_z > 0`` (the target
   is in front of the camera), then ``[r1 r2 r3]`` projected onto SO(3);
4. Levenberg-Marquardt on the reprojection error of the raw (distorted) hole centres
   (OpenCV's ``solvePnPRefineLM``);
5. the planar two-fold ambiguity checked: the second pose that a plane seen from afar
   admits (mirrored tilt about the line of sight, from OpenCV's IPPE) is refined too and
   must fit clearly worse, else the answer warns.

Eq. 23 then chains the two views through the robot:
``T_base_sensor = T_base_flange T_flange_flex T_flex_front (T_sensor_back T_back_front)^-1``.

``method="paper"`` stops after step 3 on the pixels as given (Eq. 15-19 exactly).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from backend.engine.errors import InputError
from backend.engine.frames import (
    FloatArray,
    invert,
    orthonormalize,
    rotation_between_deg,
    transform_from_rt,
)
from backend.engine.homography import homography_from_points

METHODS = ("default", "paper")

#: The alternative planar pose must fit this much worse (RMS ratio and margin, px) or the
#: pose is reported as ambiguous.
AMBIGUITY_RATIO = 2.0
AMBIGUITY_MARGIN_PX = 0.1
#: Above this reprojection RMS the hole centres do not fit the target.
BAD_FIT_PX = 2.0
REFINE_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-15)


@dataclass(frozen=True)
class TargetPose:
    """A camera's pose of a target face from its hole centres.

    Attributes
    ----------
    T_cam_face : ndarray, shape (4, 4)
        Face frame into camera frame, mm.
    rms_px : float
        Reprojection RMS of the hole centres (raw image), px.
    alternative_rms_px : float
        RMS of the refined second planar pose (``inf`` when none exists).
    warnings : tuple of str
    """

    T_cam_face: FloatArray
    rms_px: float
    alternative_rms_px: float
    warnings: tuple[str, ...]


@dataclass(frozen=True)
class StationaryResult:
    """A stationary sensor's global calibration (Eq. 23).

    Attributes
    ----------
    T_base_sensor : ndarray, shape (4, 4)
    T_flex_front : ndarray, shape (4, 4)
        The target's front face in the flexible sensor's frame.
    T_sensor_back : ndarray, shape (4, 4)
        The target's back face in the stationary sensor's frame.
    reprojection_rms_px : dict
        ``{"flex": r, "stationary": r}``, px.
    warnings : tuple of str
    """

    T_base_sensor: FloatArray
    T_flex_front: FloatArray
    T_sensor_back: FloatArray
    reprojection_rms_px: dict[str, float]
    warnings: tuple[str, ...]


def check_camera(
    K: FloatArray, dist: FloatArray | None, field: str
) -> tuple[FloatArray, FloatArray]:
    """``K`` (3, 3) and ``dist`` (5,) as OpenCV needs them, or an :class:`InputError`."""
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InputError("K must be a finite 3x3 matrix", f"{field}.K")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise InputError(
            "K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0", f"{field}.K"
        )
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=float).reshape(-1)
    if d.shape not in ((4,), (5,)) or not np.all(np.isfinite(d)):
        raise InputError("dist must be [k1, k2, p1, p2, k3] (finite)", f"{field}.dist")
    return K, np.concatenate([d, np.zeros(5 - len(d))])


def rotation_from_opencv(rvec: FloatArray) -> FloatArray:
    """Rotation (3, 3) from an OpenCV rotation vector (radians)."""
    return np.asarray(cv2.Rodrigues(np.asarray(rvec, dtype=float))[0], dtype=float)


def extrinsics_from_homography(H: FloatArray, K: FloatArray) -> FloatArray:
    """``T_cam_face`` from ``H = A [r1 r2 t]`` and known intrinsics (Eq. 19).

    ``g = 1 / |A^-1 h1|`` with the sign that puts the target in front (``t_z > 0``); the
    scale is the mean of ``|A^-1 h1|`` and ``|A^-1 h2|``, equal for exact data; ``[r1 r2 r3]``
    is then projected onto SO(3), since with noise it is only close to a rotation.
    """
    B = np.linalg.solve(K, H)
    gamma = 2.0 / (np.linalg.norm(B[:, 0]) + np.linalg.norm(B[:, 1]))
    if B[2, 2] * gamma < 0:
        gamma = -gamma
    r1, r2, t = gamma * B[:, 0], gamma * B[:, 1], gamma * B[:, 2]
    R = orthonormalize(np.column_stack([r1, r2, np.cross(r1, r2)]))
    return transform_from_rt(R, t)


def project_holes(
    T_cam_face: FloatArray, holes_xy: FloatArray, K: FloatArray, dist: FloatArray
) -> FloatArray:
    """Raw (distorted) pixels (M, 2) of face points (M, 2) seen from ``T_cam_face``."""
    pts = np.column_stack([holes_xy, np.zeros(len(holes_xy))])
    rvec = cv2.Rodrigues(T_cam_face[:3, :3])[0]
    px, _ = cv2.projectPoints(pts, rvec, T_cam_face[:3, 3].copy(), K, dist)
    return np.asarray(px.reshape(-1, 2), dtype=float)


def _rms(T_cam_face, holes_xy, px, K, dist) -> float:
    error = project_holes(T_cam_face, holes_xy, K, dist) - px
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def refine_pose(
    T_cam_face: FloatArray, holes_xy: FloatArray, px: FloatArray, K: FloatArray, dist: FloatArray
) -> FloatArray:
    """Levenberg-Marquardt on the reprojection error of the raw (distorted) pixels, from
    ``T_cam_face``: OpenCV's ``solvePnPRefineLM`` (analytic Jacobian, C++), with the
    stopping tolerance tightened so exact data come back to machine precision."""
    pts = np.column_stack([holes_xy, np.zeros(len(holes_xy))])
    rvec = np.asarray(cv2.Rodrigues(T_cam_face[:3, :3])[0], dtype=float)
    tvec = T_cam_face[:3, 3].reshape(3, 1).copy()
    r_out, t_out = cv2.solvePnPRefineLM(pts, px, K, dist, rvec, tvec, REFINE_CRITERIA)
    return transform_from_rt(
        rotation_from_opencv(np.asarray(r_out, dtype=float)), np.asarray(t_out, dtype=float).ravel()
    )


def _check_points(holes_mm, px, field: str, holes_field: str) -> tuple[FloatArray, FloatArray]:
    holes = np.asarray(holes_mm, dtype=float)
    if holes.ndim != 2 or holes.shape[1] != 3 or not np.all(np.isfinite(holes)):
        raise InputError("holes must be finite [x, y, diameter] rows", holes_field)
    pts = np.asarray(px, dtype=float)
    if pts.shape != (len(holes), 2):
        raise InputError(f"need one [u, v] per hole ({len(holes)}), got shape {pts.shape}", field)
    if not np.all(np.isfinite(pts)):
        raise InputError("NaN or infinite hole centre", field)
    return holes[:, :2], pts


def target_pose(
    holes_mm: FloatArray,
    px: FloatArray,
    K: FloatArray,
    dist: FloatArray | None,
    method: str = "default",
    field: str = "hole_centres_px",
    holes_field: str = "holes_mm",
) -> TargetPose:
    """A camera's pose of a target face from its hole centres (steps 1-5 above).

    Parameters
    ----------
    holes_mm : ndarray, shape (M, 3)
        ``[x, y, diameter]`` per hole in the face's frame (the face is z = 0), mm.
    px : ndarray, shape (M, 2)
        Hole centres in the raw image, in hole-list order, px.
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (5,) or None
        OpenCV ``[k1, k2, p1, p2, k3]``.
    method : {"default", "paper"}
    """
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; use one of {list(METHODS)}", "method")
    K, dist = check_camera(K, dist, field.rsplit(".", 1)[0] if "." in field else "camera")
    holes_xy, pts = _check_points(holes_mm, px, field, holes_field)
    warnings: list[str] = []
    if method == "paper":
        T = extrinsics_from_homography(homography_from_points(holes_xy, pts, field), K)
        return TargetPose(T, _rms(T, holes_xy, pts, K, dist), np.inf, ())
    ideal = np.asarray(cv2.undistortPoints(pts.reshape(-1, 1, 2), K, dist, P=K), dtype=float)
    ideal = ideal.reshape(-1, 2)
    T0 = extrinsics_from_homography(homography_from_points(holes_xy, ideal, field), K)
    T = refine_pose(T0, holes_xy, pts, K, dist)
    rms = _rms(T, holes_xy, pts, K, dist)
    alternative = _alternative_pose(T, holes_xy, pts, K, dist)
    alt_rms = np.inf
    if alternative is not None:
        alt_rms = _rms(alternative, holes_xy, pts, K, dist)
        if alt_rms < rms:
            T, rms, alt_rms = alternative, alt_rms, rms
        if alt_rms <= AMBIGUITY_RATIO * rms + AMBIGUITY_MARGIN_PX:
            warnings.append(
                f"{field}: planar pose ambiguity: a second pose tilted the other way fits "
                f"almost as well ({alt_rms:.3g} px against {rms:.3g} px); view the target "
                "more obliquely or from closer"
            )
    if T[2, 3] <= 0:
        raise InputError("the target comes out behind the camera: check K and the holes", field)
    if rms > BAD_FIT_PX:
        warnings.append(
            f"{field}: hole centres fit the target poorly ({rms:.3g} px RMS): check the hole "
            "order and the intrinsics"
        )
    return TargetPose(T, rms, float(alt_rms), tuple(warnings))


def _alternative_pose(T, holes_xy, pts, K, dist) -> FloatArray | None:
    """The other planar pose (IPPE's second solution), refined; ``None`` if it is ours."""
    obj = np.column_stack([holes_xy, np.zeros(len(holes_xy))]).astype(np.float64)
    ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        obj, pts.astype(np.float64), K, dist, flags=cv2.SOLVEPNP_IPPE
    )
    if not ok:
        return None
    candidates = [
        transform_from_rt(
            rotation_from_opencv(np.asarray(r, dtype=float)), np.asarray(tv, dtype=float).ravel()
        )
        for r, tv in zip(rvecs, tvecs, strict=True)
    ]
    far = max(candidates, key=lambda C: rotation_between_deg(C[:3, :3], T[:3, :3]))
    if rotation_between_deg(far[:3, :3], T[:3, :3]) < 1e-3:
        return None
    refined = refine_pose(far, holes_xy, pts, K, dist)
    if rotation_between_deg(refined[:3, :3], T[:3, :3]) < 1e-3 or refined[2, 3] <= 0:
        return None
    return refined


def target_pose_from_image_points(
    holes_mm: FloatArray, px: FloatArray, K: FloatArray, dist: FloatArray | None
) -> tuple[FloatArray, float]:
    """``(T_cam_target, rms_px)`` of a face from its hole centres (default method)."""
    pose = target_pose(holes_mm, px, K, dist)
    return pose.T_cam_face, pose.rms_px


def solve_stationary(
    T_base_flange: FloatArray,
    T_flange_flex: FloatArray,
    holes_front_mm: FloatArray,
    holes_back_mm: FloatArray,
    T_front_back: FloatArray,
    K_flex: FloatArray,
    dist_flex: FloatArray | None,
    px_flex: FloatArray,
    K_stat: FloatArray,
    dist_stat: FloatArray | None,
    px_stat: FloatArray,
    method: str = "default",
) -> StationaryResult:
    """``T_base_sensor`` of a stationary sensor by Eq. 23.

    Parameters
    ----------
    T_base_flange : ndarray, shape (4, 4)
        The flange pose while both images are taken, mm.
    T_flange_flex : ndarray, shape (4, 4)
        The flexible sensor's hand-eye (section 3.1).
    holes_front_mm, holes_back_mm : ndarray, shape (M, 3)
        The same through-holes, ``[x, y, diameter]`` in each face's own frame.
    T_front_back : ndarray, shape (4, 4)
        Back face into front face (pre-calibrated on a CMM).
    K_flex, K_stat : ndarray, shape (3, 3)
    dist_flex, dist_stat : ndarray, shape (5,) or None
    px_flex, px_stat : ndarray, shape (M, 2)
        Raw-image hole centres seen by the flexible (front) and stationary (back) camera.
    method : {"default", "paper"}
    """
    front = np.asarray(holes_front_mm, dtype=float)
    back = np.asarray(holes_back_mm, dtype=float)
    if front.shape != back.shape:
        raise InputError(
            f"holes_back_mm must list the same holes as holes_front_mm ({front.shape} vs "
            f"{back.shape})",
            "target.holes_back_mm",
        )
    try:
        flex = target_pose(
            front,
            px_flex,
            K_flex,
            dist_flex,
            method,
            "flex.hole_centres_px",
            "target.holes_front_mm",
        )
        stat = target_pose(
            back,
            px_stat,
            K_stat,
            dist_stat,
            method,
            "stationary.hole_centres_px",
            "target.holes_back_mm",
        )
    except (np.linalg.LinAlgError, cv2.error) as exc:
        raise InputError(f"the hole centres are numerically degenerate ({exc})", "target") from exc
    T_back_front = invert(T_front_back)
    T_base_sensor = (
        T_base_flange @ T_flange_flex @ flex.T_cam_face @ invert(stat.T_cam_face @ T_back_front)
    )
    return StationaryResult(
        T_base_sensor=T_base_sensor,
        T_flex_front=flex.T_cam_face,
        T_sensor_back=stat.T_cam_face,
        reprojection_rms_px={"flex": flex.rms_px, "stationary": stat.rms_px},
        warnings=flex.warnings + stat.warnings,
    )
