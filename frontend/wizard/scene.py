"""The cell in 3D: one viser scene node per frame, named after it.

Node names follow the frame chain (``T_base_flange`` -> ``/base/flange``, the flexible
sensor on it -> ``/base/flange/sensor``), so viser's scene tree composes the transforms
exactly as the station does:

- ``/base``: the robot base (the global frame); ``/base/links/A1`` ... ``/base/links/A6``
  the joints' frames, drawn with the links between them (the station YAML's kinematic
  chain, the one the simulator moves);
- ``/base/flange``; ``/base/flange/sensor`` with its ``frustum`` and ``laser`` plane;
  ``/base/flange/sensor/target`` the target's front face on its rod;
- ``/base/S01`` ... each stationary sensor with its ``frustum``;
- ``/base/sphere1`` ...; ``/base/work`` the panel with its feature ``points``;
- ``/base/stripes/scan_01`` ... the stripes taken, each with its fitted ``circle``;
- ``/base/plan/pose_01`` ... a robot calibration's planned flange poses (nominal model);
- ``/base/new/...`` the frames a new calibration would give (review step).

The scene is in metres (viser's default camera and grid), the station's millimetres
divided by 1000. Sensor frames are the active calibration when there is one, else the
design pose of the station YAML.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ParamSpec, TypeVar

import numpy as np
import viser

from backend.engine.frames import FloatArray, wxyz_from_rotation

MM = 1e-3
#: Toggle groups of the GUI: label -> scene nodes it shows or hides.
ROBOT_COLOR = (240, 140, 30)
STATIONARY_COLOR = (40, 110, 220)
FLEX_COLOR = (220, 40, 40)
NEW_COLOR = (30, 170, 60)
PLAN_COLOR = (150, 60, 200)


def pose_kwargs(T: FloatArray | Sequence[Sequence[float]]) -> dict[str, Any]:
    """``wxyz`` and ``position`` (m) of a 4x4 transform in mm, as viser takes them."""
    M = np.asarray(T, dtype=float)
    return {"wxyz": wxyz_from_rotation(M[:3, :3]), "position": M[:3, 3] * MM}


def frustum_kwargs(sensor: Mapping[str, Any]) -> dict[str, Any]:
    """A camera frustum's vertical field of view (rad) and aspect from ``K`` and size."""
    w, h = sensor["image_size_wh"]
    fy = float(sensor["K"][1][1])
    return {"fov": 2.0 * float(np.arctan2(h / 2.0, fy)), "aspect": w / h}


