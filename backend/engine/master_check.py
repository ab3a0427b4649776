"""Master-part check: has a stationary sensor moved since the reference? (beyond the paper)

In-line measuring cells run a master part (reference part, *Meisterteil*) at shift start:
a part whose geometry does not change, measured by the cell as a product is, against the
values the cell measured on it once, right after commissioning. Here the comparison is in
the robot **base frame** (the points as the calibrations in force place them, Eq. 1-2,
before the 3-2-1 frame of section 2.2), so a stationary sensor's motion is seen at its own
points and not spread over the whole part by the workpiece frame.

Per load ``l`` of the master and point ``i`` (reference ``p_i``, measured ``m_li``) the
deviation ``d_li = m_li - p_i`` is modelled as

    d_li = tau_l + omega_l x (p_i - c) + s_l (p_i - c)       (the seating, every point)
         + t_k + w_k x (p_i - c_k)                             (sensor k's motion, its points)
         + noise,

the seating a small similarity of the whole part about the flexible points' centroid ``c``
(the fixture seats the part afresh on every load; ``s_l`` takes the part's thermal growth),
and each stationary sensor ``k`` a small rigid motion about its points' centroid ``c_k``.
The seating is fitted by least squares on the **flexible** points alone: the robot, which
the drift checks keep on the spheres, is the reference that fixes the gauge (a common
motion of every stationary sensor would otherwise look like a seating). Each stationary
sensor's motion is then the least-squares rigid motion of the residuals at its points,
averaged over the loads, in the directions its points fix: the SVD of its Jacobian
``[I, -[p_i - c_k]x]`` (rotations in mrad) keeps the directions with a singular value
above ``rcond`` times the largest and drops the rest (minimum-norm solution, the dropped
directions named). One point fixes the three translations and no rotation (a rotation
about the point does not move it; one about elsewhere shows as a translation at the point
and is corrected as one); two points fix all but the rotation about the line through them;
three points not on a line fix all six.

The correction that undoes sensor ``k``'s motion is ``T_corr = M_k^-1`` (``M_k`` the rigid
motion ``x -> c_k + R(w_k)(x - c_k) + t_k``): the sensor's new ``T_base_sensor`` is
``T_corr @ T_base_sensor``. A sensor is ``out`` when its motion moves one of its points
more than the limit; the update is plausible when the seating is (flexible residual RMS
within ``fit_limit_mm``, seating within :data:`SEAT_BOUND_MM`) and the sensor's motion is
within its bounds (a knock is for the change-point alarm and a technician, not for a
silent correction).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.engine.errors import InputError
from backend.engine.frames import (
    FloatArray,
    as_nested_list,
    invert,
    rotation_from_rotvec,
    rotvec_from_rotation,
    transform_from_rt,
)

#: A seating further than this from the reference is not the fixture's scatter: the
#: master is not seated (or not the master), mm.
SEAT_BOUND_MM = 1.0
#: The SVD's cut: directions with a singular value below ``RCOND`` times the largest are
#: not fixed by a sensor's points (rotation columns in mrad).
RCOND = 1e-2
#: Parameter names of a sensor's motion (translation mm, rotation vector deg).
MOTION = ("tx", "ty", "tz", "rx", "ry", "rz")


def _skew(v: FloatArray) -> FloatArray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _seat_jacobian(q: FloatArray) -> FloatArray:
    """(3n, 7): translation, rotation (rad), scale, at offsets ``q`` (n, 3)."""
    rows = [np.hstack([np.eye(3), -_skew(qi), qi[:, None]]) for qi in q]
    return np.vstack(rows)


def _check_shapes(reference_mm: FloatArray, loads_mm: FloatArray, flexible: FloatArray) -> None:
    n = len(reference_mm)
    if reference_mm.shape != (n, 3) or not np.all(np.isfinite(reference_mm)):
        raise InputError("the reference is (n, 3) finite numbers, mm", "reference_mm")
    if loads_mm.ndim != 3 or loads_mm.shape[1:] != (n, 3) or not len(loads_mm):
        raise InputError("each load is the master's n points (n, 3), mm", "loads_mm")
    if not np.all(np.isfinite(loads_mm)):
        raise InputError("a load has a point that is not finite", "loads_mm")
    if flexible.shape != (n,):
        raise InputError("flexible is one flag per point", "flexible")


@dataclass(frozen=True)
class Seating:
    """One load's seating against the reference: the similarity ``q = s R p + t`` that
    takes the reference's flexible points onto the load's (Umeyama's closed form), reported
    as its displacement at the flexible points' centroid, its turn and its scale."""

    R: FloatArray
    scale: float
    t: FloatArray
    centre_mm: FloatArray
    residual_rms_mm: float

    @property
    def translation_mm(self) -> FloatArray:
        return self.scale * self.R @ self.centre_mm + self.t - self.centre_mm

    def back(self, measured_mm: FloatArray) -> FloatArray:
        """Measured points (n, 3) brought back onto the reference's seating."""
        return ((np.asarray(measured_mm) - self.t) @ self.R) / self.scale

    def as_json(self) -> dict[str, Any]:
        return {
            "translation_mm": [float(v) for v in self.translation_mm],
            "rotation_deg": [float(v) for v in np.degrees(rotvec_from_rotation(self.R))],
            "scale_ppm": float((self.scale - 1.0) * 1e6),
            "flexible_residual_rms_mm": float(self.residual_rms_mm),
        }


def fit_seating(
    reference_mm: FloatArray, measured_mm: FloatArray, flexible: FloatArray
) -> tuple[Seating, FloatArray]:
    """The load's seating from its flexible points (least squares: a similarity, so the
    part's thermal growth is in it) and every point's deviation from the seated reference,
    base frame (n, 3).

    Raises
    ------
    InputError
        Fewer than three flexible points, or ones on a line (``flexible``): they do not fix
        the seating.
    """
    ref = np.asarray(reference_mm, dtype=float)
    measured = np.asarray(measured_mm, dtype=float)
    mask = np.asarray(flexible, dtype=bool)
    centre = ref[mask].mean(axis=0) if mask.any() else np.zeros(3)
    J = _seat_jacobian(ref[mask] - centre)
    # scaled: rotation in mrad and scale in 1000 ppm (a column's displacement per unit at
    # a point 1 m away: 1 mm), so the cut compares like with like
    S: FloatArray = (
        np.linalg.svd(J * np.array([1.0] * 3 + [1e-3] * 4), compute_uv=False)
        if len(J)
        else np.empty(0)
    )
    if mask.sum() < 3 or len(S) < 7 or S[-1] < RCOND * S[0]:
        raise InputError(
            "the master's flexible points do not fix its seating (a turn and a scale): at "
            "least three points, not on a line, spread over the part",
            "flexible",
        )
    P, Q = ref[mask], measured[mask]
    mq = Q.mean(axis=0)
    X, Y = P - centre, Q - mq
    U, sv, Vt = np.linalg.svd(Y.T @ X)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    R = U @ D @ Vt
    scale = float(np.trace(np.diag(sv) @ D) / np.sum(X**2))
    t = mq - scale * R @ centre
    fitted = P @ (scale * R).T + t
    rms = float(np.sqrt(np.mean(np.sum((Q - fitted) ** 2, axis=1))))
    seat = Seating(R, scale, t, centre, rms)
    # a sensor moves in the base frame: what the seated reference does not explain
    return seat, measured - (ref @ (scale * R).T + t)


def reference_from_loads(loads_mm: FloatArray, flexible: FloatArray) -> FloatArray:
    """The master's reference (n, 3): the mean of its loads, each first brought onto the
    first load's seating (:func:`fit_seating` on the flexible points)."""
    loads = np.asarray(loads_mm, dtype=float)
    mask = np.asarray(flexible, dtype=bool)
    _check_shapes(loads[0], loads, mask)
    first = loads[0]
    aligned = [first]
    for load in loads[1:]:
        seat, _ = fit_seating(first, load, mask)
        aligned.append(seat.back(load))
    return np.mean(aligned, axis=0)


@dataclass(frozen=True)
class SensorShift:
    """One stationary sensor's motion since the reference (base frame).

    Attributes
    ----------
    sensor : str
    points : tuple of str
    centre_mm : ndarray (3,)
        Its points' centroid (the reference's), the motion's centre.
    translation_mm, rotation_deg : ndarray (3,)
        The motion (rotation vector); zero along the directions its points do not fix.
    fixed, dropped : tuple of str
        The directions (:data:`MOTION`) its points fix and those they leave (a dropped
        direction is named by its largest parameter).
    shift_mm : float
        The largest displacement of one of its points by the motion.
    residual_rms_mm : float
        What the motion leaves at its points (0 when they fix no more than it).
    load_scatter_mm : float or None
        RMS over its points and axes of the loads' spread about their mean (two loads or
        more): the check's own repeatability at this sensor.
    verdict : str
        ``"out"`` when ``shift_mm`` exceeds the limit.
    plausible : bool
    reason : str
        Why the update is not plausible (empty when it is).
    T_correction : ndarray (4, 4)
        ``M^-1``: the sensor's new ``T_base_sensor`` is ``T_correction @ T_base_sensor``.
    """

    sensor: str
    points: tuple[str, ...]
    centre_mm: FloatArray
    translation_mm: FloatArray
    rotation_deg: FloatArray
    fixed: tuple[str, ...]
    dropped: tuple[str, ...]
    shift_mm: float
    residual_rms_mm: float
    load_scatter_mm: float | None
    verdict: str
    plausible: bool
    reason: str
    T_correction: FloatArray

    def as_json(self) -> dict[str, Any]:
        return {
            "sensor": self.sensor,
            "points": list(self.points),
            "centre_mm": [float(v) for v in self.centre_mm],
            "translation_mm": [float(v) for v in self.translation_mm],
            "rotation_deg": [float(v) for v in self.rotation_deg],
            "fixed": list(self.fixed),
            "dropped": list(self.dropped),
            "shift_mm": float(self.shift_mm),
            "residual_rms_mm": float(self.residual_rms_mm),
            "load_scatter_mm": None
            if self.load_scatter_mm is None
            else float(self.load_scatter_mm),
            "verdict": self.verdict,
            "plausible": self.plausible,
            "reason": self.reason,
            "T_correction": as_nested_list(self.T_correction),
        }


@dataclass(frozen=True)
class MasterCheck:
    """A master-part check: the seating of each load, every stationary sensor's motion,
    the verdict against the limit and whether the update is plausible."""

    limit_mm: float
    seatings: tuple[Seating, ...]
    deviations_mm: FloatArray
    sensors: tuple[SensorShift, ...]
    verdict: str
    plausible: bool
    reason: str

    @property
    def flexible_residual_rms_mm(self) -> float:
        return float(max(s.residual_rms_mm for s in self.seatings))

    def as_json(self) -> dict[str, Any]:
        return {
            "limit_mm": self.limit_mm,
            "verdict": self.verdict,
            "plausible": self.plausible,
            "reason": self.reason,
            "flexible_residual_rms_mm": self.flexible_residual_rms_mm,
            "seatings": [s.as_json() for s in self.seatings],
            "deviations_mm": [[round(float(v), 5) for v in row] for row in self.deviations_mm],
            "sensors": [s.as_json() for s in self.sensors],
        }


def _sensor_motion(
    q: FloatArray, r: FloatArray
) -> tuple[FloatArray, tuple[str, ...], tuple[str, ...], float]:
    """Least-squares rigid motion (tx..tz mm, rx..rz rad) of residuals ``r`` (m, 3) at
    offsets ``q`` (m, 3), in the directions the points fix; the fixed and dropped names and
    the RMS left."""
    J = np.vstack([np.hstack([np.eye(3), -_skew(qi) * 1e-3]) for qi in q])  # rotation: mrad
    U, S, Vt = np.linalg.svd(J, full_matrices=True)
    keep = S / S.max() > RCOND
    rank = int(keep.sum())
    x_scaled = Vt[:rank].T @ ((U[:, :rank].T @ r.reshape(-1)) / S[:rank])
    # a parameter is fixed when it lies (almost) wholly in the kept row space
    names_fixed = [MOTION[k] for k in range(6) if float(np.sum(Vt[:rank, k] ** 2)) > 1.0 - 1e-6]
    null = Vt[rank:]
    names_dropped = [MOTION[k] for k in range(6) if MOTION[k] not in names_fixed]
    if 0 < len(null) < len(names_dropped):
        # combinations dropped (two points: the turn about their line): name each one
        names_dropped = []
        for v in null:
            part = "rotation" if np.sum(v[3:] ** 2) > 0.5 else "translation"
            axis = v[3:] if part == "rotation" else v[:3]
            axis = axis / np.linalg.norm(axis) * np.sign(axis[np.argmax(np.abs(axis))])
            names_dropped.append(f"{part} about [{', '.join(f'{a:.3f}' for a in axis)}]")
    left = r.reshape(-1) - J @ x_scaled
    x = x_scaled.copy()
    x[3:] *= 1e-3
    rms = float(np.sqrt(np.mean(left.reshape(-1, 3) ** 2 * 3))) if len(q) else 0.0
    return x, tuple(names_fixed), tuple(names_dropped), rms


def solve_master_check(
    reference_mm: FloatArray,
    loads_mm: FloatArray,
    points: Sequence[str],
    sensor_of: Sequence[str],
    flexible: FloatArray,
    limit_mm: float,
    *,
    shift_bound_mm: float,
    rotation_bound_deg: float,
    fit_limit_mm: float,
) -> MasterCheck:
    """Estimate every stationary sensor's motion from the master's loads (module docstring).

    Parameters
    ----------
    reference_mm : ndarray (n, 3)
        The master's reference, base frame (:func:`reference_from_loads`).
    loads_mm : ndarray (L, n, 3)
        This check's loads of the master, base frame, through the calibrations in force.
    points, sensor_of : sequence of str, length n
        Each point's name and its sensor's.
    flexible : ndarray (n,) of bool
        The points the flexible (robot-carried) sensor measures: they fix the seating.
    limit_mm : float
        A sensor is out when its motion moves one of its points more than this.
    shift_bound_mm, rotation_bound_deg : float
        A sensor's plausible motion: at most this displacement of a point and this turn.
    fit_limit_mm : float
        The flexible points' RMS after the seating, at most (else nothing is plausible).

    Raises
    ------
    InputError
        Shapes (``reference_mm``, ``loads_mm``, ``flexible``, ``points``), a limit or bound
        not positive (its name), flexible points that do not fix the seating.
    """
    ref = np.asarray(reference_mm, dtype=float)
    loads = np.asarray(loads_mm, dtype=float)
    mask = np.asarray(flexible, dtype=bool)
    _check_shapes(ref, loads, mask)
    if len(points) != len(ref) or len(sensor_of) != len(ref):
        raise InputError("one name and one sensor per point", "points")
    for name, value in (
        ("limit_mm", limit_mm),
        ("shift_bound_mm", shift_bound_mm),
        ("rotation_bound_deg", rotation_bound_deg),
        ("fit_limit_mm", fit_limit_mm),
    ):
        if not np.isfinite(value) or value <= 0:
            raise InputError(f"{name} must be a positive number", name)
    seatings, residuals = [], []
    for load in loads:
        seat, d = fit_seating(ref, load, mask)
        seatings.append(seat)
        residuals.append(d)
    r = np.stack(residuals)  # (L, n, 3)
    mean = r.mean(axis=0)
    reasons = []
    worst_fit = max(s.residual_rms_mm for s in seatings)
    if worst_fit > fit_limit_mm:
        reasons.append(
            f"the master's flexible points leave {worst_fit:.3f} mm RMS after its seating, over "
            f"{fit_limit_mm:g} mm: not the master, a bad load or the robot's drift"
        )
    worst_seat = max(float(np.linalg.norm(s.translation_mm)) for s in seatings)
    if worst_seat > SEAT_BOUND_MM:
        reasons.append(f"the master sits {worst_seat:.2f} mm from its reference seating, over "
                       f"{SEAT_BOUND_MM:g} mm: not seated")  # fmt: skip
    seated = not reasons
    shifts = []
    names = list(points)
    for sensor in dict.fromkeys(s for s, f in zip(sensor_of, mask, strict=True) if not f):
        idx = [i for i, s in enumerate(sensor_of) if s == sensor and not mask[i]]
        centre = ref[idx].mean(axis=0)
        q = ref[idx] - centre
        x, fixed, dropped, rms = _sensor_motion(q, mean[idx])
        t, w = x[:3], x[3:]
        moved = t[None, :] + np.cross(w[None, :], q)
        shift = float(np.max(np.linalg.norm(moved, axis=1)))
        turn = float(np.degrees(np.linalg.norm(w)))
        scatter = (
            float(np.sqrt(np.mean((r[:, idx] - mean[idx]) ** 2 * len(loads) / (len(loads) - 1))))
            if len(loads) > 1
            else None
        )
        why = []
        if shift > shift_bound_mm:
            why.append(f"{sensor} moved {shift:.3f} mm at its points, over the "
                       f"{shift_bound_mm:g} mm a warm shop explains: knocked?")  # fmt: skip
        if turn > rotation_bound_deg:
            why.append(f"{sensor} turned {turn:.3f} deg, over {rotation_bound_deg:g} deg")
        M = transform_from_rt(
            rotation_from_rotvec(w), centre + t - rotation_from_rotvec(w) @ centre
        )
        shifts.append(
            SensorShift(
                sensor=sensor,
                points=tuple(names[i] for i in idx),
                centre_mm=centre,
                translation_mm=t,
                rotation_deg=np.degrees(w),
                fixed=fixed,
                dropped=dropped,
                shift_mm=shift,
                residual_rms_mm=rms,
                load_scatter_mm=scatter,
                verdict="out" if shift > limit_mm else "ok",
                plausible=seated and not why,
                reason="; ".join(why),
                T_correction=invert(M),
            )
        )
    reasons += [s.reason for s in shifts if s.reason]
    return MasterCheck(
        limit_mm=float(limit_mm),
        seatings=tuple(seatings),
        deviations_mm=mean,
        sensors=tuple(shifts),
        verdict="out" if any(s.verdict == "out" for s in shifts) else "ok",
        plausible=not reasons,
        reason="; ".join(reasons),
    )


__all__ = [
    "MOTION",
    "MasterCheck",
    "Seating",
    "SensorShift",
    "fit_seating",
    "reference_from_loads",
    "solve_master_check",
]
