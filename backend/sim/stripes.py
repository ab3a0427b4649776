"""Sphere-scan sets of a robot-carried laser-line sensor, as the contract's ``flexible`` body.

Each scan's stripe is rendered by :func:`backend.sim.render.laser_stripe_on_sphere` with
exact truth, and may hold what real profiles hold (issue 17): a stripe near the sphere's
equator, a partial arc, too few arc points, points of the sphere's stand and of the
background, gaps, a second sphere in view, a few thousand rows.

Kinds (``kinds[i]``):

- ``"cap"``: the plane 6 +- 1 mm from the centre (offset ratio about 0.47), 300 rows.
- ``"equator"``: the plane 0.3 to 1.0 mm from the centre (ratio < 0.1).
- ``"partial"``: as ``cap``, a shadow hiding the arc beyond 2 mm right of the centre.
- ``"few"``: as ``cap`` with 8 arc points left.
- ``"clutter"``: as ``cap`` with a stand below the sphere, a wall behind it, three
  gaps in the arc and a second sphere partly in view; 3000 rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from backend.engine.frames import (
    FloatArray,
    as_nested_list,
    invert,
    rot_x,
    rot_y,
    rot_z,
    transform_from_rt,
)
from backend.sim.render import laser_stripe_on_sphere

if TYPE_CHECKING:
    from backend.sim.cell import SimulatedCell

SPHERE_RADIUS_MM = 12.7
K_LASER = np.array([[1200.0, 0.0, 640.0], [0.0, 1200.0, 512.0], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (1280, 1024)
#: The sensor's laser plane (its origin in it: the side comes from ``centre_side``).
PLANE_XZ = (np.array([0.0, 1.0, 0.0]), 0.0)
T_FLANGE_SENSOR = transform_from_rt(rot_y(40.0) @ rot_x(-5.0), [-46.0, -4.5, 413.0])
SPHERE_BASE_MM = np.array([1200.0, 300.0, 250.0])
KINDS = ("cap", "equator", "partial", "few", "clutter")


def _rows(profile: FloatArray) -> list[Any]:
    return [None if np.isnan(p[0]) else [float(v) for v in p] for p in profile]


def _clutter(centre: FloatArray, rng: np.random.Generator, seed: int) -> FloatArray:
    arc = laser_stripe_on_sphere(
        centre, SPHERE_RADIUS_MM, PLANE_XZ, K_LASER, IMAGE_SIZE, 3000, 0.01, 0.01, seed
    )
    seen = np.flatnonzero(np.isfinite(arc[:, 0]))
    for start in (len(seen) // 5, len(seen) // 2, 4 * len(seen) // 5):
        arc[seen[start : start + 150]] = np.nan
    m = 300
    t = np.linspace(0.0, 1.0, m)
    stand = np.column_stack(
        [centre[0] + 3.0 + 0.5 * t, np.zeros(m), centre[2] + 8.0 + 30.0 * t]
    ) + rng.normal(0.0, 0.01, (m, 3)) * [1.0, 0.0, 1.0]
    wall = np.column_stack(
        [np.linspace(-60.0, 60.0, 2 * m), np.zeros(2 * m), np.full(2 * m, centre[2] + 40.0)]
    )
    wall = wall[np.abs(wall[:, 0] - centre[0]) > SPHERE_RADIUS_MM + 2.0]
    other = centre + np.array([26.0, -2.0, 12.0])
    second = laser_stripe_on_sphere(
        other, SPHERE_RADIUS_MM, PLANE_XZ, K_LASER, IMAGE_SIZE, 3000, 0.01, 0.0, seed + 1
    )
    second = second[np.isfinite(second[:, 0]) & (second[:, 0] > other[0] - 6.0)]
    return np.vstack([wall[: len(wall) // 2], arc, stand, second, wall[len(wall) // 2 :]])


def flexible_scans(
    kinds: Sequence[str], seed: int = 0, noise_mm: float = 0.01, noise_seed: int | None = None
) -> tuple[list[dict[str, Any]], FloatArray]:
    """Scans (contract dicts) of the given kinds and the true centres (sensor frame, mm).

    ``seed`` draws the poses and the centres, and the stripes' noise unless ``noise_seed``
    is given (then the same poses with other noise). The first 4 scans are
    ``translation`` (one flange orientation, the sphere 150 +- 15 mm in front of the
    sensor), the rest ``rotation`` (tilts up to 20 deg about each axis, 150 +- 8 mm).
    """
    rng = np.random.default_rng(seed)
    R_fixed = rot_z(10.0) @ rot_x(170.0)
    scans, truth = [], []
    for k, kind in enumerate(kinds):
        if kind not in KINDS:
            raise ValueError(f"unknown kind {kind!r}")
        if k < 4:
            R_base_sensor = R_fixed
        else:
            a, b, c = rng.uniform(-20, 20, 3)
            R_base_sensor = R_fixed @ rot_x(a) @ rot_y(b) @ rot_z(c)
        y = rng.uniform(0.3, 1.0) if kind == "equator" else 6.0 + rng.uniform(-1, 1)
        # Translation scans move the sensor over +-6 mm across and +-15 mm in depth.
        spread = (6.0, 15.0) if k < 4 else (4.0, 8.0)
        c_sensor = np.array(
            [rng.uniform(-spread[0], spread[0]), y, 150 + rng.uniform(-spread[1], spread[1])]
        )
        T_base_sensor = transform_from_rt(R_base_sensor, SPHERE_BASE_MM - R_base_sensor @ c_sensor)
        T_base_flange = T_base_sensor @ invert(T_FLANGE_SENSOR)
        stripe_seed = (seed if noise_seed is None else 7919 * (noise_seed + 1) + seed) * 100 + k
        if kind == "clutter":
            profile = _clutter(c_sensor, rng, stripe_seed)
        else:
            profile = laser_stripe_on_sphere(
                c_sensor,
                SPHERE_RADIUS_MM,
                PLANE_XZ,
                K_LASER,
                IMAGE_SIZE,
                300,
                noise_mm,
                0.01,
                stripe_seed,
            )
            if kind == "partial":
                profile[profile[:, 0] > c_sensor[0] + 2.0] = np.nan
            elif kind == "few":
                seen = np.flatnonzero(np.isfinite(profile[:, 0]))
                profile[seen[8:]] = np.nan
        scans.append(
            {
                "T_base_flange": as_nested_list(T_base_flange),
                "motion": "translation" if k < 4 else "rotation",
                "profile_mm": _rows(profile),
            }
        )
        truth.append(c_sensor)
    return scans, np.array(truth)


def aimed_flange_pose(
    cell: SimulatedCell, T_base_flange: FloatArray, kind: str, sphere: str | None = None
) -> FloatArray:
    """``T_base_flange`` moved so that the flexible sensor's stripe on ``sphere`` is of
    ``kind`` on the simulated cell, as an operator aiming the sensor would (the truth is
    used to aim only; the stripe itself is the cell's own rendering):

    - ``"cap"``: unchanged;
    - ``"equator"``: the sensor moved along its laser plane's normal until the plane is
      ``0.05 R`` from the centre (offset ratio 0.05, below the method's 0.1);
    - ``"partial"``: the sensor moved across its view until the circle's centre sees from
      8 mm inside the image's right border, so the border cuts the arc (the camera sees
      roughly the part of it left of the centre's line of sight).
    """
    name = sphere or cell.station.spheres[0].name
    sensor = cell.sensor(cell.station.flexible_sensor.name)
    T_flange_sensor = cell.truth.T_flange_flex
    n, d = sensor.laser_plane
    cell.move_flange(T_base_flange)
    T_base_sensor = cell.robot.true_flange_pose() @ T_flange_sensor
    x = invert(T_base_sensor)[:3, :3] @ cell.truth.sphere_centres_base_mm[name]
    x = x + invert(T_base_sensor)[:3, 3]
    R = cell.sphere_radius_mm[name]
    if kind == "cap":
        return np.asarray(T_base_flange, dtype=float)
    if kind == "equator":
        h = float(n @ x - d)
        move = (h - 0.05 * R * np.sign(h)) * n
    elif kind == "partial":
        K, width = sensor.K, sensor.image_size_wh[0]
        along = np.array([1.0, 0.0, 0.0]) - n[0] * n  # the view's x axis, in the plane
        along /= np.linalg.norm(along)
        edge = (width - 1 - K[0, 2]) / K[0, 0] * x[2] - 8.0
        move = (x[0] - edge) / along[0] * along
    else:
        raise ValueError(f"unknown kind {kind!r}")
    # The sensor moved by ``move`` (its frame) sees the centre at ``x - move``.
    shift = transform_from_rt(np.eye(3), move)
    return np.asarray(T_base_flange @ T_flange_sensor @ shift @ invert(T_flange_sensor))
