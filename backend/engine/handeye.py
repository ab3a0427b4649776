"""Flexible sensor hand-eye from sphere scans (the paper's section 3.1, Eq. 6-14).

A standard sphere is fixed in the cell; the robot-carried sensor measures its centre
``x_i`` (sensor frame) at flange poses ``T_base_flange_i = [R_i, t_i]``. With the hand-eye
``T_flange_sensor = [R_F, T_F]`` every scan must map the centre onto one base point C
(Eq. 7):

    R_i (R_F x_i + T_F) + t_i = C.                                        (fixed point)

``method="paper"`` is Eq. 9-14 exactly, with the ERRATA fixes: R_F by SVD of the
difference vectors of the translation-only scans (Eq. 10-11, reflection guarded), then
T_F by linear least squares over the rotation scans against the first of them (Eq. 12-14);
it and the checks of the scans are :mod:`backend.engine.handeye_paper`.

``method="default"`` (the project's) solves the fixed-point equations of *all* scans
jointly for ``R_F, T_F, C`` by Gauss-Newton on SO(3), weighted by a residual covariance
that models the robot's pose error as correlated between nearby poses (a kinematic error
moves neighbouring poses alike), with its size estimated from the scans themselves by
restricted maximum likelihood; a robust weight per scan guards against a bad scan. Where
the robot is ideal this is the least-squares solution over every equation; where it has
kinematic errors the translation scans' differences keep their weight, as in the paper.
It starts from the paper's decomposition when there are translation scans and from the
linear form of the fixed-point equations otherwise (every pose differs).

Where the paper's method also applies, the default then compares the two solutions
(``_versus_paper``) and returns the paper's when the scans do not show the joint one to be
the nearer to the truth: when the robot's pose error dominates the noise (an F test of the
joint fit's residuals against those of the translation set, where that error cancels), or
when the probability that the joint solution is the farther, ``Phi(-|d|^2 / (2 sqrt(d^T
S d)))`` with ``d`` the difference of the two T_F and ``S`` the joint solution's covariance
of T_F, exceeds :data:`PAPER_RISK`.

Standard deviations come from the (weighted) Jacobian at the solution:
``cov = s^2 (J^T W J)^-1`` with ``s^2`` the weighted residual variance.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack
from scipy.stats import f as f_distribution

from backend.engine.errors import InputError
from backend.engine.frames import (
    FloatArray,
    exp_so3,
    orthonormalize,
    transform_from_rt,
)
from backend.engine.handeye_paper import (
    TRANSLATION_ORIENTATION_TOLERANCE_DEG,
    check_translation_orientation,
    duplicate_warnings,
    pair_rotvecs,
    paper_solution,
    rotation_checks,
    translation_rotation,
    translation_spread,
)

METHODS = ("default", "paper")
MOTIONS = ("translation", "rotation")

#: Standard deviations (norms) above which the answer warns that the hand-eye is weak.
POOR_STD_MM = 1.0
POOR_STD_DEG = 0.5
#: Gauss-Newton stops when its step (mm and rad alike), or the remaining distance to the
#: optimum that the contraction of its steps predicts, is below this.
GN_TOLERANCE = 1e-9
#: Correlation lengths of the robot pose error model (flange position, orientation).
ERROR_LENGTH_MM = 200.0
ERROR_LENGTH_DEG = 30.0
#: Outlier threshold, in robust standard deviations of the conditional residuals; beyond
#: it a scan's weight falls as 1/u^2 (redescending, so one bad scan cannot pull the fit).
OUTLIER_K = 3.5
#: The default keeps its joint solution only when the probability (from its own covariance)
#: that it is farther from the truth than the paper's is at most this; else the paper's.
PAPER_RISK = 0.1
#: The same where the robot's pose error dominates the noise: the joint solution's
#: covariance then rests on the robot error model, so it must be shown nearer more firmly.
PAPER_RISK_ROBOT_ERROR = 0.01
#: Level of the F test "the robot's pose error dominates the noise": the joint fit's
#: residual variance against the translation set's, where a smooth robot error cancels.
#: Strict, because the test assumes noise alike in every direction and a laser-line
#: sensor's is not (its centre's out-of-plane coordinate is the noisiest; docs/engine.md
#: gives the F a set with stripe noise alone reached at the 0.01 level).
ROBOT_ERROR_LEVEL = 0.001
#: A scan whose robust weight is below this lies more than 11 robust standard deviations
#: (3.5 / sqrt(0.1)) off the others: a bad scan, not the robot's pose error, and the
#: paper's method (no guard against it) is not offered in place of the joint solution.
GROSS_OUTLIER_WEIGHT = 0.1
#: Largest ratio of a scan's prior weight (from its centre variance) to the median scan's.
PRIOR_WEIGHT_RANGE = 10.0


@dataclass(frozen=True)
class HandEyeResult:
    """A hand-eye solution with its fit quality.

    Attributes
    ----------
    T_flange_sensor : ndarray, shape (4, 4)
        Sensor frame into flange frame, mm.
    sphere_centre_base_mm : ndarray, shape (3,)
        The sphere centre C in the base frame.
    residuals_mm : ndarray, shape (N,)
        Per scan, ``|T_base_flange_i @ T_flange_sensor @ x_i - C|``.
    residual_rms_mm : float
    std_translation_mm : ndarray, shape (3,)
        Standard deviation of ``T_F`` (flange axes), mm.
    std_rotation_deg : ndarray, shape (3,)
        Standard deviation of ``R_F`` as a small rotation about the flange axes, deg.
    warnings : tuple of str
    method : str
        The method asked for.
    solution : str
        What was returned: ``"paper"`` (Eq. 9-14; the paper's method, or the default's
        choice), ``"joint"`` (the default's joint refinement).
    solution_note : str
        Why the default returned that solution (empty for ``method="paper"``).
    scan_weights : ndarray, shape (N,), optional
        The default's robust weight of each scan (1: fully used; small: an outlier).
    robot_error_ratio : float
        The default's sigma_robot^2 / sigma_noise^2 (0 for the paper's method).
    isotropic_ratio : float
        With ``centre_covariances``: the isotropic noise the default found beside the
        centres' own covariances, relative to the median scan's (0 otherwise).
    centres_sensor_mm : ndarray, shape (N, 3), optional
        The sphere centres used, sensor frame; for an in-plane scan (``in_plane``) the
        centre on its line that the solution puts it at.
    """

    T_flange_sensor: FloatArray
    sphere_centre_base_mm: FloatArray
    residuals_mm: FloatArray
    residual_rms_mm: float
    std_translation_mm: FloatArray
    std_rotation_deg: FloatArray
    warnings: tuple[str, ...]
    method: str
    solution: str = "joint"
    solution_note: str = ""
    scan_weights: FloatArray | None = None
    robot_error_ratio: float = 0.0
    centres_sensor_mm: FloatArray | None = None
    isotropic_ratio: float = 0.0


def solve_flexible(
    T_base_flange: FloatArray,
    centres_sensor_mm: FloatArray,
    motions: Sequence[str],
    method: str = "default",
    in_plane: Mapping[int, FloatArray] | None = None,
    centre_covariances: FloatArray | None = None,
) -> HandEyeResult:
    """Hand-eye ``T_flange_sensor`` of the flexible sensor from sphere-centre scans.

    Parameters
    ----------
    T_base_flange : ndarray, shape (N, 4, 4)
        Flange poses as the robot controller reports them, mm.
    centres_sensor_mm : ndarray, shape (N, 3)
        The sphere centre measured at each pose, sensor frame, mm.
    motions : sequence of str, length N
        ``"translation"`` (the scan shares the translation set's flange orientation,
        Eq. 9-11) or ``"rotation"`` (Eq. 12-14).
    method : {"default", "paper"}
    in_plane : mapping of int to ndarray (3,), optional
        Scans whose stripe fixes the sphere centre only within its laser plane (near the
        sphere's equator the offset along the normal is ill-conditioned): scan index to
        the plane's unit normal (sensor frame); their ``centres_sensor_mm`` row is any
        point of the line through the centre along that normal (the stripe's circle
        centre). The default solves each one's position along the line as an unknown of
        its own (:func:`_solve_in_plane`); the paper's method does not take them.
    centre_covariances : ndarray, shape (N, 3, 3), optional
        Each measured centre's covariance (mm^2, sensor frame), e.g. from the stripe's fit
        (an in-plane scan's: its in-plane part, anything along the normal). The default then
        models each scan's noise as that covariance (relative to the median scan's) plus an
        isotropic part (the robot's repeatability, what the fit does not see), the two in
        a ratio estimated from the scans by restricted maximum likelihood together with
        the robot error ratio (:class:`_CovarianceModel`). Ignored by the paper's method.

    Raises
    ------
    InputError
        Bad shapes, unknown method or motion, or a scan set from which the hand-eye
        cannot be determined (the message names the cause).
    """
    T = np.asarray(T_base_flange, dtype=float)
    x = np.asarray(centres_sensor_mm, dtype=float)
    n = len(x)
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; use one of {list(METHODS)}", "method")
    if T.shape != (n, 4, 4) or x.shape != (n, 3):
        raise InputError(
            f"need one pose (4x4) and one centre (3) per scan, got {T.shape} and {x.shape}",
            "scans",
        )
    if len(motions) != n:
        raise InputError(f"need one motion per scan, got {len(motions)} for {n}", "scans")
    for i, motion in enumerate(motions):
        if motion not in MOTIONS:
            raise InputError(f"motion must be one of {list(MOTIONS)}", f"scans[{i}].motion")
    if not (np.all(np.isfinite(T)) and np.all(np.isfinite(x))):
        raise InputError("NaN or infinite value in the scans", "scans")
    if n < 4:
        raise InputError(f"need at least 4 scans, got {n}", "scans")
    if in_plane:
        if method != "default":
            raise InputError("the paper's method takes whole sphere centres only", "method")
        return _solve_in_plane(T, x, list(motions), dict(in_plane), centre_covariances)
    R, t = T[:, :3, :3], T[:, :3, 3]
    warnings = duplicate_warnings(R, t, x)
    translation = [i for i, m in enumerate(motions) if m == "translation"]
    rotation = [i for i, m in enumerate(motions) if m == "rotation"]
    # One set of pairwise relative rotations serves the checks of every scan and of the
    # rotation scans alone (those of the paper's method, Eq. 13).
    pairs = pair_rotvecs(R)
    warnings += rotation_checks(R, rotation if method == "paper" else range(n), pairs)
    solution, note = "paper", ""
    cov, robust, ratio, isotropic = None, None, 0.0, 0.0
    model = (
        None
        if centre_covariances is None or method == "paper"
        else _CovarianceModel(R, t, centre_covariances)
    )
    try:
        if method == "paper":
            R_F, T_F, more = paper_solution(R, t, x, translation, rotation)
            C = np.mean(_mapped(R, t, x, R_F, T_F), axis=0)
            weights = np.eye(3 * n)
        else:
            R_F, T_F, C, weights, robust, more, equal_fit, ratio, isotropic = _default(
                R, t, x, translation, model
            )
            cov = _covariance(R, t, x, R_F, T_F, C, weights)
            paper, note = _versus_paper(
                R,
                t,
                x,
                translation,
                rotation,
                (R_F, T_F, C, weights),
                robust,
                cov=cov,
                equal_fit=equal_fit,
                pairs=pairs,
            )
            solution = "joint"
            if paper is not None:
                # The paper's solution, its uncertainty still from the joint model's weights.
                R_F, T_F, more = paper
                C = np.mean(_mapped(R, t, x, R_F, T_F), axis=0)
                solution, cov = "paper", None
    except np.linalg.LinAlgError as exc:
        raise InputError(f"the scans are numerically degenerate ({exc})", "scans") from exc
    warnings += more
    mapped = _mapped(R, t, x, R_F, T_F)
    residuals = np.linalg.norm(mapped - C, axis=1)
    if cov is None:
        cov = _covariance(R, t, x, R_F, T_F, C, weights)
    var = np.clip(np.diag(cov), 0.0, None)
    std_t, std_r = np.sqrt(var[3:6]), np.degrees(np.sqrt(var[:3]))
    if np.linalg.norm(std_t) > POOR_STD_MM or np.linalg.norm(std_r) > POOR_STD_DEG:
        warnings.append(
            f"the scans determine the hand-eye poorly (std {np.linalg.norm(std_t):.3g} mm, "
            f"{np.linalg.norm(std_r):.3g} deg): add scans, turn the flange further"
        )
    return HandEyeResult(
        T_flange_sensor=transform_from_rt(R_F, T_F),
        sphere_centre_base_mm=C,
        residuals_mm=residuals,
        residual_rms_mm=float(np.sqrt(np.mean(residuals**2))),
        std_translation_mm=std_t,
        std_rotation_deg=std_r,
        warnings=tuple(warnings),
        method=method,
        solution=solution,
        solution_note=note,
        scan_weights=None
        if robust is None
        else robust * (1.0 if model is None else model.relative_weights),
        robot_error_ratio=ratio,
        centres_sensor_mm=x,
        isotropic_ratio=isotropic,
    )


def relabel_scans(text: str, index: Sequence[int]) -> str:
    """``text`` with the scan numbers of a subset (``scan 2``, ``scans 1 and 3``,
    ``scan(s) 0, 4``, ``scans[2]``) replaced by the original ones, ``index[k]``."""

    def numbers(match: re.Match[str]) -> str:
        return match.group(1) + re.sub(r"\d+", lambda m: str(index[int(m.group())]), match.group(2))

    return re.sub(r"(\bscans?(?:\(s\))?(?: |\[))(\d+(?:(?:, | and )\d+)*)", numbers, text)


#: Isotropic noise (relative to the median scan's own covariance) tried by
#: :meth:`_CovarianceModel.reml` beside the scans' covariances: a cell's robot repeatability
#: may dwarf a stripe's fit noise (the simulated cell: 20 um against 3 um), or be nil.
ISOTROPIC_RATIOS = np.array([0.0, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0])


class _CovarianceModel:
    """The residual model of scans whose centres carry their own covariances.

    Scan ``i``'s residual (base frame) has covariance ``s^2 (S_i / w_i + ratio' corr)``
    blockwise, ``S_i = R_i R_F (Sigma_i / v + beta I) R_F^T R_i^T``: ``Sigma_i`` the
    centre's covariance (sensor frame), ``v`` the median of ``trace(Sigma_i) / 3`` (over
    ``reference_scans``: the whole-centre scans, when in-plane ones join them),
    ``beta`` an isotropic part (the robot's repeatability and whatever else the fit does
    not see), ``w_i`` the robust weight, ``ratio' = ratio (1 + beta)`` the robot's
    correlated pose error (:func:`pose_correlation`) on the same scale as without
    covariances. ``beta`` and ``ratio`` are estimated together by restricted maximum
    likelihood over :data:`ISOTROPIC_RATIOS` x :data:`REML_RATIOS` (:meth:`reml`).
    """

    def __init__(
        self,
        R: FloatArray,
        t: FloatArray,
        covariances: FloatArray,
        reference_scans: Sequence[int] | None = None,
    ) -> None:
        n = len(R)
        S = np.asarray(covariances, dtype=float)
        if S.shape != (n, 3, 3) or not np.all(np.isfinite(S)):
            raise InputError("centre covariances must be N finite 3x3 matrices", "scans")
        S = 0.5 * (S + np.transpose(S, (0, 2, 1)))
        size = np.trace(S, axis1=1, axis2=2) / 3.0
        if np.any(size <= 0.0):
            raise InputError("centre covariances must be positive", "scans")
        reference = float(
            np.median(size if reference_scans is None else size[list(reference_scans)])
        )
        # Eigenvalues held within [1/range^2, range^2] of the median scan's: no direction of
        # a scan outweighs the typical one by more than PRIOR_WEIGHT_RANGE^2 (numerically
        # safe too; beta adds what the fit leaves out).
        lam, V = np.linalg.eigh(S / reference)
        lam = np.clip(lam, PRIOR_WEIGHT_RANGE**-2, PRIOR_WEIGHT_RANGE**2)
        self.sigma = np.einsum("nij,nj,nkj->nik", V, lam, V)  # sensor frame, relative
        #: Per scan ``median(size) / size_i`` within the weight range: what the answer
        #: reports as the scan's relative weight.
        self.relative_weights = np.clip(
            reference / size, 1.0 / PRIOR_WEIGHT_RANGE, PRIOR_WEIGHT_RANGE
        )
        self.R, self.n = R, n
        self.corr = np.kron(pose_correlation(R, t), np.eye(3))

    def _parts(self, R_F: FloatArray, robust: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The block-diagonal ``S_i / w_i`` at ``beta = 0`` and ``I / w_i`` (3N, 3N)."""
        n = self.n
        M = np.einsum("nij,jk->nik", self.R, R_F)
        w = np.asarray(robust, dtype=float)[:, None, None]
        blocks = np.einsum("nij,njk,nlk->nil", M, self.sigma, M) / w
        D, E = np.zeros((3 * n, 3 * n)), np.zeros((3 * n, 3 * n))
        index = np.arange(n)
        D.reshape(n, 3, n, 3)[index, :, index, :] = blocks
        E.reshape(n, 3, n, 3)[index, :, index, :] = np.eye(3) / w
        return D, E

    def covariance(
        self, R_F: FloatArray, ratio: float, beta: float, robust: FloatArray
    ) -> FloatArray:
        """The model (3N, 3N) without ``s^2``."""
        D, E = self._parts(R_F, robust)
        return np.asarray(D + beta * E + ratio * (1.0 + beta) * self.corr, dtype=float)

    def inverse(self, R_F: FloatArray, ratio: float, beta: float, robust: FloatArray):
        """The weight ``W`` (3N, 3N), the model's inverse."""
        return np.asarray(np.linalg.inv(self.covariance(R_F, ratio, beta, robust)), dtype=float)

    def reml(
        self, x: FloatArray, t: FloatArray, R_F: FloatArray, robust: FloatArray
    ) -> tuple[float, float]:
        """``(ratio, beta)`` of restricted maximum likelihood at ``R_F`` (T_F and C
        profiled out), over the grid."""
        n = self.n
        A = _linear_block(self.R).reshape(3 * n, 6)
        b = -((self.R @ (x @ R_F.T)[:, :, None])[:, :, 0] + t).reshape(-1)
        dof = 3 * n - 6
        beta = np.repeat(ISOTROPIC_RATIOS, len(REML_RATIOS))
        ratio = np.tile(REML_RATIOS, len(ISOTROPIC_RATIOS))
        D, E = self._parts(R_F, robust)
        V = (
            D[None]
            + beta[:, None, None] * E[None]
            + (ratio * (1.0 + beta))[:, None, None] * self.corr[None]
        )
        try:
            L = np.linalg.cholesky(V)
        except np.linalg.LinAlgError:
            return 0.0, 1.0
        rhs = np.concatenate([A, b[:, None]], axis=1)
        white = np.linalg.solve(L, np.broadcast_to(rhs, (len(beta), *rhs.shape)))
        Aw, bw = white[:, :, :6], white[:, :, 6]
        M = np.einsum("gki,gkj->gij", Aw, Aw)
        sol = np.linalg.solve(M, np.einsum("gki,gk->gi", Aw, bw)[..., None])[..., 0]
        r = bw - np.einsum("gki,gi->gk", Aw, sol)
        s2 = np.einsum("gk,gk->g", r, r) / dof
        if s2.min() <= 0.0:
            return 0.0, 0.0
        log_det_V = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        nll = dof * np.log(s2) + log_det_V + np.linalg.slogdet(M)[1]
        best = int(np.argmin(nll))
        return float(ratio[best]), float(beta[best])