def laser_quad_mm(sensor: Mapping[str, Any], depth_mm: float = 60.0) -> FloatArray:
    """The laser plane inside the camera's view, stand-off +- ``depth_mm``: (4, 3) mm.

    Corners of the quadrilateral where the plane ``n . p = d`` crosses the depths
    ``standoff -+ depth_mm``, as wide as the image at each depth (sensor frame).
    """
    n = np.asarray(sensor["laser_plane"]["normal"], dtype=float)
    d = float(sensor["laser_plane"]["d_mm"])
    w, _ = sensor["image_size_wh"]
    fx = float(sensor["K"][0][0])
    u = np.cross(n, [0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.cross(n, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    p0 = d * n
    corners = []
    for z in (sensor["standoff_mm"] - depth_mm, sensor["standoff_mm"] + depth_mm):
        b = 0.0 if abs(v[2]) < 1e-09 else (z - p0[2]) / v[2]
        half = z * w / (2.0 * fx)
        corners += [p0 + b * v - half * u, p0 + b * v + half * u]
    return np.array([corners[0], corners[1], corners[3], corners[2]])


def circle_points_mm(
    centre: Sequence[float], radius: float, normal: Sequence[float], n: int = 64
) -> FloatArray:
    """``n + 1`` points of a circle (closed), mm, in the frame of ``centre``/``normal``."""
    c, nrm = np.asarray(centre, dtype=float), np.asarray(normal, dtype=float)
    nrm = nrm / np.linalg.norm(nrm)
    a = np.cross(nrm, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(nrm, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(nrm, a)
    t = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return c + radius * (np.outer(np.cos(t), a) + np.outer(np.sin(t), b))


def polyline_segments(points: FloatArray) -> FloatArray:
    """Consecutive points as line segments ``(N - 1, 2, 3)``."""
    return np.stack([points[:-1], points[1:]], axis=1)


_P = ParamSpec("_P")
_R = TypeVar("_R")


def _serialised(method: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run a scene method under the scene's lock.

    The wizard redraws from two threads (its once-a-second poll and the technician's
    action): unserialised, one could remove a node while the other re-creates it, which
    viser refuses ("Cannot assign to 'visible' on a removed ... Handle").
    """

    @functools.wraps(method)
    def locked(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with args[0]._lock:  # type: ignore[attr-defined]
            return method(*args, **kwargs)

    return locked


class CellScene:
    """Draws a cell state into one client's scene and keeps it up to date.

    Parameters
    ----------
    scene : viser.SceneApi
        The client's scene (``client.scene``): each browser has its own.
    """

    def __init__(self, scene: viser.SceneApi) -> None:
        self.scene = scene
        self.moves = -1
        self.sensor_poses: dict[str, FloatArray] = {}
        self._drawn_static = False
        self.target_mounted = False
        self.nodes: dict[str, Any] = {}
        self.sphere_centres_mm: dict[str, FloatArray] = {}
        self._lock = threading.RLock()

    def _node(self, name: str, handle: Any) -> None:
        self.nodes[name] = handle

    @_serialised
    def draw(self, state: Mapping[str, Any], sensor_poses: Mapping[str, FloatArray]) -> None:
        """Draw everything (first call) or move what moved (robot, sensor frames)."""
        poses = {k: np.asarray(v, dtype=float) for k, v in sensor_poses.items()}
        changed = poses.keys() != self.sensor_poses.keys() or any(
            not np.array_equal(T, self.sensor_poses[k]) for k, T in poses.items()
        )
        self.sensor_poses = poses
        if not self._drawn_static:
            self._draw_static(state)
            self._draw_sensors(state)
            self._drawn_static = True
        elif changed:
            self._draw_sensors(state)
        if state["moves"] != self.moves or self.moves < 0:
            self._draw_robot(state)
            self.moves = int(state["moves"])

    def _group(self, name: str) -> None:
        """An axis-less parent node that shows or hides its children together."""
        visible = self.nodes[name].visible if name in self.nodes else True
        self._node(name, self.scene.add_frame(name, show_axes=False, visible=visible))

    def _empty(self, group: str, *others: str) -> None:
        """Remove ``group`` with everything under it (and the nodes ``others``); the group
        comes back empty, shown or hidden as it was."""
        for name in (group, *others):
            self.scene.remove_by_name(name)
        self._group(group)

    def _draw_static(self, state: Mapping[str, Any]) -> None:
        s = self.scene
        self._node("/base", s.add_frame("/base", axes_length=0.25, axes_radius=0.008))
        for group in ("/base/links", "/base/stripes", "/base/new", "/base/plan"):
            self._group(group)
        s.add_grid("/grid", width=4.0, height=4.0, position=(1.0, 0.0, 0.0))
        for sphere in state["spheres"]:
            self.sphere_centres_mm[sphere["name"]] = np.asarray(sphere["centre_base_mm"])
            name = f"/base/{sphere['name']}"
            self._node(
                name,
                s.add_icosphere(
                    name,
                    radius=sphere["radius_mm"] * MM,
                    color=(200, 200, 200),
                    position=np.asarray(sphere["centre_base_mm"]) * MM,
                ),
            )
        panel = state["panel"]
        work = s.add_frame(
            "/base/work", axes_length=0.15, axes_radius=0.005, **pose_kwargs(panel["T_base_work"])
        )
        self._node("/base/work", work)
        lx, ly = panel["size_mm"]
        points = np.array([p["nominal_work_mm"] for p in panel["points"]], dtype=float)
        centre = points.mean(axis=0)
        s.add_box(
            "/base/work/panel",
            color=(170, 170, 160),
            dimensions=(lx * MM, ly * MM, 0.002),
            position=(centre[0] * MM, centre[1] * MM, centre[2] * MM - 0.004),
            opacity=0.35,
        )
        kinds = {sensor["name"]: sensor["kind"] for sensor in state["sensors"]}
        colors = np.array(
            [
                FLEX_COLOR if kinds[p["sensor"]] == "flexible" else STATIONARY_COLOR
                for p in panel["points"]
            ],
            dtype=np.uint8,
        )
        self._node(
            "/base/work/points",
            s.add_point_cloud(
                "/base/work/points", points=points * MM, colors=colors, point_size=0.015
            ),
        )

    def _draw_sensors(self, state: Mapping[str, Any]) -> None:
        s = self.scene
        for sensor in state["sensors"]:
            pose = self.sensor_poses.get(sensor["name"], np.asarray(sensor["design_pose"]))
            if sensor["kind"] == "flexible":
                name, color = "/base/flange/sensor", FLEX_COLOR
            else:
                name, color = f"/base/{sensor['name']}", STATIONARY_COLOR
            self._node(
                name, s.add_frame(name, axes_length=0.08, axes_radius=0.004, **pose_kwargs(pose))
            )
            s.add_camera_frustum(
                f"{name}/frustum",
                scale=0.06,
                thickness=0.002,
                color=color,
                **frustum_kwargs(sensor),
            )
            if sensor["kind"] == "flexible":
                quad = laser_quad_mm(sensor) * MM
                s.add_mesh_simple(
                    f"{name}/laser",
                    vertices=quad,
                    faces=np.array([[0, 1, 2], [0, 2, 3]]),
                    color=(255, 30, 30),
                    opacity=0.35,
                    side="double",
                )
                self._draw_target(f"{name}/target", state["target"])
            else:
                s.add_label(f"{name}/label", sensor["name"], position=(0.0, 0.0, -0.03))

    def _draw_target(self, name: str, target: Mapping[str, Any]) -> None:
        """The target's front face on its rod; hidden until the technician mounts it."""
        s = self.scene
        visible = self.nodes[name].visible if name in self.nodes else self.target_mounted
        self._node(
            name,
            s.add_frame(
                name,
                axes_length=0.05,
                axes_radius=0.003,
                visible=visible,
                **pose_kwargs(target["T_flex_front"]),
            ),
        )
        outline = np.asarray(target["plate_outline_mm"], dtype=float)
        vertices = np.column_stack([outline, np.zeros(len(outline))]) * MM
        faces = np.array([[0, i, i + 1] for i in range(1, len(outline) - 1)])
        s.add_mesh_simple(
            f"{name}/plate", vertices=vertices, faces=faces, color=(235, 235, 235), side="double"
        )
        holes = np.asarray(target["holes_front_mm"], dtype=float)
        s.add_point_cloud(
            f"{name}/holes",
            points=np.column_stack([holes[:, :2], np.full(len(holes), 0.5)]) * MM,
            colors=(20, 20, 20),
            point_size=0.004,
        )

    def _draw_robot(self, state: Mapping[str, Any]) -> None:
        s = self.scene
        robot = state["robot"]
        links = np.asarray(robot["T_base_links"], dtype=float)
        chain = np.vstack([[0.0, 0.0, 0.0], links[:, :3, 3]]) * MM
        s.add_line_segments(
            "/base/links/arm",
            points=polyline_segments(chain),
            colors=ROBOT_COLOR,
            thickness=0.05,
        )
        for i, joint in enumerate(robot["joint_names"]):
            name = f"/base/links/{joint}"
            self._node(
                name,
                s.add_frame(name, axes_length=0.06, axes_radius=0.003, **pose_kwargs(links[i])),
            )
        flange = robot["T_base_flange"]
        self._node(
            "/base/flange",
            s.add_frame(
                "/base/flange",
                axes_length=0.07,
                axes_radius=0.004,
                **pose_kwargs(flange if flange is not None else links[-1]),
            ),
        )

    # --- per-step overlays -----------------------------------------------------------
    @_serialised
    def draw_stripe(
        self,
        index: int,
        T_base_sensor: FloatArray,
        profile_mm: Sequence[Sequence[float] | None],
        fit: Mapping[str, Any] | None,
        bad: bool,
    ) -> None:
        """Scan ``index``'s stripe and fitted circle where they were, base frame."""
        name = f"/base/stripes/scan_{index + 1:02d}"
        self.scene.add_frame(name, show_axes=False, **pose_kwargs(T_base_sensor))
        points = np.array([p for p in profile_mm if p is not None], dtype=float).reshape(-1, 3)
        self.scene.add_point_cloud(
            f"{name}/stripe",
            points=points * MM,
            colors=(255, 60, 60) if bad else (255, 200, 0),
            point_size=0.002,
        )
        if fit is not None:
            circle = circle_points_mm(
                fit["circle_centre_mm"], fit["circle_radius_mm"], fit["plane_normal"]
            )
            self.scene.add_line_segments(
                f"{name}/circle",
                points=polyline_segments(circle * MM),
                colors=(0, 200, 255),
                thickness=0.0008,
            )

    @_serialised
    def clear_stripes(self) -> None:
        """Remove the stripes drawn (a new scan plan)."""
        self._empty("/base/stripes")

    @_serialised
    def draw_plan(self, T_base_flange: Sequence[FloatArray], spheres: Sequence[str]) -> None:
        """A robot scan plan's flange poses (small frames, purple) and a line from each to
        the sphere it scans, under ``/base/plan``."""
        self._empty("/base/plan")
        centres = {
            name: np.asarray(self.sphere_centres_mm.get(name, (np.nan,) * 3), dtype=float)
            for name in set(spheres)
        }
        segments = []
        for i, (T, sphere) in enumerate(zip(T_base_flange, spheres, strict=True)):
            M = np.asarray(T, dtype=float)
            self.scene.add_frame(
                f"/base/plan/pose_{i + 1:02d}",
                axes_length=0.03,
                axes_radius=0.002,
                origin_color=PLAN_COLOR,
                **pose_kwargs(M),
            )
            if np.all(np.isfinite(centres[sphere])):
                segments.append([M[:3, 3] * MM, centres[sphere] * MM])
        if segments:
            self.scene.add_line_segments(
                "/base/plan/rays",
                points=np.asarray(segments, dtype=float),
                colors=PLAN_COLOR,
                thickness=0.001,
            )

    @_serialised
    def clear_plan(self) -> None:
        """Remove a robot scan plan's poses."""
        self._empty("/base/plan")

    @_serialised
    def clear_new_frames(self) -> None:
        """Remove the frames of a new calibration (activated or dropped)."""
        self._empty("/base/new", "/base/flange/sensor_new")

    @_serialised
    def draw_new_frames(self, new_poses: Mapping[str, FloatArray], flexible: str) -> None:
        """The frames a new calibration gives, beside the active ones (``/base/new``)."""
        for sensor, T in new_poses.items():
            name = "/base/flange/sensor_new" if sensor == flexible else f"/base/new/{sensor}"
            self.scene.add_frame(
                name, axes_length=0.1, axes_radius=0.006, origin_color=NEW_COLOR, **pose_kwargs(T)
            )

    @_serialised
    def set_visible(self, prefix: str, visible: bool) -> None:
        """Show or hide the node ``prefix`` (its children follow it)."""
        handle = self.nodes.get(prefix)
        if handle is not None:
            handle.visible = visible
