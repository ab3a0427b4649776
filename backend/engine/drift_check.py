"""Drift check: the two reference spheres watch the robot's thermal drift (beyond the paper).

The paper placed its two standard spheres in the cell "for real-time thermal error
compensation" (section 4.2) and never built it. A robot calibration
(:mod:`backend.engine.robot_calibration`) fixes the arm on its day; then the shop warms, the
links grow and the joint zeros move (docs/robot_calibration.md). A drift check is a short
fixed plan of sphere scans that measures the sphere centres against the robot model in
force and re-estimates a small identifiable subset of it:

- ``dz_j`` (``A1.zero`` .. ``A6.zero``): a change of each joint zero, deg;
- ``g`` (``growth``): a relative growth of every link (all joint origins' and the flange's
  translations scaled by ``1 + g``), ppm: the thermal scale of the arm;
- ``o`` (``sensor.x .y .z``): the flexible sensor's reading offset, sensor frame, mm (its
  optics warm too: the simulated sensor drifts 0.015 mm/K per axis, 0.2 mm over a month).

The sphere centres are held where the robot calibration put them
(``RobotCalibration.sphere_centres_base_mm``), so the base frame and the scale are fixed
by the spheres; the hand-eye's rotation is held, its translation moves only by ``o``. With
the drifted chain ``chain(dz, g)`` and the robot model's gravity deflection, the residual of
scan ``i`` (Eq. 6 with the spheres as fixed points) is::

    r_i(dz, g, o) = T_base_flange(q_i; chain(dz, g)) @ T_flange_sensor @ (c_i - o) - C_s(i)

with ``c_i`` the centre fitted in the sensor frame. At ``0`` it is the check's residual
against the model in force; its RMS over the scans against ``limit_mm`` is the verdict.
Least squares (Gauss-Newton: the residual is nearly linear in the drift) over the scaled
parameters ``u = (dz / 1 mrad, g / 1000 ppm, o / 1 mm)`` (each about 1 mm at the spheres)
gives the update. Conditioning: the SVD ``J = U S V^T`` of the scaled Jacobian at
``u = 0``; directions with ``s_k < rcond s_0`` are not identifiable from the plan, dropped
and held at zero. Standard deviations are ``sigma^2 V_r S_r^-2 V_r^T`` (``sigma`` the
residual's, at least ``noise_mm``).

Why ``o`` is in the subset: the spheres are always scanned at the sensor's stand-off, so an
A6 zero change and a sideways reading offset look almost alike (the subset's weakest
direction); held, the sensor's drift leaks into the zeros and the growth. Estimated with
them and put in force together (the offset as ``T_flange_sensor``'s translation
``t - R o``), the updated model is right where the products are read, at the same stand-off.

1. :func:`plan_drift_check`: candidates of :func:`backend.engine.robot_scan_plan.scan_candidates`
   over both spheres, a greedy choice (D-optimal until full rank, then the condition
   number) of this subset's Jacobian, ordered into a short tour of the robot;
2. :func:`solve_drift_check`: residuals, verdict, the update and the proposed
   :class:`~backend.engine.robot_calibration.RobotCalibration` (its ``chain`` and
   ``T_flange_sensor`` change; every other field is kept), and whether the update is
   plausible (bounds on the zero changes and the growth, and on what it leaves
   unexplained).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray
from backend.engine.kinematics import SerialChain
from backend.engine.robot_calibration import (
    RobotCalibration,
    RobotScan,
)
from backend.engine.robot_scan_plan import scan_candidates

#: Scans in a drift check's plan, by default; and the range a plan may take.
DRIFT_SCANS = 10
MIN_DRIFT_SCANS = 6
MAX_DRIFT_SCANS = 30
#: Fewest scans of each sphere (both are needed: one alone hardly separates A1 from growth).
MIN_PER_SPHERE = 2
#: Singular values below this fraction of the largest are not identifiable from the plan.
DRIFT_RCOND = 1e-2
#: Default verdict limit on the RMS of the sphere-centre residuals, mm.
DEFAULT_LIMIT_MM = 0.05
#: Plausibility bounds of one update. The simulated shop warms 0.25 K/day with 1 K of daily
#: scatter: a month is at most about 10 K, 23 ppm/K of growth (240 ppm) and joint zeros
#: drifting N(0, 0.0015 deg/K) (0.05 deg at 3 sigma). 500 ppm is 22 K, more than a shop
#: swings; 0.1 deg of zero is 4 sigma at 15 K. Beyond, the arm did not warm: it crashed, a
#: gear slipped, a sphere or the sensor moved; recalibrate instead.
ZERO_BOUND_DEG = 0.1
GROWTH_BOUND_PPM = 500.0
#: The sensor drifts N(0, 0.015 mm/K) per axis: 1 mm is beyond 4 sigma at 15 K; a knocked
#: sensor moves millimetres.
OFFSET_BOUND_MM = 1.0
#: Scales of the parameters: 1 mrad of zero, 1000 ppm of growth (each ~1 mm at the spheres).
ZERO_SCALE_RAD = 1e-3
GROWTH_SCALE = 1e-3
#: The robot's drift subset, then the flexible sensor's reading offset (sensor frame).
ROBOT_PARAMETERS = (*(f"A{j}.zero" for j in range(1, 7)), "growth")
PARAMETERS = (*ROBOT_PARAMETERS, "sensor.x", "sensor.y", "sensor.z")


def drifted_chain(chain: SerialChain, zero_delta_deg: FloatArray, growth: float) -> SerialChain:
    """``chain`` with joint zeros moved by ``zero_delta_deg`` (6,) and every link (joint
    origins and flange translations) longer by the relative ``growth``."""
    scale = 1.0 + float(growth)
    origins = np.array(chain.T_parent_joint, dtype=float)
    origins[:, :3, 3] *= scale
    flange = np.array(chain.T_link6_flange, dtype=float)
    flange[:3, 3] *= scale
    zeros = np.asarray(chain.zero_offsets_deg, dtype=float) + np.asarray(zero_delta_deg)
    return replace(chain, T_parent_joint=origins, T_link6_flange=flange, zero_offsets_deg=zeros)


def _drifted(robot: RobotCalibration, u: FloatArray) -> tuple[SerialChain, FloatArray]:
    """The chain and hand-eye of ``robot`` with the drift ``u`` (scaled :data:`PARAMETERS`):
    the chain drifted, the sensor's reading offset ``o`` folded into the hand-eye's
    translation (``T_flange_sensor @ (c - o)``: ``t - R o``)."""
    zero = np.degrees(u[:6] * ZERO_SCALE_RAD)
    T_fs = np.array(robot.T_flange_sensor, dtype=float)
    T_fs[:3, 3] -= T_fs[:3, :3] @ u[7:10]
    return drifted_chain(robot.chain, zero, u[6] * GROWTH_SCALE), T_fs


def _updated(robot: RobotCalibration, u: FloatArray) -> RobotCalibration:
    chain, T_fs = _drifted(robot, u)
    return replace(robot, chain=chain, T_flange_sensor=T_fs)


class _Problem:
    """Residuals of scans (or candidates) against the drifted model of ``robot``."""

    def __init__(
        self, robot: RobotCalibration, Q: FloatArray, C: FloatArray, c: FloatArray
    ) -> None:
        self.robot, self.Q, self.C, self.c = robot, Q, C, c
        # The joint corrections of the model in force (its transmission error and gravity
        # deflection), once: the drift moves the chain, not them.
        self.dq = robot.joint_corrections_rad(Q)

    def points(self, u: FloatArray) -> FloatArray:
        chain, T_fs = _drifted(self.robot, u)
        T = self.robot.flange_poses_of(chain, self.Q, self.dq) @ T_fs
        return np.asarray(np.einsum("nij,nj->ni", T[:, :3, :3], self.c) + T[:, :3, 3])

    def residual(self, u: FloatArray) -> FloatArray:
        return np.asarray((self.points(u) - self.C).ravel())

    def jacobian(self, u: FloatArray) -> FloatArray:
        """``d r / d u`` (3N, 10), analytic: a joint zero turns the point about its joint's
        axis (``a_j x (p - o_j)``); a growth of every link moves the flange origin along
        itself (``p_flange / (1 + g)``); the reading offset moves it by ``-R_base_sensor``."""
        chain, T_fs = _drifted(self.robot, u)
        q = np.radians(self.Q + chain.zero_offsets_deg) + self.dq
        origins, axes, T = chain.frames(q)
        T_s = T @ T_fs
        p = np.einsum("nij,nj->ni", T_s[:, :3, :3], self.c) + T_s[:, :3, 3]
        n = len(self.Q)
        J = np.zeros((n, 3, len(PARAMETERS)))
        J[:, :, :6] = np.cross(axes, p[:, None, :] - origins).transpose(0, 2, 1) * ZERO_SCALE_RAD
        J[:, :, 6] = T[:, :3, 3] / (1.0 + u[6] * GROWTH_SCALE) * GROWTH_SCALE
        J[:, :, 7:10] = -T_s[:, :3, :3]
        return J.reshape(3 * n, len(PARAMETERS))


@dataclass(frozen=True)
class Conditioning:
    """How well a scan set determines the subset (SVD of the scaled Jacobian at ``u = 0``).

    Attributes
    ----------
    singular_values : ndarray, shape (7,)
    condition_number : float
        Largest over smallest kept singular value.
    identifiable : list of str
        The parameters estimated (all of :data:`PARAMETERS` when the plan determines them).
    dropped : list of str
        Directions below ``rcond``, as their dominant parameters (held at zero).
    """

    singular_values: FloatArray
    condition_number: float
    identifiable: list[str]
    dropped: list[str]
    rank: int
    basis: FloatArray = field(repr=False)
    info_inv: FloatArray = field(repr=False)

    def as_json(self) -> dict[str, Any]:
        return {
            "singular_values": [float(v) for v in self.singular_values],
            "condition_number": float(self.condition_number),
            "identifiable": list(self.identifiable),
            "dropped": list(self.dropped),
        }


def _conditioning(J: FloatArray, rcond: float) -> Conditioning:
    _, s, Vt = np.linalg.svd(J, full_matrices=False)
    rank = int(np.sum(s > rcond * s[0])) if s[0] > 0 else 0
    if rank == 0:
        raise InputError("the scans do not see any drift parameter", "scans")
    V = Vt.T
    dropped = []
    for k in range(rank, len(s)):
        v = V[:, k] / V[np.argmax(np.abs(V[:, k])), k]
        terms = [
            f"{v[j]:+.2f} {PARAMETERS[j]}" for j in np.argsort(-np.abs(v)) if abs(v[j]) >= 0.05
        ]
        dropped.append(" ".join(terms[:4]))
    loads = np.sum(V[:, rank:] ** 2, axis=1)
    identifiable = [n for j, n in enumerate(PARAMETERS) if loads[j] < 0.5]
    basis = V[:, :rank]
    info_inv = (basis / s[:rank] ** 2) @ basis.T
    return Conditioning(s, float(s[0] / s[rank - 1]), identifiable, dropped, rank, basis, info_inv)


def _parameter_std(info_inv: FloatArray, sigma: float) -> dict[str, float]:
    std = np.sqrt(np.clip(np.diag(info_inv), 0.0, None)) * sigma
    scale = np.array([np.degrees(ZERO_SCALE_RAD)] * 6 + [GROWTH_SCALE * 1e6] + [1.0] * 3)
    return {n: float(v) for n, v in zip(PARAMETERS, std * scale, strict=True)}


def _sphere_centres(robot: RobotCalibration) -> dict[str, FloatArray]:
    centres = {k: np.asarray(v, dtype=float) for k, v in robot.sphere_centres_base_mm.items()}
    if len(centres) < 2:
        raise InputError(
            "the robot model in force has no two sphere centres to check against",
            "robot.sphere_centres_base_mm",
        )
    for name, c in centres.items():
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InputError(
                f"sphere {name}'s centre must be 3 finite numbers", "robot.sphere_centres_base_mm"
            )
    return centres


def invert_batch(T: FloatArray) -> FloatArray:
    """Inverses ``(N, 4, 4)`` of rigid transforms ``T`` (N, 4, 4)."""
    out = np.zeros_like(T)
    Rt = np.transpose(T[:, :3, :3], (0, 2, 1))
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, T[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


# --- the plan ------------------------------------------------------------------------


@dataclass(frozen=True)
class DriftPlan:
    """A drift check's fixed scans and what they determine.

    Attributes
    ----------
    joints_deg : ndarray, shape (N, 6)
        In the order to scan them (a short tour: each move the nearest remaining).
    spheres : list of str
    centre_sensor_mm : ndarray, shape (N, 3)
        Where the model in force puts each sphere centre in the sensor frame.
    conditioning : Conditioning
    expected_std : dict of str to float
        Standard deviation of each parameter (deg, ppm) for centres measured to ``noise_mm``.
    travel_deg : float
        Sum over the moves between scans of the largest joint move (a PTP move's length).
    candidates : int
    """

    joints_deg: FloatArray
    spheres: list[str]
    centre_sensor_mm: FloatArray
    conditioning: Conditioning
    expected_std: dict[str, float]
    travel_deg: float
    candidates: int

    def as_json(self) -> dict[str, Any]:
        return {
            "joints_deg": [[float(v) for v in q] for q in self.joints_deg],
            "spheres": list(self.spheres),
            "centre_sensor_mm": [[float(v) for v in x] for x in self.centre_sensor_mm],
            **self.conditioning.as_json(),
            "expected_std": dict(self.expected_std),
            "travel_deg": float(self.travel_deg),
            "candidates": int(self.candidates),
        }


def _tour(Q: FloatArray, start: FloatArray) -> list[int]:
    """Visit order of ``Q`` (N, 6): from ``start``, always the nearest remaining (PTP
    distance: the largest joint move)."""
    left = list(range(len(Q)))
    order: list[int] = []
    here = start
    while left:
        d = [float(np.max(np.abs(Q[i] - here))) for i in left]
        nxt = left.pop(int(np.argmin(d)))
        order.append(nxt)
        here = Q[nxt]
    return order


def plan_drift_check(
    robot: RobotCalibration,
    radii_mm: Mapping[str, float],
    laser_plane: tuple[FloatArray, float],
    standoff_mm: float,
    n_scans: int = DRIFT_SCANS,
    seed: int = 0,
    *,
    start_deg: FloatArray | None = None,
    n_candidates: int = 300,
    noise_mm: float = 0.01,
    rcond: float = DRIFT_RCOND,
) -> DriftPlan:
    """A fixed plan of ``n_scans`` sphere scans that determines the drift subset.

    Candidates are random reachable poses over both spheres at the sensor's stand-off
    (:func:`~backend.engine.robot_scan_plan.scan_candidates`, the nominal inverse
    kinematics), kept where the model in force puts the stripe at ``h/R`` in
    ``[0.35, 0.75]``. The choice is greedy on this subset's information ``J^T J``:
    D-optimal until full rank, then the scan that lowers the condition number most, with
    at least :data:`MIN_PER_SPHERE` scans of each sphere. Deterministic for ``seed``.

    Parameters
    ----------
    robot : RobotCalibration
        The robot model in force (its spheres, hand-eye, chain and compliance).
    radii_mm : mapping of str to float
        Radius of each sphere in ``robot.sphere_centres_base_mm``.
    laser_plane : (ndarray (3,), float)
        The flexible sensor's laser plane (sensor frame).
    standoff_mm : float
    n_scans : int
    seed : int
    start_deg : ndarray, shape (6,), optional
        Where the robot starts (the tour's first move); by default the first chosen scan.

    Raises
    ------
    InputError
        ``n_scans`` out of [:data:`MIN_DRIFT_SCANS`, :data:`MAX_DRIFT_SCANS`], fewer than two
        sphere centres (``robot.sphere_centres_base_mm``), a sphere with no radius
        (``radii_mm``), no reachable scan pose (``spheres[i]``).
    """
    if not MIN_DRIFT_SCANS <= n_scans <= MAX_DRIFT_SCANS:
        raise InputError(
            f"a drift check has {MIN_DRIFT_SCANS} to {MAX_DRIFT_SCANS} scans", "n_scans"
        )
    centres = _sphere_centres(robot)
    names = sorted(centres)
    rng = np.random.default_rng([seed, 23])
    normal = np.asarray(laser_plane[0], dtype=float)
    normal = normal / np.linalg.norm(normal)
    side = 1.0 if float(laser_plane[1]) >= 0 else -1.0
    Qs, Cs, idxs = [], [], []
    for k, name in enumerate(names):
        if name not in radii_mm or not float(radii_mm[name]) > 0:
            raise InputError(f"no radius for sphere {name}", "radii_mm")
        radius = float(radii_mm[name])
        Q, _ = scan_candidates(
            robot.nominal,
            robot.T_flange_sensor,
            centres[name],
            radius,
            laser_plane,
            standoff_mm,
            n_candidates,
            rng,
        )
        ok = np.zeros(len(Q), dtype=bool)
        c = np.zeros((len(Q), 3))
        if len(Q):
            T_sb = invert_batch(robot.flange_poses_from_joints(Q) @ robot.T_flange_sensor)
            c = np.einsum("nij,j->ni", T_sb[:, :3, :3], centres[name]) + T_sb[:, :3, 3]
            h = side * (c @ normal - float(laser_plane[1])) / radius
            ok = (h >= 0.35) & (h <= 0.75)
        if np.sum(ok) < MIN_PER_SPHERE:
            raise InputError(
                f"sphere {name}: only {int(np.sum(ok))} reachable scan poses found", f"spheres[{k}]"
            )
        Qs.append(Q[ok])
        Cs.append(c[ok])
        idxs.append(np.full(int(np.sum(ok)), k))
    Q_all, c_all, idx = np.concatenate(Qs), np.concatenate(Cs), np.concatenate(idxs)
    C_all = np.array([centres[names[k]] for k in idx])
    J = _Problem(robot, Q_all, C_all, c_all).jacobian(np.zeros(len(PARAMETERS)))
    blocks = J.reshape(len(Q_all), 3, len(PARAMETERS))
    info = np.zeros((len(PARAMETERS), len(PARAMETERS)))
    ridge = 1e-9 * float(np.sum(blocks**2)) / len(Q_all)
    available = np.ones(len(Q_all), dtype=bool)
    chosen: list[int] = []
    for step in range(n_scans):
        counts = [sum(1 for i in chosen if idx[i] == k) for k in range(len(names))]
        missing = [k for k in range(len(names)) if counts[k] < MIN_PER_SPHERE]
        need = sum(MIN_PER_SPHERE - counts[k] for k in missing)
        pool_mask = available.copy()
        if need >= n_scans - step:
            pool_mask &= np.isin(idx, missing)
        pool = np.flatnonzero(pool_mask)
        trial = info[None] + np.einsum("nir,nis->nrs", blocks[pool], blocks[pool])
        lam = np.linalg.eigvalsh(trial + ridge * np.eye(len(PARAMETERS)))
        full = np.linalg.eigvalsh(info + ridge * np.eye(len(PARAMETERS)))[0] > 1e3 * ridge
        score = -lam[:, -1] / lam[:, 0] if full else np.sum(np.log(lam), axis=1)
        best = int(pool[int(np.argmax(score))])
        chosen.append(best)
        available[best] = False
        info = info + blocks[best].T @ blocks[best]
    sel = np.array(chosen)
    start = Q_all[sel[0]] if start_deg is None else np.asarray(start_deg, dtype=float)
    sel = sel[_tour(Q_all[sel], start)]
    Q_plan = Q_all[sel]
    path = np.vstack([start[None], Q_plan])
    travel = float(np.sum(np.max(np.abs(np.diff(path, axis=0)), axis=1)))
    cond = _conditioning(J.reshape(len(Q_all), 3, -1)[sel].reshape(-1, len(PARAMETERS)), rcond)
    return DriftPlan(
        joints_deg=Q_plan,
        spheres=[names[int(k)] for k in idx[sel]],
        centre_sensor_mm=c_all[sel],
        conditioning=cond,
        expected_std=_parameter_std(cond.info_inv, noise_mm),
        travel_deg=travel,
        candidates=len(Q_all),
    )


# --- the check -----------------------------------------------------------------------


@dataclass(frozen=True)
class DriftCheck:
    """One drift check: the model in force against the spheres, and its update.

    Attributes
    ----------
    residuals_mm : ndarray, shape (N,)
        Distance of each scan's centre (through the model in force) from its sphere's.
    residual_rms_mm, residual_max_mm : float
    limit_mm : float
    verdict : str
        ``"out"`` when ``residual_rms_mm`` exceeds ``limit_mm``, else ``"ok"``.
    estimate : dict of str to float
        The update: ``A1.zero`` .. ``A6.zero`` (deg), ``growth`` (ppm); zero where dropped.
    estimate_std : dict of str to float
        Also of ``sensor.x .y .z`` (mm).
    sensor_offset_mm : ndarray, shape (3,)
        How far the flexible sensor's readings moved (its thermal drift), sensor frame;
        folded into ``updated.T_flange_sensor``.
    conditioning : Conditioning
    residuals_after_mm : ndarray, shape (N,)
        The same residuals through the updated model.
    residual_rms_after_mm, residual_max_after_mm : float
    updated : RobotCalibration
        The model in force with the drifted chain and the offset hand-eye (every other
        field as it was).
    plausible : bool
        Whether the update is within the bounds and explains the residuals.
    reason : str
        Why not (empty when plausible).
    warnings : list of str
    """

    residuals_mm: FloatArray
    residual_rms_mm: float
    residual_max_mm: float
    limit_mm: float
    verdict: str
    estimate: dict[str, float]
    estimate_std: dict[str, float]
    sensor_offset_mm: FloatArray
    conditioning: Conditioning
    residuals_after_mm: FloatArray
    residual_rms_after_mm: float
    residual_max_after_mm: float
    updated: RobotCalibration
    plausible: bool
    reason: str
    warnings: list[str]

    def as_json(self) -> dict[str, Any]:
        """JSON-safe check, without the updated model (``updated.as_json()`` has it)."""
        return {
            "residuals_mm": [float(v) for v in self.residuals_mm],
            "residual_rms_mm": float(self.residual_rms_mm),
            "residual_max_mm": float(self.residual_max_mm),
            "limit_mm": float(self.limit_mm),
            "verdict": self.verdict,
            "estimate": dict(self.estimate),
            "estimate_std": dict(self.estimate_std),
            "sensor_offset_mm": [float(v) for v in self.sensor_offset_mm],
            **self.conditioning.as_json(),
            "residuals_after_mm": [float(v) for v in self.residuals_after_mm],
            "residual_rms_after_mm": float(self.residual_rms_after_mm),
            "residual_max_after_mm": float(self.residual_max_after_mm),
            "plausible": bool(self.plausible),
            "reason": self.reason,
            "warnings": list(self.warnings),
        }


def _check_scans(
    scans: Sequence[RobotScan], centres: Mapping[str, FloatArray]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    if len(scans) < MIN_DRIFT_SCANS:
        raise InputError(
            f"{len(scans)} scans given, a drift check needs at least {MIN_DRIFT_SCANS}", "scans"
        )
    Q, C, c = [], [], []
    for i, scan in enumerate(scans):
        if scan.sphere not in centres:
            raise InputError(
                f"scan {i} is of sphere {scan.sphere!r}, not one of {sorted(centres)}",
                f"scans[{i}].sphere",
            )
        q = np.asarray(scan.joints_deg, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise InputError(
                f"scan {i}: joints_deg must be 6 finite angles", f"scans[{i}].joints_deg"
            )
        x = np.asarray(scan.centre_sensor_mm, dtype=float)
        if x.shape != (3,) or not np.all(np.isfinite(x)):
            raise InputError(
                f"scan {i}: centre_sensor_mm must be 3 finite numbers",
                f"scans[{i}].centre_sensor_mm",
            )
        Q.append(q)
        C.append(centres[scan.sphere])
        c.append(x)
    for name in sorted(centres):
        n = sum(1 for s in scans if s.sphere == name)
        if n < MIN_PER_SPHERE:
            raise InputError(
                f"sphere {name} has {n} scans; a drift check needs {MIN_PER_SPHERE} of each "
                "sphere (one alone hardly tells a joint zero from the arm's growth)",
                "scans",
            )
    return np.array(Q), np.array(C), np.array(c)


def _positive(value: float, name: str) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise InputError(f"{name} must be a positive number", name)
    return v


def cumulative_drift(
    robot: RobotCalibration, reference: RobotCalibration
) -> tuple[FloatArray, float]:
    """Joint zero changes (6,) deg and link growth (relative) of ``robot``'s chain since
    ``reference``'s (the least-squares scale of all link translations)."""
    a = np.concatenate(
        [reference.chain.T_parent_joint[:, :3, 3].ravel(), reference.chain.T_link6_flange[:3, 3]]
    )
    b = np.concatenate(
        [robot.chain.T_parent_joint[:, :3, 3].ravel(), robot.chain.T_link6_flange[:3, 3]]
    )
    zeros = np.asarray(robot.chain.zero_offsets_deg) - np.asarray(reference.chain.zero_offsets_deg)
    return zeros, float(a @ b / (a @ a) - 1.0)


def _gauss_newton(problem: _Problem, basis: FloatArray, iterations: int = 8) -> FloatArray:
    """Least squares in the identifiable subspace ``basis`` (P, r) from ``u = 0``: the
    residual is nearly linear in these small parameters, Gauss-Newton converges in two or
    three steps."""
    z = np.zeros(basis.shape[1])
    for _ in range(iterations):
        u = basis @ z
        J = problem.jacobian(u) @ basis
        step = np.linalg.lstsq(J, -problem.residual(u), rcond=None)[0]
        z = z + step
        if np.max(np.abs(step)) < 1e-6:
            break
    return np.asarray(basis @ z)


def solve_drift_check(
    robot: RobotCalibration,
    scans: Sequence[RobotScan],
    limit_mm: float = DEFAULT_LIMIT_MM,
    *,
    zero_bound_deg: float = ZERO_BOUND_DEG,
    growth_bound_ppm: float = GROWTH_BOUND_PPM,
    offset_bound_mm: float = OFFSET_BOUND_MM,
    reference: RobotCalibration | None = None,
    noise_mm: float = 0.01,
    rcond: float = DRIFT_RCOND,
) -> DriftCheck:
    """Check the robot model in force against the spheres and estimate its drift.

    Parameters
    ----------
    robot : RobotCalibration
        The model in force; its spheres and its hand-eye's rotation are held.
    scans : sequence of RobotScan
        At least :data:`MIN_DRIFT_SCANS`, :data:`MIN_PER_SPHERE` of each sphere.
    limit_mm : float
        The verdict's limit on the residual RMS, mm.
    zero_bound_deg, growth_bound_ppm, offset_bound_mm : float
        An update beyond them is not plausible (see :data:`ZERO_BOUND_DEG`,
        :data:`OFFSET_BOUND_MM`).
    reference : RobotCalibration, optional
        The identified model the drift updates started from: the bounds then hold for the
        cumulative drift since it (the updated chain against its chain) too.
    noise_mm : float
        Expected centre noise per axis: the floor of ``sigma`` in the standard deviations.
    rcond : float

    Raises
    ------
    InputError
        Too few scans or of one sphere (``scans``), a sphere the model does not know
        (``scans[i].sphere``), malformed joints or centres (``scans[i].joints_deg``,
        ``scans[i].centre_sensor_mm``), a non-positive ``limit_mm``, ``zero_bound_deg``,
        ``growth_bound_ppm``, ``offset_bound_mm`` or ``noise_mm``, a model without two
        sphere centres (``robot.sphere_centres_base_mm``).
    """
    limit = _positive(limit_mm, "limit_mm")
    zero_bound = _positive(zero_bound_deg, "zero_bound_deg")
    growth_bound = _positive(growth_bound_ppm, "growth_bound_ppm")
    offset_bound = _positive(offset_bound_mm, "offset_bound_mm")
    noise = _positive(noise_mm, "noise_mm")
    centres = _sphere_centres(robot)
    Q, C, c = _check_scans(scans, centres)
    problem = _Problem(robot, Q, C, c)
    u0 = np.zeros(len(PARAMETERS))
    J = problem.jacobian(u0)
    cond = _conditioning(J, rcond)

    u = _gauss_newton(problem, cond.basis)
    before = np.linalg.norm(problem.points(u0) - C, axis=1)
    after = np.linalg.norm(problem.points(u) - C, axis=1)
    r = problem.residual(u)
    sigma = max(float(np.sqrt(r @ r / max(len(r) - cond.rank, 1))), noise)
    zero = np.degrees(u[:6] * ZERO_SCALE_RAD)
    growth_ppm = float(u[6] * GROWTH_SCALE * 1e6)
    estimate = {n: float(v) for n, v in zip(PARAMETERS[:6], zero, strict=True)}
    estimate["growth"] = growth_ppm
    updated = _updated(robot, u)
    rms = float(np.sqrt(np.mean(before**2)))
    rms_after = float(np.sqrt(np.mean(after**2)))
    reasons = []
    worst = int(np.argmax(np.abs(zero)))
    if abs(zero[worst]) > zero_bound:
        reasons.append(
            f"A{worst + 1} zero would move {zero[worst]:+.4f} deg (bound {zero_bound:g} deg)"
        )
    if abs(growth_ppm) > growth_bound:
        reasons.append(f"the arm would grow {growth_ppm:+.0f} ppm (bound {growth_bound:g} ppm)")
    offset = float(np.linalg.norm(u[7:10]))
    if offset > offset_bound:
        reasons.append(
            f"the flexible sensor's readings would move {offset:.3f} mm (bound {offset_bound:g} mm)"
        )
    if reference is not None:
        total_zero, total_growth = cumulative_drift(updated, reference)
        k = int(np.argmax(np.abs(total_zero)))
        if abs(total_zero[k]) > zero_bound:
            reasons.append(
                f"A{k + 1} zero would be {total_zero[k]:+.4f} deg from the identified model's "
                f"(bound {zero_bound:g} deg)"
            )
        if abs(total_growth * 1e6) > growth_bound:
            reasons.append(
                f"the arm would be {total_growth * 1e6:+.0f} ppm longer than identified "
                f"(bound {growth_bound:g} ppm)"
            )
    if rms_after > limit:
        reasons.append(
            f"the update leaves {rms_after:.3f} mm RMS, above the {limit:g} mm limit: the drift "
            "subset does not explain the residuals"
        )
    reason = ""
    if reasons:
        reason = (
            "; ".join(reasons) + ". Not thermal drift: a crash, a slipped gear, a moved sphere "
            "or a knocked flexible sensor; recalibrate the robot"
        )
    warnings = [f"not identifiable from these scans, held: {d}" for d in cond.dropped]
    return DriftCheck(
        residuals_mm=before,
        residual_rms_mm=rms,
        residual_max_mm=float(np.max(before)),
        limit_mm=limit,
        verdict="out" if rms > limit else "ok",
        estimate=estimate,
        estimate_std=_parameter_std(cond.info_inv, sigma),
        sensor_offset_mm=np.array(u[7:10]),
        conditioning=cond,
        residuals_after_mm=after,
        residual_rms_after_mm=rms_after,
        residual_max_after_mm=float(np.max(after)),
        updated=updated,
        plausible=not reasons,
        reason=reason,
        warnings=warnings,
    )


__all__ = [
    "DEFAULT_LIMIT_MM",
    "DRIFT_SCANS",
    "GROWTH_BOUND_PPM",
    "OFFSET_BOUND_MM",
    "PARAMETERS",
    "ZERO_BOUND_DEG",
    "Conditioning",
    "DriftCheck",
    "DriftPlan",
    "cumulative_drift",
    "drifted_chain",
    "plan_drift_check",
    "solve_drift_check",
]