def _outlier_weights_full(R, t, x, R_F, T_F, C, W) -> FloatArray:
    """:func:`_outlier_weights` under a general inlier model's inverse ``W`` (3N, 3N):
    scan ``i``'s conditional residual ``(W r)_i`` standardised by its block ``W_ii``."""
    n = len(x)
    r = (_mapped(R, t, x, R_F, T_F) - C).reshape(-1)
    g = (W @ r).reshape(n, 3)
    blocks = np.array([W[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(n)])
    norms = np.sqrt(np.einsum("ni,ni->n", g, np.linalg.solve(blocks, g[..., None])[..., 0]))
    sigma = _median(norms) / 1.5382 + 1e-12
    u = norms / (OUTLIER_K * sigma)
    return np.where(u <= 1.0, 1.0, np.maximum(1.0 / np.maximum(u, 1e-12) ** 2, 1e-9))


def _solve_in_plane(
    T: FloatArray,
    x: FloatArray,
    motions: list[str],
    in_plane: dict[int, FloatArray],
    centre_covariances: FloatArray | None = None,
) -> HandEyeResult:
    """The default with some scans fixing the centre only within their laser plane.

    The scans with whole centres are solved as usual (every check, the robot error model,
    the robust weights, the choice against the paper's solution). When that gives the joint
    solution, all scans are solved together: an in-plane scan ``i`` contributes
    ``R_i (R_F (x_i + s_i n_i) + T_F) + t_i = C`` with its own unknown ``s_i``, so only the
    two in-plane directions of its centre count (the residual along ``R_i R_F n_i`` is
    absorbed by ``s_i``), weighted by the same residual model (robot error ratio of the
    whole-centre scans, weight 1 for the in-plane ones; with ``centre_covariances`` each
    scan's own, in-plane for these, and the whole-centre scans' isotropic part). When the
    paper's solution is kept, the in-plane scans are left out (it takes whole centres only)
    and the answer says so.
    """
    n = len(x)
    part = sorted(in_plane)
    full = [i for i in range(n) if i not in in_plane]
    if centre_covariances is not None:
        centre_covariances = np.asarray(centre_covariances, dtype=float)
    if len(full) < 4 or not all(0 <= i < n for i in part):
        raise InputError(
            f"only {len(full)} scan(s) fix the whole sphere centre (scan(s) "
            f"{', '.join(map(str, part))} fix it only within the laser plane): the default "
            "needs at least 4 whole centres (5 without a translation set) to start from",
            "scans",
        )
    normals = np.zeros((n, 3))
    for i in part:
        v = np.asarray(in_plane[i], dtype=float)
        if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
            raise InputError("an in-plane scan needs its laser plane's normal", f"scans[{i}]")
        normals[i] = v / np.linalg.norm(v)
    try:
        base = solve_flexible(
            T[full],
            x[full],
            [motions[i] for i in full],
            "default",
            centre_covariances=None if centre_covariances is None else centre_covariances[full],
        )
    except InputError as exc:
        raise InputError(
            relabel_scans(exc.message, full)
            + f" (scan(s) {', '.join(map(str, part))} near the equator were set aside: they "
            "fix the centre only within the laser plane)",
            relabel_scans(exc.field, full),
        ) from exc
    warnings = [relabel_scans(w, full) for w in base.warnings]
    note = relabel_scans(base.solution_note, full)
    R, t = T[:, :3, :3], T[:, :3, 3]
    weights_all = np.zeros(n)
    centres = x.copy()
    if base.solution == "paper":
        R_F, T_F = base.T_flange_sensor[:3, :3], base.T_flange_sensor[:3, 3]
        C = base.sphere_centre_base_mm
        weights_all[full] = 1.0
        warnings.append(
            f"scan(s) {', '.join(map(str, part))} left out: the paper's solution was kept "
            "and it takes whole sphere centres only"
        )
        for i in part:  # the point of its line nearest to the solution's centre
            along = normals[i] @ (_unmapped(R[i], t[i], R_F, T_F, C) - x[i])
            centres[i] = x[i] + along * normals[i]
        std_t, std_r = base.std_translation_mm, base.std_rotation_deg
    else:
        assert base.scan_weights is not None
        # The whole-centre scans' weights are relative to their median: so are these.
        robust = np.ones(n)
        model = None
        if centre_covariances is None:
            robust[full] = base.scan_weights
            corr = pose_correlation(R, t)

            def weight(robust: FloatArray) -> FloatArray:
                P = _model_inverse(corr, np.linalg.eigh(corr), base.robot_error_ratio, robust)
                return _kron_eye3(P)

            shown = np.ones(n)  # the reported weight's factor besides the robust weight
        else:
            cov = np.array(centre_covariances, dtype=float)
            for i in part:  # any variance along the normal: s_i absorbs that direction
                cov[i] += np.trace(cov[i]) * np.outer(normals[i], normals[i])
            model = _CovarianceModel(R, t, cov, full)
            # The whole-centre scans' robust weights (base.scan_weights is robust x relative).
            robust[full] = base.scan_weights / model.relative_weights[full]
            R_F0 = base.T_flange_sensor[:3, :3]

            def weight(robust: FloatArray) -> FloatArray:
                assert model is not None
                return model.inverse(R_F0, base.robot_error_ratio, base.isotropic_ratio, robust)

            # An in-plane scan's reported weight: its in-plane variance against the median's.
            size = np.trace(centre_covariances, axis1=1, axis2=2) / 3.0
            size[part] = np.trace(centre_covariances[part], axis1=1, axis2=2) / 2.0
            shown = np.clip(
                np.median(size[full]) / size, 1.0 / PRIOR_WEIGHT_RANGE, PRIOR_WEIGHT_RANGE
            )
        W = weight(robust)
        R_F, T_F = base.T_flange_sensor[:3, :3], base.T_flange_sensor[:3, 3]
        C = base.sphere_centre_base_mm
        s = np.array([normals[i] @ (_unmapped(R[i], t[i], R_F, T_F, C) - x[i]) for i in part])
        R_F, T_F, C, s, cov = _gauss_newton_in_plane(R, t, x, normals, part, R_F, T_F, C, s, W)
        # An in-plane scan far off the others (in robust standard deviations of the
        # whole-centre scans' residuals) is down-weighted as they would be (1 / u^2),
        # re-solved until the weights settle (at most 3 rounds, as for the others).
        prior_part = robust[part].copy()
        flagged = np.zeros(len(part), dtype=bool)
        for _ in range(3):
            xs = x.copy()
            xs[part] += s[:, None] * normals[part]
            norms = np.linalg.norm(_mapped(R, t, xs, R_F, T_F) - C, axis=1)
            sigma = _median(norms[full]) / 1.5382 + 1e-12
            u = norms[part] / (OUTLIER_K * sigma)
            new = np.where(u <= 1.0, 1.0, 1.0 / np.maximum(u, 1.0) ** 2) * prior_part
            if np.allclose(new, robust[part], rtol=1e-3, atol=1e-8):
                break
            flagged |= u > 1.0
            robust[part] = new
            W = weight(robust)
            R_F, T_F, C, s, cov = _gauss_newton_in_plane(R, t, x, normals, part, R_F, T_F, C, s, W)
        weights_all = robust * shown
        warnings += [
            f"scan {part[int(j)]} disagrees with the others (down-weighted as an outlier)"
            for j in np.flatnonzero(flagged & (robust[part] < 0.5 * prior_part))
        ]
        for k, i in enumerate(part):
            centres[i] = x[i] + s[k] * normals[i]
        var = np.clip(np.diag(cov), 0.0, None)
        std_t, std_r = np.sqrt(var[3:6]), np.degrees(np.sqrt(var[:3]))
        warnings = [w for w in warnings if not w.startswith("the scans determine the hand-eye")]
        if np.linalg.norm(std_t) > POOR_STD_MM or np.linalg.norm(std_r) > POOR_STD_DEG:
            warnings.append(
                f"the scans determine the hand-eye poorly (std {np.linalg.norm(std_t):.3g} "
                f"mm, {np.linalg.norm(std_r):.3g} deg): add scans, turn the flange further"
            )
        note = note + (
            f"; scan(s) {', '.join(map(str, part))} joined it with their in-plane centre only"
        )
    residuals = np.linalg.norm(_mapped(R, t, centres, R_F, T_F) - C, axis=1)
    return HandEyeResult(
        T_flange_sensor=transform_from_rt(R_F, T_F),
        sphere_centre_base_mm=C,
        residuals_mm=residuals,
        residual_rms_mm=float(np.sqrt(np.mean(residuals**2))),
        std_translation_mm=std_t,
        std_rotation_deg=std_r,
        warnings=tuple(warnings),
        method="default",
        solution=base.solution,
        solution_note=note,
        scan_weights=weights_all,
        robot_error_ratio=base.robot_error_ratio,
        centres_sensor_mm=centres,
    )


def _unmapped(R_i, t_i, R_F, T_F, C) -> FloatArray:
    """The base point ``C`` in the sensor frame of scan ``i``."""
    return np.asarray(R_F.T @ (R_i.T @ (C - t_i) - T_F), dtype=float)


def _gauss_newton_in_plane(R, t, x, normals, part, R_F, T_F, C, s, W, iterations: int = 30):
    """Minimise ``r^T W r`` over (R_F, T_F, C, s); scan ``part[k]``'s centre is
    ``x_i + s_k n_i``. Returns the solution and the (9, 9) covariance of (omega, T_F, C),
    ``s^2`` from ``3N - 9 - len(part)`` degrees of freedom."""
    n, k = len(x), len(part)
    rows = np.array([3 * i for i in part])
    J = np.zeros((3 * n, 9 + k))
    for _ in range(iterations):
        xs = x.copy()
        xs[part] += s[:, None] * normals[part]
        r = (_mapped(R, t, xs, R_F, T_F) - C).reshape(-1)
        J[:, :9] = _jacobian(R, xs, R_F)
        m = np.einsum("nij,nj->ni", R[part], normals[part] @ R_F.T)  # R_i R_F n_i
        J[:, 9:] = 0.0
        for col, (row, m_i) in enumerate(zip(rows, m, strict=True)):
            J[row : row + 3, 9 + col] = m_i
        JtW = J.T @ W
        step = np.linalg.solve(JtW @ J, -(JtW @ r))
        R_F = exp_so3(step[:3]) @ R_F
        T_F, C, s = T_F + step[3:6], C + step[6:9], s + step[9:]
        if math.sqrt(step @ step) < GN_TOLERANCE:
            break
    xs = x.copy()
    xs[part] += s[:, None] * normals[part]
    r = (_mapped(R, t, xs, R_F, T_F) - C).reshape(-1)
    J[:, :9] = _jacobian(R, xs, R_F)
    s2 = float(r @ W @ r) / max(3 * n - 9 - k, 1)
    try:
        cov = s2 * np.linalg.inv(J.T @ W @ J)[:9, :9]
    except np.linalg.LinAlgError:
        cov = np.full((9, 9), np.inf)
    return R_F, T_F, C, s, np.asarray(cov, dtype=float)


def _mapped(R: FloatArray, t: FloatArray, x: FloatArray, R_F: FloatArray, T_F: FloatArray):
    """Each scan's sphere centre in the base frame, ``R_i (R_F x_i + T_F) + t_i`` (N, 3)."""
    return np.einsum("nij,nj->ni", R, x @ R_F.T + T_F) + t


# --- the project's method -----------------------------------------------------------


def linear_fixed_point(R: FloatArray, t: FloatArray, x: FloatArray):
    """R_F, T_F, C from the fixed-point equations read as linear in (vec R_F, T_F, C).

    ``R_i R_F x_i + R_i T_F - C = -t_i`` is linear in the 9 entries of R_F, T_F and C
    (15 unknowns, 3 equations per scan); the R_F found is projected onto SO(3) and T_F, C
    re-solved with it.
    """
    n = len(x)
    A = np.zeros((3 * n, 15))
    for i in range(n):
        # (R_i R_F x_i)_a = sum_bc R_i[a,b] R_F[b,c] x_i[c] -> coefficient of R_F[b,c].
        A[3 * i : 3 * i + 3, :9] = np.einsum("ab,c->abc", R[i], x[i]).reshape(3, 9)
        A[3 * i : 3 * i + 3, 9:12] = R[i]
        A[3 * i : 3 * i + 3, 12:] = -np.eye(3)
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[-1] < 1e-9 * sv[0]:
        raise InputError(
            "the scans do not determine the hand-eye (the linear fixed-point system is "
            "singular): vary the orientation about at least two axes and move the sensor",
            "scans",
        )
    sol = np.linalg.lstsq(A, -t.reshape(-1), rcond=None)[0]
    R_F = orthonormalize(np.asarray(sol[:9], dtype=float).reshape(3, 3))
    T_F, C = translation_and_centre(R, t, x, R_F, np.eye(3 * n))
    return R_F, T_F, C


def translation_and_centre(R, t, x, R_F: FloatArray, W: FloatArray):
    """T_F and C minimising the W-weighted fixed-point residuals for a fixed R_F."""
    n = len(x)
    A = _linear_block(R).reshape(3 * n, 6)
    b = -(np.einsum("nij,nj->ni", R, x @ R_F.T) + t).reshape(-1)
    sol = np.linalg.solve(A.T @ W @ A, A.T @ W @ b)
    return sol[:3], sol[3:]


def _linear_block(R: FloatArray) -> FloatArray:
    """``[R_i, -I]`` (N, 3, 6): the fixed-point residuals' coefficients of (T_F, C)."""
    A = np.empty((len(R), 3, 6))
    A[:, :, :3] = R
    A[:, :, 3:] = -np.eye(3)
    return A


def pose_correlation(R: FloatArray, t: FloatArray) -> FloatArray:
    """Correlation (N, N) of the robot's pose error between scans.

    A kinematic error moves neighbouring poses alike: ``exp(-d^2 / 2)`` with
    ``d^2 = |t_i - t_j|^2 / L_t^2 + angle(R_i, R_j)^2 / L_r^2``.
    """
    dt = np.linalg.norm(t[:, None] - t[None], axis=2) / ERROR_LENGTH_MM
    cos = np.clip((np.einsum("nji,mji->nm", R, R) - 1.0) / 2.0, -1.0, 1.0)
    dr = np.degrees(np.arccos(cos)) / ERROR_LENGTH_DEG
    return np.exp(-0.5 * (dt**2 + dr**2))


def _default(R, t, x, translation: list[int], model: _CovarianceModel | None = None):
    """The joint solution; with ``model`` the scans' own covariances weight them
    (:func:`_default_with_covariances`)."""
    n = len(x)
    warnings: list[str] = []
    start, R_translation = None, None
    if len(translation) >= 3:
        if not check_translation_orientation(R, translation, strict=False):
            warnings.append(
                "the 'translation' scans do not share one flange orientation (> "
                f"{TRANSLATION_ORIENTATION_TOLERANCE_DEG} deg): solved as general poses"
            )
        else:
            spread = translation_spread(t[translation], strict=False)
            warnings += spread
            if not spread:
                R_translation = translation_rotation(
                    R[translation[0]], t[translation], x[translation]
                )
                T_F0, C0 = translation_and_centre(R, t, x, R_translation, np.eye(3 * n))
                start = (R_translation, T_F0, C0)
    elif translation:
        warnings.append(
            f"only {len(translation)} translation scan(s): started from the linear "
            "fixed-point solution"
        )
    if start is None:
        if n < 5:
            raise InputError(
                f"with no usable translation set, need at least 5 scans, got {n}", "scans"
            )
        start = linear_fixed_point(R, t, x)
    R_F, T_F, C = start
    if model is not None:
        return _default_with_covariances(R, t, x, start, R_translation, model, warnings)
    corr = pose_correlation(R, t)
    corr_eig = np.linalg.eigh(corr)
    ratio, robust = 0.0, np.ones(n)
    W = np.eye(3 * n)
    R_F, T_F, C = _gauss_newton(R, t, x, R_F, T_F, C, W)
    # The equal-weight fit (and the translation set's own R_F), for the robot error test.
    equal_fit = (R_F, T_F, C, R_translation)
    grid: _RemlGrid | None = None
    for _ in range(3):
        P = _model_inverse(corr, corr_eig, ratio, np.ones(n))
        new_robust = _outlier_weights(R, t, x, R_F, T_F, C, P)
        if grid is None or not np.array_equal(new_robust, grid.robust):
            grid = _RemlGrid(R, corr, new_robust, corr_eig)
        new_ratio = grid.ratio(x, t, R_F)
        if new_ratio == ratio and bool(
            np.all(np.abs(new_robust - robust) <= 1e-8 + 1e-3 * np.abs(robust))  # np.allclose
        ):
            break  # the weights are settled: W, and so the solution, would not change
        ratio, robust = new_ratio, new_robust
        # A down-weighted scan carries extra noise of its own, on top of the robot's.
        W = _kron_eye3(_model_inverse(corr, corr_eig, ratio, robust))
        R_F, T_F, C = _gauss_newton(R, t, x, R_F, T_F, C, W)
    for i in np.flatnonzero(robust < 0.5):
        warnings.append(f"scan {i} disagrees with the others (down-weighted as an outlier)")
    return R_F, T_F, C, W, robust, warnings, equal_fit, ratio, 0.0


def _default_with_covariances(R, t, x, start, R_translation, model, warnings):
    """:func:`_default` with each scan's noise its own covariance plus an isotropic part
    (:class:`_CovarianceModel`): the same rounds of outlier weights and REML, over
    (ratio, beta) here. The equal-weight fit is kept for the robot error test."""
    n = len(x)
    R_F, T_F, C = start
    R_E, T_E, C_E = _gauss_newton(R, t, x, R_F, T_F, C, np.eye(3 * n))
    equal_fit = (R_E, T_E, C_E, R_translation)
    ones = np.ones(n)
    ratio, beta = model.reml(x, t, R_E, ones)
    robust = ones
    W = model.inverse(R_E, ratio, beta, robust)
    R_F, T_F, C = _gauss_newton(R, t, x, R_E, T_E, C_E, W)
    for _ in range(3):
        inlier = model.inverse(R_F, ratio, beta, ones)
        new_robust = _outlier_weights_full(R, t, x, R_F, T_F, C, inlier)
        new_ratio, new_beta = model.reml(x, t, R_F, new_robust)
        if (new_ratio, new_beta) == (ratio, beta) and bool(
            np.all(np.abs(new_robust - robust) <= 1e-8 + 1e-3 * np.abs(robust))
        ):
            break
        ratio, beta, robust = new_ratio, new_beta, new_robust
        W = model.inverse(R_F, ratio, beta, robust)
        R_F, T_F, C = _gauss_newton(R, t, x, R_F, T_F, C, W)
    for i in np.flatnonzero(robust < 0.5):
        warnings.append(f"scan {i} disagrees with the others (down-weighted as an outlier)")
    return R_F, T_F, C, W, robust, warnings, equal_fit, ratio, beta


#: Index pattern of the cross-product matrix: ``[y]x[a, b] = sign * y[c]``.
_CROSS_ROWS = np.array([0, 0, 1, 1, 2, 2])
_CROSS_COLS = np.array([1, 2, 0, 2, 0, 1])
_CROSS_FROM = np.array([2, 1, 2, 0, 1, 0])
_CROSS_SIGN = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])


