"""The station's configuration: one YAML file describes a cell (DESIGN.md, "Data").

A station YAML names the robot (its kinematic chain, URDF-like: one fixed origin and one
axis per joint), the laser-line sensors (camera intrinsics ``K``/``dist``, image size,
laser plane, and a *design* mounting pose used to plan robot moves — never a calibration),
the standard spheres, the two-sided hole target of the paper's section 3.2, the panel's
fixture pose and the feature points: nominal in the work frame, tolerance, the sensor that
measures each, the taught robot pose (KUKA ``xyzabc``) of each flexible point, and the RPS
role (``A`` slot, ``B`` hole, ``C`` plane, section 2.2) of the three locating points.

Units: millimetres; angles in degrees where a name says ``deg``; poses as KUKA
``[x, y, z, a, b, c]`` with ``R = Rz(a) Ry(b) Rx(c)`` (``backend.engine.frames``). Any
pose field ``<name>_xyzabc`` may instead be written ``<name>_xyzwpr: [x, y, z, w, p, r]``
(FANUC, ``R = Rz(r) Ry(p) Rx(w)``) or ``<name>_xyzq: [x, y, z, q1, q2, q3, q4]`` (ABB,
unit quaternion, scalar first); it is read into ``<name>_xyzabc`` (one form per pose).
A laser plane is the points ``p`` of the sensor frame with ``normal . p = d_mm``; the
normal is a unit vector pointing away from the sensor origin (``d_mm >= 0``).

:func:`load_station` reads a file; a file the model refuses raises
:class:`~backend.engine.errors.InputError` naming the offending field (``points[3].sensor``).
:func:`parse_station_yaml` refuses, before building anything, a text over
:data:`MAX_YAML_BYTES`, nested deeper than :data:`MAX_YAML_DEPTH` or holding more than
:data:`MAX_YAML_NODES` values once its aliases are expanded (a station file is some 20 kB,
6 deep, 2,100 values); names are 1-100 characters, as the API's.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationError,
    field_validator,
    model_validator,
)

from backend.engine.errors import InputError
from backend.engine.frames import (
    FloatArray,
    transform_from_form,
    transform_from_xyzabc,
    xyzabc_from_transform,
)
from backend.engine.run_rules import RULES, WESTERN_ELECTRIC

#: Brackets the field path in the message of a cross-section check (see ``_consistent``).
FIELD_MARK = "\u241f"

#: The default station: the paper's rear-underbody cell (section 4.1).
PAPER_CELL_PATH = Path(__file__).resolve().parent / "cells" / "paper_cell.yaml"

#: A station's, sensor's, joint's or point's name: 1-100 characters (as the API's names).
Name = Annotated[str, StringConstraints(min_length=1, max_length=100)]
#: The largest station text read, its deepest nesting, its most values (aliases expanded).
MAX_YAML_BYTES = 1 << 20
MAX_YAML_DEPTH = 20
MAX_YAML_NODES = 100_000
#: libyaml's parser when PyYAML has it: its scanner is linear where the pure-Python one
#: slows down on deep flow nesting (10,000 ``[`` took seconds before a refusal).
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

Vec3 = tuple[float, float, float]
XyzAbc = tuple[float, float, float, float, float, float]


#: The other makers' forms a pose field ``<name>_xyzabc`` may be written in, as
#: ``<name>_xyzwpr`` (FANUC) or ``<name>_xyzq`` (ABB); read into ``<name>_xyzabc``.
OTHER_POSE_FORMS = ("xyzwpr", "xyzq")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    @model_validator(mode="before")
    @classmethod
    def _pose_forms(cls, data: object) -> object:
        """``<name>_xyzwpr`` / ``<name>_xyzq`` read into the field ``<name>_xyzabc``.

        KUKA's angles of the same rotation: exactly the FANUC angles reversed
        (``[w, p, r] -> [r, p, w]``), and for a quaternion ``abc_from_rotation`` of it
        (the rotation back to 1e-15). Two forms of one pose, or a malformed one, are
        refused naming the key written (``points[3].taught_pose_xyzq``).
        """
        if not isinstance(data, dict):
            return data
        out = dict(data)
        for key in data:
            if not isinstance(key, str):
                continue
            name, _, form = key.rpartition("_")
            target = f"{name}_xyzabc"
            if form not in OTHER_POSE_FORMS or target not in cls.model_fields:
                continue
            given = [f"{name}_{f}" for f in ("xyzabc", *OTHER_POSE_FORMS) if f"{name}_{f}" in data]
            if len(given) > 1:
                raise ValueError(
                    f"{FIELD_MARK}.{key}{FIELD_MARK}one pose form only: "
                    f"{' and '.join(given)} are both given"
                )
            value = out.pop(key)
            if value is None:
                out[target] = None
                continue
            if not isinstance(value, list | tuple) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value
            ):
                raise ValueError(f"{FIELD_MARK}.{key}{FIELD_MARK}a pose is a list of numbers")
            try:
                T = transform_from_form(form, value, key)
            except InputError as exc:
                raise ValueError(f"{FIELD_MARK}.{key}{FIELD_MARK}{exc.message}") from exc
            if form == "xyzwpr":
                x, y, z, w, p, r = (float(v) for v in value)
                out[target] = (x, y, z, r, p, w)
            else:
                out[target] = tuple(float(v) for v in xyzabc_from_transform(T))
        return out


def _unit(vector: Vec3, tolerance: float, what: str, norm_name: str) -> Vec3:
    """``vector`` if its norm is 1 within ``tolerance``; else a refusal naming ``what``."""
    norm = float(np.linalg.norm(vector))
    if abs(norm - 1.0) > tolerance:
        raise ValueError(f"{what} must be a unit vector, {norm_name} = {norm:.6g}")
    return vector


class JointConfig(_Model):
    """One revolute joint: its fixed origin in the parent link frame, then its axis.

    ``T_parent_child(q) = T(origin_xyz_mm, origin_rpy_deg) @ Rot(axis, q + zero_offset)``,
    with ``origin_rpy_deg`` the URDF roll-pitch-yaw, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
    """

    name: Name
    origin_xyz_mm: Vec3
    origin_rpy_deg: Vec3 = (0.0, 0.0, 0.0)
    axis: Vec3
    limits_deg: tuple[float, float]

    @field_validator("axis")
    @classmethod
    def _unit_axis(cls, axis: Vec3) -> Vec3:
        return _unit(axis, 1e-9, "joint axis", "|axis|")

    @model_validator(mode="after")
    def _ordered_limits(self) -> JointConfig:
        if self.limits_deg[0] >= self.limits_deg[1]:
            raise ValueError("limits_deg must be [lower, upper] with lower < upper")
        return self


class FlangeConfig(_Model):
    """The fixed transform from the last link to the flange (KUKA ``$FLANGE``)."""

    origin_xyz_mm: Vec3
    origin_rpy_deg: Vec3 = (0.0, 0.0, 0.0)


class RobotConfig(_Model):
    """A 6-axis serial robot as a URDF-like chain of revolute joints."""

    model: Name
    joints: tuple[JointConfig, ...] = Field(min_length=6, max_length=6)
    flange: FlangeConfig
    home_deg: tuple[float, float, float, float, float, float]
    repeatability_mm: float = Field(gt=0)


class LaserPlane(_Model):
    """The laser plane in the sensor frame: points ``p`` with ``normal . p = d_mm``."""

    normal: Vec3
    d_mm: float = Field(ge=0)

    @field_validator("normal")
    @classmethod
    def _unit_normal(cls, normal: Vec3) -> Vec3:
        return _unit(normal, 1e-6, "laser plane normal", "|n|")

    def as_tuple(self) -> tuple[FloatArray, float]:
        """``(normal (3,), d)`` as the engine's sphere fit takes it."""
        return np.asarray(self.normal, dtype=float), float(self.d_mm)


