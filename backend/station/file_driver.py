"""Replaying captures recorded on a real cell (data brought in on a USB stick).

A recording is a folder of *steps*, one per robot position, in the order they were taken::

    DIR/
      station.yaml          optional: the cell's configuration (default: the paper's cell)
      steps/
        000/                a step without pose.txt: taken wherever the robot was
          points.csv        (stationary points of a product, for instance)
        001/
          pose.txt          the flange pose the controller reported, KUKA "x y z a b c"
                            (mm, degrees, R = Rz(a) Ry(b) Rx(c)), one line; or instead
                            pose_xyzwpr.txt, FANUC "x y z w p r" (R = Rz(r) Ry(p) Rx(w)),
                            or pose_xyzq.txt, ABB "x y z q1 q2 q3 q4" (unit quaternion,
                            scalar first): one pose file per step
          joints.txt        optional: the six joint angles the controller reported,
                            degrees, one line (needed by a robot calibration's scans)
          flex.csv          a laser profile from sensor "flex": header "x,y,z", one row
                            per point in the sensor frame (mm); empty cells = nothing seen
          flex.png          an image from sensor "flex"'s camera (8-bit grey or colour)
          S01.png           ... any sensor, by its name in the station file
          points.csv        feature readings taken here: header "point,x,y,z"
                            (sensor frame, mm)

Step folder names sort in the order taken (``000``, ``001``, ...). :class:`FileDriver`
replays them: moving to a pose selects the next step (from the current one on) whose
recorded pose matches it to :data:`POSE_TOLERANCE_MM` / :data:`POSE_TOLERANCE_DEG`;
captures and readings come from the current step's files, and a stationary point's
reading may also come from a step without ``pose.txt``. :class:`FileRecorder` writes this
layout from any other driver (``hvi sim export`` uses it).
"""

from __future__ import annotations

import contextlib
import csv
import io
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.engine.errors import InputError
from backend.engine.frames import (
    POSE_FORMS,
    FloatArray,
    rotation_between_deg,
    transform_from_form,
    xyzabc_from_transform,
)
from backend.station.config import StationConfig, load_station
from backend.station.driver import DriverProxy, StationDriver

POSE_TOLERANCE_MM = 0.05
POSE_TOLERANCE_DEG = 0.01
#: A step's pose file and the form it holds (``backend.engine.frames.POSE_FORMS``).
POSE_FILES = {"pose.txt": "xyzabc", "pose_xyzwpr.txt": "xyzwpr", "pose_xyzq.txt": "xyzq"}


@dataclass(frozen=True)
class Step:
    """One recorded robot position and what was captured there."""

    name: str
    folder: Path
    T_base_flange: FloatArray | None
    joints_deg: FloatArray | None


def _read_numbers(path: Path, count: int) -> FloatArray:
    try:
        values = np.array([float(v) for v in path.read_text(encoding="utf-8").split()])
    except ValueError as exc:
        raise InputError(f"{path.name} must hold {count} numbers", str(path)) from exc
    if values.shape != (count,) or not np.all(np.isfinite(values)):
        raise InputError(f"{path.name} must hold {count} finite numbers", str(path))
    return values


def read_pose_file(folder: Path) -> FloatArray | None:
    """The flange pose of a step folder from its one pose file (:data:`POSE_FILES`), or
    ``None`` when it has none.

    Raises
    ------
    InputError
        Naming the file: not the form's count of finite numbers, a quaternion off unit
        length (``frames.QUATERNION_NORM_TOLERANCE``); naming the folder: two pose files.
    """
    found = [name for name in POSE_FILES if (folder / name).exists()]
    if len(found) > 1:
        raise InputError(
            f"step {folder.name} holds {' and '.join(found)}: one pose file per step", str(folder)
        )
    if not found:
        return None
    path = folder / found[0]
    form = POSE_FILES[found[0]]
    return transform_from_form(form, _read_numbers(path, POSE_FORMS[form]), str(path))


def read_profile_csv(path: Path) -> FloatArray:
    """A profile CSV (header ``x,y,z``; empty cells = nothing seen) as ``(N, 3)`` with NaN."""
    rows = list(csv.reader(io.StringIO(path.read_text(encoding="utf-8"))))
    if not rows or [c.strip() for c in rows[0]] != ["x", "y", "z"]:
        raise InputError("a profile CSV starts with the header x,y,z", str(path))
    out = np.full((len(rows) - 1, 3), np.nan)
    for i, row in enumerate(rows[1:]):
        cells = [c.strip() for c in row] + [""] * (3 - len(row))
        if all(c == "" for c in cells[:3]):
            continue
        try:
            out[i] = [float(c) for c in cells[:3]]
        except ValueError as exc:
            raise InputError(f"row {i + 2} is not three numbers", str(path)) from exc
    return out


