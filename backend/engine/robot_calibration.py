"""Robot calibration from sphere scans (beyond the paper; docs/robot_calibration.md).

The paper (section 4.3) leaves 2-4 mm of deviation after its global calibration, mostly the
robot's absolute accuracy, and removes it with per-point CMM offsets (Eq. 24-25). Here the
robot's own geometric errors are identified from data the cell already takes: the flexible
sensor scans the two standard spheres from many poses, and every scan must put the sphere
centre at the same place in the base frame. With the nominal chain
(:class:`backend.engine.kinematics.SerialChain`) perturbed by the parameters ``theta``, the
fixed-point residual of scan ``i`` (Eq. 6 with the robot's model made unknown) is::

    r_i(theta) = T_base_flange(q_i; theta) @ T_flange_sensor(theta) @ c_i - C_{s(i)}(theta)

with ``c_i`` the sphere centre fitted in the sensor frame (:mod:`backend.engine.sphere_fit`)
and ``C_s`` the centre of sphere ``s`` in the base frame; the certified centre distance adds
``w (|C_1 - C_2| - D)``.

Parameters (scaled: 1 unit = 1 mm, 1 mrad, or about 1 mm of flange motion):

- per joint ``A1..A6``: origin position ``.x .y .z`` (mm, parent frame) and orientation
  ``.rx .ry .rz`` (rotation vector right-multiplied onto the origin), joint zero ``.zero``;
- the flange ``flange.*`` (same six), the hand-eye ``sensor.*`` (``T_flange_sensor``);
- each sphere centre ``<sphere>.x .y .z`` (base frame);
- optionally joint compliance (``compliance=True``): ``k.Aj.mk``, the product of joint
  ``j``'s compliance and lumped mass ``k`` (at A3, at the wrist centre, at the flange), in
  urad per (N m per kg): the deflection ``dq_j = 1e-6 sum_k k_jk g_jk(q)`` with
  ``g_jk`` the gravity torque about joint ``j`` of 1 kg at mass point ``k``. No mass needs
  to be known: only products enter.

- the non-geometric terms the data support (issue 20): per joint the periodic transmission
  error ``dq_j = a1 sin q_j + b1 cos q_j + a2 sin 2q_j + b2 cos 2q_j`` (families
  ``transmission.1`` and ``transmission.2``, parameters ``t<h>.A<j>.sin .cos``), each taken
  only when it adds identifiable combinations and lowers the 5-fold cross-validated RMS of
  the scan residuals by more than 2 % and by more than one standard error of the paired
  per-scan gain (never by its fit alone); the answer states which and why
  (``model_selection``), the held-out RMS, and a model-mismatch verdict when that stays
  above :data:`MISMATCH_FACTOR` times what a correct model would leave.

Identifiability: the scaled identification Jacobian at the nominal is decomposed by SVD and
only the combinations whose singular value exceeds ``rcond`` times the largest are kept;
the others (base-frame motions absorbed by the sphere centres, flange against hand-eye,
joint zero against the origin twist about the same axis, torques that gravity never
produces...) are reported by name and held at zero. Levenberg-Marquardt
(:func:`scipy.optimize.least_squares`) solves in the kept subspace (a fixed linear subspace:
the curvature of the gauge directions costs the fit about ``|theta|^2 L``, 1e-3 mm for
errors of 1 mrad on a 1 m arm, far below the scan noise). Standard deviations are
``sigma^2 (J^T J)^+`` in the kept subspace.

The scans to take are planned before any is taken by :mod:`backend.engine.robot_scan_plan`,
with this module's model and Jacobian.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.linalg import qr
from scipy.optimize import least_squares
from threadpoolctl import threadpool_limits

from backend.engine.errors import InputError
from backend.engine.frames import (
    FloatArray,
    as_nested_list,
    rotation_from_rotvec,
    transform_from_rt,
)
from backend.engine.kinematics import SerialChain, axis_rotations

#: Singular values below this fraction of the largest are dropped (scaled Jacobian).
RCOND = 1e-3
#: Standard deviation of the certified sphere-centre distance, mm (a CMM certificate).
CERTIFIED_DISTANCE_SIGMA_MM = 0.002
#: Fewest scans accepted, and fewest per sphere.
MIN_SCANS = 12
MIN_SCANS_PER_SPHERE = 4
#: Lumped mass points of the compliance model: (name, first joint not carrying it).
MASS_POINTS = (("m1", 2), ("m2", 3), ("m3", 6))
#: Scale of a compliance parameter (urad per N m/kg): 100 moves a 1 m lever about 1 mm.
COMPLIANCE_SCALE = 100.0
#: Scale of an angle parameter, rad (1 mrad).
ANGLE_SCALE = 1e-3
#: Joint box (deg) the random evaluation poses are drawn from (elbow up, wrist not flipped).
WORK_BOX_DEG = np.array(
    [
        [-120.0, 120.0],
        [-130.0, -30.0],
        [20.0, 150.0],
        [-120.0, 120.0],
        [15.0, 120.0],
        [-150.0, 150.0],
    ]
)
#: Periodic transmission-error families (harmonic: cycles per joint turn), each per joint
#: ``dq_j = a_jh sin(h q_j) + b_jh cos(h q_j)`` with ``q_j`` the controller's joint angle.
TRANSMISSION_HARMONICS = (1, 2)
#: Prior standard deviation of each transmission coefficient, deg (a gear train's few
#: millidegrees): a Gaussian prior in the solves, so weakly seen combinations stay small.
TRANSMISSION_PRIOR_DEG = 0.005
#: Folds of the cross-validation over the scans that chooses the model's families.
FOLDS = 5
#: A family is taken only when it lowers the held-out RMS by more than this fraction (and
#: by more than ``1e-3 noise_mm``, so rounding never takes one on noise-free scans).
MIN_HELD_OUT_GAIN = 0.02
#: ... and only when that gain stands out of the folds' own scatter: the mean over the
#: scans of the paired difference of squared held-out residuals (without minus with the
#: family) must exceed this many of its standard errors (the one-standard-error rule of
#: cross-validation, paired: both models are scored on the same held-out scans).
MIN_HELD_OUT_SE = 1.0
#: Model-mismatch rule: held-out RMS above this many times what a correct model's would be,
#: ``sqrt(3) noise_mm sqrt(1 + rank / dof)`` (the RMS length of an isotropic centre error,
#: inflated by predicting from a fit of ``rank`` parameters to ``dof + rank`` rows).
MISMATCH_FACTOR = 1.5
#: The identification's and the plan's matrices are small (a few hundred rows, about 110
#: columns): BLAS threads only contend with each other and with the machine's other work
#: (120 scans took 7-10 s with OpenBLAS's 2 threads on the loaded 2-core machine, 1.1-1.7 s
#: with one), so these calls run BLAS single-threaded.
small_blas = threadpool_limits.wrap(limits=1, user_api="blas")
NDArrayInt = Any
BoolArray = npt.NDArray[np.bool_]
_XYZ = ("x", "y", "z")
_RXYZ = ("rx", "ry", "rz")


@dataclass(frozen=True)
class RobotScan:
    """One sphere scan: the sphere, the joints the robot stood at, the fitted centre.

    Attributes
    ----------
    sphere : str
    joints_deg : ndarray, shape (6,)
    centre_sensor_mm : ndarray, shape (3,)
        Sphere centre fitted to the stripe, flexible sensor frame.
    """

    sphere: str
    joints_deg: FloatArray
    centre_sensor_mm: FloatArray


def _small_transform(T: FloatArray, dt: FloatArray, dr: FloatArray) -> FloatArray:
    return transform_from_rt(T[:3, :3] @ rotation_from_rotvec(dr), T[:3, 3] + dt)


def gravity_terms(chain: SerialChain, q_rad: FloatArray) -> FloatArray:
    """Gravity torque ``(N, 6, 3)`` about each joint of 1 kg at each lumped mass point, N m.

    Mass points: the A3 origin (upper arm), the wrist centre (forearm, wrist motors), the
    flange (sensor and rod); a mass loads the joints before it. Base ``z`` is up.
    """
    origins, axes, T = chain.frames(q_rad)
    points = (origins[:, 2], origins[:, 3], T[:, :3, 3])
    weight = np.array([0.0, 0.0, -9.81])
    g = np.zeros((len(q_rad), 6, 3))
    for k, (p, (_, carried_by)) in enumerate(zip(points, MASS_POINTS, strict=True)):
        for j in range(carried_by):
            moment = np.cross((p - origins[:, j]) / 1000.0, weight)
            g[:, j, k] = np.einsum("nk,nk->n", axes[:, j], moment)
    return g


def _compliance_mask() -> FloatArray:
    mask = np.zeros((6, 3), dtype=bool)
    for k, (_, carried_by) in enumerate(MASS_POINTS):
        mask[:carried_by, k] = True
    return mask


def transmission_error_rad(Q_deg: FloatArray, coefficients: FloatArray) -> FloatArray:
    """Periodic transmission error ``dq`` (N, 6), rad, of joints ``Q_deg`` (N, 6) for
    ``coefficients`` (6, 4): per joint ``a1 sin q + b1 cos q + a2 sin 2q + b2 cos 2q``
    (the one- and two-cycle-a-turn errors of a gear train)."""
    q = np.radians(np.asarray(Q_deg, dtype=float))
    k = np.asarray(coefficients, dtype=float)
    return np.asarray(
        k[:, 0] * np.sin(q)
        + k[:, 1] * np.cos(q)
        + k[:, 2] * np.sin(2 * q)
        + k[:, 3] * np.cos(2 * q)
    )


class IdentificationModel:
    """The parametrised chain + hand-eye + sphere centres (+ compliance, + periodic
    transmission error of the harmonics in ``transmission``): ``theta`` of the module
    docstring, scaled to ``u`` (shared with :mod:`backend.engine.robot_scan_plan`).

    Transmission parameters are ``t<h>.A<j>.sin`` and ``.cos`` (mrad scaled, deg shown),
    after the compliance ones; :meth:`family_mask` selects a family's columns."""

    def __init__(
        self,
        nominal: SerialChain,
        T_flange_sensor0: FloatArray,
        spheres: Sequence[str],
        centres0: FloatArray,
        compliance: bool,
        transmission: Sequence[int] = (),
    ) -> None:
        self.nominal = nominal
        self.T_fs0 = T_flange_sensor0
        self.spheres = list(spheres)
        self.centres0 = centres0
        self.compliance = compliance
        names: list[str] = []
        scales: list[float] = []
        for i in range(6):
            names += [f"A{i + 1}.{a}" for a in (*_XYZ, *_RXYZ)]
            scales += [1.0] * 3 + [ANGLE_SCALE] * 3
        names += [f"A{i + 1}.zero" for i in range(6)]
        scales += [ANGLE_SCALE] * 6
        for frame in ("flange", "sensor"):
            names += [f"{frame}.{a}" for a in (*_XYZ, *_RXYZ)]
            scales += [1.0] * 3 + [ANGLE_SCALE] * 3
        for s in self.spheres:
            names += [f"{s}.{a}" for a in _XYZ]
            scales += [1.0] * 3
        self.n_geometric = len(names)
        self.mask = _compliance_mask()
        if compliance:
            for mass, carried_by in MASS_POINTS:
                for j in range(carried_by):
                    names.append(f"k.A{j + 1}.{mass}")
                    scales.append(COMPLIANCE_SCALE)
        self.n_rigid = len(names)
        self.transmission = tuple(int(h) for h in transmission)
        for h in self.transmission:
            if h not in TRANSMISSION_HARMONICS:
                raise InputError(
                    f"transmission harmonic {h} is not one of {list(TRANSMISSION_HARMONICS)}",
                    "transmission",
                )
            for j in range(6):
                names += [f"t{h}.A{j + 1}.sin", f"t{h}.A{j + 1}.cos"]
                scales += [ANGLE_SCALE] * 2
        self.names = names
        self.scales = np.array(scales)

    @property
    def size(self) -> int:
        return len(self.names)

    def theta(self, u: FloatArray) -> FloatArray:
        return np.asarray(u * self.scales)

    def unpack(self, u: FloatArray) -> tuple[SerialChain, FloatArray, FloatArray, FloatArray]:
        """Calibrated chain, ``T_flange_sensor``, sphere centres (S, 3), compliance (6, 3)."""
        th = self.theta(u)
        joints = th[:36].reshape(6, 6)
        origins = np.stack(
            [
                _small_transform(self.nominal.T_parent_joint[i], joints[i, :3], joints[i, 3:])
                for i in range(6)
            ]
        )
        zeros = self.nominal.zero_offsets_deg + np.degrees(th[36:42])
        flange = _small_transform(self.nominal.T_link6_flange, th[42:45], th[45:48])
        T_fs = _small_transform(self.T_fs0, th[48:51], th[51:54])
        n_s = len(self.spheres)
        centres = self.centres0 + th[54 : 54 + 3 * n_s].reshape(n_s, 3)
        kappa = np.zeros((6, 3))
        if self.compliance:
            kappa.T[self.mask.T] = th[self.n_geometric : self.n_rigid]
        chain = SerialChain(origins, self.nominal.axes, zeros, flange, self.nominal.limits_deg)
        return chain, T_fs, centres, kappa

    def transmission_coefficients(self, u: FloatArray) -> FloatArray:
        """Transmission coefficients (6, 4), rad: ``sin q, cos q, sin 2q, cos 2q`` per joint
        (zero for the harmonics not in the model)."""
        th = self.theta(u)
        out = np.zeros((6, 4))
        for k, h in enumerate(self.transmission):
            block = th[self.n_rigid + 12 * k : self.n_rigid + 12 * (k + 1)].reshape(6, 2)
            out[:, 2 * (h - 1) : 2 * h] = block
        return out

    def family_mask(self, family: str) -> BoolArray:
        """Boolean mask (P,) of the parameters of ``family`` (``"transmission.<h>"``)."""
        h = int(family.split(".")[1])
        prefix = f"t{h}."
        return np.array([n.startswith(prefix) for n in self.names])


