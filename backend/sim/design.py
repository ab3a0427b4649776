"""The design of the paper's cell, from which ``backend/station/cells/paper_cell.yaml`` is made.

Section 4.1's station: a KUKA KR16-2 with the flexible sensor on a rod, ten stationary
sensors on the fixture's baseboard, two standard spheres, the two-sided 5 x 7 hole target,
and the rear underbody panel (about 1500 x 1200 mm) with 58 feature points — 48 measured by
the flexible sensor, 10 by the stationary sensors, three of them the RPS locating points
(A slot, B hole, C plane, section 2.2).

The taught robot poses are planned here with the nominal kinematics (as a programmer
teaches them on the real cell): each flexible point is looked at along a tilted view at the
sensor's stand-off; each stationary sensor gets the flange pose that holds the target's back
face in its view; the sphere gets four translation and six rotation scan poses (Eq. 9-14).
Regenerate the YAML with ``python -m backend.sim.design backend/station/cells/paper_cell.yaml``.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from backend.engine.errors import InputError
from backend.engine.frames import (
    FloatArray,
    as_nested_list,
    invert,
    rot_x,
    rot_z,
    rotation_from_rotvec,
    transform_from_rt,
    transform_from_xyzabc,
    xyzabc_from_transform,
)
from backend.sim.robot import KinematicModel
from backend.sim.sensors import PAPER_T_FLANGE_SENSOR
from backend.station.config import RobotConfig

STANDOFF_MM = 250.0
#: The laser projector sits 100 mm from the camera along -y and aims at the stand-off point.
LASER_BASELINE_MM = 100.0
IMAGE_SIZE_WH = (1280, 960)
SPHERE_RADIUS_MM = 25.0
#: Planned distance of the sphere centre behind the laser plane during the scans: the middle
#: of the band ``sphere_fit`` accepts (0.1 R to 0.95 R), so that the sphere's placement
#: (2 mm) and the robot's absolute error (1-3 mm) leave every stripe well inside it; the
#: centre's error along the plane normal, ``r / h`` times the circle's, is half that at 0.3 R.
SPHERE_PLANE_OFFSET_MM = 13.0
#: Translation scans: where the sphere centre sits in the view, ``(a, b, dh)`` mm (see
#: :func:`sphere_scan_poses`). The four corners of the field the stripe stays whole in at
#: the near end of the working range (stand-off 250 +- 37 mm), so each scan, the first
#: included, adds leverage on R_F; ``dh`` alternates so the differences span 3D.
TRANSLATION_SCANS: tuple[tuple[float, float, float], ...] = (
    (-45.0, -40.0, 1.0),
    (45.0, -40.0, -1.0),
    (45.0, 40.0, 1.0),
    (-45.0, 40.0, -1.0),
)
#: Rotation scans: the sphere centre in the view ``(a, b, dh)``, the rotation's axis
#: (sensor frame) and angle (deg). Six axes, 28-35 deg, the sphere somewhere else in the
#: view each time, so that these scans fix R_F too (the same spot in every view fixes only
#: ``R_F x + T_F``).
ROTATION_SCANS: tuple[tuple[tuple[float, float, float], tuple[float, float, float], float], ...] = (
    ((45.0, 30.0, 0.0), (1.0, 0.0, 0.0), 30.0),
    ((-45.0, 30.0, 0.0), (0.0, 1.0, 0.0), -30.0),
    ((0.0, -50.0, 0.0), (0.0, 0.0, 1.0), 35.0),
    ((45.0, -25.0, 0.0), (1.0, 1.0, 0.0), -30.0),
    ((-45.0, -25.0, 0.0), (1.0, -1.0, 1.0), 32.0),
    ((0.0, 50.0, 0.0), (-1.0, 0.0, 1.0), -28.0),
)
TARGET_ROWS, TARGET_COLS, TARGET_PITCH_MM = 5, 7, 15.0
HOLE_DIAMETER_MM, LARGE_HOLE_DIAMETER_MM = 6.0, 9.0
TARGET_THICKNESS_MM = 8.0
#: Stationary sensors look up at their feature, tilted by this much.
STATIONARY_TILT_DEG = 10.0
#: Keep taught joints this far inside the limits.
JOINT_MARGIN_DEG = 10.0

KR16_2: dict[str, Any] = {
    "model": "KUKA KR16-2",
    "joints": [
        {"name": "A1", "origin_xyz_mm": [0, 0, 675], "axis": [0, 0, -1], "limits_deg": [-185, 185]},
        {"name": "A2", "origin_xyz_mm": [260, 0, 0], "axis": [0, 1, 0], "limits_deg": [-155, 35]},
        {"name": "A3", "origin_xyz_mm": [680, 0, 0], "axis": [0, 1, 0], "limits_deg": [-130, 154]},
        {
            "name": "A4",
            "origin_xyz_mm": [670, 0, -35],
            "axis": [-1, 0, 0],
            "limits_deg": [-350, 350],
        },
        {"name": "A5", "origin_xyz_mm": [0, 0, 0], "axis": [0, 1, 0], "limits_deg": [-130, 130]},
        {"name": "A6", "origin_xyz_mm": [0, 0, 0], "axis": [-1, 0, 0], "limits_deg": [-350, 350]},
    ],
    "flange": {"origin_xyz_mm": [158, 0, 0], "origin_rpy_deg": [0, 90, 0]},
    "home_deg": [0, -90, 90, 0, 90, 0],
    "repeatability_mm": 0.05,
}

#: Where the fixture holds the work frame (panel centre, floor of the panel at z = 0).
T_BASE_WORK_DESIGN = (1150.0, 0.0, 450.0, 0.0, 0.0, 0.0)
SPHERE_CENTRES_BASE = ((800.0, -850.0, 350.0), (800.0, 850.0, 350.0))


def laser_plane() -> dict[str, Any]:
    """The plane through the projector ``(0, -b, 0)`` and the stand-off point, containing x."""
    towards_standoff = np.array([0.0, LASER_BASELINE_MM, STANDOFF_MM])
    normal = np.cross(towards_standoff, [1.0, 0.0, 0.0])
    normal /= np.linalg.norm(normal)
    d = float(normal @ [0.0, 0.0, STANDOFF_MM])
    if d < 0:
        normal, d = -normal, -d
    return {"normal": [float(v) for v in normal], "d_mm": d}


def camera(fx: float, dist: list[float]) -> dict[str, Any]:
    """A sensor's camera and laser entries: focal length ``fx`` (px), centred principal point."""
    w, h = IMAGE_SIZE_WH
    return {
        "K": [[fx, 0.0, (w - 1) / 2.0], [0.0, fx, (h - 1) / 2.0], [0.0, 0.0, 1.0]],
        "dist": dist,
        "image_size_wh": list(IMAGE_SIZE_WH),
        "laser_plane": laser_plane(),
        "standoff_mm": STANDOFF_MM,
    }


