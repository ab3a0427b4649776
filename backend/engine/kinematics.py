"""Serial-chain kinematics of the station's 6-axis robot (the arm behind Eq. 1's
``T_base_flange`` and Eq. 23's calibration pose).

The geometry is the URDF-like chain of the station YAML (``robot.joints``: per joint a fixed
origin in its parent link, then a revolute axis; ``robot.flange``)::

    T_base_flange(q) = prod_i [ T_parent_joint[i] @ Rot(axes[i], q_i + zero_offset_i) ]
                       @ T_link6_flange

:class:`SerialChain` evaluates it for one pose or vectorised over ``N`` poses, and inverts it:
closed-form KUKA-layout seeds (elbow up, both wrist branches) refined by Levenberg-Marquardt
on the pose error. It is the nominal model a controller uses and, with identified errors,
the calibrated model of :mod:`backend.engine.robot_calibration`. The simulator's robot
(:mod:`backend.sim.robot`) builds on it and adds joint compliance and thermal growth.

:func:`chain_from_config` builds the nominal chain of a station's ``robot`` section (any
object shaped like :class:`backend.station.config.RobotConfig`; the engine does not import
the station).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from scipy.optimize import least_squares

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, rotvec_from_rotation, transform_from_rt

#: Weight of orientation against position in the inverse kinematics residual, mm per rad.
ORIENTATION_WEIGHT_MM = 1000.0


def rpy_rotation(rpy_deg: FloatArray | Sequence[float]) -> FloatArray:
    """URDF roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    roll, pitch, yaw = np.radians(np.asarray(rpy_deg, dtype=float))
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
    return np.asarray(Rz @ Ry @ Rx)


def axis_rotations(axis: FloatArray, angles_rad: FloatArray) -> FloatArray:
    """Rodrigues rotations ``(N, 4, 4)`` about the unit ``axis`` (3,) by ``angles_rad`` (N,):
    ``R = cos q I + sin q [a]x + (1 - cos q) a a^T``."""
    ax, ay, az = float(axis[0]), float(axis[1]), float(axis[2])
    K = np.array([[0.0, -az, ay], [az, 0.0, -ax], [-ay, ax, 0.0]])
    aa = np.outer(axis, axis)
    s, c = np.sin(angles_rad), np.cos(angles_rad)
    T = np.zeros((len(angles_rad), 4, 4))
    T[:, :3, :3] = (
        c[:, None, None] * np.eye(3) + s[:, None, None] * K + (1.0 - c)[:, None, None] * aa
    )
    T[:, 3, 3] = 1.0
    return T


def _joints_array(q_deg: Any, field: str, n: int | None = None) -> FloatArray:
    q = np.asarray(q_deg, dtype=float)
    if q.ndim != 2 or q.shape[1] != 6 or (n is not None and len(q) != n):
        raise InputError("joint angles must be an (N, 6) array of degrees", field)
    if not np.all(np.isfinite(q)):
        raise InputError("joint angles must be finite numbers of degrees", field)
    return q


