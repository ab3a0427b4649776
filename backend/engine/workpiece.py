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
unknowns by Newton's method (three steps on the paper's cell). Both start from the rigid
best fit (Kabsch) of the three points and agree to 1e-6 mm on exact data; since six
conditions fix six unknowns, they agree on noisy data too.

:func:`solve_rps` generalises to N >= 3 reference points with chosen axes per point
(least squares over the chosen coordinates, on SO(3)), for cells that use more.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, exp_so3, orthonormalize, transform_from_rt

METHODS = ("penalty", "so3")
#: The axes each 3-2-1 point fixes (section 2.2).
RPS_321 = {"A": "yz", "B": "xyz", "C": "z"}
#: The paper's penalty factor M of Eq. 5 (F in mm, f dimensionless).
PENALTY_M = 1e8
#: A fixed coordinate missed by more than this (mm) after the solve: no frame meets the
#: conditions (rounding leaves < 1e-9 mm even on ill-conditioned geometry).
CONDITION_MISS_MM = 1e-6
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
    return _kabsch(p_base - cb, cb, p_work - cw, cw)


def _kabsch(
    q_base: FloatArray, c_base: FloatArray, q_work: FloatArray, c_work: FloatArray
) -> FloatArray:
    """:func:`rigid_best_fit` from the centred points ``q = p - c`` and centroids ``c``."""
    U, _, Vt = np.linalg.svd(q_work.T @ q_base)
    # U diag(1, 1, det(U V^T)) V^T, the diagonal applied as a column scaling.
    R = (U * np.array([1.0, 1.0, np.linalg.det(U @ Vt)])) @ Vt
    return transform_from_rt(R, c_work - R @ c_base)


def _parse_points(points: Mapping[str, object], names, field: str) -> FloatArray:
    if not isinstance(points, Mapping):
        raise InputError("expected an object of named points", field)
    # All points at once when they are well formed; the per-point pass below names the
    # first bad one otherwise.
    if all(name in points for name in names):
        try:
            p = np.array([points[name] for name in names], dtype=float)
        except Exception:  # the per-point pass below reports it
            pass
        else:
            if p.shape == (len(names), 3) and np.isfinite(p).all():
                return p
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


def _not_collinear(q: FloatArray) -> NDArray[np.bool_]:
    """Whether centred points ``q`` (..., N, 3) span a plane at least 1 mm wide."""
    sv = np.linalg.svd(q, compute_uv=False)
    s0, s1 = sv[..., 0], sv[..., 1]
    return ~((s0 < 1e-6) | (s1 < 1e-6 * s0) | (s1 < 1.0))


def _collinear_error(field: str) -> InputError:
    return InputError(
        "the reference points are collinear (or coincide): they do not fix a frame", field
    )


@dataclass(frozen=True)
class _Selection:
    """The chosen coordinates ``(k, a)`` (point k, axis a) of Eq. 3 as index arrays.

    ``flat`` picks ``(R p_k + t - p_work,k)_a`` out of the flattened (N, 3) residuals;
    ``cross``/``sign`` pick the rotation row of the Jacobian, ``-[y_k]x[a] = (y_k x e_a)^T``
    with ``y_k = R p_k``, out of the flattened (N, 3) ``y``; ``unit`` is the translation
    row ``e_a^T``.
    """

    size: int
    flat: NDArray[np.intp]
    cross: NDArray[np.intp]
    sign: FloatArray
    unit: FloatArray


#: ``y x e_a`` = ``sign[a] * y[cross[a]]``: (0, y_z, -y_y), (-y_z, 0, y_x), (y_y, -y_x, 0).
_CROSS_INDEX = np.array([[0, 2, 1], [2, 1, 0], [1, 0, 2]])
_CROSS_SIGN = np.array([[0.0, 1.0, -1.0], [-1.0, 0.0, 1.0], [1.0, -1.0, 0.0]])