def _rounded_pose(T: FloatArray, decimals: int = 1) -> list[float]:
    return [round(float(v), decimals) for v in xyzabc_from_transform(T)]


def look_at(position: FloatArray, view: FloatArray, roll_deg: float) -> FloatArray:
    """``T_base_sensor`` of a sensor at ``position`` looking along ``view`` (+z), rolled."""
    z = view / np.linalg.norm(view)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z]) @ rot_z(roll_deg)
    return transform_from_rt(R, position)


def view_directions(down: FloatArray) -> Iterator[tuple[FloatArray, float]]:
    """Candidate viewing directions around ``down`` (tilts and azimuths) and rolls."""
    for tilt in (20.0, 35.0, 0.0, 50.0):
        for azimuth in range(0, 360, 45):
            tilted = rot_z(float(azimuth)) @ rot_x(tilt) @ np.array([0.0, 0.0, 1.0])
            helper = np.array([1.0, 0.0, 0.0]) if abs(down[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            x = np.cross(helper, down)
            x /= np.linalg.norm(x)
            frame = np.column_stack([x, np.cross(down, x), down])
            view = frame @ tilted
            for roll in range(0, 360, 30):
                yield view, float(roll)
            if tilt == 0.0:
                break


class Planner:
    """Taught poses by the nominal model: the first reachable candidate with margin."""

    def __init__(self, robot: dict[str, Any]) -> None:
        config = RobotConfig.model_validate(robot)
        self.model = KinematicModel.from_config(config)
        self.home = np.asarray(config.home_deg, dtype=float)

    def reachable(self, T_base_flange: FloatArray, min_flange_z: float) -> bool:
        """Whether the flange pose is reachable with margin, the flange above ``min_flange_z``."""
        if T_base_flange[2, 3] < min_flange_z:
            return False
        try:
            q = self.model.inverse(T_base_flange, self.home)
        except InputError:
            return False
        return self.model.within_limits(q, JOINT_MARGIN_DEG)

    def flange_for_view(
        self,
        target_base: FloatArray,
        down: FloatArray,
        T_flange_sensor: FloatArray,
        standoff: float,
        min_flange_z: float,
    ) -> FloatArray:
        """The first reachable flange pose that puts ``target_base`` at the sensor's stand-off."""
        for view, roll in view_directions(down):
            T_base_sensor = look_at(target_base - standoff * view, view, roll)
            T_base_flange = T_base_sensor @ invert(T_flange_sensor)
            if self.reachable(T_base_flange, min_flange_z):
                return T_base_flange
        raise RuntimeError(f"no reachable view of {target_base}")


def target_holes() -> tuple[list[list[float]], list[list[float]], FloatArray]:
    """Front holes ``[x, y, d]``, back holes, and ``T_front_back`` of the two-sided target."""
    T_front_back = transform_from_rt(rot_x(180.0), [0.02, -0.03, -TARGET_THICKNESS_MM])
    T_back_front = invert(T_front_back)
    front, back = [], []
    for r in range(TARGET_ROWS):
        for c in range(TARGET_COLS):
            x = (c - (TARGET_COLS - 1) / 2.0) * TARGET_PITCH_MM
            y = (r - (TARGET_ROWS - 1) / 2.0) * TARGET_PITCH_MM
            d = LARGE_HOLE_DIAMETER_MM if (r, c) == (0, 0) else HOLE_DIAMETER_MM
            front.append([x, y, d])
            p_back = T_back_front[:3, :3] @ [x, y, -TARGET_THICKNESS_MM] + T_back_front[:3, 3]
            back.append([round(float(p_back[0]), 6), round(float(p_back[1]), 6), d])
    return front, back, T_front_back


def panel_points() -> list[dict[str, Any]]:
    """The 58 feature points: nominal (work frame), kind and measuring sensor."""
    points: list[dict[str, Any]] = []

    def add(
        kind: str, xyz: tuple[float, float, float], sensor: str, rps: str | None = None
    ) -> None:
        points.append(
            {
                "name": f"P{len(points) + 1:02d}",
                "kind": kind,
                "nominal_work_mm": [float(v) for v in xyz],
                "tolerance_mm": 2.0,
                "sensor": sensor,
                "rps": rps,
            }
        )

    for side in (-1.0, 1.0):
        for x in np.linspace(-660.0, 660.0, 8):
            add("flange", (float(x), side * 585.0, 75.0 - 10.0 * side), "flex")
    for end in (-1.0, 1.0):
        for y in np.linspace(-450.0, 450.0, 6):
            add("edge", (end * 735.0, float(y), 60.0), "flex")
    for x in np.linspace(-560.0, 560.0, 5):
        for y in (-380.0, -130.0, 130.0, 380.0):
            well = -120.0 if abs(x) < 300 and abs(y) < 200 else 0.0
            add("hole", (float(x), y + 0.1 * x, well), "flex")
    underside = [
        ("hole", (-550.0, -300.0, -5.0), "B"),
        ("slot", (550.0, -300.0, -5.0), "A"),
        ("plane", (0.0, 450.0, -5.0), "C"),
        ("hole", (-400.0, 250.0, -5.0), None),
        ("hole", (400.0, 250.0, -5.0), None),
        ("hole", (-150.0, -60.0, -125.0), None),
        ("hole", (150.0, 60.0, -125.0), None),
        ("flange", (-650.0, 0.0, -5.0), None),
        ("flange", (650.0, 0.0, -5.0), None),
        ("hole", (0.0, -420.0, -5.0), None),
    ]
    for i, (kind, xyz, rps) in enumerate(underside):
        add(kind, xyz, f"S{i + 1:02d}", rps)
    return points


def paper_cell_document() -> dict[str, Any]:
    """The whole station document of the paper's cell, taught poses planned."""
    planner = Planner(KR16_2)
    T_base_work = transform_from_xyzabc(T_BASE_WORK_DESIGN)
    T_flange_flex_design = transform_from_xyzabc(_rounded_pose(PAPER_T_FLANGE_SENSOR))
    down = np.array([0.0, 0.0, -1.0])
    up = np.array([0.0, 0.0, 1.0])
    panel_top_z = T_base_work[2, 3] + 150.0

    points = panel_points()
    for point in points:
        if point["sensor"] != "flex":
            continue
        p_base = T_base_work[:3, :3] @ point["nominal_work_mm"] + T_base_work[:3, 3]
        T_flange = planner.flange_for_view(
            p_base, down, T_flange_flex_design, STANDOFF_MM, panel_top_z
        )
        point["taught_pose_xyzabc"] = _rounded_pose(T_flange, 3)

    front, back, T_front_back = target_holes()
    T_flex_front = transform_from_rt(rot_x(180.0), [0.0, 0.0, STANDOFF_MM])
    sensors: list[dict[str, Any]] = [
        {
            "name": "flex",
            "kind": "flexible",
            **camera(1800.0, [-0.08, 0.12, 0.0005, -0.0003, 0.0]),
            "design_pose_xyzabc": _rounded_pose(T_flange_flex_design),
        }
    ]
    rng = np.random.default_rng(2017)
    for point in points:
        if point["sensor"] == "flex":
            continue
        p_base = T_base_work[:3, :3] @ point["nominal_work_mm"] + T_base_work[:3, 3]
        tilt_axis = rot_z(float(rng.uniform(0, 360))) @ np.array([1.0, 0.0, 0.0])
        view = up + np.tan(np.radians(STATIONARY_TILT_DEG)) * tilt_axis
        view /= np.linalg.norm(view)
        T_base_stat = look_at(p_base - STANDOFF_MM * view, view, float(rng.uniform(0, 360)))
        calibration = None
        for roll in range(0, 360, 15):
            T_stat_back = transform_from_rt(rot_z(float(roll)) @ rot_x(180.0), [0, 0, STANDOFF_MM])
            T_base_front = T_base_stat @ T_stat_back @ invert(T_front_back)
            T_base_flange = T_base_front @ invert(T_flex_front) @ invert(T_flange_flex_design)
            if planner.reachable(T_base_flange, p_base[2] + 200.0):
                calibration = T_base_flange
                break
        if calibration is None:
            raise RuntimeError(f"no calibration pose for {point['sensor']}")
        fx = 1750.0 + 10.0 * len(sensors)
        k1 = round(float(rng.uniform(-0.12, -0.05)), 4)
        sensors.append(
            {
                "name": point["sensor"],
                "kind": "stationary",
                **camera(fx, [k1, 0.1, 0.0002, -0.0004, 0.0]),
                "design_pose_xyzabc": _rounded_pose(T_base_stat, 3),
                "calibration_pose_xyzabc": _rounded_pose(calibration, 3),
            }
        )

    spheres = []
    for i, centre in enumerate(SPHERE_CENTRES_BASE):
        spheres.append(
            {
                "name": f"sphere{i + 1}",
                "radius_mm": SPHERE_RADIUS_MM,
                "centre_base_mm": list(centre),
                "scan_poses": sphere_scan_poses(
                    planner, np.asarray(centre), T_flange_flex_design, laser_plane()
                ),
            }
        )

    outline_x = (TARGET_COLS + 1) * TARGET_PITCH_MM / 2.0
    outline_y = (TARGET_ROWS + 1) * TARGET_PITCH_MM / 2.0
    return {
        "name": "paper_cell",
        "description": (
            "Rear underbody inspection station of Liu et al. 2017, section 4.1: KUKA KR16-2 "
            "with a flexible laser-line sensor, 10 stationary sensors, 58 feature points."
        ),
        "robot": KR16_2,
        "sensors": sensors,
        "spheres": spheres,
        "target": {
            "rows": TARGET_ROWS,
            "cols": TARGET_COLS,
            "holes_front_mm": front,
            "holes_back_mm": back,
            "T_front_back": as_nested_list(T_front_back),
            "thickness_mm": TARGET_THICKNESS_MM,
            "plate_outline_mm": [
                [-outline_x, -outline_y],
                [outline_x, -outline_y],
                [outline_x, outline_y],
                [-outline_x, outline_y],
            ],
            "design_T_flex_front_xyzabc": _rounded_pose(T_flex_front),
        },
        "panel": {
            "name": "rear underbody panel",
            "size_mm": [1500.0, 1200.0],
            "design_T_base_work_xyzabc": list(T_BASE_WORK_DESIGN),
        },
        "points": [{k: v for k, v in p.items() if v is not None} for p in points],
    }


def sphere_scan_poses(
    planner: Planner,
    centre_base: FloatArray,
    T_flange_sensor: FloatArray,
    plane: dict[str, Any],
) -> list[dict[str, Any]]:
    """Four translation and six rotation scan poses of a sphere (section 4.2).

    Where the sphere centre sits in the sensor frame is planned in the laser plane's axes:
    ``a`` along the stripe (camera x), ``b`` along the plane away from it (mostly depth),
    ``h`` behind the plane, about the stand-off point ``(0, 0, standoff)``. The
    translations (:data:`TRANSLATION_SCANS`) spread the sphere over the field and the
    working range; the rotations (:data:`ROTATION_SCANS`) tilt the sensor about varied
    axes and put the sphere elsewhere in the view each time. The first orientation of the
    translations for which all ten poses are reachable with margin is taken.
    """
    n = np.asarray(plane["normal"])
    u1 = np.array([1.0, 0.0, 0.0])
    u2 = np.cross(n, u1)
    standoff_point = np.array([0.0, 0.0, STANDOFF_MM])

    def in_view(a: float, b: float, dh: float) -> FloatArray:
        return standoff_point + a * u1 + b * u2 + (SPHERE_PLANE_OFFSET_MM + dh) * n

    down = np.array([0.0, 0.0, -1.0])
    for view, roll in view_directions(down):
        R0 = look_at(np.zeros(3), view, roll)[:3, :3]
        poses = []
        for a, b, dh in TRANSLATION_SCANS:
            T_base_sensor = transform_from_rt(R0, centre_base - R0 @ in_view(a, b, dh))
            poses.append(("translation", T_base_sensor @ invert(T_flange_sensor)))
        for (a, b, dh), axis, angle in ROTATION_SCANS:
            k = np.asarray(axis) / np.linalg.norm(axis)
            R = R0 @ rotation_from_rotvec(np.radians(angle) * k)
            T_base_sensor = transform_from_rt(R, centre_base - R @ in_view(a, b, dh))
            poses.append(("rotation", T_base_sensor @ invert(T_flange_sensor)))
        if all(planner.reachable(T, centre_base[2] + 150.0) for _, T in poses):
            return [{"motion": m, "pose_xyzabc": _rounded_pose(T, 3)} for m, T in poses]
    raise RuntimeError(f"no reachable scan of the sphere at {centre_base}")


def main(argv: list[str]) -> None:
    """Write the paper cell's YAML to ``argv[0]`` (stdout when absent)."""
    text = (
        "# The paper's cell (Liu et al. 2017, section 4). Generated by backend/sim/design.py:\n"
        "# edit that file and regenerate rather than editing poses by hand.\n"
        + yaml.safe_dump(paper_cell_document(), sort_keys=False, default_flow_style=None, width=100)
    )
    if argv:
        Path(argv[0]).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main(sys.argv[1:])
