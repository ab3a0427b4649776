"""The wizard's thumbnails on made-up captures: the holes found drawn on the image, and a
stripe with its fitted circle in the laser plane."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import pytest

from frontend.wizard.api import ApiError
from frontend.wizard.thumbnails import decode_png, holes_overlay, stripe_plot


def _png(image: np.ndarray) -> str:
    return base64.b64encode(cv2.imencode(".png", image)[1].tobytes()).decode("ascii")


def test_holes_overlay_circles_the_holes_found_or_frames_the_image_in_red() -> None:
    capture = {"image_base64": _png(np.full((480, 720), 90, np.uint8))}
    # Half size: hole (100, 200) of the image is drawn around (49.75, 99.75) of the thumbnail.
    found = holes_overlay({**capture, "hole_centres_px": [[100.0, 200.0]]})
    assert found.shape == (240, 360, 3)
    green = np.argwhere(found[..., 1].astype(int) - found[..., 0] > 100)
    assert len(green) > 20
    radius = np.hypot(green[:, 0] - 99.75, green[:, 1] - 49.75)
    assert np.all(np.abs(radius - 6) < 1.5)
    none = holes_overlay({**capture, "hole_centres_px": None})
    assert tuple(none[0, 0]) == (230, 0, 0) and tuple(none[120, 180]) == (90, 90, 90)


def test_an_image_that_is_not_a_png_is_an_api_error() -> None:
    assert decode_png(_png(np.zeros((4, 5), np.uint8))).shape == (4, 5)
    with pytest.raises(ApiError, match="not a PNG"):
        decode_png(base64.b64encode(b"no image").decode("ascii"))


def test_stripe_plot_draws_the_fitted_circle() -> None:
    t = np.linspace(0.2, 2.6, 200)
    n = np.array([0.0, -0.9284766908852593, 0.3713906763541037])
    a = np.cross(n, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    centre = np.array([0.0, -1.0, 248.0])
    points = centre + 24.0 * (np.outer(np.cos(t), a) + np.outer(np.sin(t), b))
    capture = {
        "profile_mm": points.tolist(),
        "fit": {
            "circle_centre_mm": centre.tolist(),
            "circle_radius_mm": 24.0,
            "plane_normal": n.tolist(),
        },
        "bad": False,
    }
    image = stripe_plot(capture).astype(int)
    # The circle (blue) all round at the plot's radius, the stripe (yellow) on its arc only.
    radius_px = 0.42 * 240

    def polar(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ys, xs = np.nonzero(mask)
        return np.hypot(xs - 180, 120 - ys), np.degrees(np.arctan2(120 - ys, xs - 180)) % 360

    blue = image[..., 2] - image[..., 0] > 60
    yellow = (image[..., 0] > 200) & (image[..., 2] < 60)
    r_blue, _ = polar(blue)
    assert np.all(np.abs(r_blue - radius_px) < 2.0)
    _, a_drawn = polar(blue | yellow)
    assert np.all(np.diff(np.sort(a_drawn)) < 2.0) and np.ptp(a_drawn) > 355
    r_yellow, a_yellow = polar(yellow)
    assert np.all(np.abs(r_yellow - radius_px) < 2.5)
    span = np.degrees(2.6 - 0.2)
    assert np.ptp(a_yellow) == pytest.approx(span, abs=3.0)
