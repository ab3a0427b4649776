"""Robot scan planning: which sphere scans to take before the robot is identified.

:func:`backend.engine.robot_calibration.identify_robot` can only recover the parameter
combinations the scans excite; a badly chosen set leaves the identification Jacobian
ill-conditioned and the calibrated flange no better than the nominal one. This module
chooses the scans from the same model and Jacobian (the fixed-point residual of
:mod:`backend.engine.robot_calibration`, Eq. 6 with the robot's model made unknown), before
any is taken:

1. :func:`scan_candidates`: many random reachable poses per sphere that put it in the
   sensor's view at its stand-off, the stripe cutting the sphere at ``h/R`` in
   ``[0.3, 0.8]``, spread over the laser plane so the sensor's orientation is observable;
2. :func:`plan_scans`: a greedy choice among them, D-optimal (log-determinant of the
   information matrix of the identifiable subspace) until it has full rank, then the pose
   that lowers its condition number most;
3. the plan's promise: the condition number, the noise amplification and the flange
   position standard deviation predicted over random work poses (:class:`ScanPlan`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, as_nested_list, invert
from backend.engine.kinematics import SerialChain
from backend.engine.robot_calibration import (
    CERTIFIED_DISTANCE_SIGMA_MM,
    MIN_SCANS,
    MIN_SCANS_PER_SPHERE,
    RCOND,
    TRANSMISSION_HARMONICS,
    IdentificationModel,
    IdentificationProblem,
    check_pose,
    identifiable_subspace,
    position_std,
    random_work_joints,
    small_blas,
)

#: Half-width (mm) of the region of the laser plane, about the stand-off, where a planned
#: sphere centre may appear (spread in the sensor frame makes its orientation observable).
SPREAD_MM = 30.0
#: Candidates scored at each greedy step of :func:`plan_scans`.
POOL = 200


@dataclass(frozen=True)
class ScanPlan:
    """Planned sphere scans and the accuracy they promise.

    Attributes
    ----------
    joints_deg : ndarray, shape (N, 6)
    spheres : list of str
        The sphere each scan looks at.
    T_base_flange : ndarray, shape (N, 4, 4)
        Nominal flange poses of the planned joints.
    centre_sensor_mm : ndarray, shape (N, 3)
        Where the sphere centre should appear in the sensor frame.
    condition_number : float
        Of the scaled identification Jacobian in its identifiable subspace.
    noise_amplification : float
        ``sigma_min^2 / sigma_max`` of the same (Nahvi and Hollerbach's O5; larger is better).
    expected_flange_error_mm : float
        Median predicted flange position standard deviation over random work poses, for
        centres measured to ``noise_mm``.
    candidates : int
        Reachable candidate poses the plan was chosen from.
    """

    joints_deg: FloatArray
    spheres: list[str]
    T_base_flange: FloatArray
    centre_sensor_mm: FloatArray
    condition_number: float
    noise_amplification: float
    expected_flange_error_mm: float
    candidates: int

    def as_json(self) -> dict[str, Any]:
        return {
            "joints_deg": [[float(v) for v in q] for q in self.joints_deg],
            "spheres": list(self.spheres),
            "T_base_flange": [as_nested_list(T) for T in self.T_base_flange],
            "centre_sensor_mm": [[float(v) for v in x] for x in self.centre_sensor_mm],
            "condition_number": float(self.condition_number),
            "noise_amplification": float(self.noise_amplification),
            "expected_flange_error_mm": float(self.expected_flange_error_mm),
            "candidates": int(self.candidates),
        }


def _random_rotations(rng: np.random.Generator, n: int) -> FloatArray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def scan_candidates(
    nominal: SerialChain,
    T_flange_sensor: FloatArray,
    centre_base_mm: FloatArray,
    radius_mm: float,
    laser_plane: tuple[FloatArray, float],
    standoff_mm: float,
    n: int,
    rng: np.random.Generator,
    margin_deg: float = 5.0,
    h_range: tuple[float, float] = (0.3, 0.8),
    max_tilt_deg: float = 75.0,
    spread_mm: float = SPREAD_MM,
) -> tuple[FloatArray, FloatArray]:
    """Random reachable scan poses of one sphere: joints (M, 6) and sensor centres (M, 3).

    The sphere centre is put at the sensor's stand-off, shifted in the laser plane by up to
    ``spread_mm`` along both of its axes and off it by ``h`` with ``h/R`` in ``h_range``
    (on the side the sphere fit takes, beyond the plane); the sensor looks down within
    ``max_tilt_deg`` of vertical. Both wrist branches of the nominal inverse kinematics are
    candidates; joints stay ``margin_deg`` inside the limits and ``|A5| > 5`` deg (wrist
    singularity).
    """
    normal = np.asarray(laser_plane[0], dtype=float)
    normal = normal / np.linalg.norm(normal)
    d = float(laser_plane[1])
    side = 1.0 if d >= 0 else -1.0
    view = np.array([0.0, 0.0, standoff_mm])
    p0 = view - (normal @ view - d) * normal
    e1 = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    m = 6 * n
    R = _random_rotations(rng, m)
    down = -R[:, 2, 2]  # sensor z axis against base z
    keep = down > np.cos(np.radians(max_tilt_deg))
    R = R[keep]
    m = len(R)
    h = rng.uniform(*h_range, m) * radius_mm * side
    c = (
        p0
        + rng.uniform(-spread_mm, spread_mm, (m, 1)) * e1
        + rng.uniform(-spread_mm, spread_mm, (m, 1)) * e2
        + h[:, None] * normal
    )
    T_bs = np.zeros((m, 4, 4))
    T_bs[:, :3, :3] = R
    T_bs[:, :3, 3] = centre_base_mm - np.einsum("nij,nj->ni", R, c)
    T_bs[:, 3, 3] = 1.0
    T_bf = T_bs @ invert(T_flange_sensor)
    first, second = nominal.wrist_seeds_batch(T_bf)
    Q = np.concatenate([first, second])
    C = np.concatenate([c, c])
    T_all = np.concatenate([T_bf, T_bf])
    ok = np.all(np.isfinite(Q), axis=1)
    Q, C, T_all = Q[ok], C[ok], T_all[ok]
    lo, hi = nominal.limits_deg[:, 0] + margin_deg, nominal.limits_deg[:, 1] - margin_deg
    ok = np.all((lo <= Q) & (hi >= Q), axis=1) & (np.abs(Q[:, 4]) > 5.0)
    Q, C, T_all = Q[ok], C[ok], T_all[ok]
    back = nominal.flange_poses(Q)
    exact = np.max(np.abs(back - T_all), axis=(1, 2)) < 1e-6
    return Q[exact][:n], C[exact][:n]


@small_blas
def plan_scans(
    nominal: SerialChain,
    T_flange_sensor: FloatArray,
    spheres: Sequence[tuple[str, FloatArray, float]],
    laser_plane: tuple[FloatArray, float],
    standoff_mm: float,
    n_scans: int = 60,
    seed: int = 0,
    *,
    n_candidates: int = 600,
    noise_mm: float = 0.01,
    compliance: bool = True,
    rcond: float = RCOND,
    greedy: bool = True,
    transmission: bool = True,
) -> ScanPlan:
    """A scan plan of both spheres that maximises the identification's observability.

    ``n_candidates`` random reachable poses per sphere (:func:`scan_candidates`), then a
    greedy choice: D-optimal (log-determinant) until the information matrix of the
    identifiable subspace has full rank, then the pose that lowers the condition number
    most, each step over up to :data:`POOL` random candidates. ``greedy=False`` takes a
    random choice of the same candidates (the baseline a plan should beat).

    Parameters
    ----------
    nominal : SerialChain
    T_flange_sensor : ndarray, shape (4, 4)
        Current hand-eye estimate (the design mount or the paper's flow's).
    spheres : sequence of (name, centre_base_mm (3,), radius_mm)
        Both standard spheres, design or measured centres.
    laser_plane : (ndarray (3,), float)
        The flexible sensor's laser plane (sensor frame).
    standoff_mm : float
    n_scans : int
    seed : int

    Raises
    ------
    InputError
        Fewer than two spheres (``spheres``), ``n_scans`` below :data:`MIN_SCANS`
        (``n_scans``), or no reachable scan pose of a sphere (``spheres[i]``).
    """
    T_fs = check_pose(T_flange_sensor, "T_flange_sensor")
    if len(spheres) != 2:
        raise InputError("a robot scan plan needs exactly the two standard spheres", "spheres")
    if n_scans < MIN_SCANS:
        raise InputError(f"a plan needs at least {MIN_SCANS} scans", "n_scans")
    rng = np.random.default_rng([seed, 17])
    Qs, Cs, idxs = [], [], []
    for k, (name, centre, radius) in enumerate(spheres):
        Q, C = scan_candidates(
            nominal,
            T_fs,
            np.asarray(centre, dtype=float),
            radius,
            laser_plane,
            standoff_mm,
            n_candidates,
            rng,
        )
        if len(Q) < MIN_SCANS_PER_SPHERE:
            raise InputError(
                f"sphere {name}: only {len(Q)} reachable scan poses found", f"spheres[{k}]"
            )
        Qs.append(Q)
        Cs.append(C)
        idxs.append(np.full(len(Q), k))
    Q_all, C_all, idx_all = np.concatenate(Qs), np.concatenate(Cs), np.concatenate(idxs)
    names = [s[0] for s in spheres]
    centres0 = np.array([np.asarray(s[1], dtype=float) for s in spheres])
    harmonics = TRANSMISSION_HARMONICS if transmission else ()
    model = IdentificationModel(nominal, T_fs, names, centres0, compliance, harmonics)
    distance = float(np.linalg.norm(centres0[0] - centres0[1]))
    problem = IdentificationProblem(
        model, Q_all, idx_all, C_all, distance, noise_mm / CERTIFIED_DISTANCE_SIGMA_MM
    )
    u = np.zeros(model.size)
    J = problem.jacobian(u)  # (3M + 1, P)
    _, V, rank = identifiable_subspace(J, rcond)
    basis = V[:, :rank]
    Jr = J @ basis
    blocks = Jr[:-1].reshape(len(Q_all), 3, rank)
    info = np.outer(Jr[-1], Jr[-1])
    chosen: list[int] = []
    available = np.ones(len(Q_all), dtype=bool)
    ridge = 1e-9 * float(np.trace(np.einsum("nir,nis->rs", blocks, blocks))) / len(Q_all)
    if greedy:
        for _ in range(n_scans):
            pool = np.flatnonzero(available)
            if len(pool) > POOL:
                pool = rng.choice(pool, POOL, replace=False)
            trial = info[None] + np.einsum("nir,nis->nrs", blocks[pool], blocks[pool])
            lam = np.linalg.eigvalsh(trial + ridge * np.eye(rank))
            full = np.linalg.eigvalsh(info + ridge * np.eye(rank))[0] > 1e3 * ridge
            score = -lam[:, -1] / lam[:, 0] if full else np.sum(np.log(lam), axis=1)
            best = int(pool[int(np.argmax(score))])
            chosen.append(best)
            available[best] = False
            info = info + blocks[best].T @ blocks[best]
    else:
        chosen = [int(v) for v in rng.choice(len(Q_all), n_scans, replace=False)]
        info = info + np.einsum("nir,nis->rs", blocks[chosen], blocks[chosen])
    sel = np.array(chosen)
    lam = np.linalg.eigvalsh(info)
    sv = np.sqrt(np.clip(lam, 0.0, None))
    condition = float(sv[-1] / sv[0]) if sv[0] > 0 else float("inf")
    amplification = float(sv[0] ** 2 / sv[-1])
    info_inv = np.linalg.pinv(info)
    Q_eval = random_work_joints(nominal, 200, seed)
    flange_std = position_std(model, u, basis, info_inv, noise_mm, Q_eval)
    return ScanPlan(
        joints_deg=Q_all[sel],
        spheres=[names[int(k)] for k in idx_all[sel]],
        T_base_flange=nominal.flange_poses(Q_all[sel]),
        centre_sensor_mm=C_all[sel],
        condition_number=condition,
        noise_amplification=amplification,
        expected_flange_error_mm=float(np.median(flange_std)),
        candidates=len(Q_all),
    )


__all__ = ["POOL", "SPREAD_MM", "ScanPlan", "plan_scans", "scan_candidates"]