def joint_corrections_rad(
    Q_deg: FloatArray,
    kappa: FloatArray,
    G: FloatArray | None,
    transmission: FloatArray | None = None,
) -> FloatArray:
    """The robot model's non-geometric joint corrections ``dq`` (N, 6), rad, at the
    controller's joints ``Q_deg`` (N, 6): the periodic transmission error (coefficients
    (6, 4), rad; :func:`transmission_error_rad`) plus the gravity deflection
    ``1e-6 sum_k kappa_jk G_jk`` (``G`` the :func:`gravity_terms` of the nominal chain at
    the joints, ``None`` without compliance). The one rule of the identification, of
    :meth:`RobotCalibration.flange_poses_from_joints` and of the drift check."""
    Q = np.asarray(Q_deg, dtype=float)
    dq = np.zeros_like(Q)
    if transmission is not None and np.any(transmission):
        dq = dq + transmission_error_rad(Q, transmission)
    if G is not None and np.any(kappa):
        dq = dq + 1e-6 * np.einsum("njk,jk->nj", G, kappa)
    return dq


def _deflected_poses(
    chain: SerialChain,
    kappa: FloatArray,
    Q_deg: FloatArray,
    G: FloatArray | None,
    transmission: FloatArray | None = None,
) -> FloatArray:
    """``T_base_flange`` (N, 4, 4) of the calibrated chain with the gravity deflection and
    the periodic transmission error (coefficients (6, 4), rad)."""
    q = np.radians(Q_deg + chain.zero_offsets_deg)
    return chain.chain_poses(q + joint_corrections_rad(Q_deg, kappa, G, transmission))