def _jacobian_frame(R: FloatArray) -> FloatArray:
    """The Jacobian (N, 3, 9) with its constant blocks filled: ``R_i`` for T_F, ``-I`` for
    C; the rotation block is written by :func:`_rotation_block` at each R_F."""
    J = np.empty((len(R), 3, 9))
    J[:, :, 3:] = _linear_block(R)
    return J


def _rotation_block(R: FloatArray, y: FloatArray, J: FloatArray) -> None:
    """``J[:, :, :3] = -R_i [y_i]x`` (in place), ``y_i = R_F x_i``."""
    minus_cross = np.zeros((len(y), 3, 3))
    minus_cross[:, _CROSS_ROWS, _CROSS_COLS] = y[:, _CROSS_FROM] * -_CROSS_SIGN
    np.matmul(R, minus_cross, out=J[:, :, :3])


def _jacobian(R, x, R_F):
    """d(residual)/d(omega, T_F, C), (3N, 9); R_F perturbed as Exp(omega) R_F."""
    J = _jacobian_frame(R)
    _rotation_block(R, x @ R_F.T, J)
    return J.reshape(3 * len(x), 9)


def _solve_normal(N: FloatArray, g: FloatArray) -> FloatArray:
    """``N^-1 g`` for a normal matrix ``N = J^T W J`` by Cholesky (LAPACK's dposv, without
    NumPy's per-call overhead, which exceeds a 9x9 solve's arithmetic); by LU where ``N``
    is not numerically positive definite (``np.linalg.solve`` raising if it is singular)."""
    _, solution, info = lapack.dposv(N, g)
    if info != 0:
        return np.asarray(np.linalg.solve(N, g), dtype=float)
    return np.asarray(solution, dtype=float)


