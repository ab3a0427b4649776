"""The renderers' truth: pixel convention, coverage, lens model, noise, stripes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from backend.engine.frames import rot_x, rot_y, transform_from_rt
from backend.sim.render import (
    laser_stripe_on_sphere,
    normalised_from_pixels,
    project_points,
    render_target_image,
    true_hole_centres_px,
)

K = np.array([[1000.0, 0.0, 100.0], [0.0, 1000.0, 80.0], [0.0, 0.0, 1.0]])
FRONT = transform_from_rt(np.eye(3), [0.0, 0.0, 100.0])  # face 100 mm ahead, 10 px/mm


def _render(holes, outline, T=FRONT, dist=None, size=(200, 160), seed=0, **kw):
    return render_target_image(K, dist, T, np.asarray(holes, float), size, outline, seed, **kw)


def test_pixel_centre_convention_and_area_coverage() -> None:
    # The plate ends at face x = 0.025 mm -> u = 100.25 px: pixel 100 spans [99.5, 100.5],
    # so three quarters of it are plate. Pixel (0, 0)'s centre is at (0, 0).
    outline = np.array([[-20.0, -20.0], [0.025, -20.0], [0.025, 20.0], [-20.0, 20.0]])
    image = _render([[50.0, 50.0, 1.0]], outline, background=0.0, plate_level=200.0)
    row = image[80].astype(float)
    assert row[99] == 200 and row[101] == 0
    assert row[100] == pytest.approx(150.0, abs=0.5)


def test_hole_darkness_centroid_is_its_projected_centre() -> None:
    # A head-on hole is a disc: its darkness centroid is the projected centre.
    holes = [[-3.0137, 2.4871, 4.0]]
    outline = np.array([[-9.0, -7.0], [9.0, -7.0], [9.0, 7.0], [-9.0, 7.0]])
    image = _render(holes, outline, background=0.0, plate_level=200.0)
    darkness = 200.0 - image.astype(float)
    v, u = np.mgrid[: image.shape[0], : image.shape[1]]
    inside = (u - 70) ** 2 + (v - 105) ** 2 < 30**2
    w = darkness * inside
    centroid = np.array([(w * u).sum(), (w * v).sum()]) / w.sum()
    truth = true_hole_centres_px(K, None, FRONT, np.asarray(holes))[0]
    np.testing.assert_allclose(truth, [100.0 - 30.137, 80.0 + 24.871], atol=1e-9)
    np.testing.assert_allclose(centroid, truth, atol=0.01)


def test_lens_model_matches_opencv_and_inverts() -> None:
    dist = np.array([-0.3, 0.12, 0.002, -0.001, 0.01])
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-40, 40, (50, 2)), rng.uniform(90, 200, 50)])
    ours = project_points(K, dist, p)
    theirs, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, dist)
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), atol=1e-9)
    xy = normalised_from_pixels(K, dist, ours)
    np.testing.assert_allclose(xy, p[:, :2] / p[:, 2:], atol=1e-9)


def test_background_shows_outside_the_plate_and_through_holes() -> None:
    outline = np.array([[-5.0, -4.0], [5.0, -4.0], [5.0, 4.0], [-5.0, 4.0]])
    image = _render([[0.0, 0.0, 2.0]], outline, background=30.0, plate_level=220.0, hole_level=5)
    assert image[80, 100] == 5  # through the hole
    assert image[80, 130] == 220  # plate
    assert image[5, 5] == 30  # beyond the plate


def test_blur_vignetting_noise() -> None:
    outline = np.array([[-50.0, -50.0], [50.0, -50.0], [50.0, 50.0], [-50.0, 50.0]])
    flat = _render([[30.0, 30.0, 1.0]], outline, plate_level=200.0, vignetting=0.4)
    cx, cy = 99.5, 79.5
    assert flat[80, 100] == pytest.approx(200.0 * (1 - 0.4 * (0.25 / (cx**2 + cy**2))), abs=0.6)
    assert flat[0, 0] == pytest.approx(200.0 * 0.6, abs=0.6)
    noise = {"seed": 5, "plate_level": 150.0, "noise_sigma": 4.0}
    noisy = _render([[30.0, 30.0, 1.0]], outline, **noise)
    np.testing.assert_array_equal(noisy, _render([[30.0, 30.0, 1.0]], outline, **noise))
    assert float(np.std(noisy[:40, :40].astype(float))) == pytest.approx(4.0, rel=0.15)
    edge = np.array([[-50.0, -50.0], [0.0, -50.0], [0.0, 50.0], [-50.0, 50.0]])
    blurred = _render([[30.0, 30.0, 1.0]], edge, background=0.0, plate_level=200.0, blur_px=2.0)
    # A blurred step keeps its half level on the edge (u = 100), and Phi(-1) two px out.
    assert blurred[80, 100] == pytest.approx(100.0, abs=1.0)
    assert blurred[80, 102] == pytest.approx(200.0 * 0.1587, abs=1.5)


def test_tilted_plate_projects_where_the_truth_says() -> None:
    T = transform_from_rt(rot_x(30.0) @ rot_y(-20.0), [0.0, 0.0, 120.0])
    holes = np.array([[0.0, 0.0, 3.0]])
    outline = np.array([[-6.0, -6.0], [6.0, -6.0], [6.0, 6.0], [-6.0, 6.0]])
    image = render_target_image(
        K, [-0.2, 0, 0, 0, 0], T, holes, (200, 160), outline, 0, background=0.0, plate_level=200.0
    )
    u, v = true_hole_centres_px(K, [-0.2, 0, 0, 0, 0], T, holes)[0]
    assert image[round(v), round(u)] == 0
    assert image[round(v), round(u) + 20] == 200


def test_stripe_lies_on_the_sphere_and_in_the_plane() -> None:
    centre = np.array([2.0, 5.0, 150.0])
    normal = np.array([0.0, 1.0, 0.0])
    p = laser_stripe_on_sphere(centre, 12.7, (normal, 0.0), K, (1280, 1024), 300, 0.0, 0.0, 3)
    seen = np.all(np.isfinite(p), axis=1)
    assert 100 < seen.sum() < 300  # the arc, with null rows beyond it
    q = p[seen]
    np.testing.assert_allclose(np.linalg.norm(q - centre, axis=1), 12.7, atol=1e-9)
    np.testing.assert_allclose(q @ normal, 0.0, atol=1e-12)
    # Only the cap facing the sensor: outward normals point to the origin.
    assert np.all(np.einsum("ij,ij->i", q - centre, -q) > 0)


def test_stripe_noise_and_outliers_are_seeded() -> None:
    centre = np.array([0.0, -6.0, 140.0])
    plane = (np.array([0.0, 1.0, 0.0]), 0.0)
    a = laser_stripe_on_sphere(centre, 12.7, plane, K, (1280, 1024), 300, 0.01, 0.05, 9)
    b = laser_stripe_on_sphere(centre, 12.7, plane, K, (1280, 1024), 300, 0.01, 0.05, 9)
    np.testing.assert_array_equal(a, b)
    q = a[np.all(np.isfinite(a), axis=1)]
    off = np.abs(np.linalg.norm(q - centre, axis=1) - 12.7)
    assert 0.01 < np.mean(off > 0.15) < 0.12  # the reflections
    assert np.median(off) < 0.02


def test_plane_missing_the_sphere_gives_only_nulls() -> None:
    p = laser_stripe_on_sphere(
        [0.0, 20.0, 150.0], 12.7, (np.array([0.0, 1.0, 0.0]), 0.0), K, (1280, 1024), 50, 0.0, 0.0, 0
    )
    assert np.all(np.isnan(p))
