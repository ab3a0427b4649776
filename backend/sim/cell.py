"""The simulated inspection cell: the paper's station (section 4) with a ground truth.

:class:`SimulatedCell` holds one virtual cell, drawn from a seed: a robot with this robot's
kinematic errors (:mod:`backend.sim.robot`), the flexible sensor on its true hand-eye and
ten stationary sensors on their true mounts (:mod:`backend.sim.sensors`), two standard
spheres, the two-sided target on its rod, and the line's panels with their CMM
(:mod:`backend.sim.panel`, :mod:`backend.sim.cmm`). It does what the real cell does:

- move the robot (nominal inverse kinematics) and report the *nominal* flange pose;
- capture a laser stripe (the visible, lit arc on a sphere) or a camera image (the target
  face in view) from a sensor, rendered by :mod:`backend.sim.render`;
- measure a feature point of the part in the fixture, in the sensor's frame.

For the line PLC's bridge, :meth:`SimulatedCell.measure_product` measures a whole product
(each flexible point from its taught pose) and :meth:`SimulatedCell.cmm_measure` gives the
CMM's reading of the same part. Everything is deterministic for the cell seed and, per
product, for ``(serial, seed)``.

Time enters through the shop temperature: a product measured ``day`` days after the
calibration sees the shop ``temperature_trend_k_per_day * day`` warmer (plus a daily
scatter); the robot's links and the part grow with it. This is the drift a per-point
offset fixed on early products cannot follow (section 4.3's one-month follow-up).
:meth:`SimulatedCell.set_day` puts the whole cell on a shop day instead (one scatter per
calendar day): every move, sphere profile and reading after it, and the products loaded
with no day of their own, see that day's warm robot and sensors (a drift check between
products). Robot time is counted: PTP moves (:class:`backend.sim.robot.MotionTime`) and
profiles (:data:`PROFILE_TIME_S`), :attr:`SimulatedCell.robot_time_s`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.engine.errors import InputError
from backend.engine.frames import (
    FloatArray,
    as_nested_list,
    invert,
    rotation_from_rotvec,
    transform_from_rt,
    transform_from_xyzabc,
)
from backend.sim.cmm import cmm_measure as cmm_read
from backend.sim.panel import ClampedPart, PanelProcess, PanelVariation, Part
from backend.sim.render import laser_stripe_on_sphere, render_target_image
from backend.sim.robot import KinematicModel, RobotErrors, SimRobot
from backend.sim.sensors import PAPER_T_FLANGE_SENSOR, SimSensor
from backend.station.config import StationConfig

#: How far from its stand-off (mm) a feature may be and still be in a sensor's view.
DEPTH_OF_FIELD_MM = 60.0

# Independent random streams of one cell seed (the second word of each generator's seed).
_STREAM_CELL, _STREAM_ROBOT, _STREAM_CAPTURE, _STREAM_PART, _STREAM_MEASURE, _STREAM_CMM = range(6)
_STREAM_CERTIFICATE = 6
_STREAM_SHOP = 7
#: A repeated measurement of the same part (MSA studies): its own clamping and noise.
_STREAM_REPEAT = 8
#: A part's loads after its first (:meth:`SimulatedCell.remeasure_product`: the master
#: part's). The same index as :data:`_STREAM_REPEAT` under another key's shape: a part is
#: a master remeasured or an MSA study's repeated part, not both.
_STREAM_REMEASURE = 8

#: Time a laser-line profile takes (a few frames averaged at the sensor's rate), s.
PROFILE_TIME_S = 0.1


#: The robot's periodic transmission error (a stream apart from the others).
_STREAM_TRANSMISSION = 20

#: Standard deviation of the sphere-distance certificate (a CMM's), mm.
CERTIFICATE_SIGMA_MM = 0.002


@dataclass(frozen=True)
class SimParams:
    """Every error and noise level of the simulated cell (mm, deg, K, grey levels)."""

    robot: RobotErrors = field(default_factory=RobotErrors)
    panel: PanelVariation = field(default_factory=PanelVariation)
    stationary_mount_sigma_mm: float = 3.0
    stationary_mount_sigma_deg: float = 0.5
    target_mount_sigma_mm: float = 1.0
    target_mount_sigma_deg: float = 0.5
    sphere_place_sigma_mm: float = 2.0
    feature_noise_mm: float = 0.04
    sensor_thermal_drift_mm_per_k: float = 0.015
    profile_points: int = 400
    profile_noise_mm: float = 0.01
    profile_outlier_rate: float = 0.01
    image_blur_px: float = 0.8
    image_noise_sigma: float = 2.0
    image_vignetting: float = 0.25
    #: Samples per axis in edge pixels (anti-aliasing to 1 / s^2 of a grey step).
    image_supersample: int = 8
    cmm_sigma_mm: float = 0.005
    #: Effective growth of the arm per kelvin (cast aluminium links, warm motors).
    robot_expansion_per_k: float = 23e-6
    temperature_trend_k_per_day: float = 0.25
    temperature_daily_sigma_k: float = 1.0

    @classmethod
    def noise_free(cls) -> SimParams:
        """A perfect cell: nominal robot, exact sensors and CMM, constant temperature.

        Mounting errors and part variation stay: they are truths to be recovered.
        """
        return cls(
            robot=RobotErrors(
                0.0, 0.0, 0.0, 0.0, 0.0, (0.0,) * 6, transmission_amplitude_deg=(0.0, 0.0)
            ),
            panel=replace(PanelVariation(), clamp_deformation_sigma_mm=0.0),
            feature_noise_mm=0.0,
            sensor_thermal_drift_mm_per_k=0.0,
            profile_noise_mm=0.0,
            profile_outlier_rate=0.0,
            image_blur_px=0.0,
            image_noise_sigma=0.0,
            image_vignetting=0.0,
            cmm_sigma_mm=0.0,
            temperature_trend_k_per_day=0.0,
            temperature_daily_sigma_k=0.0,
        )


@dataclass(frozen=True)
class CellTruth:
    """What the calibration should find, and what the cell really is.

    Attributes
    ----------
    T_flange_flex : ndarray, shape (4, 4)
        The flexible sensor's hand-eye (section 4.2's matrix on SO(3)).
    T_base_sensor : dict of str to ndarray (4, 4)
        Each stationary sensor's true mount.
    T_flex_front : ndarray, shape (4, 4)
        Where the rod holds the target's front face, flexible sensor frame.
    T_front_back : ndarray, shape (4, 4)
    sphere_centres_base_mm : dict of str to ndarray (3,)
    robot : KinematicModel
        This robot's true geometry at the calibration temperature.
    """

    T_flange_flex: FloatArray
    T_base_sensor: dict[str, FloatArray]
    T_flex_front: FloatArray
    T_front_back: FloatArray
    sphere_centres_base_mm: dict[str, FloatArray]
    robot: KinematicModel

    def as_json(self) -> dict[str, Any]:
        """JSON-safe truth (``truth.json`` of an export)."""
        return {
            "T_flange_flex": as_nested_list(self.T_flange_flex),
            "T_base_sensor": {k: as_nested_list(v) for k, v in self.T_base_sensor.items()},
            "T_flex_front": as_nested_list(self.T_flex_front),
            "T_front_back": as_nested_list(self.T_front_back),
            "sphere_centres_base_mm": {
                k: [float(c) for c in v] for k, v in self.sphere_centres_base_mm.items()
            },
            "robot_zero_offsets_deg": [float(v) for v in self.robot.zero_offsets_deg],
        }


@dataclass(frozen=True)
class PointReading:
    """One feature point's raw reading, as the PLC bridge posts it.

    Attributes
    ----------
    point, sensor : str
    p_sensor_mm : ndarray, shape (3,)
        The feature in the measuring sensor's frame.
    T_base_flange : ndarray (4, 4) or None
        The controller's reported flange pose, for flexible points.
    joints_deg : ndarray (6,) or None
        The controller's joint angles with that pose (a KRC's ``$AXIS_ACT``), for flexible
        points: a robot calibration needs them, since a pose alone does not tell the wrist
        branch.
    """

    point: str
    sensor: str
    p_sensor_mm: FloatArray
    T_base_flange: FloatArray | None
    joints_deg: FloatArray | None = None

    def as_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "point": self.point,
            "sensor": self.sensor,
            "p_sensor_mm": [float(v) for v in self.p_sensor_mm],
            "T_base_flange": None
            if self.T_base_flange is None
            else as_nested_list(self.T_base_flange),
        }
        if self.joints_deg is not None:
            out["joints_deg"] = [float(v) for v in self.joints_deg]
        return out


@dataclass(frozen=True)
class ProductReading:
    """A whole product's raw readings, in the station's point order."""

    serial: str
    readings: tuple[PointReading, ...]

    def as_json(self) -> dict[str, Any]:
        return {"serial": self.serial, "readings": [r.as_json() for r in self.readings]}


def _product_key(serial: str, seed: int) -> list[int]:
    return [zlib.crc32(serial.encode("utf-8")), int(seed)]


def _small_motion(rng: np.random.Generator, sigma_mm: float, sigma_deg: float) -> FloatArray:
    return transform_from_rt(
        rotation_from_rotvec(np.radians(rng.normal(0.0, sigma_deg, 3))),
        rng.normal(0.0, sigma_mm, 3),
    )


def _motion_of(translation_mm: FloatArray, rotation_deg: FloatArray) -> FloatArray:
    """The rigid motion (4, 4) of a translation (3,) mm and a rotation vector (3,) deg;
    :class:`InputError` naming the one that is not three finite numbers."""
    parts = []
    for field_name, value in (("translation_mm", translation_mm), ("rotation_deg", rotation_deg)):
        v = np.asarray(value, dtype=float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise InputError(f"{field_name} must be three finite numbers", field_name)
        parts.append(v)
    return transform_from_rt(rotation_from_rotvec(np.radians(parts[1])), parts[0])


class SimulatedCell:
    """A virtual hybrid inspection cell with ground truth, deterministic for ``seed``.

    Parameters
    ----------
    station : StationConfig
        The cell's design (the default: ``backend/station/cells/paper_cell.yaml``).
    seed : int
        Draws this cell's robot errors, sensor mounts, sphere places and process mean.
    params : SimParams
        Error and noise levels; :meth:`SimParams.noise_free` for a perfect cell.
    """

    def __init__(self, station: StationConfig, seed: int, params: SimParams | None = None) -> None:
        self.station = station
        self.seed = int(seed)
        self.params = params or SimParams()
        p = self.params
        rng = np.random.default_rng([self.seed, _STREAM_CELL])
        nominal = KinematicModel.from_config(station.robot)
        true_robot = nominal.with_errors(
            rng, p.robot.link_sigma_mm, p.robot.origin_angle_sigma_deg, p.robot.zero_sigma_deg
        ).with_compliance(np.asarray(p.robot.compliance_rad_per_nm), np.asarray(p.robot.masses_kg))
        # Its own stream: the transmission error leaves every other draw of the seed as it was.
        true_robot = true_robot.with_transmission(
            p.robot.draw_transmission(np.random.default_rng([self.seed, _STREAM_TRANSMISSION]))
        )
        self.sensors: dict[str, SimSensor] = {}
        T_base_sensor: dict[str, FloatArray] = {}
        for s in station.sensors:
            if s.kind == "flexible":
                mount = PAPER_T_FLANGE_SENSOR
            else:
                mount = s.design_pose() @ _small_motion(
                    rng, p.stationary_mount_sigma_mm, p.stationary_mount_sigma_deg
                )
                T_base_sensor[s.name] = mount
            normal, d = s.laser_plane.as_tuple()
            self.sensors[s.name] = SimSensor(
                s.name,
                s.kind,
                s.K_array(),
                s.dist_array(),
                s.image_size_wh,
                normal,
                d,
                mount,
                p.feature_noise_mm,
                rng.normal(0.0, p.sensor_thermal_drift_mm_per_k, 3),
            )
        target = station.target
        T_flex_front = transform_from_xyzabc(target.design_T_flex_front_xyzabc) @ _small_motion(
            rng, p.target_mount_sigma_mm, p.target_mount_sigma_deg
        )
        spheres = {
            s.name: np.asarray(s.centre_base_mm) + rng.normal(0.0, p.sphere_place_sigma_mm, 3)
            for s in station.spheres
        }
        self.truth = CellTruth(
            T_flange_flex=PAPER_T_FLANGE_SENSOR,
            T_base_sensor=T_base_sensor,
            T_flex_front=T_flex_front,
            T_front_back=target.T_front_back_array(),
            sphere_centres_base_mm=spheres,
            robot=true_robot,
        )
        self.sphere_radius_mm = {s.name: s.radius_mm for s in station.spheres}
        self.panels = PanelProcess(station, rng, p.panel)
        self.thermal_zero_drift_deg_per_k = rng.normal(0.0, p.robot.thermal_zero_drift_deg_per_k, 6)
        self.T_base_work_fixture = transform_from_xyzabc(station.panel.design_T_base_work_xyzabc)
        self.robot = SimRobot(
            nominal,
            true_robot,
            p.robot.joint_noise_deg,
            np.random.default_rng([self.seed, _STREAM_ROBOT]),
            np.asarray(station.robot.home_deg, dtype=float),
        )
        self._captures = 0
        self._product: ClampedPart | None = None
        self._measure_rng: np.random.Generator | None = None
        self._delta_k = 0.0
        self._day: float | None = None
        #: Seconds the flexible sensor spent taking profiles (the robot's time is
        #: ``robot.motion_time_s``).
        self.profile_time_s = 0.0
        self._holes_front = np.asarray(target.holes_front_mm, dtype=float)
        self._holes_back = np.asarray(target.holes_back_mm, dtype=float)
        outline = np.asarray(target.plate_outline_mm, dtype=float)
        self._outline_front = outline
        T_back_front = invert(self.truth.T_front_back)
        corners = np.column_stack([outline, np.full(len(outline), -target.thickness_mm)])
        self._outline_back = (corners @ T_back_front[:3, :3].T + T_back_front[:3, 3])[:, :2]

    # --- the robot -------------------------------------------------------------------
    def move_flange(self, T_base_flange: FloatArray) -> FloatArray:
        """Command a flange pose; returns the joint angles the controller chose (deg)."""
        return self.robot.move_flange(np.asarray(T_base_flange, dtype=float))

    def move_joints(self, q_deg: FloatArray) -> None:
        """Command joint angles, degrees."""
        self.robot.move_joints(q_deg)

    def reported_flange_pose(self) -> FloatArray:
        """The controller's ``T_base_flange``: the nominal model of the commanded joints."""
        return self.robot.reported_flange_pose()

    def _T_base_sensor_true(self, sensor: SimSensor) -> FloatArray:
        if sensor.kind == "flexible":
            return self.robot.true_flange_pose() @ sensor.T_mount_sensor
        return sensor.T_mount_sensor

    def knock_sensor(
        self, name: str, translation_mm: FloatArray, rotation_deg: FloatArray
    ) -> FloatArray:
        """Knock stationary sensor ``name`` on its mount: its true ``T_base_sensor`` becomes
        ``T_base_sensor @ T_delta``, a motion in the sensor's own frame.

        Parameters
        ----------
        name : str
            A stationary sensor of the cell.
        translation_mm : ndarray, shape (3,)
            How far the sensor moves, mm, along its own axes.
        rotation_deg : ndarray, shape (3,)
            The turn it takes, a rotation vector in degrees, its own axes.

        Returns
        -------
        T_base_sensor : ndarray, shape (4, 4)
            The new true mount (also in ``truth.T_base_sensor``); readings taken from now on
            see it, the calibration in force does not know it.

        Raises
        ------
        InputError
            Unknown sensor or the flexible one (``sensor``); a motion not three finite
            numbers (``translation_mm`` / ``rotation_deg``).
        """
        sensor = self.sensor(name)
        if sensor.kind != "stationary":
            raise InputError(f"sensor {name!r} is not a stationary sensor", "sensor")
        motion = {}
        given = (("translation_mm", translation_mm), ("rotation_deg", rotation_deg))
        for field_name, value in given:
            v = np.asarray(value, dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InputError(f"{field_name} must be three finite numbers", field_name)
            motion[field_name] = v
        T_delta = transform_from_rt(
            rotation_from_rotvec(np.radians(motion["rotation_deg"])), motion["translation_mm"]
        )
        T_base_sensor = sensor.T_mount_sensor @ T_delta
        self.sensors[name] = replace(sensor, T_mount_sensor=T_base_sensor)
        self.truth = replace(
            self.truth, T_base_sensor={**self.truth.T_base_sensor, name: T_base_sensor}
        )
        return T_base_sensor

    def sensor(self, name: str) -> SimSensor:
        """The simulated sensor ``name``; :class:`InputError` naming ``sensor`` if unknown."""
        if name not in self.sensors:
            raise InputError(f"no sensor {name!r} in this cell", "sensor")
        return self.sensors[name]

    def _next_capture_seed(self) -> list[int]:
        self._captures += 1
        return [self.seed, _STREAM_CAPTURE, self._captures]

    # --- captures --------------------------------------------------------------------
    def capture_profile(self, sensor_name: str) -> FloatArray:
        """The laser profile ``(N, 3)`` the sensor sees now (NaN rows: nothing seen).

        The stripe is the visible, lit arc of the laser plane on the sphere in view (the
        one giving the most points); with no sphere in view every row is NaN.
        """
        sensor = self.sensor(sensor_name)
        p = self.params
        T_sensor_base = invert(self._T_base_sensor_true(sensor))
        seed = int(np.random.default_rng(self._next_capture_seed()).integers(2**31))
        best = np.full((p.profile_points, 3), np.nan)
        self.profile_time_s += PROFILE_TIME_S
        # A warm sensor reads everything shifted by its thermal drift, the stripe too.
        shift = self._delta_k * sensor.thermal_drift_mm_per_k
        for name, centre in self.truth.sphere_centres_base_mm.items():
            c_sensor = T_sensor_base[:3, :3] @ centre + T_sensor_base[:3, 3] + shift
            profile = laser_stripe_on_sphere(
                c_sensor,
                self.sphere_radius_mm[name],
                sensor.laser_plane,
                sensor.K,
                sensor.image_size_wh,
                p.profile_points,
                p.profile_noise_mm,
                p.profile_outlier_rate,
                seed,
            )
            if np.sum(np.isfinite(profile[:, 0])) > np.sum(np.isfinite(best[:, 0])):
                best = profile
        return best

    def target_face_pose(self, sensor_name: str) -> FloatArray:
        """True ``T_sensor_face`` of the target face this sensor looks at (4, 4).

        The flexible sensor sees the front face, a stationary sensor the back face.
        """
        sensor = self.sensor(sensor_name)
        T_base_front = (
            self.robot.true_flange_pose() @ self.truth.T_flange_flex @ self.truth.T_flex_front
        )
        T_base_face = (
            T_base_front if sensor.kind == "flexible" else T_base_front @ self.truth.T_front_back
        )
        return invert(self._T_base_sensor_true(sensor)) @ T_base_face

    def capture_image(self, sensor_name: str) -> NDArray[np.uint8]:
        """The sensor camera's 8-bit grey image of the target face it looks at."""
        sensor = self.sensor(sensor_name)
        p = self.params
        flexible = sensor.kind == "flexible"
        seed = int(np.random.default_rng(self._next_capture_seed()).integers(2**31))
        return render_target_image(
            sensor.K,
            sensor.dist,
            self.target_face_pose(sensor_name),
            self._holes_front if flexible else self._holes_back,
            sensor.image_size_wh,
            self._outline_front if flexible else self._outline_back,
            seed,
            blur_px=p.image_blur_px,
            noise_sigma=p.image_noise_sigma,
            vignetting=p.image_vignetting,
            supersample=p.image_supersample,
        )

    def certified_sphere_distance_mm(self, first: str, second: str) -> float:
        """The certificate of the two standard spheres' centre distance, mm: the true
        distance as a CMM measured it (``CERTIFICATE_SIGMA_MM``), the same for a seed."""
        centres = self.truth.sphere_centres_base_mm
        for name, field_name in ((first, "first"), (second, "second")):
            if name not in centres:
                raise InputError(f"no sphere {name!r} in this cell", field_name)
        rng = np.random.default_rng([self.seed, _STREAM_CERTIFICATE])
        distance = float(np.linalg.norm(centres[first] - centres[second]))
        return distance + float(rng.normal(0.0, CERTIFICATE_SIGMA_MM))

    # --- maintenance -----------------------------------------------------------------
    def replace_flexible_sensor(
        self, translation_mm: FloatArray, rotation_deg: FloatArray
    ) -> FloatArray:
        """Replace the robot-carried sensor: the new one sits on its mount a little off
        the old one's place, its true hand-eye ``T_flange_sensor @ T_delta`` (a motion in
        the old sensor's own frame). The target's rod is held by the sensor, so it moves
        with it (``truth.T_flex_front`` is kept in the sensor's frame).

        Parameters
        ----------
        translation_mm : ndarray, shape (3,)
            How far the new sensor sits from the old one, mm, along the old one's axes.
        rotation_deg : ndarray, shape (3,)
            Its turn from the old one, a rotation vector in degrees, the old one's axes.

        Returns
        -------
        T_flange_sensor : ndarray, shape (4, 4)
            The new true hand-eye (also in ``truth.T_flange_flex``); readings taken from now
            on see it, the calibration in force does not know it.

        Raises
        ------
        InputError
            A motion not three finite numbers (``translation_mm`` / ``rotation_deg``).
        """
        T_delta = _motion_of(translation_mm, rotation_deg)
        name = self.station.flexible_sensor.name
        sensor = self.sensors[name]
        T_flange_sensor = sensor.T_mount_sensor @ T_delta
        self.sensors[name] = replace(sensor, T_mount_sensor=T_flange_sensor)
        self.truth = replace(self.truth, T_flange_flex=T_flange_sensor)
        return T_flange_sensor

    # --- products --------------------------------------------------------------------
    def shop_delta_k(self, day: float, rng: np.random.Generator) -> float:
        """Shop temperature above the calibration's, ``day`` days after it."""
        p = self.params
        scatter = rng.normal(0.0, p.temperature_daily_sigma_k) if day > 0 else 0.0
        return float(p.temperature_trend_k_per_day * day + scatter)

    def shop_delta_k_of_day(self, day: float) -> float:
        """The shop's temperature above the calibration's on shop time ``day``: the trend
        plus one scatter per calendar day (drawn per cell seed and day), the state
        :meth:`set_day` puts the cell in."""
        p = self.params
        if day <= 0:
            return float(p.temperature_trend_k_per_day * day)
        rng = np.random.default_rng([self.seed, _STREAM_SHOP, int(np.floor(day))])
        return float(
            p.temperature_trend_k_per_day * day + rng.normal(0.0, p.temperature_daily_sigma_k)
        )

    def _warm(self, delta_k: float) -> None:
        self.robot.set_thermal_state(
            delta_k * self.params.robot_expansion_per_k, delta_k * self.thermal_zero_drift_deg_per_k
        )
        self._delta_k = delta_k

    def set_day(self, day: float) -> float:
        """Set the shop time to ``day`` days after the calibration: the robot warms and the
        sensors drift for that day's temperature (:meth:`shop_delta_k_of_day`), seen by
        every move, profile and reading from now on, and by the products loaded with no
        ``day`` of their own. Returns the shop's temperature above the calibration's, K."""
        if not np.isfinite(day) or day < 0:
            raise InputError("the shop day must be a number of days >= 0", "day")
        self._day = float(day)
        self._warm(self.shop_delta_k_of_day(self._day))
        return self._delta_k

    @property
    def day(self) -> float | None:
        """The shop time of :meth:`set_day` (``None``: products keep their own day)."""
        return self._day

    @property
    def robot_time_s(self) -> float:
        """Robot time spent so far: moves (:attr:`SimRobot.motion_time_s`) and profiles."""
        return self.robot.motion_time_s + self.profile_time_s

    def part(self, serial: str, seed: int) -> Part:
        """The physical part ``(serial, seed)``: the same part every time it is asked for."""
        rng = np.random.default_rng([self.seed, _STREAM_PART, *_product_key(serial, seed)])
        return self.panels.make_part(serial, rng)

    def load_product(
        self, serial: str, seed: int, day: float | None = None, *, repeat: int = 0
    ) -> ClampedPart:
        """Clamp part ``(serial, seed)`` in the fixture, ``day`` days after the calibration
        (its own temperature scatter); with no ``day``, at the shop time of :meth:`set_day`
        (that day's temperature), else on day 0. ``repeat`` k >= 1 loads the same physical
        part again (an MSA study's repeat): clamping, temperature scatter, robot and sensor
        noise of its own; ``repeat=0`` is the part's first (and usual) loading."""
        key = [self.seed, _STREAM_MEASURE, *_product_key(serial, seed)]
        rng = np.random.default_rng(key if repeat == 0 else [*key, _STREAM_REPEAT, repeat])
        if day is None and self._day is not None:
            delta_k = self.shop_delta_k_of_day(self._day)
        else:
            delta_k = self.shop_delta_k(0.0 if day is None else day, rng)
        self._warm(delta_k)
        self.robot.set_rng(rng)
        self._measure_rng = rng
        self._product = self.panels.clamp(
            self.part(serial, seed), self.T_base_work_fixture, delta_k, rng
        )
        return self._product

    def unload_product(self) -> None:
        """Take the part out of the fixture."""
        self._product = None

    def measure_feature(self, point_name: str) -> FloatArray:
        """The point's reading ``(3,)`` in its sensor's frame, robot where it is now.

        Raises
        ------
        InputError
            No product in the fixture (``field="product"``); unknown point or the point not
            in its sensor's view (``field="point"``).
        """
        if self._product is None:
            raise InputError("no product in the fixture", "product")
        names = self.panels.names
        if point_name not in names:
            raise InputError(f"no point {point_name!r} in this cell", "point")
        config = self.station.points[names.index(point_name)]
        sensor = self.sensors[config.sensor]
        T_sensor_base = invert(self._T_base_sensor_true(sensor))
        p_base = self._product.points_base_mm[names.index(point_name)]
        p_sensor = T_sensor_base[:3, :3] @ p_base + T_sensor_base[:3, 3]
        standoff = self.station.sensor(sensor.name).standoff_mm
        if abs(p_sensor[2] - standoff) > DEPTH_OF_FIELD_MM:
            raise InputError(
                f"point {point_name} is {p_sensor[2]:.0f} mm in front of sensor {sensor.name}, "
                f"outside its {standoff:.0f} +- {DEPTH_OF_FIELD_MM:.0f} mm view",
                "point",
            )
        return sensor.read_feature(p_sensor, self._measure_rng, self._delta_k)

    def measure_product(
        self, serial: str, seed: int, day: float | None = None, *, repeat: int = 0
    ) -> ProductReading:
        """Clamp part ``(serial, seed)`` and read every feature point, in station order.

        Flexible points are read from their taught poses (the reported flange pose goes
        with each reading); the part is unloaded afterwards. ``repeat`` k >= 1 measures the
        same part again (:meth:`load_product`).
        """
        self.load_product(serial, seed, day, repeat=repeat)
        return self._read_product(serial)

    def _read_product(self, serial: str, stationary_reads: int = 1) -> ProductReading:
        """Read every feature point of the part in the fixture, in station order (a
        stationary point: the mean of ``stationary_reads`` readings); unload."""
        readings = []
        try:
            for point in self.station.points:
                T_reported, joints = None, None
                if point.taught_pose_xyzabc is not None:
                    self.move_flange(transform_from_xyzabc(point.taught_pose_xyzabc))
                    T_reported, joints = self.reported_flange_pose(), self.robot.joints_deg
                reads = 1 if point.taught_pose_xyzabc is not None else stationary_reads
                p_sensor = np.mean([self.measure_feature(point.name) for _ in range(reads)], 0)
                readings.append(
                    PointReading(point.name, point.sensor, p_sensor, T_reported, joints)
                )
        finally:
            self.unload_product()
        return ProductReading(serial, tuple(readings))

    def remeasure_product(
        self,
        serial: str,
        seed: int,
        repeat: int,
        *,
        fresh_deformation: bool = False,
        stationary_reads: int = 1,
    ) -> ProductReading:
        """Measure the same physical part ``(serial, seed)`` again: its ``repeat``-th load
        (a master part, or a part measured twice). The geometry is the part's own (the same
        :meth:`part`); the fixture seats it afresh (``seat_shift_sigma_mm``,
        ``seat_rotation_sigma_deg``), and the readings and the robot's joint noise are new
        draws for ``(serial, seed, repeat)``. The clamps' elastic deformation is the part's
        own (the same clamps on the same part bend it the same way: the draw of its first
        load) unless ``fresh_deformation``. Each stationary sensor gives the mean of
        ``stationary_reads`` readings of its point (it reads while the robot moves: no robot
        time). At the shop time of :meth:`set_day` (else day 0); the part is unloaded
        afterwards. Deterministic for ``(serial, seed, repeat)``."""
        if repeat < 0:
            raise InputError("repeat is a whole number >= 0", "repeat")
        if stationary_reads < 1:
            raise InputError("stationary_reads is a whole number >= 1", "stationary_reads")
        key = [self.seed, _STREAM_MEASURE, *_product_key(serial, seed)]
        first = self.load_product(serial, seed)
        rng = np.random.default_rng([*key, _STREAM_REMEASURE, int(repeat)])
        delta_k = self._delta_k
        v = self.panels.variation
        seat = transform_from_rt(
            rotation_from_rotvec(np.radians(rng.normal(0.0, v.seat_rotation_sigma_deg, 3))),
            rng.normal(0.0, v.seat_shift_sigma_mm, 3),
        )
        if fresh_deformation:
            clamped = self.panels.clamp(first.part, self.T_base_work_fixture, delta_k, rng)
        else:
            T_base_work = self.T_base_work_fixture @ seat
            p_work = (
                invert(first.T_base_work)
                @ np.column_stack([first.points_base_mm, np.ones(len(first.points_base_mm))]).T
            )
            points = (T_base_work @ p_work).T[:, :3]
            clamped = ClampedPart(first.part, T_base_work, points)
        self.robot.set_rng(rng)
        self._measure_rng = rng
        self._product = clamped
        return self._read_product(serial, stationary_reads)

    def cmm_measure(self, serial: str, seed: int) -> dict[str, FloatArray]:
        """The CMM's reading of part ``(serial, seed)``: point name to work-frame mm (3,)."""
        rng = np.random.default_rng([self.seed, _STREAM_CMM, *_product_key(serial, seed)])
        values = cmm_read(self.part(serial, seed), rng, self.params.cmm_sigma_mm)
        return dict(zip(self.panels.names, values, strict=True))
