"""Seeded synthetic ground truth for the engine's tests and benchmarks.

A small stand-in for the simulator (``backend/sim``, written separately): a six-axis arm of
the KUKA KR16 class in standard Denavit-Hartenberg form, with optional kinematic errors
(the controller reports the flange pose from its nominal model while the real arm follows
perturbed parameters), sphere scans for the hand-eye, a two-sided hole target seen by two
cameras, and 3-2-1 locating data. Everything in mm and degrees, frames ``T_a_b``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.optimize import least_squares

from backend.engine.frames import (
    FloatArray,
    invert,
    orthonormalize,
    rotation_from_abc,
    rotation_from_rotvec,
    rotvec_from_rotation,
    transform_from_rt,
    transform_from_xyzabc,
    transform_points,
)
from backend.engine.kinematics import SerialChain, chain_from_config
from backend.engine.robot_calibration import RobotCalibration
from backend.station.config import load_station

#: Standard DH rows (a mm, alpha deg, d mm, theta offset deg) of a KR16-class arm.
KR16_DH = np.array(
    [
        [260.0, -90.0, 675.0, 0.0],
        [680.0, 0.0, 0.0, -90.0],
        [35.0, -90.0, 0.0, 0.0],
        [0.0, 90.0, 670.0, 0.0],
        [0.0, -90.0, 0.0, 0.0],
        [0.0, 0.0, 115.0, 0.0],
    ]
)

#: The paper's section 4.2 hand-eye, projected onto SO(3) (ERRATA.md).
PAPER_T_FLANGE_SENSOR = np.array(
    [
        [0.647394, 0.01769, 0.76195, -46.037782],
        [-0.014428, 0.999836, -0.010954, -4.455687],
        [-0.762019, -0.003901, 0.647543, 413.045474],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def _dh(a: float, alpha_deg: float, d: float, theta_deg: float) -> FloatArray:
    ct, st = np.cos(np.radians(theta_deg)), np.sin(np.radians(theta_deg))
    ca, sa = np.cos(np.radians(alpha_deg)), np.sin(np.radians(alpha_deg))
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


@dataclass(frozen=True)
class Robot:
    """A DH arm: ``dh`` rows ``(a, alpha_deg, d, theta_offset_deg)``."""

    dh: FloatArray

    def forward(self, q_deg: FloatArray) -> FloatArray:
        """``T_base_flange`` at joint angles ``q_deg`` (6,), degrees."""
        T = np.eye(4)
        for (a, alpha, d, offset), q in zip(self.dh, q_deg, strict=True):
            T = T @ _dh(a, alpha, d, q + offset)
        return T

    def inverse(self, T_base_flange: FloatArray, q0_deg: FloatArray) -> FloatArray:
        """Joint angles reaching ``T_base_flange`` (numerical, from ``q0_deg``)."""

        def residual(q: FloatArray) -> FloatArray:
            T = self.forward(q)
            dR = rotvec_from_rotation(T_base_flange[:3, :3].T @ T[:3, :3])
            return np.concatenate([T[:3, 3] - T_base_flange[:3, 3], 1000.0 * dR])

        sol = least_squares(residual, q0_deg, xtol=1e-14, ftol=1e-14, gtol=1e-14)
        return np.asarray(sol.x)


NOMINAL_ROBOT = Robot(KR16_DH)
HOME_Q_DEG = np.array([0.0, -60.0, 100.0, 0.0, 50.0, 0.0])


def perturbed_robot(rng: np.random.Generator, length_mm: float, angle_deg: float) -> Robot:
    """The real arm: DH lengths and angles off by normal errors of the given sizes."""
    dh = KR16_DH.copy()
    dh[:, 0] += rng.normal(0.0, length_mm, 6)
    dh[:, 2] += rng.normal(0.0, length_mm, 6)
    dh[:, 1] += rng.normal(0.0, angle_deg, 6)
    dh[:, 3] += rng.normal(0.0, angle_deg, 6)
    return Robot(dh)


def random_rotation(rng: np.random.Generator, max_deg: float = 180.0) -> FloatArray:
    """A rotation about a uniformly random axis by an angle uniform in [0, max_deg]."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return rotation_from_rotvec(axis * np.radians(rng.uniform(0.0, max_deg)))


def random_transform(rng: np.random.Generator, scale_mm: float = 500.0) -> FloatArray:
    return transform_from_rt(random_rotation(rng), rng.uniform(-scale_mm, scale_mm, 3))


@dataclass(frozen=True)
class SphereScans:
    """Ground truth and readings of a hand-eye calibration by sphere scans."""

    T_base_flange: FloatArray  # (N, 4, 4), as the controller reports them
    centres_sensor_mm: FloatArray  # (N, 3), measured
    motions: tuple[str, ...]
    T_flange_sensor: FloatArray  # truth
    sphere_centre_base_mm: FloatArray  # truth, in the real base frame
    absolute_error_mm: float  # RMS |reported - real| flange position over the scans


