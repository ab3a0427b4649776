"""Workpiece frame by the 3-2-1 rule (the paper's section 2.2, Eq. 3-5).

Three locating features measured in the base frame fix ``T_work_base = [R | t]``
(``p_work = R p_base + t``): the slot A fixes y and z, the hole B x, y and z, the plane
point C z. Eq. 3 states the six conditions

    F1 = (R p_A + t)_y - y_WA,   F2 = (R p_A + t)_z - z_WA,
    F3..F5 = (R p_B + t)_xyz - p_WB,   F6 = (R p_C + t)_z - z_WC,

and Eq. 4 the orthonormality of R (f1..f6, with the ERRATA fix of f6).

``method="penalty"`` is the paper's Eq. 5: the 12 entries of [R | t] minimise
``E = sum F_i^2 + M f_i^2`` by Levenberg-Marquardt; the R found is then projected onto
SO(3) (it is orthonormal only to about 1/M). ``method="so3"`` needs no penalty: R is
parametrised on SO(3) (``Exp(omega) R_0``) and the six F_i are solved for the six
unknowns. Both start from the rigid best fit (Kabsch) of the three points and agree to
1e-6 mm on exact data; since six conditions fix six unknowns, they agree on noisy data too.

:func:`solve_rps` generalises to N >= 3 reference points with chosen axes per point
(least squares over the chosen coordinates, on SO(3)), for cells that use more.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from backend.engine.errors import InputError
from backend.engine.frames import orthonormalize, rotation_from_rotvec, skew, transform_from_rt

FloatArray = NDArray[np.float64]

METHODS = ("penalty", "so3")
#: The axes each 3-2-1 point fixes (section 2.2).
RPS_321 = {"A": "yz", "B": "xyz", "C": "z"}
#: The paper's penalty factor M of Eq. 5 (F in mm, f dimensionless).
PENALTY_M = 1e8
#: A residual in a free direction above this (mm) means the measurements do not match
#: the nominals (wrong feature, wrong frame).
MISMATCH_MM = 10.0
AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class WorkpieceResult:
    """The workpiece frame.

    Attributes
    ----------
    T_work_base : ndarray, shape (4, 4)
        Base frame into work frame, mm.
    residuals_mm : dict of str to ndarray, shape (3,)
        Per point, ``T_work_base @ p_base - p_work_nominal``: zero in the fixed axes,
        the feature's position along its free axes (a slot's length, a plane) elsewhere.
    warnings : tuple of str
    method : str
    """

    T_work_base: FloatArray
    residuals_mm: dict[str, FloatArray]
    warnings: tuple[str, ...]
    method: str


def rigid_best_fit(p_base: FloatArray, p_work: FloatArray) -> FloatArray:
    """``T_work_base`` minimising ``sum |R p_base + t - p_work|^2`` (Kabsch), (4, 4).

    Parameters
    ----------
    p_base, p_work : ndarray, shape (N, 3)
        The same points in the base and in the work frame, mm, N >= 3, not collinear.
    """
    cb, cw = p_base.mean(axis=0), p_work.mean(axis=0)
    U, _, Vt = np.linalg.svd((p_work - cw).T @ (p_base - cb))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return transform_from_rt(R, cw - R @ cb)


def _parse_points(points: Mapping[str, object], names, field: str) -> FloatArray:
    if not isinstance(points, Mapping):
        raise InputError("expected an object of named points", field)
    out = []
    for name in names:
        if name not in points:
            raise InputError(f"point {name!r} is missing", f"{field}.{name}")
        try:
            p = np.asarray(points[name], dtype=float)
        except (TypeError, ValueError) as exc:
            raise InputError("expected [x, y, z]", f"{field}.{name}") from exc
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise InputError("expected three finite numbers [x, y, z]", f"{field}.{name}")
        out.append(p)
    return np.array(out)


def _check_not_collinear(p: FloatArray, field: str) -> None:
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    if sv[0] < 1e-6 or sv[1] < 1e-6 * sv[0] or sv[1] < 1.0:
        raise InputError(
            "the reference points are collinear (or coincide): they do not fix a frame", field
        )


def _selection(names, axes: Mapping[str, str]) -> list[tuple[int, int]]:
    pairs: list[tuple[int, int]] = []
    for k, name in enumerate(names):
        chosen = axes[name]
        if (
            not chosen
            or any(a not in AXIS_INDEX for a in chosen)
            or len(set(chosen)) != len(chosen)
        ):
            raise InputError("axes must be a non-empty subset of 'xyz'", f"axes.{name}")
        pairs.extend((k, AXIS_INDEX[a]) for a in chosen)
    return pairs


def _conditions(R, t, p_base, p_work, pairs) -> FloatArray:
    """The Eq. 3 conditions: chosen coordinates of ``R p + t - p_work``."""
    mapped = p_base @ R.T + t - p_work
    return np.array([mapped[k, a] for k, a in pairs])


def _condition_jacobian(R, p_base, pairs) -> FloatArray:
    """d(conditions)/d(omega, t) for ``R = Exp(omega) R``."""
    rows = []
    for k, a in pairs:
        y = R @ p_base[k]
        rows.append(np.concatenate([-skew(y)[a], np.eye(3)[a]]))
    return np.array(rows)


def _solve_so3(T0, p_base, p_work, pairs, iterations: int = 50):
    """Gauss-Newton on SO(3) x R^3: ``R <- Exp(delta) R``, exact Jacobian at each step.
    With six conditions it is Newton's method on a square system."""
    R, t = T0[:3, :3], T0[:3, 3]
    for _ in range(iterations):
        F = _conditions(R, t, p_base, p_work, pairs)
        J = _condition_jacobian(R, p_base, pairs)
        step = np.asarray(np.linalg.lstsq(J, -F, rcond=None)[0], dtype=float)
        R, t = rotation_from_rotvec(step[:3]) @ R, t + step[3:]
        if np.linalg.norm(step) < 1e-15 * (1.0 + np.linalg.norm(t)):
            break
    return transform_from_rt(orthonormalize(R), t)