def _selection(names, axes: Mapping[str, str]) -> _Selection:
    """The chosen coordinates, or an :class:`InputError` naming the bad axes. Selections
    given as strings (as :data:`RPS_321`) are built once."""
    chosen = tuple((name, axes[name]) for name in names)
    if all(isinstance(c, str) for _, c in chosen):
        return _selection_of(chosen)
    return _build_selection(chosen)


@functools.lru_cache(maxsize=64)
def _selection_of(chosen: tuple[tuple[str, str], ...]) -> _Selection:
    return _build_selection(chosen)


def _build_selection(chosen) -> _Selection:
    k_list: list[int] = []
    a_list: list[int] = []
    for k, (name, axes_k) in enumerate(chosen):
        if (
            not axes_k
            or any(a not in AXIS_INDEX for a in axes_k)
            or len(set(axes_k)) != len(axes_k)
        ):
            raise InputError("axes must be a non-empty subset of 'xyz'", f"axes.{name}")
        for a in axes_k:
            k_list.append(k)
            a_list.append(AXIS_INDEX[a])
    k_idx, a_idx = np.array(k_list, dtype=np.intp), np.array(a_list, dtype=np.intp)
    sel = _Selection(
        size=len(k_list),
        flat=3 * k_idx + a_idx,
        cross=3 * k_idx[:, None] + _CROSS_INDEX[a_idx],
        sign=_CROSS_SIGN[a_idx],
        unit=np.eye(3)[a_idx],
    )
    for array in (sel.flat, sel.cross, sel.sign, sel.unit):
        array.flags.writeable = False  # shared by every solve with these axes
    return sel


def _conditions(R, t, p_base, p_work, sel: _Selection) -> FloatArray:
    """The Eq. 3 conditions: chosen coordinates of ``R p + t - p_work``."""
    return (p_base @ R.T + t - p_work).take(sel.flat)


def _condition_jacobian(y: FloatArray, sel: _Selection) -> FloatArray:
    """d(conditions)/d(omega, t) for ``R = Exp(omega) R``, at ``y = p_base R^T``: row
    ``[-[y_k]x[a], e_a]`` per chosen coordinate."""
    return np.concatenate((sel.sign * y.take(sel.cross), sel.unit), axis=1)


_EYE3 = np.eye(3)


def _solve_so3(T0, p_base, p_work, sel: _Selection, J0=None, iterations: int = 50):
    """Gauss-Newton on SO(3) x R^3: ``R <- Exp(delta) R``, exact Jacobian at each step.
    With six conditions it is Newton's method on a square system (``J0``: the Jacobian
    at ``T0`` if already built).

    It stops when a step (rad and mm together) is below ``tol = 1e-15 (1 + |t|)``, or when
    the steps contract, ``rho = |step_k| / |step_k-1| < 1/2``, fast enough that the rest of
    a geometric series, ``|step_k| rho / (1 - rho)``, is below ``tol`` (Newton's quadratic
    convergence leaves less still). From the Kabsch start that is three steps; the third,
    ~1e-12 mm, is still needed, and the fourth, at the rounding floor, is spared. Where
    rounding keeps the steps above ``tol`` (a Jacobian with condition ~1e6) that test
    mostly ends the walk at the rounding floor (random 1-2 m triangles: 4 in 1500 still
    take all 50 steps, 118 did with the first test alone).
    """
    R, t = T0[:3, :3], T0[:3, 3]
    square = sel.size == 6
    previous = 0.0
    for k in range(iterations):
        y = p_base @ R.T
        F = (y + t - p_work).take(sel.flat)  # Eq. 3, as _conditions
        J = J0 if k == 0 and J0 is not None else _condition_jacobian(y, sel)
        step = _newton_step(J, F) if square else _gauss_newton_step(J, F)
        R, t = exp_so3(step[:3]) @ R, t + step[3:]
        size = math.sqrt(float(step @ step))
        tol = 1e-15 * (1.0 + math.sqrt(float(t @ t)))
        rho = size / previous if k > 0 else 1.0  # no contraction seen yet
        if size < tol or (rho < 0.5 and size * rho / (1.0 - rho) < tol):
            break
        previous = size
    # R is a product of exact rotations, orthonormal to rounding (|R^T R - I| ~ 1e-16):
    # one Newton step of the polar decomposition, R (3 I - R^T R) / 2, projects it onto
    # SO(3) to O(|R^T R - I|^2).
    return transform_from_rt(0.5 * R @ (3.0 * _EYE3 - R.T @ R), t)