def _gauss_newton(R, t, x, R_F, T_F, C, W, iterations: int = 20):
    """Minimise ``r^T W r`` over (R_F on SO(3), T_F, C); ``r`` the fixed-point residuals."""
    n = len(x)
    J = _jacobian_frame(R)
    J_flat = J.reshape(3 * n, 9)
    previous = math.inf
    for _ in range(iterations):
        y = x @ R_F.T
        r = (R @ (y + T_F)[:, :, None]).reshape(3 * n) + (t - C).reshape(3 * n)
        _rotation_block(R, y, J)
        JtW = J_flat.T @ W
        step = _solve_normal(JtW @ J_flat, -(JtW @ r))
        R_F = exp_so3(step[:3]) @ R_F
        T_F, C = T_F + step[3:6], C + step[6:]
        # Converged when the step, or the distance still to go that the steps' contraction
        # (linear near the optimum) predicts, ``|s_k| rate / (1 - rate)``, is below tolerance.
        size = math.sqrt(step @ step)
        if size < GN_TOLERANCE or (
            size < 0.5 * previous < math.inf and size * size / (previous - size) < GN_TOLERANCE
        ):
            break
        previous = size
    return R_F, T_F, C


def _model_inverse(corr, corr_eig, ratio: float, robust: FloatArray) -> FloatArray:
    """``(diag(1 / robust) + ratio * corr)^-1`` (N, N), the per-scan residual model's
    inverse: I where there is neither robot error nor an outlier, from corr's
    eigendecomposition ``corr_eig`` while no scan is down-weighted."""
    if np.all(robust == 1.0):
        if ratio == 0.0:
            return np.eye(len(corr))
        lam, V = corr_eig
        return np.asarray((V / (1.0 + ratio * lam)) @ V.T, dtype=float)
    return np.asarray(np.linalg.inv(np.diag(1.0 / robust) + ratio * corr), dtype=float)