def _solve_penalty(T0, p_base, p_work, pairs):
    """Eq. 5: ``E = sum F_i^2 + M f_i^2`` over the 12 entries of [R | t] by LM."""
    sqrt_m = np.sqrt(PENALTY_M)

    def residual(v: FloatArray) -> FloatArray:
        R, t = v[:9].reshape(3, 3), v[9:]
        F = _conditions(R, t, p_base, p_work, pairs)
        G = R.T @ R
        # Eq. 4: unit columns (f1-f3) and orthogonal rows (f4-f6, ERRATA's f6).
        RRt = R @ R.T
        f = np.array([G[0, 0] - 1, G[1, 1] - 1, G[2, 2] - 1, RRt[0, 1], RRt[0, 2], RRt[1, 2]])
        return np.concatenate([F, sqrt_m * f])

    v0 = np.concatenate([T0[:3, :3].reshape(-1), T0[:3, 3]])
    sol = least_squares(residual, v0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    R = sol.x[:9].reshape(3, 3)
    if np.linalg.det(R) <= 0:
        raise InputError("the penalty solution is a reflection: the points do not fix R", "")
    return transform_from_rt(orthonormalize(R), sol.x[9:])


def solve_rps(
    nominal_work_mm: Mapping[str, object],
    measured_base_mm: Mapping[str, object],
    axes: Mapping[str, str],
    method: str = "so3",
) -> WorkpieceResult:
    """``T_work_base`` from N >= 3 reference points, each fixing the axes chosen for it.

    Parameters
    ----------
    nominal_work_mm : mapping of str to array_like, shape (3,)
        CAD positions of the reference features, work frame, mm.
    measured_base_mm : mapping of str to array_like, shape (3,)
        The same features as measured, unified into the base frame (Eq. 1-2), mm.
    axes : mapping of str to str
        Per point the work-frame axes it fixes, e.g. ``{"A": "yz", "B": "xyz", "C": "z"}``;
        together at least six, fixing all six degrees of freedom.
    method : {"so3", "penalty"}

    Raises
    ------
    InputError
        Missing or bad points, unknown axes, collinear points, or chosen axes that leave
        a degree of freedom free.
    """
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; use one of {list(METHODS)}", "method")
    names = list(axes)
    if len(names) < 3:
        raise InputError(f"need at least 3 reference points, got {len(names)}", "axes")
    p_work = _parse_points(nominal_work_mm, names, "nominal_work_mm")
    p_base = _parse_points(measured_base_mm, names, "measured_base_mm")
    _check_not_collinear(p_work, "nominal_work_mm")
    _check_not_collinear(p_base, "measured_base_mm")
    pairs = _selection(names, axes)
    T0 = rigid_best_fit(p_base, p_work)
    J = _condition_jacobian(T0[:3, :3], p_base, pairs)
    if len(pairs) < 6 or np.linalg.matrix_rank(J, tol=1e-6 * np.abs(J).max()) < 6:
        raise InputError(
            f"the chosen axes ({len(pairs)} conditions) do not fix all six degrees of "
            "freedom of the workpiece",
            "axes",
        )
    T = (
        _solve_so3(T0, p_base, p_work, pairs)
        if method == "so3"
        else (_solve_penalty(T0, p_base, p_work, pairs))
    )
    mapped = p_base @ T[:3, :3].T + T[:3, 3]
    residuals = {name: mapped[k] - p_work[k] for k, name in enumerate(names)}
    warnings = [
        f"point {name} is {np.max(np.abs(r)):.3g} mm from its nominal along a free axis: "
        "check that it is the right feature"
        for name, r in residuals.items()
        if np.max(np.abs(r)) > MISMATCH_MM
    ]
    return WorkpieceResult(T, residuals, tuple(warnings), method)


def solve_321(
    nominal_work_mm: Mapping[str, object],
    measured_base_mm: Mapping[str, object],
    method: str = "penalty",
) -> WorkpieceResult:
    """``T_work_base`` by the 3-2-1 rule from the slot A, hole B and plane point C
    (Eq. 3-5). See :func:`solve_rps` for the parameters."""
    for field, points in (
        ("nominal_work_mm", nominal_work_mm),
        ("measured_base_mm", measured_base_mm),
    ):
        if isinstance(points, Mapping):
            extra = sorted(set(points) - set(RPS_321))
            if extra:
                raise InputError(
                    f"the 3-2-1 rule uses points A, B and C only, not {extra}",
                    f"{field}.{extra[0]}",
                )
    return solve_rps(nominal_work_mm, measured_base_mm, RPS_321, method)
