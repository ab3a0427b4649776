"""Hole centres from rendered target images with exact truth; ellipse maths; refusals."""

from __future__ import annotations

import functools
from typing import Any

import cv2
import numpy as np
import pytest

from backend.engine.ellipse import (
    circle_image_conic,
    conic_centre,
    eccentricity_px,
    ellipse_from_conic,
    fit_ellipse_direct,
    fit_ellipses_direct,
)
from backend.engine.errors import InputError
from backend.engine.frames import rot_x, rot_y, rot_z, transform_from_rt
from backend.engine.holes import (
    HoleDetection,
    dot_grid_holes_mm,
    find_dot_grid,
    hole_centres_from_image,
)
from backend.sim.render import project_points, render_target_image, true_hole_centres_px

K = np.array([[900.0, 0.0, 239.5], [0.0, 900.0, 179.5], [0.0, 0.0, 1.0]])
SIZE = (480, 360)
HOLES = np.array([[x * 10.0, y * 10.0, 4.0] for y in range(5) for x in range(7)])
HOLES[0, 2] = 6.0  # the marker
OUTLINE = np.array([[-8.0, -8.0], [68.0, -8.0], [68.0, 48.0], [-8.0, 48.0]])
DIST = np.array([-0.25, 0.1, 0.001, -0.001, 0.0])


def _pose(rx: float, ry: float, rz: float = 0.0, z: float = 250.0, shift=(0.0, 0.0)):
    """Face pose in the camera, its +z towards the camera; the plate's middle on the axis."""
    R = rot_x(180.0 + rx) @ rot_y(ry) @ rot_z(rz)
    middle = np.array([30.0 + shift[0], 20.0 + shift[1], 0.0])
    return transform_from_rt(R, -R @ middle + [0.0, 0.0, z])


def _scene(T, dist=None, holes=HOLES, rendered=None, seed=7, **kw: Any):
    image = render_target_image(
        K, dist, T, holes if rendered is None else rendered, SIZE, OUTLINE, seed, **kw
    )
    return image, true_hole_centres_px(K, dist, T, holes)


def _errors(det: HoleDetection, truth: np.ndarray) -> np.ndarray:
    return np.asarray(np.linalg.norm(det.centres_px - truth, axis=1))


# ----------------------------------------------------------------------------- ellipse


def test_direct_fit_recovers_an_exact_ellipse() -> None:
    t = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    a, b, angle = 30.0, 12.0, np.radians(25.0)
    pts = np.column_stack([a * np.cos(t), b * np.sin(t)])
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    pts = pts @ rot.T + [101.3, 57.9]
    e = ellipse_from_conic(fit_ellipse_direct(pts))
    np.testing.assert_allclose(e.centre_px, [101.3, 57.9], atol=1e-9)
    np.testing.assert_allclose(e.semi_axes_px, [30.0, 12.0], atol=1e-9)
    assert e.angle_deg == pytest.approx(25.0, abs=1e-7)
    with pytest.raises(InputError, match="at least 5"):
        fit_ellipse_direct(pts[:4])
    with pytest.raises(InputError, match="no ellipse"):
        fit_ellipse_direct(np.column_stack([np.arange(10.0), 2.0 * np.arange(10.0)]))


def test_batched_fits_equal_single_fits() -> None:
    rng = np.random.default_rng(4)
    sets = []
    for k in range(4):
        t = rng.uniform(0.0, 2.0 * np.pi, 30 + k)
        ring = np.column_stack([(9 + k) * np.cos(t), (5 + k) * np.sin(t)])
        sets.append(ring + np.array([20.0 * k, 3.0]))
    sets[2] = sets[2][:3]  # too few points: that set fails, the others do not
    starts = np.cumsum([0] + [len(p) for p in sets[:-1]])
    C, ok = fit_ellipses_direct(np.vstack(sets), starts)
    assert ok.tolist() == [True, True, False, True]
    for k in (0, 1, 3):
        single = fit_ellipse_direct(sets[k])
        np.testing.assert_allclose(
            C[k] * np.sign(C[k, 0, 0]), single * np.sign(single[0, 0]), atol=1e-12
        )


def test_eccentricity_is_the_ellipse_centre_minus_the_projected_centre() -> None:
    T = transform_from_rt(rot_x(40.0) @ rot_y(15.0), [5.0, -3.0, 150.0])
    H = K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])
    centre, radius = np.array([12.0, -7.0]), 5.0
    t = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
    rim = np.column_stack([centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t)])
    rim_px = project_points(K, None, np.column_stack([rim, np.zeros(64)]) @ T[:3, :3].T + T[:3, 3])
    fitted = ellipse_from_conic(fit_ellipse_direct(rim_px)).centre_px
    np.testing.assert_allclose(
        conic_centre(circle_image_conic(H, centre, radius)), fitted, atol=1e-8
    )
    c_px = project_points(K, None, (T[:3, :3] @ [*centre, 0.0] + T[:3, 3])[None])[0]
    offset = eccentricity_px(H, centre, radius)
    np.testing.assert_allclose(offset, fitted - c_px, atol=1e-8)
    assert np.linalg.norm(offset) > 0.05  # real at this tilt: worth correcting
    fronto = K @ np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 150.0]])
    np.testing.assert_allclose(eccentricity_px(fronto, centre, radius), 0.0, atol=1e-12)


