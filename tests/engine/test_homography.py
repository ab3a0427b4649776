"""Normalised DLT homography (Eq. 17-18)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.engine.errors import InputError
from backend.engine.homography import (
    apply_homography,
    homography_from_points,
    normalising_transform,
)


def random_homography(rng: np.random.Generator) -> np.ndarray:
    """Target mm to pixels: about 10 px/mm, with perspective."""
    H = np.array([[10.0, 0.3, 1000.0], [-0.2, 10.5, 700.0], [0.0, 0.0, 1.0]])
    H[2, :2] = rng.uniform(-2e-3, 2e-3, 2)
    return H + rng.normal(0.0, 1.0, (3, 3)) * [[1, 1, 50], [1, 1, 50], [0, 0, 0]]


def test_normalising_transform_centres_and_scales() -> None:
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 20.0], [0.0, 20.0]]) + 500.0
    N = normalising_transform(pts)
    q = pts @ N[:2, :2].T + N[:2, 2]
    assert np.allclose(q.mean(axis=0), 0.0)
    assert np.isclose(np.mean(np.linalg.norm(q, axis=1)), np.sqrt(2.0))


@given(seed=st.integers(0, 2**32 - 1))
@settings(max_examples=30, deadline=None)
def test_exact_correspondences_recover_the_homography(seed: int) -> None:
    rng = np.random.default_rng(seed)
    H_true = random_homography(rng)
    src = rng.uniform(-50.0, 50.0, (12, 2))
    dst = apply_homography(H_true, src)
    H = homography_from_points(src, dst)
    assert np.allclose(apply_homography(H, src), dst, atol=1e-6)
    assert np.allclose(H / H[2, 2], H_true / H_true[2, 2], rtol=1e-7, atol=1e-9)
    assert np.isclose(np.linalg.norm(H), 1.0)


def test_noisy_correspondences_stay_within_a_pixel_bound() -> None:
    rng = np.random.default_rng(4)
    H_true = random_homography(rng)
    src = np.array([[x, y] for x in range(0, 91, 15) for y in range(0, 61, 15)], dtype=float)
    dst = apply_homography(H_true, src)
    H = homography_from_points(src, dst + rng.normal(0.0, 0.1, dst.shape))
    # 35 points with 0.1 px noise, 8 parameters: the fitted mapping's error is about
    # 0.1 * sqrt(8 / 35) = 0.05 px RMS, highest at the corners.
    error = np.linalg.norm(apply_homography(H, src) - dst, axis=1)
    assert np.sqrt(np.mean(error**2)) < 0.08
    assert np.max(error) < 0.2


def test_four_points_are_enough_and_three_are_not() -> None:
    src = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    dst = src * 100.0 + [5.0, 7.0]
    H = homography_from_points(src, dst)
    assert np.allclose(apply_homography(H, src), dst)
    with pytest.raises(InputError, match="at least 4 points, got 3") as info:
        homography_from_points(src[:3], dst[:3], field="flex.hole_centres_px")
    assert info.value.field == "flex.hole_centres_px"


def test_collinear_points_are_refused() -> None:
    src = np.column_stack([np.arange(6.0), 2.0 * np.arange(6.0)])
    with pytest.raises(InputError, match="collinear"):
        homography_from_points(src, src * 3.0)


def test_mismatched_and_non_finite_points_are_refused() -> None:
    src = np.random.default_rng(0).uniform(0, 1, (6, 2))
    with pytest.raises(InputError, match="matching"):
        homography_from_points(src, src[:5])
    bad = src.copy()
    bad[2, 0] = np.inf
    with pytest.raises(InputError, match="NaN or infinite"):
        homography_from_points(src, bad)