def _kron_eye3(P: NDArray[np.floating]) -> FloatArray:
    """``kron(P, I_3)``: a per-scan (N, N) weight on each scan's 3 residuals."""
    n = len(P)
    return np.asarray(P[:, None, :, None] * np.eye(3)[None, :, None, :], dtype=float).reshape(
        3 * n, 3 * n
    )


#: The variance ratios tried by :class:`_RemlGrid` (a log grid, and no robot error).
REML_RATIOS = np.concatenate([[0.0], np.logspace(-2, 4, 13)])


class _RemlGrid:
    """sigma_robot^2 / sigma_noise^2 of the residual model
    ``s^2 (diag(1 / robust) + ratio * corr)``, by restricted maximum likelihood over
    :data:`REML_RATIOS` (R_F held at its current value, T_F and C profiled out).

    Whitened by the robust weights, the model is ``I + ratio * corr'``, diagonalised once;
    what depends on the poses and the robust weights only (the eigenbasis, the normal
    matrices, their log-determinants and inverses) is computed once, so each R_F
    (:meth:`ratio`) costs the right-hand sides and their products with the inverses.
    ``corr_eig`` is corr's eigendecomposition, used where no scan is down-weighted.
    """

    def __init__(self, R: FloatArray, corr: FloatArray, robust: FloatArray, corr_eig=None) -> None:
        n = len(R)
        self.R, self.robust = R, robust
        self.h = np.sqrt(robust)
        h = self.h
        if corr_eig is not None and np.all(robust == 1.0):
            lam, self.Q = corr_eig
        else:
            lam, self.Q = np.linalg.eigh(h[:, None] * corr * h[None])
        lam = np.clip(lam, 0.0, None)
        A = _linear_block(R) * h[:, None, None]
        # Rotate scan space into corr's eigenbasis: (Q^T kron I3) A.
        self.A_e = np.einsum("nk,nij->kij", self.Q, A).reshape(-1, 6)
        self.dof = 3 * n - 6
        self.w = np.repeat(1.0 / (1.0 + REML_RATIOS[:, None] * lam[None]), 3, axis=1)  # (G, 3n)
        self.M = (self.A_e.T[None] * self.w[:, None, :]) @ self.A_e
        self.log_w = np.sum(np.log(self.w), axis=1)
        self.log_det = np.linalg.slogdet(self.M)[1]
        self.M_inv = np.linalg.inv(self.M)

    def ratio(self, x: FloatArray, t: FloatArray, R_F: FloatArray) -> float:
        """The grid's maximum-likelihood ratio at R_F."""
        b = -((self.R @ (x @ R_F.T)[:, :, None])[:, :, 0] + t) * self.h[:, None]
        b_e = (self.Q.T @ b).reshape(-1)
        w, A_e = self.w, self.A_e
        rhs = (w * b_e) @ A_e
        sol = (self.M_inv @ rhs[..., None])[..., 0]
        r = b_e[None] - sol @ A_e.T
        s2 = (w * r * r).sum(axis=1) / self.dof
        if s2.min() <= 0.0:
            return 0.0
        nll = self.dof * np.log(s2) - self.log_w + self.log_det
        return float(REML_RATIOS[int(np.argmin(nll))])