# ---------------------------------------------------------------------- accuracy cases

CASES = {
    # name: (pose, dist, render options, median bound px, max bound px)
    # Unblurred edges (area coverage only) are the hardest for bilinear profiles.
    "clean": (_pose(3, -2, shift=(0.37, -0.21)), None, {}, 0.015, 0.025),
    "noise_and_blur": (_pose(10, -8), None, {"blur_px": 1.0, "noise_sigma": 3.0}, 0.02, 0.06),
    "vignetting_dark_background_small_plate": (
        _pose(5, 5, z=320.0),
        None,
        {"vignetting": 0.5, "noise_sigma": 1.0, "background": 35.0, "blur_px": 0.7},
        0.02,
        0.05,
    ),
    "distortion": (_pose(8, 12, z=230.0), DIST, {"blur_px": 0.8, "noise_sigma": 1.0}, 0.015, 0.04),
    "tilt_45_deg": (_pose(45, 20, 30), None, {"blur_px": 0.8, "noise_sigma": 1.0}, 0.015, 0.04),
}


@functools.cache
def _case(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The image of a case (rendered once) and its true centres; do not modify."""
    T, dist, options, *_ = CASES[name]
    return _scene(T, dist, **options)


@pytest.mark.parametrize("name", list(CASES))
def test_centres_within_bounds(name: str) -> None:
    _, dist, _, median_bound, max_bound = CASES[name]
    image, truth = _case(name)
    det = hole_centres_from_image(image, K, dist, HOLES)
    errors = _errors(det, truth)
    assert np.median(errors) < median_bound
    assert errors.max() < max_bound
    assert det.centres_px.shape == (35, 2) and len(det.ellipses) == 35
    assert np.all(det.edge_rms_px < 0.2)


def test_closer_to_the_truth_than_opencv_find_circles_grid() -> None:
    ours, theirs = [], []
    for name in ("distortion", "tilt_45_deg"):
        dist = CASES[name][1]
        image, truth = _case(name)
        ours.append(_errors(hole_centres_from_image(image, K, dist, HOLES), truth))
        found, centres = cv2.findCirclesGrid(image, (7, 5), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
        assert found
        centres = centres.reshape(-1, 2)
        nearest = np.linalg.norm(truth[:, None] - centres[None], axis=2).argmin(axis=1)
        theirs.append(np.linalg.norm(truth - centres[nearest], axis=1))
    assert np.median(np.concatenate(ours)) < 0.5 * np.median(np.concatenate(theirs))


def test_eccentricity_correction_is_applied() -> None:
    image, truth = _case("tilt_45_deg")
    det = hole_centres_from_image(image, K, None, HOLES)
    uncorrected = np.array([e.centre_px for e in det.ellipses])
    assert np.median(np.linalg.norm(uncorrected - truth, axis=1)) > 0.02
    assert np.median(_errors(det, truth)) < 0.015
    np.testing.assert_allclose(uncorrected - det.centres_px, det.eccentricity_px, atol=1e-9)


def test_order_follows_the_marker_under_rotation_and_clutter() -> None:
    T = _pose(6, -4, rz=180.0)
    image, truth = _scene(T, noise_sigma=1.0, blur_px=0.7)
    # Clutter on the plate: a dark bar and a smudge that are no holes.
    cv2.rectangle(image, (100, 60), (130, 66), 20, -1)
    cv2.circle(image, (60, 300), 3, 30, -1)
    det = hole_centres_from_image(image, K, None, HOLES)
    assert _errors(det, truth).max() < 0.05


def test_mirrored_back_face_matches_in_its_own_list_order() -> None:
    # The back face frame: x mirrored, +z out of the back face (towards this camera).
    holes_back = HOLES * [-1.0, 1.0, 1.0]
    R = rot_x(180.0 + 7.0) @ rot_y(-9.0)
    T_cam_back = transform_from_rt(R, -R @ [-30.0, 20.0, 0.0] + [0.0, 0.0, 260.0])
    outline_back = OUTLINE * [-1.0, 1.0]
    image = render_target_image(
        K, None, T_cam_back, holes_back, SIZE, outline_back, 3, noise_sigma=1
    )
    truth = true_hole_centres_px(K, None, T_cam_back, holes_back)
    det = hole_centres_from_image(image, K, None, holes_back, field="stationary.image")
    assert _errors(det, truth).max() < 0.05


def test_holes_cut_by_the_image_border_are_measured_and_reported() -> None:
    # The plate runs off the right border: the x = 60 mm column is cut by ~2 px.
    image, truth = _scene(_pose(0, 0, shift=(-35.1, 0.0)), noise_sigma=1.0, blur_px=0.7)
    assert np.all(truth[6::7, 0] + 7.2 > SIZE[0] - 0.5)
    det = hole_centres_from_image(image, K, None, HOLES)
    assert len(det.warnings) == 5
    assert det.warnings[0].startswith("hole 6 (x=60, y=0 mm) is cut by the image border")
    assert _errors(det, truth)[6::7].max() < 0.08
    assert np.median(_errors(det, truth)) < 0.02


def test_colour_and_single_channel_images_are_accepted() -> None:
    image, truth = _case("clean")
    for layout in (np.dstack([image] * 3), np.dstack([image] * 4), image[:, :, None]):
        det = hole_centres_from_image(layout, K, None, HOLES)
        assert _errors(det, truth).max() < 0.025
    with pytest.raises(InputError, match="got shape"):
        hole_centres_from_image(np.dstack([image] * 2), K, None, HOLES)


def test_dot_grid_finder_orders_a_square_grid_by_its_big_dot() -> None:
    holes = dot_grid_holes_mm(6, 6, 10.0, 4.0, 8.0)
    R = rot_x(180.0 + 10.0) @ rot_y(8.0) @ rot_z(-20.0)
    T = transform_from_rt(R, -R @ [25.0, 25.0, 0.0] + [0.0, 0.0, 260.0])
    outline = np.array([[-10.0, -10.0], [62.0, -10.0], [62.0, 62.0], [-10.0, 62.0]])
    image = render_target_image(K, None, T, holes, SIZE, outline, 2, noise_sigma=1.0)
    truth = true_hole_centres_px(K, None, T, holes)
    det = find_dot_grid(image, 6, 6, 10.0, 4.0, 8.0, K)
    assert _errors(det, truth).max() < 0.05
    # Without knowing which way the sheet faces, a square grid's diagonal mirror fits too.
    with pytest.raises(InputError, match="ambiguous"):
        find_dot_grid(image, 6, 6, 10.0, 4.0, 8.0, K, face_toward_camera=None)


# -------------------------------------------------------------------------- refusals


def test_missing_hole_is_named() -> None:
    image, _ = _scene(
        _pose(4, 3), rendered=np.delete(HOLES, 12, axis=0), noise_sigma=1.0, supersample=6
    )
    with pytest.raises(InputError, match=r"hole 12 \(x=50, y=10 mm\) not found") as err:
        hole_centres_from_image(image, K, None, HOLES, field="flex.image")
    assert err.value.field == "flex.image"


def test_blurred_hole_is_named() -> None:
    image, truth = _scene(_pose(4, 3), noise_sigma=1.0, supersample=6)
    u, v = np.round(truth[17]).astype(int)
    patch = image[v - 14 : v + 15, u - 14 : u + 15]
    image[v - 14 : v + 15, u - 14 : u + 15] = cv2.GaussianBlur(patch, (0, 0), 4.0)
    with pytest.raises(InputError, match=r"hole 17 \(x=30, y=20 mm\) is blurred"):
        hole_centres_from_image(image, K, None, HOLES)


def test_second_marker_sized_hole_is_ambiguous() -> None:
    rendered = HOLES.copy()
    rendered[34, 2] = 6.0  # the opposite corner looks like the marker too
    image, _ = _scene(_pose(4, 3), rendered=rendered, noise_sigma=1.0, supersample=6)
    with pytest.raises(InputError, match="marker is ambiguous"):
        hole_centres_from_image(image, K, None, HOLES)


def test_missing_marker_is_named() -> None:
    rendered = HOLES.copy()
    rendered[0, 2] = 4.0
    image, _ = _scene(_pose(4, 3), rendered=rendered, noise_sigma=1.0, supersample=6)
    with pytest.raises(InputError, match=r"hole 0 \(x=0, y=0 mm\), the larger marker hole"):
        hole_centres_from_image(image, K, None, HOLES)


def test_pattern_symmetric_about_its_marker_is_ambiguous() -> None:
    holes = np.array([[x * 10.0, y * 10.0, 4.0] for y in range(5) for x in range(5)])
    holes[12, 2] = 6.0  # the marker in the middle fixes nothing
    T = _pose(5, 5, shift=(-10.0, 0.0))
    image = render_target_image(K, None, T, holes, SIZE, OUTLINE, 1, noise_sigma=1, supersample=6)
    with pytest.raises(InputError, match="ambiguous"):
        hole_centres_from_image(image, K, None, holes)


def test_bad_inputs_name_their_field() -> None:
    image, _ = _case("clean")
    with pytest.raises(InputError, match="no single larger hole") as err:
        hole_centres_from_image(image, K, None, HOLES[1:], field="target.holes_front_mm")
    assert err.value.field == "target.holes_front_mm"
    with pytest.raises(InputError, match="8-bit"):
        hole_centres_from_image(image.astype(float), K, None, HOLES)
    with pytest.raises(InputError, match="3x3 camera matrix"):
        hole_centres_from_image(image, np.eye(2), None, HOLES)
    with pytest.raises(InputError, match="dist"):
        hole_centres_from_image(image, K, [0.1, 0.2], HOLES)
    blank = np.full((360, 480), 200, np.uint8)
    with pytest.raises(InputError, match="marker"):
        hole_centres_from_image(blank, K, None, HOLES)