def point_jacobian(
    model: IdentificationModel,
    u: FloatArray,
    Q_deg: FloatArray,
    G: FloatArray | None,
    c_sensor: FloatArray | None,
) -> tuple[FloatArray, FloatArray]:
    """Base-frame points (N, 3) and their analytic Jacobian (N, 3, P) in scaled ``u``.

    The points are the sensor-frame points ``c_sensor`` (N, 3) carried by the calibrated
    arm at joints ``Q_deg`` (``None``: the flange origin). A joint's angle (its zero, the
    compliance and transmission terms enter through it) turns the points about its axis;
    an origin's shift moves them in its parent's frame, its tilt turns them about its
    origin; a sphere centre does not move them (the residual subtracts it). First order in
    the rotation vectors (exact at ``u = 0``; off by ``|theta|/2``, a few 1e-4, elsewhere,
    which moves only the solver's path, not its fixed point).
    """
    chain, T_fs, _, kappa = model.unpack(u)
    tr = model.transmission_coefficients(u)
    Q = np.asarray(Q_deg, dtype=float)
    n = len(Q)
    q = np.radians(Q + chain.zero_offsets_deg) + joint_corrections_rad(Q, kappa, G, tr)
    T = np.broadcast_to(np.eye(4), (n, 4, 4))
    before, at = [], []
    for i in range(6):
        before.append(T)
        T = T @ chain.T_parent_joint[i]
        at.append(T)
        T = T @ axis_rotations(chain.axes[i], q[:, i])
    F6 = T
    Tf = F6 @ chain.T_link6_flange
    if c_sensor is None:
        p = Tf[:, :3, 3].copy()
    else:
        Ts = Tf @ T_fs
        p = np.einsum("nij,nj->ni", Ts[:, :3, :3], c_sensor) + Ts[:, :3, 3]
    D = np.zeros((n, 3, model.size))

    def cross(a: FloatArray, b: FloatArray) -> FloatArray:
        """Row-wise ``a x b`` of (N, 3) arrays (numpy's ``cross`` costs more than it does)."""
        out = np.empty_like(b)
        out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
        out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
        out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        return out

    def turn(R: FloatArray, origin: FloatArray) -> FloatArray:
        lever = p - origin
        return np.stack([cross(R[:, :, k], lever) for k in range(3)], axis=-1)

    for i in range(6):
        D[:, :, 6 * i : 6 * i + 3] = before[i][:, :3, :3]
        D[:, :, 6 * i + 3 : 6 * i + 6] = turn(at[i][:, :3, :3], at[i][:, :3, 3])
    dq = np.stack(
        [cross(at[j][:, :3, :3] @ chain.axes[j], p - at[j][:, :3, 3]) for j in range(6)],
        axis=-1,
    )  # (N, 3, 6): the points' motion per radian of each joint
    D[:, :, 36:42] = dq
    D[:, :, 42:45] = F6[:, :3, :3]
    D[:, :, 45:48] = turn(Tf[:, :3, :3], Tf[:, :3, 3])
    if c_sensor is not None:
        D[:, :, 48:51] = Tf[:, :3, :3]
        D[:, :, 51:54] = turn(Ts[:, :3, :3], Ts[:, :3, 3])
    col = model.n_geometric
    if model.compliance:
        for k, (_, carried_by) in enumerate(MASS_POINTS):
            for j in range(carried_by):
                g = np.zeros(n) if G is None else G[:, j, k]
                D[:, :, col] = dq[:, :, j] * (1e-6 * g)[:, None]
                col += 1
    Qr = np.radians(Q)
    for h in model.transmission:
        for j in range(6):
            D[:, :, col] = dq[:, :, j] * np.sin(h * Qr[:, j])[:, None]
            D[:, :, col + 1] = dq[:, :, j] * np.cos(h * Qr[:, j])[:, None]
            col += 2
    return p, D * model.scales


