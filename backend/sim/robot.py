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

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, rotation_from_rotvec, transform_from_rt
from backend.engine.kinematics import SerialChain, chain_from_config
from backend.engine.robot_calibration import transmission_error_rad
from backend.station.config import RobotConfig


@dataclass(frozen=True)
class KinematicModel(SerialChain):
    """The engine's serial chain (:class:`backend.engine.kinematics.SerialChain`) with a real
    arm's non-geometric errors: joints that give way under gravity, and the periodic
    transmission error of their gear trains.

    Attributes
    ----------
    compliance_rad_per_nm : ndarray, shape (6,)
        Joint compliance: each joint gives way by this much per N m of gravity torque
        (zero in a controller's rigid model).
    masses_kg : ndarray, shape (3,)
        Point masses loading the joints: at A3 (upper arm and A3 motor), at the wrist
        centre (forearm, wrist motors) and at the flange (sensor, rod, target).
    transmission_deg : ndarray, shape (6, 4)
        Periodic transmission error per joint, deg: coefficients of ``sin q, cos q, sin 2q,
        cos 2q`` of the commanded joint angle ``q`` (one and two cycles a turn; zero in a
        controller's model). The same terms as
        :func:`backend.engine.robot_calibration.transmission_error_rad`.
    """

    compliance_rad_per_nm: FloatArray = field(default_factory=lambda: np.zeros(6))
    masses_kg: FloatArray = field(default_factory=lambda: np.zeros(3))
    transmission_deg: FloatArray = field(default_factory=lambda: np.zeros((6, 4)))

    @classmethod
    def from_config(cls, robot: RobotConfig) -> KinematicModel:
        """The nominal model of a station YAML's ``robot`` section: the engine's chain,
        rigid (no compliance)."""
        return cls(**vars(chain_from_config(robot)))

    def rigid(self) -> SerialChain:
        """The geometric chain alone (no compliance, no transmission error)."""
        return SerialChain(
            self.T_parent_joint,
            self.axes,
            self.zero_offsets_deg,
            self.T_link6_flange,
            self.limits_deg,
        )

    def gravity_torques_batch_nm(self, q_rad: FloatArray) -> FloatArray:
        """Gravity torque ``(N, 6)`` about each joint axis from :attr:`masses_kg`, N m."""
        origins, axes, T = self.frames(q_rad)
        # Mass points and the first joint not carrying each (A3 origin, wrist centre, flange).
        points = ((origins[:, 2], 2), (origins[:, 3], 3), (T[:, :3, 3], 6))
        torques = np.zeros((len(q_rad), 6))
        for (p, carried_by), m in zip(points, self.masses_kg, strict=True):
            # The moment r x W of the weight W = (0, 0, -9.81 m) N written out (np.cross of
            # one vector is most of a product's simulation time): (r_y W_z, -r_x W_z, 0).
            w_z = m * -9.81
            for j in range(carried_by):
                r = (p - origins[:, j]) / 1000.0
                torques[:, j] += axes[:, j, 0] * (r[:, 1] * w_z) + axes[:, j, 1] * -(r[:, 0] * w_z)
        return torques

    def gravity_torques_nm(self, q_rad: FloatArray) -> FloatArray:
        """Gravity torque (6,) about each joint axis from :attr:`masses_kg`, N m."""
        return self.gravity_torques_batch_nm(np.asarray(q_rad, dtype=float)[None])[0]

    def flange_poses(self, Q_deg: FloatArray) -> FloatArray:
        """Forward kinematics ``T_base_flange`` ``(N, 4, 4)`` of joint angles ``(N, 6)``, deg.

        The gear trains' periodic transmission error moves each joint off its angle; with
        joint compliance, each joint then gives way under the gravity torque of the arm's
        pose (one fixed-point step: the deflection is tiny next to the angles).
        """
        Q = np.asarray(Q_deg, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != 6:
            raise InputError("joint angles must be an (N, 6) array of degrees", "joints_deg")
        q = np.radians(Q + self.zero_offsets_deg)
        if np.any(self.transmission_deg):
            q = q + transmission_error_rad(Q, np.radians(self.transmission_deg))
        if np.any(self.compliance_rad_per_nm):
            q = q + self.compliance_rad_per_nm * self.gravity_torques_batch_nm(q)
        return self.chain_poses(q)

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

    def with_transmission(self, transmission_deg: FloatArray) -> KinematicModel:
        """This model with periodic transmission errors (6, 4), deg (see the attribute)."""
        k = np.asarray(transmission_deg, dtype=float)
        if k.shape != (6, 4) or not np.all(np.isfinite(k)):
            raise InputError("transmission_deg must be 6x4 finite numbers", "transmission_deg")
        return replace(self, transmission_deg=k)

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
    #: Range of the periodic transmission error's amplitude, deg, drawn uniformly per joint
    #: and per harmonic (one and two cycles a turn) with a uniform phase; ``(0, 0)`` for a
    #: robot without it.
    transmission_amplitude_deg: tuple[float, float] = (0.002, 0.006)

    def draw_transmission(self, rng: np.random.Generator) -> FloatArray:
        """One robot's transmission coefficients (6, 4), deg: ``sin q, cos q, sin 2q, cos 2q``
        per joint, amplitudes in :attr:`transmission_amplitude_deg`, random phases."""
        lo, hi = self.transmission_amplitude_deg
        if not (np.isfinite(lo) and np.isfinite(hi)) or lo < 0 or hi < lo:
            raise InputError(
                "transmission_amplitude_deg must be (low, high) with 0 <= low <= high",
                "transmission_amplitude_deg",
            )
        amplitude = rng.uniform(lo, hi, (6, 2))
        phase = rng.uniform(0.0, 2 * np.pi, (6, 2))
        out = np.zeros((6, 4))
        out[:, 0::2] = amplitude * np.cos(phase)
        out[:, 1::2] = amplitude * np.sin(phase)
        return out


@dataclass(frozen=True)
class MotionTime:
    """How long a synchronised PTP move takes: each axis a trapezoidal speed profile, the
    slowest axis sets the time, then the arm settles.

    The speeds are below a KR 16-2's rated axis speeds (about 200, 175, 190, 370, 310 and
    535 deg/s): a cell moves a sensor near fixtures at reduced override.
    """

    speed_deg_s: tuple[float, ...] = (150.0, 150.0, 150.0, 300.0, 300.0, 300.0)
    accel_deg_s2: tuple[float, ...] = (300.0, 300.0, 300.0, 600.0, 600.0, 600.0)
    settle_s: float = 0.3

    def move_time_s(self, q_from_deg: FloatArray, q_to_deg: FloatArray) -> float:
        """Duration of the PTP move between two joint sets (6,), s (0 when none moves)."""
        d = np.abs(np.asarray(q_to_deg, dtype=float) - np.asarray(q_from_deg, dtype=float))
        if not np.any(d > 0):
            return 0.0
        v, a = np.asarray(self.speed_deg_s), np.asarray(self.accel_deg_s2)
        ramp = v * v / a  # the distance speeding up and slowing down takes
        t = np.where(d >= ramp, d / v + v / a, 2.0 * np.sqrt(d / a))
        return float(np.max(t) + self.settle_s)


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
        self.motion = MotionTime()
        #: Seconds of moving so far (:class:`MotionTime` of each commanded move).
        self.motion_time_s = 0.0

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
        self.motion_time_s += self.motion.move_time_s(self._q_commanded, q)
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


@dataclass(frozen=True)
class RobotAccuracy:
    """Position errors (mm) of a model of the arm against the simulator's truth, over joint
    sets, after the best rigid registration of the base frame (the one a laser tracker's
    evaluation also makes; a base-frame motion is invisible to any measurement in the cell).

    Attributes
    ----------
    point_mm : ndarray, shape (N,)
        Of the flexible sensor's working point (its stand-off on the optical axis): the
        point a flexible reading lands on, what Eq. 1 maps.
    flange_mm : ndarray, shape (N,)
        Of the flange, in the hand-eye's gauge: ``T_base_flange T_flange_sensor
        T_flange_sensor_true^-1`` (flange and hand-eye are only determined together).
    """

    point_mm: FloatArray
    flange_mm: FloatArray
    #: The registration of the working points: the model's base frame in the true one.
    T_true_model: FloatArray = field(default_factory=lambda: np.eye(4))


def _registration(reference: FloatArray, moved: FloatArray) -> FloatArray:
    """The rigid motion (4, 4) that best fits ``moved`` (N, 3) onto ``reference``."""
    a, b = reference - reference.mean(axis=0), moved - moved.mean(axis=0)
    U, _, Vt = np.linalg.svd(b.T @ a)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    R = (U @ D @ Vt).T
    return transform_from_rt(R, reference.mean(axis=0) - R @ moved.mean(axis=0))


def _registered(reference: FloatArray, moved: FloatArray) -> FloatArray:
    """``moved`` (N, 3) after the rigid motion that best fits it onto ``reference``."""
    T = _registration(reference, moved)
    return np.asarray(moved @ T[:3, :3].T + T[:3, 3])


def robot_accuracy(
    true: KinematicModel,
    T_flange_sensor_true: FloatArray,
    T_base_flange_model: FloatArray,
    T_flange_sensor_model: FloatArray,
    Q_deg: FloatArray,
    standoff_mm: float,
) -> RobotAccuracy:
    """Errors of a model's flange poses ``T_base_flange_model`` (N, 4, 4) at joints
    ``Q_deg`` (N, 6), with its hand-eye, against the true arm (no joint noise)."""
    T_true = true.flange_poses(Q_deg)
    tool = np.array([0.0, 0.0, standoff_mm, 1.0])
    p_true = (T_true @ T_flange_sensor_true @ tool)[:, :3]
    p_model = (T_base_flange_model @ T_flange_sensor_model @ tool)[:, :3]
    gauge = T_flange_sensor_model @ np.linalg.inv(T_flange_sensor_true)
    f_true = T_true[:, :3, 3]
    f_model = (T_base_flange_model @ gauge)[:, :3, 3]
    return RobotAccuracy(
        point_mm=np.linalg.norm(_registered(p_true, p_model) - p_true, axis=1),
        flange_mm=np.linalg.norm(_registered(f_true, f_model) - f_true, axis=1),
        T_true_model=_registration(p_true, p_model),
    )
