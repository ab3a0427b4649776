"""Raw sensor inputs through the contract: stripes for ``flexible``, images for ``stationary``.

Both scenes are rendered with exact truth (``backend.sim.render``); the answers must give
back the hand-eye, the stationary sensor's pose and the hole centres found.
"""

from __future__ import annotations

import base64
import copy
import functools
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import (
    as_nested_list,
    invert,
    rot_x,
    rot_y,
    rot_z,
    rotation_between_deg,
    transform_from_rt,
)
from backend.sim.render import laser_stripe_on_sphere, render_target_image, true_hole_centres_px

contract = pytest.importorskip("backend.engine.contract")

R_SPHERE = 12.7
K_LASER = np.array([[1200.0, 0.0, 640.0], [0.0, 1200.0, 512.0], [0.0, 0.0, 1.0]])
PLANE_XZ = (np.array([0.0, 1.0, 0.0]), 0.0)  # the sensor's origin lies in its laser plane
T_FLANGE_SENSOR = transform_from_rt(rot_y(40.0) @ rot_x(-5.0), [-46.0, -4.5, 413.0])
SPHERE_BASE = np.array([1200.0, 300.0, 250.0])


def _scans(seed: int = 0) -> tuple[list[dict], np.ndarray]:
    """4 translation and 6 rotation scans; each stripe cuts the sphere 6 mm from its centre."""
    rng = np.random.default_rng(seed)
    scans, truth = [], []
    R_fixed = rot_z(10.0) @ rot_x(170.0)
    orientations = [R_fixed] * 4 + [
        R_fixed @ rot_x(a) @ rot_y(b) @ rot_z(c)
        for a, b, c in [
            (15, 0, 5),
            (-12, 10, 0),
            (0, -18, 10),
            (10, 12, -15),
            (-8, -10, 20),
            (5, 20, -8),
        ]
    ]
    for k, R_base_sensor in enumerate(orientations):
        c_sensor = np.array(
            [rng.uniform(-4, 4), 6.0 + rng.uniform(-1, 1), 150 + rng.uniform(-8, 8)]
        )
        T_base_sensor = transform_from_rt(R_base_sensor, SPHERE_BASE - R_base_sensor @ c_sensor)
        T_base_flange = T_base_sensor @ invert(T_FLANGE_SENSOR)
        profile = laser_stripe_on_sphere(
            c_sensor, R_SPHERE, PLANE_XZ, K_LASER, (1280, 1024), 300, 0.01, 0.01, seed * 100 + k
        )
        scans.append(
            {
                "T_base_flange": as_nested_list(T_base_flange),
                "motion": "translation" if k < 4 else "rotation",
                "profile_mm": [None if np.isnan(p[0]) else [float(v) for v in p] for p in profile],
            }
        )
        truth.append(c_sensor)
    return scans, np.array(truth)


def _check_flexible(answer: dict, truth: np.ndarray) -> None:
    json.dumps(answer, allow_nan=False)
    np.testing.assert_allclose(answer["centres_sensor_mm"], truth, atol=0.02)
    T = np.array(answer["T_flange_sensor"])
    assert np.linalg.norm(T[:3, 3] - T_FLANGE_SENSOR[:3, 3]) < 0.1
    assert rotation_between_deg(T[:3, :3], T_FLANGE_SENSOR[:3, :3]) < 0.05
    np.testing.assert_allclose(answer["sphere_centre_base_mm"], SPHERE_BASE, atol=0.1)
    assert answer["residual_rms_mm"] < 0.05


def test_flexible_from_stripes_with_centre_side() -> None:
    scans, truth = _scans()
    answer = contract.solve(
        "flexible", {"sphere_radius_mm": R_SPHERE, "centre_side": [0, 1, 0], "scans": scans}
    )
    _check_flexible(answer, truth)


def test_flexible_from_stripes_finds_the_side_the_scans_agree_on() -> None:
    scans, truth = _scans(seed=1)
    answer = contract.solve("flexible", {"sphere_radius_mm": R_SPHERE, "scans": scans})
    _check_flexible(answer, truth)
    np.testing.assert_allclose(answer["centre_side"], [0.0, 1.0, 0.0], atol=1e-6)