@dataclass(frozen=True)
class SerialChain:
    """A serial chain of six revolute joints (mm, deg).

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
    """

    T_parent_joint: FloatArray
    axes: FloatArray
    zero_offsets_deg: FloatArray
    T_link6_flange: FloatArray
    limits_deg: FloatArray

    # --- forward ---------------------------------------------------------------------
    def frames(self, q_rad: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Joint origins ``(N, 6, 3)`` and axes ``(N, 6, 3)`` in base, flange ``(N, 4, 4)``.

        ``q_rad`` ``(N, 6)`` are the angles that turn the chain (zero offsets included).
        """
        n = len(q_rad)
        origins, axes = np.zeros((n, 6, 3)), np.zeros((n, 6, 3))
        T = np.broadcast_to(np.eye(4), (n, 4, 4))
        for i in range(6):
            T = T @ self.T_parent_joint[i]
            origins[:, i], axes[:, i] = T[:, :3, 3], T[:, :3, :3] @ self.axes[i]
            T = T @ axis_rotations(self.axes[i], q_rad[:, i])
        return origins, axes, T @ self.T_link6_flange

    def chain_poses(self, q_rad: FloatArray) -> FloatArray:
        """``T_base_flange`` ``(N, 4, 4)`` of chain angles ``q_rad`` ``(N, 6)`` (radians,
        zero offsets already added)."""
        T = np.broadcast_to(np.eye(4), (len(q_rad), 4, 4))
        for i in range(6):
            T = T @ self.T_parent_joint[i] @ axis_rotations(self.axes[i], q_rad[:, i])
        return np.asarray(T @ self.T_link6_flange)

    def flange_poses(self, Q_deg: FloatArray) -> FloatArray:
        """Forward kinematics ``T_base_flange`` ``(N, 4, 4)`` of joint angles ``(N, 6)``, deg."""
        Q = _joints_array(Q_deg, "joints_deg")
        return self.chain_poses(np.radians(Q + self.zero_offsets_deg))

    def flange_pose(self, q_deg: FloatArray) -> FloatArray:
        """Forward kinematics ``T_base_flange`` (4, 4) of joint angles ``q_deg`` (6,), deg."""
        q = np.asarray(q_deg, dtype=float)
        if q.shape != (6,):
            raise InputError("joint angles must be 6 numbers in degrees", "joints_deg")
        return self.flange_poses(q[None, :])[0]

    def within_limits(self, q_deg: FloatArray, margin_deg: float = 0.0) -> bool:
        """Whether every joint is inside its limits by at least ``margin_deg``."""
        q = np.asarray(q_deg, dtype=float)
        lower, upper = self.limits_deg[:, 0] + margin_deg, self.limits_deg[:, 1] - margin_deg
        return bool(np.all(q >= lower) and np.all(q <= upper))

    # --- inverse ---------------------------------------------------------------------
    def wrist_seeds(self, T_base_flange: FloatArray) -> list[FloatArray]:
        """Closed-form joint angles of a KUKA-layout arm for ``T_base_flange`` (seeds).

        Assumes the KR16 layout of the chain's zero pose: A1 about -z, A2 and A3 about +y,
        a spherical wrist A4/A6 about -x and A5 about +y, the flange along link 6's +x. It
        ignores joint zero offsets and origin tilts, so on a model with errors it is a seed
        for :meth:`inverse`, exact only on a nominal model. Returns the elbow-up solutions,
        both wrist branches; an empty list when the wrist centre is out of reach.
        """
        seeds = self.wrist_seeds_batch(np.asarray(T_base_flange, dtype=float)[None])
        return [s[0] for s in seeds if np.all(np.isfinite(s[0]))]

    def wrist_seeds_batch(self, T_base_flange: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`wrist_seeds` of ``(N, 4, 4)`` poses: both wrist branches ``(N, 6)`` each,
        NaN rows where the wrist centre is out of reach."""
        d1 = self.T_parent_joint[0, 2, 3]
        a1 = self.T_parent_joint[1, 0, 3]
        upper = self.T_parent_joint[2, 0, 3]
        fore_x, fore_z = self.T_parent_joint[3, 0, 3], self.T_parent_joint[3, 2, 3]
        flange_length = self.T_link6_flange[0, 3]
        R_flange_link6 = self.T_link6_flange[:3, :3].T
        R_base_link6 = T_base_flange[:, :3, :3] @ R_flange_link6
        wrist = T_base_flange[:, :3, 3] - flange_length * R_base_link6[:, :, 0]
        q1 = -np.arctan2(wrist[:, 1], wrist[:, 0])
        r = np.hypot(wrist[:, 0], wrist[:, 1]) - a1
        h = wrist[:, 2] - d1
        fore = np.hypot(fore_x, fore_z)
        e0 = np.arctan2(fore_z, fore_x)
        cos_delta = (r * r + h * h - upper**2 - fore**2) / (2.0 * upper * fore)
        reach = np.abs(cos_delta) <= 1.0
        delta = -np.arccos(np.clip(cos_delta, -1.0, 1.0))
        alpha2 = np.arctan2(h, r) - np.arctan2(fore * np.sin(delta), upper + fore * np.cos(delta))
        q2, q3 = -alpha2, e0 - delta
        c1, s1 = np.cos(-q1), np.sin(-q1)
        n = len(T_base_flange)
        R_z = np.zeros((n, 3, 3))
        R_z[:, 0, 0], R_z[:, 0, 1], R_z[:, 1, 0], R_z[:, 1, 1] = c1, -s1, s1, c1
        R_z[:, 2, 2] = 1.0
        c23, s23 = np.cos(q2 + q3), np.sin(q2 + q3)
        R_y = np.zeros((n, 3, 3))
        R_y[:, 0, 0], R_y[:, 0, 2], R_y[:, 2, 0], R_y[:, 2, 2] = c23, s23, -s23, c23
        R_y[:, 1, 1] = 1.0
        M = np.transpose(R_z @ R_y, (0, 2, 1)) @ R_base_link6
        b = np.arccos(np.clip(M[:, 0, 0], -1.0, 1.0))
        a = np.arctan2(M[:, 1, 0], -M[:, 2, 0])
        c = np.arctan2(M[:, 0, 1], M[:, 0, 2])
        out = []
        for q4, q5, q6 in ((-a, b, -c), (-a + np.pi, -b, -c + np.pi)):
            q = np.degrees(np.column_stack([q1, q2, q3, q4, q5, q6]))
            q = (q + 180.0) % 360.0 - 180.0
            q[~reach] = np.nan
            out.append(q)
        return out[0], out[1]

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
        T_goal = np.asarray(T_base_flange, dtype=float)
        if T_goal.shape != (4, 4) or not np.all(np.isfinite(T_goal)):
            raise InputError("a flange pose is a finite 4x4 matrix", "T_base_flange")
        near = np.asarray(near_deg, dtype=float)
        R_goal, t_goal = T_goal[:3, :3], T_goal[:3, 3]

        def residual(q: FloatArray) -> FloatArray:
            T = self.flange_pose(q)
            rot_error = rotvec_from_rotation(R_goal.T @ T[:3, :3])
            return np.concatenate([T[:3, 3] - t_goal, ORIENTATION_WEIGHT_MM * rot_error])

        seeds = sorted(self.wrist_seeds(T_goal), key=lambda q: float(np.abs(q - near).sum()))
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

    def inverse_batch(
        self, T_base_flange: FloatArray, near_deg: FloatArray | None = None
    ) -> FloatArray:
        """Joint angles ``(N, 6)`` of ``(N, 4, 4)`` flange poses (vectorised :meth:`inverse`).

        The closed-form seeds are exact on a nominal KUKA-layout chain; of the two wrist
        branches the one nearer ``near_deg`` ((6,) for all poses, or (N, 6) per pose) is
        taken, by default the branch with ``A5 >= 0`` (the KUKA home's). Poses whose seed
        is not exact or not within the limits fall back to :meth:`inverse`, near the
        chosen seed.
        """
        T = np.asarray(T_base_flange, dtype=float)
        if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError("flange poses must be a finite (N, 4, 4) array", "T_base_flange")
        first, second = self.wrist_seeds_batch(T)
        if near_deg is None:
            take_first = first[:, 4] >= 0.0
        else:
            near = np.asarray(near_deg, dtype=float)
            if near.shape not in ((6,), (len(T), 6)) or not np.all(np.isfinite(near)):
                raise InputError("near_deg must be 6 or (N, 6) finite angles", "near_deg")
            take_first = np.abs(first - near).sum(axis=1) <= np.abs(second - near).sum(axis=1)
        q = np.where(take_first[:, None], first, second)
        reached = np.all(np.isfinite(q), axis=1)
        q_safe = np.where(reached[:, None], q, 0.0)
        T_back = self.flange_poses(q_safe)
        err = np.max(np.abs(T_back[:, :3, 3] - T[:, :3, 3]), axis=1) + ORIENTATION_WEIGHT_MM * (
            np.max(np.abs(T_back[:, :3, :3] - T[:, :3, :3]), axis=(1, 2))
        )
        inside = np.all(
            (q_safe >= self.limits_deg[:, 0]) & (q_safe <= self.limits_deg[:, 1]), axis=1
        )
        good = reached & (err < 1e-7) & inside
        for i in np.flatnonzero(~good):
            q_safe[i] = self.inverse(T[i], q_safe[i] if reached[i] else np.zeros(6))
        return q_safe

    # --- persistence -----------------------------------------------------------------
    def as_json(self) -> dict[str, Any]:
        """JSON-safe chain (lists of floats)."""
        return {
            "T_parent_joint": [[[float(v) for v in row] for row in T] for T in self.T_parent_joint],
            "axes": [[float(v) for v in a] for a in self.axes],
            "zero_offsets_deg": [float(v) for v in self.zero_offsets_deg],
            "T_link6_flange": [[float(v) for v in row] for row in self.T_link6_flange],
            "limits_deg": [[float(v) for v in lim] for lim in self.limits_deg],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SerialChain:
        """The chain of :meth:`as_json`; :class:`InputError` naming a malformed field."""
        shapes = {
            "T_parent_joint": (6, 4, 4),
            "axes": (6, 3),
            "zero_offsets_deg": (6,),
            "T_link6_flange": (4, 4),
            "limits_deg": (6, 2),
        }
        values = {}
        for name, shape in shapes.items():
            try:
                value = np.asarray(data[name], dtype=float)
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(f"chain needs {name} as numbers of shape {shape}", name) from exc
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise InputError(f"chain {name} must be finite numbers of shape {shape}", name)
            values[name] = value
        return cls(**values)


class _JointLike(Protocol):
    @property
    def origin_xyz_mm(self) -> Sequence[float]: ...
    @property
    def origin_rpy_deg(self) -> Sequence[float]: ...
    @property
    def axis(self) -> Sequence[float]: ...
    @property
    def limits_deg(self) -> Sequence[float]: ...


class _FlangeLike(Protocol):
    @property
    def origin_xyz_mm(self) -> Sequence[float]: ...
    @property
    def origin_rpy_deg(self) -> Sequence[float]: ...


class RobotLike(Protocol):
    """What :func:`chain_from_config` reads (``backend.station.config.RobotConfig``)."""

    @property
    def joints(self) -> Sequence[_JointLike]: ...
    @property
    def flange(self) -> _FlangeLike: ...


def chain_from_config(robot: RobotLike) -> SerialChain:
    """The nominal chain of a station YAML's ``robot`` section (zero offsets zero)."""
    if len(robot.joints) != 6:
        raise InputError("the robot must have 6 joints", "robot.joints")
    origins = np.stack(
        [transform_from_rt(rpy_rotation(j.origin_rpy_deg), j.origin_xyz_mm) for j in robot.joints]
    )
    flange = transform_from_rt(
        rpy_rotation(robot.flange.origin_rpy_deg), robot.flange.origin_xyz_mm
    )
    return SerialChain(
        T_parent_joint=origins,
        axes=np.array([j.axis for j in robot.joints], dtype=float),
        zero_offsets_deg=np.zeros(6),
        T_link6_flange=flange,
        limits_deg=np.array([j.limits_deg for j in robot.joints], dtype=float),
    )