def sphere_scans(
    seed: int,
    n_translation: int = 4,
    n_rotation: int = 6,
    centre_noise_mm: float = 0.0,
    repeatability_mm: float = 0.0,
    kinematic_length_mm: float = 0.0,
    kinematic_angle_deg: float = 0.0,
    rotation_deg: float = 25.0,
    translation_mm: float = 40.0,
    centre_y_offset_mm: float = 0.0,
) -> SphereScans:
    """Scans of a fixed sphere by the flexible sensor, in the paper's layout (section 4.2).

    The translation scans share one flange orientation; the rotation scans look at the
    sphere from directions tilted by up to ``rotation_deg``. The commanded poses are
    reached through the nominal inverse kinematics, so with kinematic errors the real flange
    sits elsewhere than reported. Centres are measured by the real sensor with
    ``centre_noise_mm`` per coordinate; ``repeatability_mm`` jitters the real flange.
    ``centre_y_offset_mm`` moves every centre off the laser plane (y = 0) to one side.
    """
    rng = np.random.default_rng(seed)
    real = (
        perturbed_robot(rng, kinematic_length_mm, kinematic_angle_deg)
        if kinematic_length_mm or kinematic_angle_deg
        else NOMINAL_ROBOT
    )
    T_flange_sensor = PAPER_T_FLANGE_SENSOR.copy()
    T_flange_sensor[:3, :3] = orthonormalize(T_flange_sensor[:3, :3]) @ rotation_from_rotvec(
        rng.normal(0.0, 0.02, 3)
    )
    T_flange_sensor[:3, 3] += rng.normal(0.0, 5.0, 3)
    sphere = np.array([1100.0, 150.0, 350.0]) + rng.uniform(-50.0, 50.0, 3)
    # The sensor looks down at the sphere (+z of the sensor towards -z of the base).
    R_look = rotation_from_abc(90.0, 0.0, 180.0)
    targets = []
    for _ in range(n_translation):
        x_target = np.array([0.0, 0.0, 300.0]) + rng.uniform(-1.0, 1.0, 3) * [
            translation_mm,
            4.0,
            translation_mm,
        ]
        targets.append((R_look, x_target + np.array([0.0, centre_y_offset_mm, 0.0])))
    for _ in range(n_rotation):
        axis = rng.normal(size=3)
        angle = np.radians(rng.uniform(0.5, 1.0) * rotation_deg)
        tilt = rotation_from_rotvec(axis / np.linalg.norm(axis) * angle)
        x_target = np.array([0.0, 0.0, 300.0]) + rng.uniform(-1.0, 1.0, 3) * [15.0, 3.0, 15.0]
        targets.append((R_look @ tilt, x_target + np.array([0.0, centre_y_offset_mm, 0.0])))
    motions = ("translation",) * n_translation + ("rotation",) * n_rotation
    reported, centres, errors = [], [], []
    q_seed = HOME_Q_DEG
    for R_base_sensor, x_target in targets:
        T_base_sensor = transform_from_rt(R_base_sensor, sphere - R_base_sensor @ x_target)
        T_cmd = T_base_sensor @ invert(T_flange_sensor)
        q = NOMINAL_ROBOT.inverse(T_cmd, q_seed)
        T_real = real.forward(q)
        if repeatability_mm:
            jitter = transform_from_rt(
                rotation_from_rotvec(rng.normal(0.0, repeatability_mm / 1000.0, 3)),
                rng.normal(0.0, repeatability_mm, 3),
            )
            T_real = T_real @ jitter
        x = transform_points(invert(T_real @ T_flange_sensor), sphere)
        centres.append(x + rng.normal(0.0, centre_noise_mm, 3))
        reported.append(NOMINAL_ROBOT.forward(q))
        errors.append(np.linalg.norm(reported[-1][:3, 3] - T_real[:3, 3]))
    return SphereScans(
        T_base_flange=np.array(reported),
        centres_sensor_mm=np.array(centres),
        motions=motions,
        T_flange_sensor=T_flange_sensor,
        sphere_centre_base_mm=sphere,
        absolute_error_mm=float(np.sqrt(np.mean(np.square(errors)))),
    )


def translation_error_mm(T_est: FloatArray, T_true: FloatArray) -> float:
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))


def rotation_error_deg(T_est: FloatArray, T_true: FloatArray) -> float:
    return float(np.degrees(np.linalg.norm(rotvec_from_rotation(T_true[:3, :3].T @ T_est[:3, :3]))))


# --- planar hole target -------------------------------------------------------------