def _outlier_weights(R, t, x, R_F, T_F, C, P) -> FloatArray:
    """Per-scan robust weights from conditional residuals under the inlier model ``corr``
    (N, N), given as its inverse ``P = corr^-1``: how far each scan is from what the
    others predict for it, in units of its own conditional standard deviation,
    ``(P r)_i / sqrt(P_ii)`` (robust scale: MAD)."""
    r = _mapped(R, t, x, R_F, T_F) - C
    z = (P @ r) / np.sqrt(np.diag(P))[:, None]
    norms = np.sqrt(np.einsum("ni,ni->n", z, z))
    # The median norm of a 3-D normal vector is 1.5382 sigma.
    sigma = _median(norms) / 1.5382 + 1e-12
    u = norms / (OUTLIER_K * sigma)
    return np.where(u <= 1.0, 1.0, np.maximum(1.0 / np.maximum(u, 1e-12) ** 2, 1e-9))


def _median(values: FloatArray) -> float:
    """``np.median`` of a short 1-D array, by one sort (its own cost is mostly overhead)."""
    v = np.sort(values)
    k = len(v) // 2
    return float(v[k]) if len(v) % 2 else float((v[k - 1] + v[k]) / 2.0)


def _covariance(R, t, x, R_F, T_F, C, W) -> FloatArray:
    """``s^2 (J^T W J)^-1`` (9, 9) over (omega, T_F, C), ``s^2 = r^T W r / (3N - 9)``."""
    n = len(x)
    r = (_mapped(R, t, x, R_F, T_F) - C).reshape(-1)
    J = _jacobian(R, x, R_F)
    s2 = float(r @ W @ r) / max(3 * n - 9, 1)
    try:
        return np.asarray(s2 * np.linalg.inv(J.T @ W @ J), dtype=float)
    except np.linalg.LinAlgError:
        return np.full((9, 9), np.inf)