def test_flexible_bad_stripe_names_its_scan() -> None:
    scans, _ = _scans(seed=2)
    rows = scans[2]["profile_mm"]
    seen = [k for k, row in enumerate(rows) if row is not None]
    scans[2]["profile_mm"] = [rows[k] for k in seen[:20]]  # a sliver of the arc
    body = {"sphere_radius_mm": R_SPHERE, "scans": scans}
    # The paper's method refuses the set, naming the stripe ...
    with pytest.raises(InputError, match="arc too short") as err:
        contract.solve("flexible", {**body, "method": "paper"})
    assert err.value.field == "scans[2].profile_mm"
    # ... the default leaves that scan out, saying why (issue 17).
    answer = contract.solve("flexible", body)
    used = answer["scans_used"][2]
    assert not used["used"] and used["reason"].startswith("arc too short")
    assert any(w.startswith("scan 2 left out: arc too short") for w in answer["warnings"])


# ------------------------------------------------------------------------- stationary

K_CAM = np.array([[900.0, 0.0, 239.5], [0.0, 900.0, 179.5], [0.0, 0.0, 1.0]])
SIZE = (480, 360)
HOLES_FRONT = np.array([[x * 10.0, y * 10.0, 4.0] for y in range(5) for x in range(7)])
HOLES_FRONT[0, 2] = 6.0
HOLES_BACK = HOLES_FRONT * [-1.0, 1.0, 1.0]  # the back face's frame: x mirrored, +z out of it
OUTLINE_FRONT = np.array([[-8.0, -8.0], [68.0, -8.0], [68.0, 48.0], [-8.0, 48.0]])
T_FRONT_BACK = transform_from_rt(rot_y(180.0), [0.0, 0.0, -5.0])  # a 5 mm plate
DIST_STAT = np.array([-0.15, 0.05, 0.0, 0.0, 0.0])


def _facing(middle_xy, rx: float, ry: float, z: float) -> np.ndarray:
    """Pose of a face in a camera that it faces (+z towards the camera)."""
    R = rot_x(180.0 + rx) @ rot_y(ry)
    return transform_from_rt(R, -R @ [middle_xy[0], middle_xy[1], 0.0] + [0.0, 0.0, z])


@functools.cache
def _rendered_scene():
    T_base_flange = transform_from_rt(rot_z(30.0) @ rot_x(175.0), [900.0, -200.0, 700.0])
    T_flange_flex = T_FLANGE_SENSOR
    T_flex_front = _facing((30.0, 20.0), 6.0, -4.0, 250.0)
    T_sensor_back = _facing((-30.0, 20.0), -5.0, 7.0, 260.0)
    T_base_sensor = (
        T_base_flange @ T_flange_flex @ T_flex_front @ T_FRONT_BACK @ invert(T_sensor_back)
    )
    flex = render_target_image(
        K_CAM, None, T_flex_front, HOLES_FRONT, SIZE, OUTLINE_FRONT, 1, blur_px=0.7, noise_sigma=1.0
    )
    stat = render_target_image(
        K_CAM,
        DIST_STAT,
        T_sensor_back,
        HOLES_BACK,
        SIZE,
        OUTLINE_FRONT * [-1.0, 1.0],
        2,
        blur_px=0.7,
        noise_sigma=1.0,
        vignetting=0.3,
    )
    truth_px = {
        "flex": true_hole_centres_px(K_CAM, None, T_flex_front, HOLES_FRONT),
        "stationary": true_hole_centres_px(K_CAM, DIST_STAT, T_sensor_back, HOLES_BACK),
    }
    body = {
        "T_base_flange": as_nested_list(T_base_flange),
        "T_flange_flex": as_nested_list(T_flange_flex),
        "target": {
            "holes_front_mm": HOLES_FRONT.tolist(),
            "holes_back_mm": HOLES_BACK.tolist(),
            "T_front_back": as_nested_list(T_FRONT_BACK),
        },
        "flex": {"K": K_CAM.tolist(), "dist": [0.0] * 5},
        "stationary": {"K": K_CAM.tolist(), "dist": DIST_STAT.tolist()},
    }
    return body, flex, stat, T_base_sensor, truth_px


