"""The images the wizard shows: a target capture with the holes found, a stripe with its
fitted circle (thumbnails, RGB ``uint8``)."""

from __future__ import annotations

import base64
from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np

from frontend.wizard.api import ApiError

#: Thumbnail width of the images shown in the GUI, px.
THUMB_W = 360


def decode_png(image_base64: str) -> np.ndarray:
    """An 8-bit grey image from the API's base64 PNG."""
    data = np.frombuffer(base64.b64decode(image_base64), dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ApiError("the station sent an image that is not a PNG")
    return np.asarray(image)


def holes_overlay(capture: Mapping[str, Any], width: int = THUMB_W) -> np.ndarray:
    """The capture as an RGB thumbnail with the holes found drawn (green), or a red
    border when none were found."""
    grey = decode_png(capture["image_base64"])
    rgb = cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)
    scale = width / rgb.shape[1]
    rgb = cv2.resize(rgb, (width, round(rgb.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    centres = capture.get("hole_centres_px")
    if centres:
        for k, (u, v) in enumerate(centres):
            # Pixel-centre convention: pixel (0, 0)'s centre is at (0, 0) in both images.
            p = (round((u + 0.5) * scale - 0.5), round((v + 0.5) * scale - 0.5))
            cv2.circle(rgb, p, 6 if k == 0 else 4, (0, 220, 0), 1, cv2.LINE_AA)
    else:
        cv2.rectangle(rgb, (0, 0), (rgb.shape[1] - 1, rgb.shape[0] - 1), (230, 0, 0), 4)
    return rgb


def stripe_plot(capture: Mapping[str, Any], size: tuple[int, int] = (THUMB_W, 240)) -> np.ndarray:
    """The stripe in its laser plane (yellow, red if bad) with the fitted circle (blue)."""
    w, h = size
    image = np.full((h, w, 3), 255, dtype=np.uint8)
    points = np.array([p for p in capture["profile_mm"] if p is not None], dtype=float)
    fit = capture.get("fit")
    if len(points) == 0:
        cv2.putText(image, "no stripe", (10, h // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (200, 0, 0))
        return image
    centre = np.asarray(fit["circle_centre_mm"]) if fit else points.mean(axis=0)
    normal = np.asarray(fit["plane_normal"]) if fit else np.array([0.0, -1.0, 0.0])
    a = np.cross(normal, [0.0, 0.0, 1.0])
    a = a / np.linalg.norm(a) if np.linalg.norm(a) > 1e-9 else np.array([1.0, 0.0, 0.0])
    b = np.cross(normal, a)
    uv = np.column_stack([(points - centre) @ a, (points - centre) @ b])
    radius = float(fit["circle_radius_mm"]) if fit else float(np.max(np.abs(uv)) or 1.0)
    scale = 0.42 * min(w, h) / radius

    def px(q: np.ndarray) -> tuple[int, int]:
        return round(w / 2 + q[0] * scale), round(h / 2 - q[1] * scale)

    if fit:
        cv2.circle(image, px(np.zeros(2)), round(radius * scale), (0, 120, 255), 1, cv2.LINE_AA)
    color = (230, 40, 40) if capture.get("bad") else (230, 170, 0)
    for q in uv:
        cv2.circle(image, px(q), 1, color, -1)
    return image
