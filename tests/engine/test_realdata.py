"""Real pixels: the 15 photographs of a printed 10 x 10 dot grid among clutter.

``<repo>/../shared/realdata/circlegrid-10x10/`` (its SOURCE.md and LICENSE there): dark
dots 12.7 mm across at 25.4 mm pitch, one 25.4 mm dot at the origin (bottom-left; +x along
the bottom row, +y up the page), calibrated intrinsics, no distortion model. There is no
ground truth for the centres, so the checks are those SOURCE.md suggests: the grid is
found and ordered by its big dot in every image, the centres are those of a plane seen in
perspective (homography residual) at least as well as OpenCV's ``findCirclesGrid`` finds
them on the same image, no clutter blob is taken for a dot, and the pose puts the print
facing the camera. The same photographs through the solver contract's ``stationary``
command (``image`` named relative to the data folder, as ``hvi solve stationary`` reads
it): refused as ambiguous without ``face_toward_camera`` (a square grid with its big dot
at a corner is symmetric about its diagonal), solved with it, no worse than OpenCV.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.engine.contract import solve
from backend.engine.errors import InputError
from backend.engine.frames import as_nested_list, transform_from_rt
from backend.engine.holes import HoleDetection, dot_grid_holes_mm, find_dot_grid

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "realdata" / "circlegrid-10x10"
pytestmark = pytest.mark.skipif(
    not (DATA / "images").is_dir(), reason=f"real photographs not found at {DATA}"
)

ROWS = COLS = 10
PITCH, DOT, BIG = 25.4, 12.7, 25.4
HOLES = dot_grid_holes_mm(ROWS, COLS, PITCH, DOT, BIG)


def _intrinsics() -> np.ndarray:
    values: dict[str, float] = {}
    for line in (DATA / "rct_camera_intr_calibrated.yaml").read_text().splitlines():
        key, _, rest = line.partition(":")
        if key.strip() in ("fx", "fy", "cx", "cy"):
            values[key.strip()] = float(rest.split("#")[0])
    return np.array(
        [[values["fx"], 0.0, values["cx"]], [0.0, values["fy"], values["cy"]], [0.0, 0.0, 1.0]]
    )


K = _intrinsics() if (DATA / "images").is_dir() else np.eye(3)


def _homography_rms(uv: np.ndarray) -> tuple[float, float]:
    """RMS and largest residual (px) of the least-squares homography grid -> image."""
    H, _ = cv2.findHomography(HOLES[:, :2], uv, 0)
    q = np.column_stack([HOLES[:, :2], np.ones(len(HOLES))]) @ H.T
    r = np.linalg.norm(q[:, :2] / q[:, 2:] - uv, axis=1)
    return float(np.sqrt(np.mean(r**2))), float(r.max())


def _opencv(grey: np.ndarray) -> np.ndarray | None:
    found, centres = cv2.findCirclesGrid(grey, (COLS, ROWS), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    return centres.reshape(-1, 2) if found else None


@pytest.fixture(scope="module")
def detections() -> dict[int, tuple[HoleDetection, np.ndarray | None]]:
    """Per image: our detection and OpenCV's findCirclesGrid centres on the same pixels."""
    out = {}
    for i in range(15):
        image = np.asarray(
            cv2.imread(str(DATA / "images" / f"{i}.png"), cv2.IMREAD_COLOR), np.uint8
        )
        assert image.ndim == 3, f"cannot read image {i}"
        det = find_dot_grid(image, ROWS, COLS, PITCH, DOT, BIG, K)
        out[i] = (det, _opencv(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)))
    return out


def test_grid_found_in_every_image_and_ordered_by_its_big_dot(detections) -> None:
    for i, (det, theirs) in detections.items():
        radii = np.array([e.mean_radius_px for e in det.ellipses])
        assert det.centres_px.shape == (100, 2)
        # Index 0 is the big dot: twice the neighbours' diameter.
        assert radii[0] / np.median(radii[1:]) == pytest.approx(2.0, rel=0.3), i
        assert np.all(radii[1:] / np.median(radii[1:]) < 1.4), i
        assert theirs is not None, i
        nearest = np.linalg.norm(det.centres_px[:, None] - theirs[None], axis=2)
        # Every dot found is one of OpenCV's dots (no clutter blob), each used once.
        assert nearest.min(axis=1).max() < 0.5, i
        assert len(set(nearest.argmin(axis=1).tolist())) == 100, i


def test_homography_residual_no_worse_than_opencv(detections) -> None:
    for i, (det, theirs) in detections.items():
        assert theirs is not None
        matched = theirs[np.linalg.norm(det.centres_px[:, None] - theirs[None], axis=2).argmin(1)]
        ours_rms, ours_max = _homography_rms(det.centres_px)
        theirs_rms, _ = _homography_rms(matched)
        assert ours_rms <= theirs_rms, f"image {i}: {ours_rms:.4f} px vs OpenCV {theirs_rms:.4f}"
        assert ours_max < 4.0, i  # a wrong dot would stand out by a pitch (>= 12 px)