def _stationary_scene():
    """A fresh copy of the (rendered once) scene: body, images, truth."""
    return copy.deepcopy(_rendered_scene())


def _check_stationary(answer: dict, T_base_sensor: np.ndarray, truth_px: dict) -> None:
    json.dumps(answer, allow_nan=False)
    for name in ("flex", "stationary"):
        found = np.array(answer["hole_centres_px"][name])
        assert np.linalg.norm(found - truth_px[name], axis=1).max() < 0.05, name
    T = np.array(answer["T_base_sensor"])
    assert np.linalg.norm(T[:3, 3] - T_base_sensor[:3, 3]) < 0.2
    assert rotation_between_deg(T[:3, :3], T_base_sensor[:3, :3]) < 0.05
    assert answer["reprojection_rms_px"]["flex"] < 0.05
    assert answer["reprojection_rms_px"]["stationary"] < 0.05


def test_stationary_from_image_files(tmp_path: Path) -> None:
    body, flex, stat, T_base_sensor, truth_px = _stationary_scene()
    cv2.imwrite(str(tmp_path / "flex.png"), flex)
    cv2.imwrite(str(tmp_path / "stationary.png"), stat)
    body["flex"]["image"] = "flex.png"
    body["stationary"]["image"] = "stationary.png"
    _check_stationary(contract.solve("stationary", body, tmp_path), T_base_sensor, truth_px)


def test_stationary_from_base64_and_centres_mixed() -> None:
    body, flex, _, T_base_sensor, truth_px = _stationary_scene()
    ok, png = cv2.imencode(".png", flex)
    assert ok
    body["flex"]["image_base64"] = base64.b64encode(png.tobytes()).decode()
    body["stationary"]["hole_centres_px"] = truth_px["stationary"].tolist()
    _check_stationary(contract.solve("stationary", body, None), T_base_sensor, truth_px)


def test_stationary_missing_hole_is_named(tmp_path: Path) -> None:
    body, flex, _, _, _ = _stationary_scene()
    T_sensor_back = _facing((-30.0, 20.0), -5.0, 7.0, 260.0)
    stat = render_target_image(
        K_CAM,
        DIST_STAT,
        T_sensor_back,
        np.delete(HOLES_BACK, 20, axis=0),
        SIZE,
        OUTLINE_FRONT * [-1.0, 1.0],
        2,
        noise_sigma=1.0,
    )
    cv2.imwrite(str(tmp_path / "flex.png"), flex)
    cv2.imwrite(str(tmp_path / "stationary.png"), stat)
    body["flex"]["image"] = "flex.png"
    body["stationary"]["image"] = "stationary.png"
    with pytest.raises(InputError, match=r"hole 20 \(x=-60, y=20 mm\) not found") as err:
        contract.solve("stationary", body, tmp_path)
    assert err.value.field == "stationary.image"


# ------------------------------------------------ a pattern symmetric about its marker