# --- the default against the paper's solution -----------------------------------------


def probability_farther(T_F: FloatArray, cov_T_F: FloatArray, T_F_other: FloatArray) -> float:
    """Probability that ``T_F`` is farther from the truth than ``T_F_other``.

    With the truth distributed as ``N(T_F, cov_T_F)`` given the scans (the estimate being
    the efficient one, its error is independent of ``d = T_F_other - T_F``), ``T_F`` is the
    farther iff ``2 e . d < -|d|^2`` for its error ``e``, so the probability is
    ``Phi(-|d|^2 / (2 sqrt(d^T cov d)))``: 1/2 when the two agree, falling as they part in
    units of ``T_F``'s own uncertainty along their difference.
    """
    d = np.asarray(T_F_other, dtype=float) - np.asarray(T_F, dtype=float)
    spread = float(d @ cov_T_F @ d)
    if not np.isfinite(spread) or spread <= 0.0:
        return 0.5
    z = float(d @ d) / (2.0 * np.sqrt(spread))
    return 0.5 * math.erfc(z / math.sqrt(2.0))  # Phi(-z)


def robot_error_test(R, t, x, translation: list[int], R_F, T_F, C) -> tuple[float, float]:
    """F statistic and its critical value for "the robot's pose error dominates the noise".

    Within the translation set (one orientation, nearby positions) a smooth robot error
    nearly cancels, so the least-squares residuals of those scans alone (Eq. 9 by
    Procrustes, ``3 n_T - 6`` degrees of freedom) measure the sensor noise and the
    repeatability; the equal-weight joint fit's residuals over all scans (``3N - 9``)
    add the robot's pose error between orientations. The translation set's residual
    space lies inside the joint fit's, so with noise alone
    ``F = [(RSS_J - RSS_T) / (df_J - df_T)] / [RSS_T / df_T]`` is F-distributed;
    the critical value is at :data:`ROBOT_ERROR_LEVEL`.
    """
    # From the default's solution two Gauss-Newton steps reach the equal-weight optimum.
    R_J, T_J, C_J = _gauss_newton(R, t, x, R_F, T_F, C, np.eye(3 * len(x)), iterations=2)
    return _robot_error_f(R, t, x, translation, (R_J, T_J, C_J, None))


