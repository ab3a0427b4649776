"""The simulated robot: KR16-2 class 6-axis kinematics with a real robot's errors.

The geometry is the URDF-like chain of the station YAML (``robot.joints``: per joint a fixed
origin in its parent link, then a revolute axis; ``robot.flange``), for the paper's cell the
KUKA KR16-2 chain of the ROS-Industrial ``kuka_kr16_support`` description (A1 at 675 mm,
A2 260 mm out, 680 mm upper arm, 670 mm forearm with a 35 mm drop, 158 mm to the flange).

A real robot differs from its nominal model (paper section 4.3): link origins are off by a
few tenths of a millimetre, joint zeros by a few hundredths of a degree, and each move lands
within the repeatability. So :class:`SimRobot` keeps two models:

- ``nominal`` — the manufacturer's model the controller uses. The *reported* flange pose is
  the nominal forward kinematics of the *commanded* joints, as a KRC reports ``$POS_ACT``;
  commanding a flange pose runs the nominal inverse kinematics.
- ``true`` — the nominal model with this robot's geometric errors and thermal growth; the
  *true* flange pose is its forward kinematics of the commanded joints plus joint noise.

The difference, 1-3 mm over the workspace, is the systematic error the paper's Eq. 24-25
compensation removes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from backend.engine.errors import InputError
from backend.engine.frames import (
    FloatArray,
    rotation_from_rotvec,
    rotvec_from_rotation,
    transform_from_rt,
)
from backend.station.config import RobotConfig


def _rpy_rotation(rpy_deg: FloatArray) -> FloatArray:
    """URDF roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    roll, pitch, yaw = np.radians(rpy_deg)
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Rz @ Ry @ Rx