#: Flexible and stationary cameras of the laser sensors (pixels).
K_FLEX = np.array([[2400.0, 0.0, 1024.0], [0.0, 2400.0, 768.0], [0.0, 0.0, 1.0]])
K_STAT = np.array([[1800.0, 0.0, 640.0], [0.0, 1805.0, 512.0], [0.0, 0.0, 1.0]])
DIST_FLEX = np.array([-0.08, 0.05, 0.0005, -0.0003, 0.0])
DIST_STAT = np.array([-0.12, 0.09, -0.0004, 0.0002, -0.01])


def hole_grid(rows: int = 5, cols: int = 7, pitch_mm: float = 15.0) -> FloatArray:
    """The paper's 5 x 7 hole target, [x, y, diameter] (M, 3) in the front face's frame;
    the hole at the origin is larger, to fix the orientation."""
    holes = []
    for r in range(rows):
        for c in range(cols):
            diameter = 8.0 if (r, c) == (0, 0) else 5.0
            holes.append([c * pitch_mm, r * pitch_mm, diameter])
    return np.array(holes)


def back_face(holes_front: FloatArray, thickness_mm: float) -> tuple[FloatArray, FloatArray]:
    """``T_front_back`` and the same through-holes in the back face's frame.

    The back frame is the front frame turned over about its x axis and moved to the far
    side of the plate, so that its +z points out of the back face (right-handed).
    """
    T_front_back = transform_from_rt(rotation_from_abc(0.0, 0.0, 180.0), [0.0, 0.0, thickness_mm])
    holes_back = holes_front.copy()
    xyz_front = np.column_stack([holes_front[:, :2], np.full(len(holes_front), thickness_mm)])
    holes_back[:, :2] = transform_points(invert(T_front_back), xyz_front)[:, :2]
    return T_front_back, holes_back


def project(
    T_cam_face: FloatArray, holes_mm: FloatArray, K: FloatArray, dist: FloatArray
) -> FloatArray:
    """Raw (distorted) pixel positions (M, 2) of the hole centres seen from ``T_cam_face``."""
    pts = np.column_stack([holes_mm[:, :2], np.zeros(len(holes_mm))])
    rvec = cv2.Rodrigues(T_cam_face[:3, :3])[0]
    px, _ = cv2.projectPoints(pts, rvec, T_cam_face[:3, 3], K, dist)
    return np.asarray(px.reshape(-1, 2), dtype=float)


def look_at(
    rng: np.random.Generator, centre_face_mm: FloatArray, distance_mm: float, tilt_deg: float
) -> FloatArray:
    """``T_cam_face`` for a camera ``distance_mm`` away looking at a point of the face,
    its optical axis tilted by up to ``tilt_deg`` from the face normal."""
    R_cam_face = rotation_from_abc(0.0, 0.0, 180.0) @ random_rotation(rng, tilt_deg)
    t = np.array([0.0, 0.0, distance_mm]) - R_cam_face @ centre_face_mm
    return transform_from_rt(R_cam_face, t)


@dataclass(frozen=True)
class TargetCapture:
    """One stationary-sensor calibration move (section 3.2) with its ground truth."""

    T_base_flange: FloatArray
    T_flange_flex: FloatArray
    holes_front_mm: FloatArray
    holes_back_mm: FloatArray
    T_front_back: FloatArray
    px_flex: FloatArray
    px_stat: FloatArray
    T_flex_front: FloatArray
    T_sensor_back: FloatArray
    T_base_sensor: FloatArray


def target_capture(seed: int, pixel_noise: float = 0.0, tilt_deg: float = 20.0) -> TargetCapture:
    """The flexible sensor sees the front face, a stationary sensor the back face."""
    rng = np.random.default_rng(seed)
    holes_front = hole_grid()
    T_front_back, holes_back = back_face(holes_front, 6.0)
    centre = np.array([45.0, 30.0, 0.0])
    T_flex_front = look_at(rng, centre, 280.0, tilt_deg)
    centre_back = transform_points(invert(T_front_back), centre)
    T_sensor_back = look_at(rng, centre_back, 350.0, tilt_deg)
    T_base_flange = transform_from_xyzabc([900.0, -300.0, 700.0, 30.0, 10.0, 170.0])
    T_flange_flex = PAPER_T_FLANGE_SENSOR.copy()
    T_flange_flex[:3, :3] = orthonormalize(T_flange_flex[:3, :3])
    T_base_front = T_base_flange @ T_flange_flex @ T_flex_front
    T_base_sensor = T_base_front @ invert(T_sensor_back @ invert(T_front_back))
    px_flex = project(T_flex_front, holes_front, K_FLEX, DIST_FLEX)
    px_stat = project(T_sensor_back, holes_back, K_STAT, DIST_STAT)
    px_flex = px_flex + rng.normal(0.0, pixel_noise, px_flex.shape)
    px_stat = px_stat + rng.normal(0.0, pixel_noise, px_stat.shape)
    return TargetCapture(
        T_base_flange=T_base_flange,
        T_flange_flex=T_flange_flex,
        holes_front_mm=holes_front,
        holes_back_mm=holes_back,
        T_front_back=T_front_back,
        px_flex=px_flex,
        px_stat=px_stat,
        T_flex_front=T_flex_front,
        T_sensor_back=T_sensor_back,
        T_base_sensor=T_base_sensor,
    )