def write_profile_csv(path: Path, profile: FloatArray) -> None:
    """Write ``(N, 3)`` points (NaN rows as empty cells) in the profile CSV layout."""
    lines = ["x,y,z"]
    for row in np.asarray(profile, dtype=float):
        lines.append(",".join("" if not np.isfinite(v) else f"{v:.6f}" for v in row))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _read_points_csv(path: Path) -> dict[str, FloatArray]:
    rows = list(csv.DictReader(io.StringIO(path.read_text(encoding="utf-8"))))
    readings: dict[str, FloatArray] = {}
    for row in rows:
        try:
            readings[row["point"]] = np.array([float(row[k]) for k in ("x", "y", "z")])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError("points.csv rows are point,x,y,z", str(path)) from exc
    return readings


class FileDriver:
    """Replays a recorded folder (layout in the module docstring).

    Parameters
    ----------
    directory : Path
    station : StationConfig, optional
        Default: ``DIR/station.yaml`` when present, else the paper's cell.

    Raises
    ------
    InputError
        The folder has no ``steps/`` or a step's files are malformed.
    """

    def __init__(self, directory: Path | str, station: StationConfig | None = None) -> None:
        self.directory = Path(directory)
        steps_dir = self.directory / "steps"
        if not steps_dir.is_dir():
            raise InputError(f"{self.directory} has no steps/ folder", "directory")
        if station is None:
            yaml_path = self.directory / "station.yaml"
            station = load_station(yaml_path) if yaml_path.exists() else load_station()
        self._station = station
        self.steps: list[Step] = []
        for folder in sorted(p for p in steps_dir.iterdir() if p.is_dir()):
            joints = folder / "joints.txt"
            self.steps.append(
                Step(
                    folder.name,
                    folder,
                    read_pose_file(folder),
                    _read_numbers(joints, 6) if joints.exists() else None,
                )
            )
        self._current = next((i for i, s in enumerate(self.steps) if s.T_base_flange is None), -1)

    @property
    def station(self) -> StationConfig:
        return self._station

    @property
    def current_step(self) -> Step | None:
        """The step the replay is at, ``None`` before the first move."""
        return self.steps[self._current] if self._current >= 0 else None

    def _select(self, matches: list[int], field: str, what: str) -> None:
        later = [i for i in matches if i > self._current]
        if not later and not matches:
            raise InputError(f"no recorded step at {what}", field)
        self._current = (later or matches)[0]

    def move_to_pose(self, T_base_flange: FloatArray) -> None:
        T = np.asarray(T_base_flange, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError("a pose is a finite 4x4 matrix", "T_base_flange")
        matches = [
            i
            for i, s in enumerate(self.steps)
            if s.T_base_flange is not None
            and np.linalg.norm(s.T_base_flange[:3, 3] - T[:3, 3]) <= POSE_TOLERANCE_MM
            and rotation_between_deg(s.T_base_flange[:3, :3], T[:3, :3]) <= POSE_TOLERANCE_DEG
        ]
        xyzabc = " ".join(f"{v:.3f}" for v in xyzabc_from_transform(T))
        self._select(matches, "T_base_flange", f"the flange pose xyzabc [{xyzabc}]")

    def move_to_joints(self, joints_deg: FloatArray) -> None:
        q = np.asarray(joints_deg, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise InputError("joint angles must be 6 finite numbers in degrees", "joints_deg")
        matches = [
            i
            for i, s in enumerate(self.steps)
            if s.joints_deg is not None and np.max(np.abs(s.joints_deg - q)) <= POSE_TOLERANCE_DEG
        ]
        self._select(matches, "joints_deg", f"the joint angles {np.round(q, 3).tolist()}")

    def _step(self, field: str) -> Step:
        step = self.current_step
        if step is None:
            raise InputError("nothing recorded before the first robot move", field)
        return step

    def read_flange_pose(self) -> FloatArray:
        step = self._step("T_base_flange")
        if step.T_base_flange is None:
            raise InputError(
                f"step {step.name} has no pose file ({', '.join(POSE_FILES)})", "T_base_flange"
            )
        return step.T_base_flange.copy()

    def read_joints(self) -> FloatArray:
        step = self._step("joints_deg")
        if step.joints_deg is None:
            raise InputError(
                f"step {step.name} has no joints.txt: no joint angles were recorded there",
                "joints_deg",
            )
        return step.joints_deg.copy()

    def capture_profile(self, sensor: str) -> FloatArray:
        self._station.sensor(sensor)
        step = self._step("sensor")
        path = step.folder / f"{sensor}.csv"
        if not path.exists():
            raise InputError(f"no profile from {sensor} recorded at step {step.name}", "sensor")
        return read_profile_csv(path)

    def capture_image(self, sensor: str) -> NDArray[np.uint8]:
        self._station.sensor(sensor)
        step = self._step("sensor")
        path = step.folder / f"{sensor}.png"
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.exists() else None
        if image is None:
            raise InputError(f"no image from {sensor} recorded at step {step.name}", "sensor")
        if image.dtype != np.uint8:
            raise InputError(f"{path.name} is not an 8-bit image", "sensor")
        return np.asarray(image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))

    def measure_point(self, point: str) -> FloatArray:
        config = self._station.point(point)
        stationary = self._station.sensor(config.sensor).kind == "stationary"
        candidates = [] if self.current_step is None else [self.current_step]
        if stationary:
            candidates += [s for s in self.steps if s.T_base_flange is None]
        for step in candidates:
            path = step.folder / "points.csv"
            if path.exists() and point in (readings := _read_points_csv(path)):
                return readings[point]
        where = "this step" if self.current_step is None else f"step {self.current_step.name}"
        raise InputError(f"no reading of {point} recorded at {where}", "point")


class FileRecorder(DriverProxy):
    """A driver that passes every call to ``driver`` and records it in the file layout.

    A move starts a new step (``001``, ``002``, ...) holding the reported pose and joints
    (the driver's :meth:`read_joints`; the commanded ones if it has none); captures and
    readings before the first move go to step ``000``.
    """

    def __init__(self, driver: StationDriver, directory: Path | str) -> None:
        super().__init__(driver)
        self.directory = Path(directory)
        self._count = 0
        self._folder = self.directory / "steps" / "000"
        self._points: list[tuple[str, FloatArray]] = []

    def _new_step(self, joints_deg: FloatArray | None) -> None:
        self._count += 1
        self._folder = self.directory / "steps" / f"{self._count:03d}"
        self._folder.mkdir(parents=True, exist_ok=True)
        self._points = []
        pose = xyzabc_from_transform(self.driver.read_flange_pose())
        (self._folder / "pose.txt").write_text(
            " ".join(f"{v:.6f}" for v in pose) + "\n", encoding="utf-8"
        )
        # A replay without recorded joints keeps the commanded ones, if any.
        with contextlib.suppress(InputError):
            joints_deg = self.driver.read_joints()
        if joints_deg is not None:
            (self._folder / "joints.txt").write_text(
                " ".join(f"{v:.6f}" for v in joints_deg) + "\n", encoding="utf-8"
            )

    def move_to_pose(self, T_base_flange: FloatArray) -> None:
        self.driver.move_to_pose(T_base_flange)
        self._new_step(None)

    def move_to_joints(self, joints_deg: FloatArray) -> None:
        self.driver.move_to_joints(joints_deg)
        self._new_step(np.asarray(joints_deg, dtype=float))

    def capture_profile(self, sensor: str) -> FloatArray:
        profile = self.driver.capture_profile(sensor)
        self._folder.mkdir(parents=True, exist_ok=True)
        write_profile_csv(self._folder / f"{sensor}.csv", profile)
        return profile

    def capture_image(self, sensor: str) -> NDArray[np.uint8]:
        image = self.driver.capture_image(sensor)
        self._folder.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(self._folder / f"{sensor}.png"), image)
        return image

    def measure_point(self, point: str) -> FloatArray:
        p = self.driver.measure_point(point)
        self._folder.mkdir(parents=True, exist_ok=True)
        self._points.append((point, p))
        lines = ["point,x,y,z"] + [f"{n},{v[0]:.6f},{v[1]:.6f},{v[2]:.6f}" for n, v in self._points]
        (self._folder / "points.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
        return p