def _newton_step(J: FloatArray, F: FloatArray) -> FloatArray:
    try:
        return np.asarray(np.linalg.solve(J, -F), dtype=float)
    except np.linalg.LinAlgError:
        return _gauss_newton_step(J, F)


def _gauss_newton_step(J: FloatArray, F: FloatArray) -> FloatArray:
    return np.asarray(np.linalg.lstsq(J, -F, rcond=None)[0], dtype=float)


def _solve_penalty(T0, p_base, p_work, sel: _Selection):
    """Eq. 5: ``E = sum F_i^2 + M f_i^2`` over the 12 entries of [R | t] by LM."""
    sqrt_m = np.sqrt(PENALTY_M)

    def residual(v: FloatArray) -> FloatArray:
        R, t = v[:9].reshape(3, 3), v[9:]
        F = _conditions(R, t, p_base, p_work, sel)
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
        Missing or bad points, unknown axes, collinear points, chosen axes that leave
        a degree of freedom free, or six conditions no frame meets.
    """
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; use one of {list(METHODS)}", "method")
    names = list(axes)
    if len(names) < 3:
        raise InputError(f"need at least 3 reference points, got {len(names)}", "axes")
    p_work = _parse_points(nominal_work_mm, names, "nominal_work_mm")
    p_base = _parse_points(measured_base_mm, names, "measured_base_mm")
    c_work, c_base = p_work.mean(axis=0), p_base.mean(axis=0)
    q_work, q_base = p_work - c_work, p_base - c_base
    spans = _not_collinear(np.stack((q_work, q_base)))
    if not spans[0]:
        raise _collinear_error("nominal_work_mm")
    if not spans[1]:
        raise _collinear_error("measured_base_mm")
    sel = _selection(names, axes)
    T0 = _kabsch(q_base, c_base, q_work, c_work)
    J0 = _condition_jacobian(p_base @ T0[:3, :3].T, sel)
    # rank(J0) < 6, as matrix_rank counts it: the smallest singular value at or below
    # 1e-6 of the largest entry.
    if sel.size < 6 or np.linalg.svd(J0, compute_uv=False)[5] <= 1e-6 * np.abs(J0).max():
        raise InputError(
            f"the chosen axes ({sel.size} conditions) do not fix all six degrees of "
            "freedom of the workpiece",
            "axes",
        )
    T = (
        _solve_so3(T0, p_base, p_work, sel, J0)
        if method == "so3"
        else (_solve_penalty(T0, p_base, p_work, sel))
    )
    offsets = p_base @ T[:3, :3].T + T[:3, 3] - p_work
    if sel.size == 6:
        # Six conditions for six freedoms: a frame meets them exactly, if one exists (the
        # measured distances between the points can forbid it). Newton then stops at a
        # least-squares point that misses them: name it, never answer it.
        miss = float(np.abs(offsets.take(sel.flat)).max())
        if miss > CONDITION_MISS_MM:
            raise InputError(
                f"no workpiece frame meets the {method} solve's six conditions (Eq. 3): the "
                f"closest misses by {miss:.3g} mm; the measured points are not where the "
                "nominal ones allow (check that each is the right feature)",
                "measured_base_mm",
            )
    residuals = dict(zip(names, offsets, strict=True))
    warnings = [
        f"point {name} is {worst:.3g} mm from its nominal along a free axis: "
        "check that it is the right feature"
        for name, worst in zip(names, np.abs(offsets).max(axis=1).tolist(), strict=True)
        if worst > MISMATCH_MM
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