@dataclass
class IdentificationProblem:
    """Residuals and Jacobians of one scan set (or of candidate poses).

    Attributes
    ----------
    model : IdentificationModel
    Q : ndarray, shape (N, 6)
        Joints of the scans, deg.
    idx : ndarray of int, shape (N,)
        The sphere (index into ``model.spheres``) each scan looks at.
    c : ndarray, shape (N, 3)
        Sphere centres fitted in the sensor frame, mm.
    distance : float or None
        Certified distance of the two sphere centres, mm (``None``: not used).
    w : float
        Weight of the distance residual against the scans'.
    G : ndarray, shape (N, 6, 3) or None
        :func:`gravity_terms` of the scans' joints, with compliance.
    prior : ndarray, shape (P,), optional
        Weights of prior rows ``prior * u`` appended to the residual (zero: no row), the
        Gaussian prior of the transmission terms; ``None``: none.
    """

    model: IdentificationModel
    Q: FloatArray
    idx: NDArrayInt
    c: FloatArray
    distance: float | None
    w: float
    G: FloatArray | None = field(init=False)
    prior: FloatArray | None = None

    def __post_init__(self) -> None:
        nominal = self.model.nominal
        self.G = (
            gravity_terms(nominal, np.radians(self.Q + nominal.zero_offsets_deg))
            if self.model.compliance
            else None
        )

    def points(self, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Scan centres in base (N, 3) and the sphere centres (S, 3)."""
        chain, T_fs, centres, kappa = self.model.unpack(u)
        tr = self.model.transmission_coefficients(u)
        T = _deflected_poses(chain, kappa, self.Q, self.G, tr) @ T_fs
        p = np.einsum("nij,nj->ni", T[:, :3, :3], self.c) + T[:, :3, 3]
        return p, centres

    def residual(self, u: FloatArray) -> FloatArray:
        p, centres = self.points(u)
        r = (p - centres[self.idx]).ravel()
        if self.distance is not None:
            gap = float(np.linalg.norm(centres[0] - centres[1])) - self.distance
            r = np.append(r, self.w * gap)
        if self.prior is not None:
            r = np.concatenate([r, (self.prior * u)[self.prior > 0]])
        return r

    def jacobian(
        self,
        u: FloatArray,
        basis: FloatArray | None = None,
        step: float = 1e-6,
        central: bool = True,
    ) -> FloatArray:
        """Jacobian of :meth:`residual` along ``basis`` columns: analytic
        (:func:`point_jacobian`); ``step`` and ``central`` are kept for callers and apply
        only to :meth:`jacobian_fd`."""
        _, D = point_jacobian(self.model, u, self.Q, self.G, self.c)
        n, s = len(self.Q), len(self.model.spheres)
        J = D.reshape(3 * n, -1)
        base = self.model.n_geometric - 3 * s
        for k in range(s):
            rows = np.flatnonzero(np.repeat(self.idx == k, 3))
            J[rows, base + 3 * k + (rows % 3)] -= self.model.scales[base + 3 * k]
        if self.distance is not None:
            _, centres = self.points(u)
            d = centres[0] - centres[1]
            g = self.w * d / max(float(np.linalg.norm(d)), 1e-12)
            row = np.zeros(self.model.size)
            row[base : base + 3] = g * self.model.scales[base : base + 3]
            row[base + 3 : base + 6] = -g * self.model.scales[base + 3 : base + 6]
            J = np.vstack([J, row])
        if self.prior is not None:
            on = np.flatnonzero(self.prior > 0)
            prior_rows = np.zeros((len(on), self.model.size))
            prior_rows[np.arange(len(on)), on] = self.prior[on]
            J = np.vstack([J, prior_rows])
        return J if basis is None else J @ basis

    def jacobian_fd(
        self,
        u: FloatArray,
        basis: FloatArray | None = None,
        step: float = 1e-6,
        central: bool = True,
    ) -> FloatArray:
        """Finite-difference Jacobian of :meth:`residual` along ``basis`` columns (central,
        or forward: half the evaluations); the check of :meth:`jacobian`."""
        B = np.eye(len(u)) if basis is None else basis
        cols = []
        r0 = None if central else self.residual(u)
        for k in range(B.shape[1]):
            du = step * B[:, k]
            if r0 is None:
                cols.append((self.residual(u + du) - self.residual(u - du)) / (2.0 * step))
            else:
                cols.append((self.residual(u + du) - r0) / step)
        return np.column_stack(cols)


def _name_subspaces(V: FloatArray, rank: int, names: Sequence[str]) -> tuple[list[str], list[str]]:
    """Name the kept and dropped directions of the right singular vectors ``V`` (P, P).

    The dropped space is put in reduced row-echelon form over the parameters chosen by a
    column-pivoted QR, so each dropped direction reads as one redundant parameter and what
    absorbs it (``"+1.00 A2.z -1.00 A1.z"``: moving A2's origin up is moving A1's). The
    kept list names an identifiable subset: the parameters that are not pivots.
    """
    null = V[:, rank:]
    if null.shape[1] == 0:
        return list(names), []
    _, _, piv = qr(null.T, pivoting=True)
    pivots = piv[: null.shape[1]]
    echelon = null @ np.linalg.inv(null[pivots, :])
    dropped = []
    for k, p in enumerate(pivots):
        v = echelon[:, k]
        others = [j for j in np.argsort(-np.abs(v)) if j != p and abs(v[j]) >= 0.05][:4]
        terms = [f"+1.00 {names[p]}", *(f"{v[j]:+.2f} {names[j]}" for j in others)]
        dropped.append(" ".join(terms))
    pivot_set = {int(p) for p in pivots}
    kept = [n for j, n in enumerate(names) if j not in pivot_set]
    return kept, dropped


def identifiable_subspace(J: FloatArray, rcond: float) -> tuple[FloatArray, FloatArray, int]:
    """Singular values (P,), right singular vectors (P, P) and the number kept: those above
    ``rcond`` times the largest (the identifiable combinations of the parameters).

    From the eigen-decomposition of the Gram matrix ``J^T J`` (P x P) when ``J`` has at
    least as many rows as columns: the same singular values and vectors to ``eps`` of the
    largest squared (far below ``rcond``), at a fraction of an SVD of the tall ``J``.
    """
    if J.shape[0] >= J.shape[1]:
        lam, W = np.linalg.eigh(J.T @ J)
        order = np.argsort(lam)[::-1]
        s_full = np.sqrt(np.clip(lam[order], 0.0, None))
        V = W[:, order]
    else:
        _, s, Vt = np.linalg.svd(J, full_matrices=True)
        s_full = np.zeros(J.shape[1])
        s_full[: len(s)] = s
        V = Vt.T
    rank = int(np.sum(s_full > rcond * s_full[0]))
    return s_full, V, rank


def random_work_joints(chain: SerialChain, n: int, seed: int = 0) -> FloatArray:
    """``n`` random joint sets (N, 6) in :data:`WORK_BOX_DEG` within the limits whose flange is
    at least 200 mm above the base and 600 mm from A1 (the working region), deg."""
    rng = np.random.default_rng([seed, 9])
    box = np.column_stack(
        [
            np.maximum(WORK_BOX_DEG[:, 0], chain.limits_deg[:, 0]),
            np.minimum(WORK_BOX_DEG[:, 1], chain.limits_deg[:, 1]),
        ]
    )
    out: list[FloatArray] = []
    while sum(len(o) for o in out) < n:
        Q = rng.uniform(box[:, 0], box[:, 1], size=(4 * n, 6))
        p = chain.flange_poses(Q)[:, :3, 3]
        ok = (p[:, 2] > 200.0) & (np.hypot(p[:, 0], p[:, 1]) > 600.0)
        out.append(Q[ok])
    return np.concatenate(out)[:n]


def position_std(
    model: IdentificationModel,
    u: FloatArray,
    basis: FloatArray,
    info_inv: FloatArray,
    sigma: float,
    Q_eval: FloatArray,
    tool_sensor: FloatArray | None = None,
) -> FloatArray:
    """Position standard deviation (N,) of the flange (or a sensor-frame point) at
    ``Q_eval``, for parameter covariance ``sigma^2 basis info_inv basis^T``."""
    nominal = model.nominal
    G = (
        gravity_terms(nominal, np.radians(Q_eval + nominal.zero_offsets_deg))
        if model.compliance
        else None
    )
    c = None if tool_sensor is None else np.broadcast_to(tool_sensor, (len(Q_eval), 3))
    _, D_full = point_jacobian(model, u, Q_eval, G, c)
    D = D_full @ basis  # (N, 3, r)
    cov = np.einsum("nir,rs,njs->nij", D, info_inv, D) * sigma**2
    return np.asarray(np.sqrt(np.clip(np.trace(cov, axis1=1, axis2=2), 0.0, None)))


# --- identification ------------------------------------------------------------------


@dataclass(frozen=True)
class RobotCalibration:
    """The identified robot with its hand-eye.

    Attributes
    ----------
    nominal : SerialChain
        The controller's model (reported poses are its forward kinematics).
    chain : SerialChain
        The calibrated geometric chain.
    T_flange_sensor : ndarray, shape (4, 4)
        The flexible sensor's hand-eye, identified jointly with ``chain`` (valid with it).
    sphere_centres_base_mm : dict of str to ndarray (3,)
    kept, dropped : list of str
        The parameter combinations identified and those held at zero (SVD at the nominal),
        each as its dominant parameters with their weights.
    singular_values : ndarray, shape (K,)
        Of the scaled identification Jacobian at the nominal.
    condition_number : float
        Largest over smallest kept singular value.
    residuals_mm : ndarray, shape (N,)
        Distance of each scan's centre from its sphere's centre, base frame.
    residual_rms_mm : float
    expected_flange_error_mm : float
        Median over random work poses of the predicted flange position standard deviation.
    expected_point_error_mm : float
        The same for a point at the scans' mean sensor-frame centre (the working point).
    parameters : dict of str to float
        Identified deviations from the nominal (mm, deg; compliance in urad per N m/kg).
    parameter_std : dict of str to float
        Their standard deviations (zero for dropped directions).
    compliance : ndarray, shape (6, 3)
        Compliance-mass products ``k_jk`` (urad per N m/kg); zero without compliance.
    warnings : list of str
    transmission_deg : ndarray, shape (6, 4)
        Periodic transmission error per joint, deg: the coefficients of ``sin q, cos q,
        sin 2q, cos 2q`` (``q`` the controller's joint angle); zero for a family not taken.
    model_selection : list of dict
        One entry per candidate family beyond geometry and compliance: ``family``,
        ``parameters``, ``identifiable`` (combinations it adds above ``rcond``), ``taken``,
        ``held_out_rms_mm_without`` / ``held_out_rms_mm_with`` (``None`` when not solved)
        and ``reason``.
    held_out_rms_mm : float or None
        RMS over the scans of each scan's residual when it was held out (k-fold
        cross-validation of the chosen model); ``None`` for calibrations stored before it.
    held_out_folds : int
    mismatch_threshold_mm : float or None
        :data:`MISMATCH_FACTOR` times the held-out RMS a correct model would have:
        ``sqrt(3) noise_mm sqrt(1 + rank / dof)``, ``dof`` the rows of a fold's fit less
        ``rank``.
    model_mismatch : bool
        ``held_out_rms_mm > mismatch_threshold_mm``: the model does not describe this arm
        (a warning gives the figures).
    """

    nominal: SerialChain
    chain: SerialChain
    T_flange_sensor: FloatArray
    sphere_centres_base_mm: dict[str, FloatArray]
    kept: list[str]
    dropped: list[str]
    singular_values: FloatArray
    condition_number: float
    residuals_mm: FloatArray
    residual_rms_mm: float
    expected_flange_error_mm: float
    expected_point_error_mm: float = 0.0
    parameters: dict[str, float] = field(default_factory=dict)
    parameter_std: dict[str, float] = field(default_factory=dict)
    compliance: FloatArray = field(default_factory=lambda: np.zeros((6, 3)))
    warnings: list[str] = field(default_factory=list)
    transmission_deg: FloatArray = field(default_factory=lambda: np.zeros((6, 4)))
    model_selection: list[dict[str, Any]] = field(default_factory=list)
    held_out_rms_mm: float | None = None
    held_out_folds: int = 0
    mismatch_threshold_mm: float | None = None
    model_mismatch: bool = False

    @property
    def terms(self) -> list[str]:
        """The model's families: ``geometry``, ``compliance`` if identified, and each taken
        transmission family."""
        out = ["geometry"]
        if np.any(self.compliance):
            out.append("compliance")
        out += [str(e["family"]) for e in self.model_selection if e.get("taken")]
        return out

    def flange_poses_from_joints(self, Q_deg: FloatArray) -> FloatArray:
        """Calibrated ``T_base_flange`` (N, 4, 4) of joint angles (N, 6), deg."""
        return self.flange_poses_of(self.chain, Q_deg)

    def joint_corrections_rad(self, Q_deg: FloatArray) -> FloatArray:
        """This model's non-geometric joint corrections ``dq`` (N, 6), rad, at the
        controller's joints ``Q_deg`` (N, 6), deg: its periodic transmission error and its
        gravity deflection (:func:`joint_corrections_rad`). The joint the model puts at
        ``Q`` turns ``radians(Q + chain.zero_offsets_deg) + dq``."""
        Q = np.asarray(Q_deg, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != 6 or not np.all(np.isfinite(Q)):
            raise InputError("joint angles must be a finite (N, 6) array", "joints_deg")
        G = None
        if np.any(self.compliance):
            G = gravity_terms(self.nominal, np.radians(Q + self.nominal.zero_offsets_deg))
        tr = np.radians(np.asarray(self.transmission_deg, dtype=float))
        return joint_corrections_rad(Q, self.compliance, G, tr)

    def flange_poses_of(
        self, chain: SerialChain, Q_deg: FloatArray, dq: FloatArray | None = None
    ) -> FloatArray:
        """``T_base_flange`` (N, 4, 4) of ``chain`` (this model's, or one derived from it,
        e.g. a drift check's) at the controller's joints ``Q_deg`` with this model's joint
        corrections (``dq`` if already computed by :meth:`joint_corrections_rad`)."""
        Q = np.asarray(Q_deg, dtype=float)
        if dq is None:
            dq = self.joint_corrections_rad(Q)
        return chain.chain_poses(np.radians(Q + chain.zero_offsets_deg) + dq)

    def corrected_flange_poses(
        self, T_reported: FloatArray, near_deg: FloatArray | None = None
    ) -> FloatArray:
        """Where the flange really is (N, 4, 4) for the controller's reported poses.

        The joints are recovered by the nominal inverse kinematics of each reported pose
        (the wrist branch nearer ``near_deg``, (6,) or (N, 6) per pose; by default
        ``A5 >= 0``), then the calibrated chain's forward kinematics (with the gravity
        deflection) gives the flange pose. A pose does not tell its wrist branch (a KRC's
        Status bits do): the wrong one costs about a millimetre, so pass the joints read
        with the pose (or use :meth:`flange_poses_from_joints`) whenever they are known.
        """
        T = np.asarray(T_reported, dtype=float)
        if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError("reported flange poses must be a finite (N, 4, 4) array", "T_reported")
        Q = self.nominal.inverse_batch(T, near_deg)
        return self.flange_poses_from_joints(Q)

    def T_base_flange_at(
        self,
        T_reported: FloatArray,
        joints_deg: FloatArray | Sequence[Sequence[float] | None] | None = None,
    ) -> FloatArray:
        """The one rule for where the flange really is: the calibrated forward kinematics
        of the joints the controller reported with the pose, else (no joints) of the joints
        the nominal inverse kinematics puts at the reported pose.

        ``T_reported`` is one pose (4, 4) or N poses (N, 4, 4); ``joints_deg`` is ``None``
        (no joints for any pose), the joints of one pose (6,), of every pose (N, 6), or a
        sequence of N entries each (6,) or ``None``. Answers the shape of ``T_reported``.
        """
        T = np.asarray(T_reported, dtype=float)
        single = T.shape == (4, 4)
        T_all = T[None] if single else T
        if T_all.ndim != 3 or T_all.shape[1:] != (4, 4) or not np.all(np.isfinite(T_all)):
            raise InputError("reported flange poses must be a finite (N, 4, 4) array", "T_reported")
        n = len(T_all)
        if joints_deg is None:
            per_pose: list[Any] = [None] * n
        elif isinstance(joints_deg, np.ndarray) and joints_deg.dtype != object:
            Q = np.asarray(joints_deg, dtype=float)
            per_pose = list(Q[None] if Q.ndim == 1 else Q)
        else:
            per_pose = list(joints_deg)
            if single and len(per_pose) == 6 and all(isinstance(v, (int, float)) for v in per_pose):
                per_pose = [per_pose]
        if len(per_pose) != n:
            raise InputError("one set of joints (or none) per reported pose", "joints_deg")
        out = np.empty_like(T_all)
        given = [i for i, q in enumerate(per_pose) if q is not None]
        solved = [i for i, q in enumerate(per_pose) if q is None]
        if given:
            out[given] = self.flange_poses_from_joints(
                np.array([per_pose[i] for i in given], dtype=float)
            )
        if solved:
            out[solved] = self.corrected_flange_poses(T_all[solved])
        return out[0] if single else out

    def as_json(self) -> dict[str, Any]:
        """JSON-safe calibration (``result["robot"]`` of a ``kind="robot"`` calibration)."""
        return {
            "nominal": self.nominal.as_json(),
            "chain": self.chain.as_json(),
            "T_flange_sensor": as_nested_list(self.T_flange_sensor),
            "sphere_centres_base_mm": {
                k: [float(c) for c in v] for k, v in self.sphere_centres_base_mm.items()
            },
            "kept": list(self.kept),
            "dropped": list(self.dropped),
            "singular_values": [float(v) for v in self.singular_values],
            "condition_number": float(self.condition_number),
            "residuals_mm": [float(v) for v in self.residuals_mm],
            "residual_rms_mm": float(self.residual_rms_mm),
            "expected_flange_error_mm": float(self.expected_flange_error_mm),
            "expected_point_error_mm": float(self.expected_point_error_mm),
            "parameters": {k: float(v) for k, v in self.parameters.items()},
            "parameter_std": {k: float(v) for k, v in self.parameter_std.items()},
            "compliance": [[float(v) for v in row] for row in self.compliance],
            "warnings": list(self.warnings),
            "transmission_deg": [[float(v) for v in row] for row in self.transmission_deg],
            "model_selection": [_json_entry(e) for e in self.model_selection],
            "held_out_rms_mm": None
            if self.held_out_rms_mm is None
            else float(self.held_out_rms_mm),
            "held_out_folds": int(self.held_out_folds),
            "mismatch_threshold_mm": (
                None if self.mismatch_threshold_mm is None else float(self.mismatch_threshold_mm)
            ),
            "model_mismatch": bool(self.model_mismatch),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RobotCalibration:
        """The calibration of :meth:`as_json`; :class:`InputError` naming a bad field."""
        try:
            T_fs = np.asarray(data["T_flange_sensor"], dtype=float)
            if T_fs.shape != (4, 4) or not np.all(np.isfinite(T_fs)):
                raise InputError("T_flange_sensor must be a finite 4x4 matrix", "T_flange_sensor")
            compliance = np.asarray(data.get("compliance", np.zeros((6, 3))), dtype=float)
            if compliance.shape != (6, 3):
                raise InputError("compliance must be 6x3 numbers", "compliance")
            transmission = np.asarray(data.get("transmission_deg", np.zeros((6, 4))), dtype=float)
            if transmission.shape != (6, 4) or not np.all(np.isfinite(transmission)):
                raise InputError("transmission_deg must be 6x4 finite numbers", "transmission_deg")
            selection = data.get("model_selection", [])
            if not isinstance(selection, list) or not all(isinstance(e, dict) for e in selection):
                raise InputError("model_selection must be a list of objects", "model_selection")
            held = data.get("held_out_rms_mm")
            threshold = data.get("mismatch_threshold_mm")
            return cls(
                nominal=SerialChain.from_json(data["nominal"]),
                chain=SerialChain.from_json(data["chain"]),
                T_flange_sensor=T_fs,
                sphere_centres_base_mm={
                    k: np.asarray(v, dtype=float) for k, v in data["sphere_centres_base_mm"].items()
                },
                kept=[str(v) for v in data["kept"]],
                dropped=[str(v) for v in data["dropped"]],
                singular_values=np.asarray(data["singular_values"], dtype=float),
                condition_number=float(data["condition_number"]),
                residuals_mm=np.asarray(data["residuals_mm"], dtype=float),
                residual_rms_mm=float(data["residual_rms_mm"]),
                expected_flange_error_mm=float(data["expected_flange_error_mm"]),
                expected_point_error_mm=float(data.get("expected_point_error_mm", 0.0)),
                parameters={k: float(v) for k, v in data.get("parameters", {}).items()},
                parameter_std={k: float(v) for k, v in data.get("parameter_std", {}).items()},
                compliance=compliance,
                warnings=[str(v) for v in data.get("warnings", [])],
                transmission_deg=transmission,
                model_selection=[_json_entry(e) for e in selection],
                held_out_rms_mm=None if held is None else float(held),
                held_out_folds=int(data.get("held_out_folds", 0)),
                mismatch_threshold_mm=None if threshold is None else float(threshold),
                model_mismatch=bool(data.get("model_mismatch", False)),
            )
        except KeyError as exc:
            raise InputError(f"robot calibration lacks {exc.args[0]}", str(exc.args[0])) from exc
        except (TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"malformed robot calibration: {exc}", "robot") from exc


def _json_entry(entry: Mapping[str, Any]) -> dict[str, Any]:
    """A model-selection entry with JSON-safe values."""
    out: dict[str, Any] = {}
    for k, v in entry.items():
        if isinstance(v, (bool, np.bool_)):
            out[str(k)] = bool(v)
        elif isinstance(v, (int, np.integer)):
            out[str(k)] = int(v)
        elif isinstance(v, (float, np.floating)):
            out[str(k)] = float(v)
        else:
            out[str(k)] = v if v is None else str(v)
    return out


def check_pose(T: Any, name: str) -> FloatArray:
    """``T`` as a (4, 4) float array, or :class:`InputError` on ``name``."""
    try:
        A = np.asarray(T, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a 4x4 matrix", name) from exc
    if A.shape != (4, 4) or not np.all(np.isfinite(A)):
        raise InputError(f"{name} must be a finite 4x4 matrix", name)
    R = A[:3, :3]
    if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-6 or np.linalg.det(R) < 0:
        raise InputError(f"{name} must be a rigid transform (rotation part orthonormal)", name)
    return A


def _check_scans(
    scans: Sequence[RobotScan], sphere_pair: tuple[str, str]
) -> tuple[FloatArray, NDArrayInt, FloatArray]:
    if len(scans) < MIN_SCANS:
        raise InputError(
            f"{len(scans)} scans given, at least {MIN_SCANS} needed to identify the robot",
            "scans",
        )
    if len(sphere_pair) != 2 or sphere_pair[0] == sphere_pair[1]:
        raise InputError("sphere_pair must name two different spheres", "sphere_pair")
    Q, idx, c = [], [], []
    for i, scan in enumerate(scans):
        if scan.sphere not in sphere_pair:
            raise InputError(
                f"scan {i} is of sphere {scan.sphere!r}, not one of {list(sphere_pair)}",
                f"scans[{i}].sphere",
            )
        q = np.asarray(scan.joints_deg, dtype=float)
        if q.shape != (6,):
            raise InputError(f"scan {i}: joints_deg must be 6 angles", f"scans[{i}].joints_deg")
        if not np.all(np.isfinite(q)):
            raise InputError(f"scan {i}: joints_deg is not finite", f"scans[{i}].joints_deg")
        x = np.asarray(scan.centre_sensor_mm, dtype=float)
        if x.shape != (3,):
            raise InputError(
                f"scan {i}: centre_sensor_mm must be 3 numbers", f"scans[{i}].centre_sensor_mm"
            )
        if not np.all(np.isfinite(x)):
            raise InputError(
                f"scan {i}: centre_sensor_mm is not finite", f"scans[{i}].centre_sensor_mm"
            )
        Q.append(q)
        idx.append(sphere_pair.index(scan.sphere))
        c.append(x)
    counts = np.bincount(np.array(idx), minlength=2)
    for k, name in enumerate(sphere_pair):
        if counts[k] < MIN_SCANS_PER_SPHERE:
            raise InputError(
                f"sphere {name} has {counts[k]} scans; both spheres need at least "
                f"{MIN_SCANS_PER_SPHERE} (one sphere alone leaves the scale and the base "
                "frame undetermined)",
                "scans",
            )
    return np.array(Q), np.array(idx), np.array(c)


def _held_out_residuals(
    problem: IdentificationProblem,
    u: FloatArray,
    basis: FloatArray,
    J: FloatArray,
    folds: int,
    iterations: int = 3,
) -> FloatArray:
    """Each scan's residual (N,), mm, when its fold is left out of the fit.

    The scans are dealt into ``folds`` folds (each sphere's in turn, in a fixed shuffled
    order). Each fold's fit starts from the full solution ``u`` and takes Gauss-Newton
    steps with the full solution's Jacobian ``J`` (rows of the kept scans only, along
    ``basis``): the problem is nearly linear at these scales (fractions of a mm and mrad),
    so a few steps reach the fold's own least-squares solution at a fraction of a re-solve.
    """
    n = len(problem.Q)
    rng = np.random.default_rng(20)
    fold_of = np.empty(n, dtype=int)
    start = 0
    for k in range(len(problem.model.spheres)):
        members = np.flatnonzero(problem.idx == k)
        members = members[rng.permutation(len(members))]
        fold_of[members] = (start + np.arange(len(members))) % folds
        start += len(members)
    out = np.empty(n)
    extra = J.shape[0] - 3 * n
    for k in range(folds):
        test = fold_of == k
        rows = np.concatenate([np.repeat(~test, 3), np.ones(extra, dtype=bool)])
        Jt = J[rows]
        # Normal equations (a small ridge for a fold that loses a direction): an inverse of
        # rank x rank, no SVD, which the shared BLAS threads make slow.
        A = Jt.T @ Jt
        A_inv = np.linalg.inv(A + 1e-12 * np.trace(A) / len(A) * np.eye(len(A)))
        z = np.zeros(basis.shape[1])
        for _ in range(iterations):
            r = problem.residual(u + basis @ z)[rows]
            dz = -A_inv @ (Jt.T @ r)
            z = z + dz
            if np.linalg.norm(dz) < 1e-9:
                break
        p, C = problem.points(u + basis @ z)
        out[test] = np.linalg.norm(p[test] - C[problem.idx[test]], axis=1)
    return out


def _solve(
    problem: IdentificationProblem,
    u0: FloatArray,
    basis: FloatArray,
    z0: FloatArray | None = None,
) -> FloatArray:
    """Levenberg-Marquardt over ``u0 + basis z`` from ``z0`` (default 0)."""

    def fun(z: FloatArray) -> FloatArray:
        return problem.residual(u0 + basis @ z)

    def jac(z: FloatArray) -> FloatArray:
        return problem.jacobian(u0 + basis @ z, basis, central=False)

    z0 = np.zeros(basis.shape[1]) if z0 is None else z0
    result = least_squares(fun, z0, jac=jac, method="lm", xtol=1e-12, ftol=1e-15, gtol=1e-15)
    return np.asarray(u0 + basis @ result.x)


@dataclass
class _Fit:
    """One candidate model solved: its active parameters, subspace, solution, held-out."""

    active: BoolArray
    singular_values: FloatArray
    V: FloatArray
    rank: int
    basis: FloatArray
    u: FloatArray
    J: FloatArray
    held_out: FloatArray

    @property
    def held_out_rms(self) -> float:
        return float(np.sqrt(np.mean(self.held_out**2)))


def _fit(
    problem: IdentificationProblem,
    J0: FloatArray,
    active: BoolArray,
    u0: FloatArray,
    rcond: float,
    folds: int,
    subspace: tuple[FloatArray, FloatArray, int] | None = None,
) -> _Fit:
    """Solve the model of the ``active`` parameters from ``u0`` (warm start: its projection
    on the model's identifiable subspace, so the dropped directions stay at zero whatever
    the path of the selection) and cross-validate it. ``subspace``: the identifiable
    subspace of ``J0[:, active]`` if already decomposed."""
    s, V, rank = subspace or identifiable_subspace(J0[:, active], rcond)
    basis = np.zeros((len(active), rank))
    basis[active] = V[:, :rank]
    u = _solve(problem, np.zeros(len(active)), basis, basis.T @ u0)
    J = problem.jacobian(u, basis)
    held = _held_out_residuals(problem, u, basis, J, folds)
    return _Fit(active, s, V, rank, basis, u, J, held)


@small_blas
def identify_robot(
    nominal: SerialChain,
    scans: Sequence[RobotScan],
    T_flange_sensor0: FloatArray,
    certified_distance_mm: float | None = None,
    *,
    sphere_pair: tuple[str, str] = ("sphere1", "sphere2"),
    noise_mm: float = 0.01,
    compliance: bool = True,
    rcond: float = RCOND,
    sphere_centres0: Mapping[str, FloatArray] | None = None,
    transmission: bool = True,
    folds: int = FOLDS,
    transmission_prior_deg: float | None = TRANSMISSION_PRIOR_DEG,
) -> RobotCalibration:
    """Identify the robot's geometric errors jointly with the hand-eye and sphere centres,
    and the non-geometric terms the scans support.

    The model starts as geometry (+ compliance). Each transmission family
    (:data:`TRANSMISSION_HARMONICS`: one, then two cycles a joint turn, every joint) is a
    candidate: it is taken only when it adds identifiable combinations (SVD above
    ``rcond``) and lowers the ``folds``-fold cross-validated RMS of the scan residuals by
    more than :data:`MIN_HELD_OUT_GAIN` and by more than :data:`MIN_HELD_OUT_SE` standard
    errors of the paired per-scan gain; never on its fit alone
    (``RobotCalibration.model_selection`` says which and why). The chosen model's held-out
    RMS is compared with the expected centre noise (model-mismatch verdict).

    Parameters
    ----------
    nominal : SerialChain
        The controller's model.
    scans : sequence of RobotScan
        Scans of both spheres of ``sphere_pair`` (at least :data:`MIN_SCANS`, each sphere
        :data:`MIN_SCANS_PER_SPHERE`).
    T_flange_sensor0 : ndarray, shape (4, 4)
        Starting hand-eye (the paper's flow's, or the design mount).
    certified_distance_mm : float, optional
        The certified distance between the two sphere centres; without it the scale of the
        arm rests on the sensor alone (a warning says so).
    sphere_pair : (str, str)
    noise_mm : float
        Expected standard deviation of a fitted centre (per axis), mm: the weight of the
        distance constraint and the noise of the model-mismatch rule.
    compliance : bool
        Identify the joint compliance-mass products too (gravity deflection).
    rcond : float
        Singular values below ``rcond`` times the largest are dropped.
    sphere_centres0 : mapping of str to ndarray (3,), optional
        Starting sphere centres (base frame); by default the mean of each sphere's scan
        centres through the nominal model. The dropped (gauge) directions are held at this
        start, so it fixes which of the equivalent solutions is returned.
    transmission : bool
        Offer the periodic transmission-error families to the cross-validation (``False``:
        geometry and compliance only, still cross-validated).
    folds : int
        Folds of the cross-validation over the scans (2 to the number of scans).

    Raises
    ------
    InputError
        Too few scans or one sphere only (``scans``), a scan of another sphere
        (``scans[i].sphere``), a malformed or non-finite value (``scans[i].joints_deg``,
        ``scans[i].centre_sensor_mm``, ``T_flange_sensor0``, ``certified_distance_mm``,
        ``noise_mm``), ``folds`` not an integer in ``[2, len(scans)]``.
    """
    T_fs0 = check_pose(T_flange_sensor0, "T_flange_sensor0")
    Q, idx, c = _check_scans(scans, sphere_pair)
    if certified_distance_mm is not None and (
        not np.isfinite(certified_distance_mm) or certified_distance_mm <= 0
    ):
        raise InputError(
            "the certified distance must be a positive number of mm", "certified_distance_mm"
        )
    if not np.isfinite(noise_mm) or noise_mm <= 0:
        raise InputError("noise_mm must be a positive number of mm", "noise_mm")
    if transmission_prior_deg is not None and (
        not np.isfinite(transmission_prior_deg) or transmission_prior_deg <= 0
    ):
        raise InputError(
            "transmission_prior_deg must be a positive number of degrees or None",
            "transmission_prior_deg",
        )
    if isinstance(folds, bool) or not isinstance(folds, (int, np.integer)):
        raise InputError("folds must be an integer", "folds")
    if not 2 <= folds <= len(Q):
        raise InputError(f"folds must be between 2 and the {len(Q)} scans", "folds")
    warnings: list[str] = []
    if certified_distance_mm is None:
        warnings.append(
            "no certified sphere distance: the arm's scale rests on the sensor's own scale"
        )
    T_nominal = nominal.flange_poses(Q) @ T_fs0
    p0 = np.einsum("nij,nj->ni", T_nominal[:, :3, :3], c) + T_nominal[:, :3, 3]
    centres0 = np.array([p0[idx == k].mean(axis=0) for k in range(2)])
    if sphere_centres0 is not None:
        for k, name in enumerate(sphere_pair):
            if name not in sphere_centres0:
                raise InputError(f"no starting centre for sphere {name}", "sphere_centres0")
            centre = np.asarray(sphere_centres0[name], dtype=float)
            if centre.shape != (3,) or not np.all(np.isfinite(centre)):
                raise InputError(f"starting centre of {name} must be 3 numbers", "sphere_centres0")
            centres0[k] = centre
    harmonics = TRANSMISSION_HARMONICS if transmission else ()
    model = IdentificationModel(nominal, T_fs0, sphere_pair, centres0, compliance, harmonics)
    weight = noise_mm / CERTIFIED_DISTANCE_SIGMA_MM
    problem = IdentificationProblem(
        model,
        Q,
        idx,
        c,
        None if certified_distance_mm is None else float(certified_distance_mm),
        weight,
    )
    J0 = problem.jacobian(np.zeros(model.size))
    if transmission_prior_deg is not None and transmission:
        # Identifiability is the scans' own (J0 above); the solves carry the prior.
        prior = np.zeros(model.size)
        prior[model.n_rigid :] = noise_mm * ANGLE_SCALE / np.radians(transmission_prior_deg)
        problem.prior = prior
    families = [f"transmission.{h}" for h in harmonics]
    masks = {f: model.family_mask(f) for f in families}
    active = np.ones(model.size, dtype=bool)
    for m in masks.values():
        active &= ~m
    best = _fit(problem, J0, active, np.zeros(model.size), rcond, folds)
    selection: list[dict[str, Any]] = []
    for family in families:
        trial = best.active | masks[family]
        sub = identifiable_subspace(J0[:, trial], rcond)
        added = sub[2] - best.rank
        entry: dict[str, Any] = {
            "family": family,
            "parameters": int(masks[family].sum()),
            "identifiable": int(added),
            "taken": False,
            "held_out_rms_mm_without": best.held_out_rms,
            "held_out_rms_mm_with": None,
            "held_out_gain_se": None,
        }
        if added <= 0:
            entry["reason"] = "not identifiable from these scans (no singular value above rcond)"
            selection.append(entry)
            continue
        candidate = _fit(problem, J0, trial, best.u, rcond, folds, subspace=sub)
        entry["held_out_rms_mm_with"] = candidate.held_out_rms
        gain = best.held_out_rms - candidate.held_out_rms
        d = best.held_out**2 - candidate.held_out**2
        se = float(np.std(d, ddof=1) / np.sqrt(len(d)))
        # None: no scatter at all (noise-free scans), the gain alone decides.
        gain_se = float(np.mean(d)) / se if se > 0 else None
        entry["held_out_gain_se"] = gain_se
        lower = gain > max(MIN_HELD_OUT_GAIN * best.held_out_rms, 1e-3 * noise_mm)
        if lower and (gain_se is None or gain_se > MIN_HELD_OUT_SE):
            entry["taken"] = True
            entry["reason"] = (
                f"{added} identifiable combinations; held-out RMS "
                f"{best.held_out_rms:.4f} -> {candidate.held_out_rms:.4f} mm"
                + ("" if gain_se is None else f" ({gain_se:.1f} standard errors)")
            )
            best = candidate
        elif lower:
            entry["reason"] = (
                f"held-out RMS {best.held_out_rms:.4f} -> {candidate.held_out_rms:.4f} mm: "
                f"{gain_se:.1f} standard errors of the paired per-scan difference, not more "
                f"than {MIN_HELD_OUT_SE:g} (within the folds' scatter)"
            )
        else:
            entry["reason"] = (
                f"held-out RMS {best.held_out_rms:.4f} -> {candidate.held_out_rms:.4f} mm: "
                f"not lower by more than {MIN_HELD_OUT_GAIN:.0%}"
            )
        selection.append(entry)
    u, basis, rank, active = best.u, best.basis, best.rank, best.active
    names = [n for n, a in zip(model.names, active, strict=True) if a]
    kept, dropped = _name_subspaces(best.V, rank, names)
    s0 = best.singular_values
    info_inv: FloatArray = np.asarray(np.linalg.inv(best.J.T @ best.J), dtype=float)
    r = problem.residual(u)
    n_obs = len(r)
    ssr = float(r @ r)
    sigma = max(np.sqrt(ssr / max(n_obs - rank, 1)), 0.0)
    sigma_prop = max(sigma, 1e-12)
    cov_theta = (basis * model.scales[:, None]) @ info_inv @ (basis * model.scales[:, None]).T
    std = np.sqrt(np.clip(np.diag(cov_theta), 0.0, None)) * sigma_prop
    chain, T_fs, centres, kappa = model.unpack(u)
    p, C = problem.points(u)
    residuals = np.linalg.norm(p - C[idx], axis=1)
    Q_eval = random_work_joints(nominal, 200)
    flange_std = position_std(model, u, basis, info_inv, sigma_prop, Q_eval)
    point_std = position_std(model, u, basis, info_inv, sigma_prop, Q_eval, c.mean(axis=0))
    theta = model.theta(u)
    display = np.where(model.scales == ANGLE_SCALE, np.degrees(theta), theta)
    display_std = np.where(model.scales == ANGLE_SCALE, np.degrees(std), std)
    rms = float(np.sqrt(np.mean(residuals**2)))
    if rms > 10 * noise_mm:
        warnings.append(
            f"scan residual RMS {rms:.3f} mm is over ten times the expected {noise_mm:g} mm: "
            "wrong sphere labels, a moved sphere, or an arm the model cannot describe"
        )
    held_out = best.held_out_rms
    # A correct model's held-out RMS: the centre noise, inflated by predicting from a fit
    # of (1 - 1/folds) of the scans with ``rank`` parameters.
    dof = max(3 * len(Q) * (1.0 - 1.0 / folds) - rank, 1.0)
    expected = float(np.sqrt(3.0) * noise_mm * np.sqrt(1.0 + rank / dof))
    threshold = MISMATCH_FACTOR * expected
    mismatch = held_out > threshold
    if mismatch:
        warnings.append(
            f"model mismatch: held-out scan RMS {held_out:.3f} mm ({folds}-fold "
            f"cross-validation) is over {MISMATCH_FACTOR:g}x the {expected:.3f} mm a correct "
            f"model would leave (centre noise {noise_mm:g} mm per axis); the arm has an error "
            "this model cannot describe (or a moved sphere, wrong labels), and its "
            "predictions are only good to about that"
        )
    return RobotCalibration(
        nominal=nominal,
        chain=chain,
        T_flange_sensor=T_fs,
        sphere_centres_base_mm={name: centres[k] for k, name in enumerate(sphere_pair)},
        kept=kept,
        dropped=dropped,
        singular_values=s0,
        condition_number=float(s0[0] / s0[rank - 1]),
        residuals_mm=residuals,
        residual_rms_mm=rms,
        expected_flange_error_mm=float(np.median(flange_std)),
        expected_point_error_mm=float(np.median(point_std)),
        parameters={n: float(v) for n, v, a in zip(model.names, display, active, strict=True) if a},
        parameter_std={
            n: float(v) for n, v, a in zip(model.names, display_std, active, strict=True) if a
        },
        compliance=kappa,
        warnings=warnings,
        transmission_deg=np.degrees(model.transmission_coefficients(u)),
        model_selection=selection,
        held_out_rms_mm=held_out,
        held_out_folds=int(folds),
        mismatch_threshold_mm=threshold,
        model_mismatch=bool(mismatch),
    )


__all__ = [
    "FOLDS",
    "MIN_HELD_OUT_GAIN",
    "MIN_HELD_OUT_SE",
    "MISMATCH_FACTOR",
    "TRANSMISSION_HARMONICS",
    "IdentificationModel",
    "IdentificationProblem",
    "RobotCalibration",
    "RobotScan",
    "check_pose",
    "gravity_terms",
    "identifiable_subspace",
    "identify_robot",
    "joint_corrections_rad",
    "point_jacobian",
    "position_std",
    "random_work_joints",
    "transmission_error_rad",
]