# --- workpiece and products ---------------------------------------------------------


def rps_points(seed: int, noise_mm: float = 0.0) -> tuple[dict, dict, FloatArray]:
    """3-2-1 locating points: nominals (work frame), measurements (base frame), truth
    ``T_work_base``. A slot is free along x, C's plane point free in x and y."""
    rng = np.random.default_rng(seed)
    nominal = {
        "A": np.array([-600.0, 400.0, 20.0]),
        "B": np.array([650.0, 380.0, 15.0]),
        "C": np.array([100.0, -500.0, 5.0]),
    }
    T_work_base = invert(random_transform(rng, 800.0))
    T_base_work = invert(T_work_base)
    # The measured features sit where the sensors see them: a slot anywhere along its
    # length, a plane point anywhere in the plane.
    shift = {"A": [rng.uniform(-3, 3), 0.0, 0.0], "B": [0.0, 0.0, 0.0], "C": [2.0, -1.5, 0.0]}
    measured = {
        k: transform_points(T_base_work, v + np.array(shift[k])) + rng.normal(0.0, noise_mm, 3)
        for k, v in nominal.items()
    }
    return nominal, measured, T_work_base


def products(
    seed: int,
    n_products: int,
    n_points: int,
    bias_mm: float,
    part_sigma_mm: float,
    noise_mm: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """CMM and hybrid readings (n, P, 3) of ``n_products`` parts: parts vary by
    ``part_sigma_mm``, the hybrid system has a per-vector bias (uniform +-``bias_mm``) and
    ``noise_mm`` of its own. Returns ``(hybrid, cmm, bias)``."""
    rng = np.random.default_rng(seed)
    nominal = rng.uniform(-800.0, 800.0, (n_points, 3))
    cmm = nominal + rng.normal(0.0, part_sigma_mm, (n_products, n_points, 3))
    bias = rng.uniform(-bias_mm, bias_mm, (n_points, 3))
    hybrid = cmm + bias + rng.normal(0.0, noise_mm, cmm.shape)
    return hybrid, cmm, bias


def stripe_on_sphere(
    centre_sensor_mm: FloatArray, radius_mm: float, n_points: int = 41, span_deg: float = 120.0
) -> list[list[float] | None]:
    """A noise-free laser stripe (the laser plane is the sensor's x-z plane) on the cap of
    a sphere facing the sensor, as the contract's ``profile_mm`` with two ``null`` points."""
    c = np.asarray(centre_sensor_mm, dtype=float)
    r = np.sqrt(radius_mm**2 - c[1] ** 2)
    theta = np.radians(np.linspace(-span_deg / 2, span_deg / 2, n_points))
    points: list[list[float] | None] = [
        [float(c[0] + r * np.sin(a)), 0.0, float(c[2] - r * np.cos(a))] for a in theta
    ]
    points[3] = None
    points[-5] = None
    return points


def known_robot(
    nominal: SerialChain, chain: SerialChain, T_flange_sensor: np.ndarray, kept: list[str]
) -> RobotCalibration:
    """A robot calibration whose calibrated ``chain`` is given (the truth), with no
    identification behind it: its statistics are placeholders no test reads."""
    return RobotCalibration(
        nominal=nominal,
        chain=chain,
        T_flange_sensor=T_flange_sensor,
        sphere_centres_base_mm={},
        kept=kept,
        dropped=[],
        singular_values=np.ones(1),
        condition_number=1.0,
        residuals_mm=np.zeros(1),
        residual_rms_mm=0.0,
        expected_flange_error_mm=0.0,
    )


def shifted_robot(shift_x_mm: float) -> RobotCalibration:
    """A robot model of the paper cell's robot whose whole chain is shifted along base x
    by ``shift_x_mm`` (its base frame is off): at any joints its flange is exactly that
    far from the nominal one; its hand-eye is the flexible sensor's design pose."""
    config = load_station()
    nominal = chain_from_config(config.robot)
    T_parent_joint = nominal.T_parent_joint.copy()
    shift = np.eye(4)
    shift[0, 3] = shift_x_mm
    T_parent_joint[0] = shift @ T_parent_joint[0]
    chain = replace(nominal, T_parent_joint=T_parent_joint)
    return known_robot(nominal, chain, config.flexible_sensor.design_pose(), kept=["base x"])