# A square 6 x 6 grid with its big hole at a corner: mirrored about the grid's diagonal it
# is itself, so each image fits it two ways, one per side of the face.
SQUARE = np.array([[x * 10.0, y * 10.0, 4.0] for y in range(6) for x in range(6)])
SQUARE[0, 2] = 8.0
SQUARE_OUTLINE = np.array([[-9.0, -9.0], [59.0, -9.0], [59.0, 59.0], [-9.0, 59.0]])
#: The back face's frame is the front's, 5 mm behind it: its +z axis points into the plate,
#: away from the stationary camera that looks at the back face.
T_FRONT_BACK_SAME_WAY = transform_from_rt(np.eye(3), [0.0, 0.0, -5.0])
#: Index of each hole's mirror about the grid's diagonal (x <-> y).
TRANSPOSED = np.array([(k % 6) * 6 + k // 6 for k in range(36)])


@functools.cache
def _square_scene():
    T_base_flange = transform_from_rt(rot_z(-20.0) @ rot_x(178.0), [850.0, 150.0, 720.0])
    T_flex_front = _facing((25.0, 25.0), 7.0, -5.0, 250.0) @ transform_from_rt(
        rot_z(15.0), [0.0, 0.0, 0.0]
    )
    # Seen from behind: the face's +z axis runs along the line of sight.
    R_back = rot_x(-6.0) @ rot_y(8.0) @ rot_z(-25.0)
    T_sensor_back = transform_from_rt(R_back, -R_back @ [25.0, 25.0, 0.0] + [0.0, 0.0, 265.0])
    T_base_sensor = (
        T_base_flange
        @ T_FLANGE_SENSOR
        @ T_flex_front
        @ T_FRONT_BACK_SAME_WAY
        @ invert(T_sensor_back)
    )
    images = {
        "flex": render_target_image(
            K_CAM, None, T_flex_front, SQUARE, SIZE, SQUARE_OUTLINE, 3, blur_px=0.7, noise_sigma=1.0
        ),
        "stationary": render_target_image(
            K_CAM, DIST_STAT, T_sensor_back, SQUARE, SIZE, SQUARE_OUTLINE, 4, noise_sigma=1.0
        ),
    }
    truth_px = {
        "flex": true_hole_centres_px(K_CAM, None, T_flex_front, SQUARE),
        "stationary": true_hole_centres_px(K_CAM, DIST_STAT, T_sensor_back, SQUARE),
    }
    body = {
        "T_base_flange": as_nested_list(T_base_flange),
        "T_flange_flex": as_nested_list(T_FLANGE_SENSOR),
        "target": {
            "holes_front_mm": SQUARE.tolist(),
            "holes_back_mm": SQUARE.tolist(),
            "T_front_back": as_nested_list(T_FRONT_BACK_SAME_WAY),
        },
        "flex": {"K": K_CAM.tolist(), "dist": [0.0] * 5},
        "stationary": {"K": K_CAM.tolist(), "dist": DIST_STAT.tolist()},
    }
    for name, image in images.items():
        ok, png = cv2.imencode(".png", image)
        assert ok
        body[name]["image_base64"] = base64.b64encode(png.tobytes()).decode()
    return body, T_base_sensor, truth_px


def test_symmetric_pattern_is_ambiguous_without_the_face_side() -> None:
    body, _, _ = copy.deepcopy(_square_scene())
    with pytest.raises(InputError, match=r"ambiguous.*give face_toward_camera") as err:
        contract.solve("stationary", body)
    assert err.value.field == "flex.image_base64"
    body["flex"]["face_toward_camera"] = True
    with pytest.raises(InputError, match=r"ambiguous.*give face_toward_camera") as err:
        contract.solve("stationary", body)
    assert err.value.field == "stationary.image_base64"


def test_symmetric_pattern_is_solved_with_the_face_side_of_each_camera() -> None:
    body, T_base_sensor, truth_px = copy.deepcopy(_square_scene())
    body["flex"]["face_toward_camera"] = True
    body["stationary"]["face_toward_camera"] = False
    _check_stationary(contract.solve("stationary", body), T_base_sensor, truth_px)


def test_the_face_side_decides_which_mirror_image_is_taken() -> None:
    # Told the wrong side, the finder takes the other fit: every hole named as its mirror
    # about the diagonal (the image cannot tell; the field decides).
    body, _, truth_px = copy.deepcopy(_square_scene())
    body["flex"]["face_toward_camera"] = False
    body["stationary"]["face_toward_camera"] = True
    answer = contract.solve("stationary", body)
    for name in ("flex", "stationary"):
        found = np.array(answer["hole_centres_px"][name])
        assert np.linalg.norm(found - truth_px[name][TRANSPOSED], axis=1).max() < 0.05, name


def test_an_asymmetric_pattern_seen_from_the_other_side_than_said_is_refused() -> None:
    body, flex, _, _, truth_px = _stationary_scene()
    ok, png = cv2.imencode(".png", flex)
    assert ok
    body["flex"]["image_base64"] = base64.b64encode(png.tobytes()).decode()
    body["flex"]["face_toward_camera"] = False
    body["stationary"]["hole_centres_px"] = truth_px["stationary"].tolist()
    with pytest.raises(InputError, match="only with the face's \\+z axis pointing towards") as err:
        contract.solve("stationary", body)
    assert err.value.field == "flex.face_toward_camera"