class SensorConfig(_Model):
    """A laser-line sensor: its camera, its laser plane and its design mounting pose.

    ``design_pose_xyzabc`` is where the cell's drawing puts the sensor: relative to the
    flange (``T_flange_sensor``) for the flexible sensor, to the robot base
    (``T_base_sensor``) for a stationary one. It plans robot moves; the calibration finds
    the real pose. ``calibration_pose_xyzabc`` (stationary sensors) is the taught flange
    pose that holds the target's back face in this sensor's view and its front face in the
    flexible sensor's (section 3.2).
    """

    name: Name
    kind: Literal["flexible", "stationary"]
    K: tuple[Vec3, Vec3, Vec3]
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    image_size_wh: tuple[int, int]
    laser_plane: LaserPlane
    standoff_mm: float = Field(gt=0)
    design_pose_xyzabc: XyzAbc
    calibration_pose_xyzabc: XyzAbc | None = None

    @field_validator("K")
    @classmethod
    def _intrinsics(cls, K: tuple[Vec3, Vec3, Vec3]) -> tuple[Vec3, Vec3, Vec3]:
        M = np.asarray(K, dtype=float)
        if M[0, 0] <= 0 or M[1, 1] <= 0 or M[1, 0] != 0 or np.any(M[2] != [0.0, 0.0, 1.0]):
            raise ValueError("K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        return K

    def K_array(self) -> FloatArray:
        """``K`` as a (3, 3) array."""
        return np.asarray(self.K, dtype=float)

    def dist_array(self) -> FloatArray:
        """OpenCV ``[k1, k2, p1, p2, k3]`` as a (5,) array."""
        return np.asarray(self.dist, dtype=float)

    def design_pose(self) -> FloatArray:
        """The design mounting pose as a (4, 4) transform."""
        return transform_from_xyzabc(self.design_pose_xyzabc)

    def calibration_pose(self) -> FloatArray:
        """The taught target-holding flange pose (4, 4); :class:`InputError` if none."""
        if self.calibration_pose_xyzabc is None:
            raise InputError(f"sensor {self.name} has no calibration pose", "sensor")
        return transform_from_xyzabc(self.calibration_pose_xyzabc)


class ScanPoseConfig(_Model):
    """One taught flange pose of the sphere scan and its kind of motion (Eq. 9-14)."""

    motion: Literal["translation", "rotation"]
    pose_xyzabc: XyzAbc


class SphereConfig(_Model):
    """A standard sphere fixed in the workspace (section 4.2): design centre in base, and
    the taught flange poses that scan it (translations share one orientation)."""

    name: Name
    radius_mm: float = Field(gt=0)
    centre_base_mm: Vec3
    scan_poses: tuple[ScanPoseConfig, ...] = ()


#: Each target face's frame has ``+z`` out of that face, and a camera sees its face from
#: outside: the contract's ``face_toward_camera`` of both views of a target capture (the
#: one that tells a pattern symmetric about its marker from its mirror image).
FACE_TOWARD_CAMERA = True


class TargetConfig(_Model):
    """The two-sided planar hole target of section 3.2, carried on the connecting rod.

    Each face has its own frame, ``+z`` out of that face (:data:`FACE_TOWARD_CAMERA`);
    ``holes_*_mm`` rows are ``[x, y, diameter]`` of the same through-holes in that face's
    frame, in the same order.
    ``T_front_back`` (pre-measured on a CMM) maps back-face coordinates into the front
    face's frame. ``design_T_flex_front_xyzabc`` is where the rod holds the front face
    relative to the flexible sensor (planning only).
    """

    rows: int = Field(gt=0)
    cols: int = Field(gt=0)
    holes_front_mm: tuple[Vec3, ...]
    holes_back_mm: tuple[Vec3, ...]
    T_front_back: tuple[
        tuple[float, float, float, float],
        tuple[float, float, float, float],
        tuple[float, float, float, float],
        tuple[float, float, float, float],
    ]
    thickness_mm: float = Field(gt=0)
    plate_outline_mm: tuple[tuple[float, float], ...] = Field(min_length=3)
    design_T_flex_front_xyzabc: XyzAbc

    @model_validator(mode="after")
    def _same_holes(self) -> TargetConfig:
        if len(self.holes_front_mm) != self.rows * self.cols:
            raise ValueError(f"holes_front_mm must list rows*cols = {self.rows * self.cols}")
        if len(self.holes_back_mm) != len(self.holes_front_mm):
            raise ValueError("holes_back_mm must list the same holes as holes_front_mm")
        return self

    def T_front_back_array(self) -> FloatArray:
        """``T_front_back`` as a (4, 4) array."""
        return np.asarray(self.T_front_back, dtype=float)


class PanelConfig(_Model):
    """The part and its fixture: size, and where the fixture holds the work frame."""

    name: Name
    size_mm: tuple[float, float]
    design_T_base_work_xyzabc: XyzAbc


class PointConfig(_Model):
    """One feature point: nominal in the work frame, tolerance, how it is measured."""

    name: Name
    kind: Literal["hole", "slot", "edge", "flange", "plane"]
    nominal_work_mm: Vec3
    tolerance_mm: float = Field(gt=0)
    sensor: Name
    taught_pose_xyzabc: XyzAbc | None = None
    rps: Literal["A", "B", "C"] | None = None


class DriftCheckConfig(_Model):
    """How the station watches its robot's drift (``docs/robot_calibration.md``, Drift
    check): the verdict's limit, whether a plausible update of a check that is out is put
    in force by itself, how often the line checks, and the bounds of a plausible update."""

    limit_mm: float = Field(default=0.05, gt=0)
    auto_apply: bool = False
    #: The simulated line (``hvi run``) checks after every this many products (0: never).
    every_n_products: int = Field(default=0, ge=0)
    n_scans: int = Field(default=10, ge=6, le=30)
    zero_bound_deg: float = Field(default=0.1, gt=0)
    growth_bound_ppm: float = Field(default=500.0, gt=0)
    offset_bound_mm: float = Field(default=1.0, gt=0)


class MasterCheckConfig(_Model):
    """How the station watches its stationary sensors with a master part
    (``docs/robot_calibration.md``, Master-part check): the master's serial, how many loads
    its reference and each check take and how many readings a stationary sensor averages
    per load, the verdict's limit, whether a plausible update of a
    check that is out is put in force by itself, how often the simulated line checks, and
    the bounds of a plausible update."""

    serial: Annotated[str, StringConstraints(min_length=1, max_length=100)] = "MASTER"
    reference_loads: int = Field(default=5, ge=1, le=20)
    loads: int = Field(default=2, ge=1, le=10)
    #: Readings each stationary sensor averages per load (the cell's program for the
    #: master: the sensors read while the robot moves to the flexible points).
    stationary_reads: int = Field(default=8, ge=1, le=100)
    limit_mm: float = Field(default=0.05, gt=0)
    auto_apply: bool = False
    shift_bound_mm: float = Field(default=0.25, gt=0)
    rotation_bound_deg: float = Field(default=0.05, gt=0)
    fit_limit_mm: float = Field(default=0.15, gt=0)


class SpcConfig(_Model):
    """Which run rules the station's control charts and alarms apply
    (:mod:`backend.engine.run_rules`: the Western Electric ``WE1``-``WE4`` by default, or
    Nelson's eight ``N1``-``N8``, any subset), and over how many of the latest products
    the line's alarm list reads each point and axis. In control, the Western Electric
    rules raise about 12 alarms per 1,000 points of one vector, Nelson's eight about 16
    (measured on 200,000 normal points), so a cell of 174 vectors sees some on every
    product: choose the rules per station."""

    rules: tuple[str, ...] = Field(default=WESTERN_ELECTRIC, min_length=1, max_length=len(RULES))
    window_products: int = Field(default=200, ge=20, le=5000)

    @field_validator("rules")
    @classmethod
    def _known(cls, rules: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [r for r in rules if r not in RULES]
        if unknown:
            raise ValueError(f"no run rule {unknown[0]!r}; the rules are {list(RULES)}")
        if len(set(rules)) != len(rules):
            raise ValueError("a rule is named twice")
        return rules


class StationConfig(_Model):
    """A whole cell, as the station YAML describes it."""

    name: Name
    description: Annotated[str, StringConstraints(max_length=2000)] = ""
    robot: RobotConfig
    sensors: tuple[SensorConfig, ...]
    spheres: tuple[SphereConfig, ...] = Field(min_length=1)
    target: TargetConfig
    panel: PanelConfig
    points: tuple[PointConfig, ...] = Field(min_length=3)
    drift_check: DriftCheckConfig = DriftCheckConfig()
    spc: SpcConfig = SpcConfig()
    master_check: MasterCheckConfig = MasterCheckConfig()

    @model_validator(mode="after")
    def _consistent(self) -> StationConfig:
        problem = self.cross_check()
        if problem is not None:
            field, message = problem
            raise ValueError(f"{FIELD_MARK}{field}{FIELD_MARK}{message}")
        return self

    def cross_check(self) -> tuple[str, str] | None:
        """The first inconsistency between sections as ``(field, message)``, or ``None``."""
        names = [s.name for s in self.sensors]
        for i, name in enumerate(names):
            if names.index(name) != i:
                return f"sensors[{i}].name", f"sensor name {name!r} is used twice"
        flexible_sensors = [i for i, s in enumerate(self.sensors) if s.kind == "flexible"]
        if len(flexible_sensors) != 1:
            return (
                "sensors",
                f"a station has exactly one flexible sensor, found {len(flexible_sensors)}",
            )
        point_names = [p.name for p in self.points]
        kinds = {s.name: s.kind for s in self.sensors}
        for i, point in enumerate(self.points):
            where = f"points[{i}]"
            if point_names.index(point.name) != i:
                return f"{where}.name", f"point name {point.name!r} is used twice"
            if point.sensor not in kinds:
                return f"{where}.sensor", f"unknown sensor {point.sensor!r}"
            flexible = kinds[point.sensor] == "flexible"
            if flexible and point.taught_pose_xyzabc is None:
                return (
                    f"{where}.taught_pose_xyzabc",
                    "a flexible point needs taught_pose_xyzabc (KUKA), or "
                    "taught_pose_xyzwpr (FANUC) or taught_pose_xyzq (ABB)",
                )
            if not flexible and point.taught_pose_xyzabc is not None:
                return f"{where}.taught_pose_xyzabc", "a stationary point has no taught pose"
            if point.rps is not None and flexible:
                return f"{where}.rps", "RPS points are measured by stationary sensors"
        roles = sorted(p.rps for p in self.points if p.rps is not None)
        if roles != ["A", "B", "C"]:
            return "points", f"exactly one point each must have rps A, B and C, found {roles}"
        return None

    @property
    def flexible_sensor(self) -> SensorConfig:
        """The robot-carried sensor."""
        return next(s for s in self.sensors if s.kind == "flexible")

    @property
    def stationary_sensors(self) -> tuple[SensorConfig, ...]:
        """The fixed sensors under the part, in file order."""
        return tuple(s for s in self.sensors if s.kind == "stationary")

    def sensor(self, name: str) -> SensorConfig:
        """The sensor called ``name``; :class:`InputError` if there is none."""
        for sensor in self.sensors:
            if sensor.name == name:
                return sensor
        raise InputError(f"no sensor {name!r} in station {self.name!r}", "sensor")

    def point(self, name: str) -> PointConfig:
        """The feature point called ``name``; :class:`InputError` if there is none."""
        for point in self.points:
            if point.name == name:
                return point
        raise InputError(f"no point {name!r} in station {self.name!r}", "point")

    def with_image_scale(self, scale: float) -> StationConfig:
        """This station with every camera's resolution scaled by ``scale`` (same field of
        view, same lens): ``K`` scaled about the pixel-centre convention's origin
        (``c' = (c + 0.5) s - 0.5``), image sizes rounded. For fast simulations."""
        sensors = []
        for sensor in self.sensors:
            K = sensor.K_array()
            K_scaled = K.copy()
            K_scaled[:2, :2] *= scale
            K_scaled[:2, 2] = (K[:2, 2] + 0.5) * scale - 0.5
            w, h = sensor.image_size_wh
            rows = tuple(tuple(float(v) for v in row) for row in K_scaled)
            sensors.append(
                sensor.model_copy(
                    update={"K": rows, "image_size_wh": (round(w * scale), round(h * scale))}
                )
            )
        return self.model_copy(update={"sensors": tuple(sensors)})

    def rps_point(self, role: str) -> PointConfig:
        """The locating point with RPS role ``role`` (``"A"``, ``"B"`` or ``"C"``)."""
        return next(p for p in self.points if p.rps == role)


def _field_path(location: tuple[int | str, ...]) -> str:
    path = ""
    for part in location:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path


def station_from_dict(data: object) -> StationConfig:
    """Validate a parsed station document.

    Raises
    ------
    InputError
        The first problem, with its field path (``sensors[2].K``).
    """
    if not isinstance(data, dict):
        raise InputError("a station file is a mapping at the top level", "")
    try:
        return StationConfig.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        message, field = str(first["msg"]), _field_path(tuple(first["loc"]))
        if FIELD_MARK in message:
            _, marked, message = message.split(FIELD_MARK, 2)
            # A mark starting with "." names a key of the model that refused.
            field = f"{field}{marked}" if marked.startswith(".") and field else marked.lstrip(".")
        raise InputError(message, field) from exc


def _check_shape(text: str, field: str) -> None:
    """Refuse a text too large, too deep or too many values, from libyaml's events (no
    document is built)."""
    if len(text) > MAX_YAML_BYTES:
        raise InputError(f"a station file is at most {MAX_YAML_BYTES} characters", field)
    sizes: dict[str, int] = {}
    # One open collection per level: its anchor and the values it holds so far.
    open_: list[tuple[str | None, int]] = [(None, 0)]

    def add(count: int) -> None:
        anchor, held = open_[-1]
        open_[-1] = (anchor, held + count)
        if open_[0][1] + sum(h for _, h in open_[1:]) > MAX_YAML_NODES:
            raise InputError(f"a station file holds at most {MAX_YAML_NODES} values", field)

    try:
        for event in yaml.parse(text, Loader=_LOADER):
            if isinstance(event, yaml.CollectionStartEvent):
                if len(open_) > MAX_YAML_DEPTH:
                    raise InputError(
                        f"a station file is nested at most {MAX_YAML_DEPTH} deep", field
                    )
                open_.append((event.anchor, 0))
            elif isinstance(event, yaml.CollectionEndEvent):
                anchor, held = open_.pop()
                if anchor is not None:
                    sizes[anchor] = held + 1
                add(held + 1)
            elif isinstance(event, yaml.ScalarEvent):
                if event.anchor is not None:
                    sizes[event.anchor] = 1
                add(1)
            elif isinstance(event, yaml.AliasEvent):
                add(sizes.get(event.anchor or "", 1))
    except yaml.YAMLError as exc:
        raise InputError(f"not valid YAML: {exc}", field) from exc


def parse_station_yaml(text: str, field: str = "body") -> object:
    """The document of a station YAML ``text``, its shape checked first (size, depth,
    values: :data:`MAX_YAML_BYTES` ...); refusals name ``field``.

    Raises
    ------
    InputError
        Not YAML, or over one of the limits.
    """
    _check_shape(text, field)
    try:
        return yaml.load(text, Loader=_LOADER)
    except (yaml.YAMLError, RecursionError) as exc:
        raise InputError(f"not valid YAML: {exc}", field) from exc


def load_station(path: Path | str = PAPER_CELL_PATH) -> StationConfig:
    """Read and validate a station YAML (default: the paper's cell).

    Raises
    ------
    InputError
        The file is missing, is not YAML, or the model refuses it (field named).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read station file {path}: {exc.strerror}", "path") from exc
    return station_from_dict(parse_station_yaml(text, "path"))