@dataclass(frozen=True)
class KinematicModel:
    """A serial chain of six revolute joints.

    Attributes
    ----------
    T_parent_joint : ndarray, shape (6, 4, 4)
        Fixed origin of each joint in its parent link's frame, mm.
    axes : ndarray, shape (6, 3)
        Unit rotation axis of each joint in its own origin frame.
    zero_offsets_deg : ndarray, shape (6,)
        Added to each joint angle before it turns the chain (the joint zero error).
    T_link6_flange : ndarray, shape (4, 4)
        Last link to the flange.
    limits_deg : ndarray, shape (6, 2)
        Lower and upper joint limits of the *commanded* angles.
    compliance_rad_per_nm : ndarray, shape (6,)
        Joint compliance: each joint gives way by this much per N m of gravity torque
        (zero in a controller's rigid model).
    masses_kg : ndarray, shape (3,)
        Point masses loading the joints: at A3 (upper arm and A3 motor), at the wrist
        centre (forearm, wrist motors) and at the flange (sensor, rod, target).
    """

    T_parent_joint: FloatArray
    axes: FloatArray
    zero_offsets_deg: FloatArray
    T_link6_flange: FloatArray
    limits_deg: FloatArray
    compliance_rad_per_nm: FloatArray = field(default_factory=lambda: np.zeros(6))
    masses_kg: FloatArray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def from_config(cls, robot: RobotConfig) -> KinematicModel:
        """The nominal model of a station YAML's ``robot`` section."""
        origins = np.stack(
            [
                transform_from_rt(_rpy_rotation(np.asarray(j.origin_rpy_deg)), j.origin_xyz_mm)
                for j in robot.joints
            ]
        )
        flange = transform_from_rt(
            _rpy_rotation(np.asarray(robot.flange.origin_rpy_deg)), robot.flange.origin_xyz_mm
        )
        return cls(
            T_parent_joint=origins,
            axes=np.array([j.axis for j in robot.joints], dtype=float),
            zero_offsets_deg=np.zeros(6),
            T_link6_flange=flange,
            limits_deg=np.array([j.limits_deg for j in robot.joints], dtype=float),
        )

    def _chain(self, q_rad: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Joint origins (6, 3) and axes (6, 3) in base, and the flange pose (4, 4)."""
        origins, axes = np.zeros((6, 3)), np.zeros((6, 3))
        T = np.eye(4)
        for i in range(6):
            T = T @ self.T_parent_joint[i]
            origins[i], axes[i] = T[:3, 3], T[:3, :3] @ self.axes[i]
            T = T @ transform_from_rt(rotation_from_rotvec(self.axes[i] * q_rad[i]), np.zeros(3))
        return origins, axes, T @ self.T_link6_flange

    def gravity_torques_nm(self, q_rad: FloatArray) -> FloatArray:
        """Gravity torque (6,) about each joint axis from :attr:`masses_kg`, N m."""
        origins, axes, T = self._chain(q_rad)
        # Mass points and the first joint not carrying each (A3 origin, wrist centre, flange).
        points = ((origins[2], 2), (origins[3], 3), (T[:3, 3], 6))
        weight = np.array([0.0, 0.0, -9.81])
        torques = np.zeros(6)
        for (p, carried_by), m in zip(points, self.masses_kg, strict=True):
            for j in range(carried_by):
                torques[j] += axes[j] @ np.cross((p - origins[j]) / 1000.0, m * weight)
        return torques

    def flange_pose(self, q_deg: FloatArray) -> FloatArray:
        """Forward kinematics ``T_base_flange`` (4, 4) of joint angles ``q_deg`` (6,).

        With joint compliance, each joint first gives way under the gravity torque of the
        arm's pose (one fixed-point step: the deflection is tiny next to the angles).
        """
        q = np.radians(np.asarray(q_deg, dtype=float) + self.zero_offsets_deg)
        if np.any(self.compliance_rad_per_nm):
            q = q + self.compliance_rad_per_nm * self.gravity_torques_nm(q)
        return self._chain(q)[2]

    def within_limits(self, q_deg: FloatArray, margin_deg: float = 0.0) -> bool:
        """Whether every joint is inside its limits by at least ``margin_deg``."""
        q = np.asarray(q_deg, dtype=float)
        lower, upper = self.limits_deg[:, 0] + margin_deg, self.limits_deg[:, 1] - margin_deg
        return bool(np.all(q >= lower) and np.all(q <= upper))

    def wrist_seeds(self, T_base_flange: FloatArray) -> list[FloatArray]:
        """Closed-form joint angles of a KUKA-layout arm for ``T_base_flange`` (seeds).

        Assumes the KR16 layout of the chain's zero pose: A1 about -z, A2 and A3 about +y,
        a spherical wrist A4/A6 about -x and A5 about +y, the flange along link 6's +x. It
        ignores joint zero offsets and origin tilts, so on a model with errors it is a seed
        for :meth:`inverse`, exact only on a nominal model. Returns the elbow-up solutions,
        both wrist branches; an empty list when the wrist centre is out of reach.
        """
        d1 = self.T_parent_joint[0, 2, 3]
        a1 = self.T_parent_joint[1, 0, 3]
        upper = self.T_parent_joint[2, 0, 3]
        fore_x, fore_z = self.T_parent_joint[3, 0, 3], self.T_parent_joint[3, 2, 3]
        flange_length = self.T_link6_flange[0, 3]
        R_flange_link6 = self.T_link6_flange[:3, :3].T
        R_base_link6 = T_base_flange[:3, :3] @ R_flange_link6
        wrist = T_base_flange[:3, 3] - flange_length * R_base_link6[:, 0]
        q1 = -np.arctan2(wrist[1], wrist[0])
        r = np.hypot(wrist[0], wrist[1]) - a1
        h = wrist[2] - d1
        fore = np.hypot(fore_x, fore_z)
        e0 = np.arctan2(fore_z, fore_x)
        cos_delta = (r * r + h * h - upper**2 - fore**2) / (2.0 * upper * fore)
        if abs(cos_delta) > 1.0:
            return []
        delta = -np.arccos(cos_delta)
        alpha2 = np.arctan2(h, r) - np.arctan2(fore * np.sin(delta), upper + fore * np.cos(delta))
        q2, q3 = -alpha2, e0 - delta
        c1, s1 = np.cos(-q1), np.sin(-q1)
        R_z = np.array([[c1, -s1, 0.0], [s1, c1, 0.0], [0.0, 0.0, 1.0]])
        c23, s23 = np.cos(q2 + q3), np.sin(q2 + q3)
        R_y = np.array([[c23, 0.0, s23], [0.0, 1.0, 0.0], [-s23, 0.0, c23]])
        M = (R_z @ R_y).T @ R_base_link6
        b = np.arccos(np.clip(M[0, 0], -1.0, 1.0))
        a = np.arctan2(M[1, 0], -M[2, 0])
        c = np.arctan2(M[0, 1], M[0, 2])
        seeds = []
        for q4, q5, q6 in ((-a, b, -c), (-a + np.pi, -b, -c + np.pi)):
            q = np.degrees([q1, q2, q3, q4, q5, q6])
            seeds.append((q + 180.0) % 360.0 - 180.0)
        return seeds

    def inverse(self, T_base_flange: FloatArray, near_deg: FloatArray) -> FloatArray:
        """Joint angles (6,) whose flange pose is ``T_base_flange``, inside the limits.

        The closed-form elbow-up solutions (:meth:`wrist_seeds`), nearest to ``near_deg``
        first, then ``near_deg`` itself, are refined by least squares on the pose error
        (position in mm, orientation as a rotation vector scaled by 1000 mm/rad); the first
        that reaches the pose to 1e-7 inside the joint limits is returned.

        Parameters
        ----------
        T_base_flange : ndarray, shape (4, 4)
        near_deg : ndarray, shape (6,)
            Preferred configuration (the current joints).

        Raises
        ------
        InputError
            ``field="T_base_flange"`` when the pose is out of reach inside the limits.
        """
        near = np.asarray(near_deg, dtype=float)
        R_goal, t_goal = T_base_flange[:3, :3], T_base_flange[:3, 3]

        def residual(q: FloatArray) -> FloatArray:
            T = self.flange_pose(q)
            rot_error = rotvec_from_rotation(R_goal.T @ T[:3, :3])
            return np.concatenate([T[:3, 3] - t_goal, 1000.0 * rot_error])

        seeds = sorted(self.wrist_seeds(T_base_flange), key=lambda q: float(np.abs(q - near).sum()))
        for seed in [*seeds, near]:
            if np.max(np.abs(residual(seed))) < 1e-9:
                q = seed
            else:
                q = least_squares(residual, seed, method="lm", xtol=1e-15, ftol=1e-15).x
            if np.max(np.abs(residual(q))) < 1e-7 and self.within_limits(q):
                return np.asarray(q, dtype=float)
        raise InputError(
            "the robot cannot reach this flange pose within its joint limits", "T_base_flange"
        )

    def with_errors(
        self,
        rng: np.random.Generator,
        link_sigma_mm: float,
        origin_angle_sigma_deg: float,
        zero_sigma_deg: float,
    ) -> KinematicModel:
        """This model with one robot's geometric errors drawn from ``rng``.

        Each joint origin (and the flange) moves by ``N(0, link_sigma_mm)`` per axis and
        tilts by ``N(0, origin_angle_sigma_deg)`` per axis; each joint zero shifts by
        ``N(0, zero_sigma_deg)``. Compliance and masses are kept (:meth:`with_compliance`).
        """

        def perturb(T: FloatArray) -> FloatArray:
            dR = rotation_from_rotvec(np.radians(rng.normal(0.0, origin_angle_sigma_deg, 3)))
            return transform_from_rt(T[:3, :3] @ dR, T[:3, 3] + rng.normal(0.0, link_sigma_mm, 3))

        origins = np.stack([perturb(T) for T in self.T_parent_joint])
        flange = perturb(self.T_link6_flange)
        zeros = self.zero_offsets_deg + rng.normal(0.0, zero_sigma_deg, 6)
        return replace(self, T_parent_joint=origins, T_link6_flange=flange, zero_offsets_deg=zeros)

    def with_compliance(
        self, compliance_rad_per_nm: FloatArray, masses_kg: FloatArray
    ) -> KinematicModel:
        """This model with joints that give way under gravity (a non-geometric error)."""
        return replace(
            self,
            compliance_rad_per_nm=np.asarray(compliance_rad_per_nm, dtype=float),
            masses_kg=np.asarray(masses_kg, dtype=float),
        )

    def warmed(self, growth: float, zero_drift_deg: FloatArray) -> KinematicModel:
        """This model warmed up: links longer by the relative ``growth`` (1e-5 = 10 um/m)
        and joint zeros drifted by ``zero_drift_deg`` (6,) (warm motors and gears)."""
        scale = 1.0 + growth
        origins = self.T_parent_joint.copy()
        origins[:, :3, 3] *= scale
        flange = self.T_link6_flange.copy()
        flange[:3, 3] *= scale
        zeros = self.zero_offsets_deg + np.asarray(zero_drift_deg, dtype=float)
        return replace(self, T_parent_joint=origins, T_link6_flange=flange, zero_offsets_deg=zeros)


@dataclass(frozen=True)
class RobotErrors:
    """How far one simulated robot is from its nominal model (drawn per seed)."""

    link_sigma_mm: float = 0.4
    origin_angle_sigma_deg: float = 0.02
    zero_sigma_deg: float = 0.04
    #: Per-move joint noise; 0.0006 deg at a 1.5 m lever is 0.016 mm, about +-0.05 mm at 3 sigma.
    joint_noise_deg: float = 0.0006
    #: Spread over joints and robots of each joint zero's thermal drift, deg per kelvin.
    thermal_zero_drift_deg_per_k: float = 0.0015
    #: Joint compliance (rad per N m) of A1..A6: the gears of A2, A3 and A5 give way most.
    compliance_rad_per_nm: tuple[float, ...] = (0.25e-6, 0.75e-6, 1.0e-6, 0.5e-6, 2.0e-6, 0.5e-6)
    #: Masses at A3, at the wrist centre and at the flange (sensor on its rod, target), kg.
    masses_kg: tuple[float, float, float] = (25.0, 30.0, 12.0)


class SimRobot:
    """A robot cell's arm: commanded joints, nominal reports, true poses with noise.

    Parameters
    ----------
    nominal : KinematicModel
        The controller's model.
    true : KinematicModel
        This robot's real geometry at the reference temperature.
    joint_noise_deg : float
        Standard deviation of the joint angle actually reached at each move.
    rng : numpy.random.Generator
        Drives the joint noise (one draw per move), so a run is deterministic for a seed.
    home_deg : ndarray, shape (6,)
        Where the robot starts; also the first inverse-kinematics seed.
    """

    def __init__(
        self,
        nominal: KinematicModel,
        true: KinematicModel,
        joint_noise_deg: float,
        rng: np.random.Generator,
        home_deg: FloatArray,
    ) -> None:
        self.nominal = nominal
        self._true_reference = true
        self._true = true
        self._joint_noise_deg = joint_noise_deg
        self._rng = rng
        self.home_deg = np.asarray(home_deg, dtype=float)
        self._q_commanded = self.home_deg.copy()
        self._q_actual = self.home_deg.copy()

    def set_thermal_state(self, growth: float, zero_drift_deg: FloatArray) -> None:
        """Warm the true arm from its reference state (see :meth:`KinematicModel.warmed`)."""
        self._true = self._true_reference.warmed(growth, zero_drift_deg)

    def set_rng(self, rng: np.random.Generator) -> None:
        """Draw the joint noise of the next moves from ``rng``."""
        self._rng = rng

    def move_joints(self, q_deg: FloatArray) -> None:
        """Command joint angles (6,), degrees; the arm lands within its repeatability."""
        q = np.asarray(q_deg, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise InputError("joint angles must be 6 finite numbers in degrees", "joints_deg")
        if not self.nominal.within_limits(q):
            raise InputError("joint angles outside the robot's limits", "joints_deg")
        self._q_commanded = q.copy()
        self._q_actual = q + self._rng.normal(0.0, self._joint_noise_deg, 6)

    def move_flange(self, T_base_flange: FloatArray) -> FloatArray:
        """Command a flange pose (nominal inverse kinematics); returns the joints used."""
        q = self.nominal.inverse(T_base_flange, self._q_commanded)
        self.move_joints(q)
        return q

    @property
    def joints_deg(self) -> FloatArray:
        """The commanded joint angles (6,), degrees."""
        return self._q_commanded.copy()

    def reported_flange_pose(self) -> FloatArray:
        """``T_base_flange`` as the controller reports it: nominal model, commanded joints."""
        return self.nominal.flange_pose(self._q_commanded)

    def true_flange_pose(self) -> FloatArray:
        """``T_base_flange`` where the flange really is (the simulator's ground truth)."""
        return self._true.flange_pose(self._q_actual)

    def absolute_error_mm(self, T_base_flange: FloatArray) -> float:
        """Distance between the commanded and the reached flange position, no joint noise."""
        q = self.nominal.inverse(T_base_flange, self.home_deg)
        reached = self._true.flange_pose(q)
        return float(np.linalg.norm(reached[:3, 3] - T_base_flange[:3, 3]))