def _robot_error_f(R, t, x, translation: list[int], equal_fit) -> tuple[float, float]:
    """:func:`robot_error_test` from the equal-weight joint fit ``(R_F, T_F, C, R_T)``,
    ``R_T`` the translation set's :func:`translation_rotation` (``None``: computed here)."""
    n, n_t = len(x), len(translation)
    R_J, T_J, C_J, R_T = equal_fit
    rss_joint = float(np.sum((_mapped(R, t, x, R_J, T_J) - C_J) ** 2))
    R_0 = R[translation[0]]
    if R_T is None:
        R_T = translation_rotation(R_0, t[translation], x[translation])
    mapped = x[translation] @ (R_0 @ R_T).T + t[translation]
    rss_t = float(np.sum((mapped - mapped.mean(axis=0)) ** 2))
    df_t, df_joint = 3 * n_t - 6, 3 * n - 9
    critical = _f_critical(df_joint - df_t, df_t)
    if rss_t <= 0.0:
        return (np.inf if rss_joint > 1e-18 else 0.0), critical
    return ((rss_joint - rss_t) / (df_joint - df_t)) / (rss_t / df_t), critical


@lru_cache(maxsize=64)
def _f_critical(df_1: int, df_2: int) -> float:
    return float(f_distribution.ppf(1.0 - ROBOT_ERROR_LEVEL, df_1, df_2))


def _versus_paper(
    R, t, x, translation, rotation, joint, robust, cov=None, equal_fit=None, pairs=None
):
    """The paper's (R_F, T_F, warnings) when the default should return it, and why.

    ``joint`` is the default's (R_F, T_F, C, W), ``robust`` its per-scan weights. ``None``
    (keep the joint solution) when the paper's method does not apply to the scans, when a
    scan was down-weighted as an outlier (the paper's method has no guard against it), or
    when the joint solution is shown the nearer: no dominant robot error
    (:func:`robot_error_test`) and a probability of being the farther
    (:func:`probability_farther`) of at most :data:`PAPER_RISK`.

    What the caller has already computed may be passed: ``cov``, the joint solution's
    (9, 9) covariance; ``equal_fit``, the equal-weight joint fit and the translation set's
    R_F ``(R_F, T_F, C, R_T or None)`` (else two Gauss-Newton steps from the joint
    solution reach it); ``pairs``, the scans' :func:`pair_rotvecs`.
    """
    R_F, T_F, C, W = joint
    try:
        rotation_checks(R, rotation, pairs)
        # The default started from the translation set only if it passed the same checks.
        checked = equal_fit is not None and equal_fit[3] is not None
        paper = paper_solution(R, t, x, translation, rotation, checked)
    except InputError as exc:
        return None, f"joint solution (the paper's method does not apply: {exc.message})"
    outliers = np.flatnonzero(robust < GROSS_OUTLIER_WEIGHT)
    if len(outliers):
        return None, (
            f"joint solution (scan(s) {', '.join(map(str, outliers))} far off the others: "
            "the paper's method has no guard against them)"
        )
    n_t = len(translation)
    if 3 * n_t - 6 >= 3 * len(x) - 9:
        f_stat, critical = 0.0, np.inf
    elif equal_fit is None:
        f_stat, critical = robot_error_test(R, t, x, translation, R_F, T_F, C)
    else:
        f_stat, critical = _robot_error_f(R, t, x, translation, equal_fit)
    if cov is None:
        cov = _covariance(R, t, x, R_F, T_F, C, W)
    farther = probability_farther(T_F, cov[3:6, 3:6], paper[1])
    robot = f_stat > critical
    risk = PAPER_RISK_ROBOT_ERROR if robot else PAPER_RISK
    test = f"robot error test F = {f_stat:.3g} {'>' if robot else '<='} {critical:.3g}" + (
        ": the robot's pose error dominates the noise" if robot else ""
    )
    if farther > risk:
        return paper, (
            f"the paper's solution (Eq. 9-14): the joint solution is not shown nearer the "
            f"truth (probability {farther:.2g} > {risk:g} that it is the farther; {test})"
        )
    return None, (
        f"joint solution (probability {farther:.2g} <= {risk:g} that it is farther from the "
        f"truth than the paper's; {test})"
    )