def test_pose_has_the_print_facing_the_camera(detections) -> None:
    # With the grid ordered as printed (x along the big dot's row, y up the page), the
    # sheet's +z axis, out of the print, must point back at the camera.
    obj = np.column_stack([HOLES[:, :2], np.zeros(len(HOLES))])
    for i, (det, _) in detections.items():
        ok, rvec, tvec = cv2.solvePnP(obj, det.centres_px, K, None)
        assert ok, i
        R, _ = cv2.Rodrigues(rvec)
        assert R[2, 2] < 0 and float(tvec[2, 0]) > 0, i
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
        assert np.sqrt(np.mean((proj.reshape(-1, 2) - det.centres_px) ** 2)) < 1.0, i


# --------------------------------------------------------------- through the contract

#: Index of each dot's mirror about the grid's diagonal (row <-> column).
TRANSPOSED = np.array([(k % COLS) * COLS + k // COLS for k in range(ROWS * COLS)])


def _flange_pose(i: int) -> np.ndarray:
    """``poses/i.yaml``: robot base to wrist, metres and quaternion (x, y, z, w), in mm."""
    values = {}
    for line in (DATA / "poses" / f"{i}.yaml").read_text().splitlines():
        key, _, rest = line.partition(":")
        values[key.strip()] = float(rest)
    q = [values["qx"], values["qy"], values["qz"], values["qw"]]
    t = [1000.0 * values[k] for k in ("x", "y", "z")]
    return transform_from_rt(Rotation.from_quat(q).as_matrix(), t)


def _stationary_body(i: int, centres_px: np.ndarray, facing: bool | None) -> dict:
    """Photograph ``i`` as the flexible camera's image of the front face (its side
    ``facing``); the stationary camera sees the same face from the same place (the centres
    given, seen from the same side), so Eq. 23 must give back the flange pose."""
    flex = {"K": K.tolist(), "image": f"images/{i}.png"}
    if facing is not None:
        flex["face_toward_camera"] = facing
    return {
        "T_base_flange": as_nested_list(_flange_pose(i)),
        "T_flange_flex": as_nested_list(np.eye(4)),
        "target": {
            "holes_front_mm": HOLES.tolist(),
            "holes_back_mm": HOLES.tolist(),
            "T_front_back": as_nested_list(np.eye(4)),
        },
        "flex": flex,
        "stationary": {
            "K": K.tolist(),
            "hole_centres_px": centres_px.tolist(),
            "face_toward_camera": True if facing is None else facing,
        },
    }


@pytest.mark.parametrize("i", [0, 7, 14])
def test_contract_refuses_the_photographs_as_ambiguous_without_the_face_side(
    detections, i: int
) -> None:
    body = _stationary_body(i, detections[i][0].centres_px, None)
    with pytest.raises(InputError, match=r"ambiguous.*give face_toward_camera") as err:
        solve("stationary", body, DATA)
    assert err.value.field == "flex.image"


def test_contract_solves_every_photograph_no_worse_than_opencv(detections) -> None:
    for i, (det, theirs) in detections.items():
        answer = solve("stationary", _stationary_body(i, det.centres_px, True), DATA)
        found = np.array(answer["hole_centres_px"]["flex"])
        assert theirs is not None
        nearest = np.linalg.norm(found[:, None] - theirs[None], axis=2)
        assert nearest.min(axis=1).max() < 0.5, i
        assert len(set(nearest.argmin(axis=1).tolist())) == 100, i  # OpenCV's dots, once each
        ours_rms, ours_max = _homography_rms(found)
        theirs_rms, _ = _homography_rms(theirs[nearest.argmin(axis=1)])
        assert ours_rms <= theirs_rms, f"image {i}: {ours_rms:.4f} px vs OpenCV {theirs_rms:.4f}"
        assert ours_max < 4.0, i
        assert answer["reprojection_rms_px"]["flex"] < 1.0, i
        np.testing.assert_allclose(answer["T_base_sensor"], _flange_pose(i), atol=1e-6)
        assert answer["warnings"] == list(det.warnings), i  # image 2's big dot: cut by the border


def test_contract_told_the_print_faces_away_takes_the_mirrored_grid(detections) -> None:
    det = detections[0][0]
    answer = solve("stationary", _stationary_body(0, det.centres_px[TRANSPOSED], False), DATA)
    np.testing.assert_allclose(answer["hole_centres_px"]["flex"], det.centres_px[TRANSPOSED])
    T_flex_front = np.array(answer["T_flex_front"])
    assert T_flex_front[:3, 2] @ T_flex_front[:3, 3] > 0  # the grid's +z away from the camera
