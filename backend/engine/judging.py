"""Judging one product: its raw readings to feature points in the work frame, OK or NOK.

The steps, each the paper's (Liu et al., Sensors 2017) and each an engine module's:

1. Flange poses. A flexible reading comes with the flange pose the robot reported. With a
   robot calibration in force for its sensor, the flange is where the calibrated chain
   puts it: :meth:`~backend.engine.robot_calibration.RobotCalibration.T_base_flange_at`
   (the reading's joints if given, else the nominal inverse kinematics of the pose).
   Without one, the reported pose as it is.
2. Unification in the base frame (Eq. 1-2, :mod:`backend.engine.unification`):
   ``T_base_flange T_flange_sensor p`` for a flexible reading, ``T_base_sensor p`` for a
   stationary one.
3. The workpiece frame by the 3-2-1 rule (section 2.2, Eq. 3-5,
   :func:`backend.engine.workpiece.solve_321`) from the locating points A, B, C.
4. Every point in the work frame, ``T_work_base p_base``.
5. Compensation (Eq. 25, :func:`backend.engine.compensation.compensate`): the point plus
   its CMM offset (Eq. 24).
6. Tolerance judgement: the deviation from nominal within +/- the tolerance on every axis
   (OK), the product OK when every point is.

Numbers in, numbers out: no store, no request. The service that calls it names the
readings in its errors (:class:`ReadingError`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.engine.compensation import compensate
from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, transform_points
from backend.engine.robot_calibration import RobotCalibration
from backend.engine.unification import base_from_flexible, base_from_stationary
from backend.engine.workpiece import solve_321

#: The 3-2-1 solve used for products. ``"so3"`` (Newton on SO(3) x R^3) finds the same
#: root of the six Eq. 3 conditions as the paper's Eq. 5 penalty (``"penalty"``;
#: agreement to 1e-9 mm is tested) in fewer steps (docs/api.md has the timing).
WORKPIECE_METHOD = "so3"


class ReadingError(InputError):
    """A reading the judgement cannot use.

    ``point`` is the index of the point whose reading is at fault and ``part`` the part
    of it (``"T_base_flange"`` or ``"joints_deg"``); ``point`` is ``None`` when the
    readings as a whole fail (the locating points give no workpiece frame).
    """

    def __init__(self, message: str, field: str, point: int | None, part: str = "") -> None:
        super().__init__(message, field)
        self.point = point
        self.part = part


@dataclass(frozen=True)
class ProductJudgement:
    """One product judged.

    Attributes
    ----------
    base_mm, work_mm, compensated_mm, deviation_mm : ndarray, shape (n, 3)
        Per point: unified in the base frame (Eq. 1-2), in the work frame, compensated
        (Eq. 25), and compensated minus nominal; mm.
    point_ok : ndarray of bool, shape (n,)
        Every axis of the deviation within +/- its tolerance.
    ok : bool
        Every point OK.
    T_work_base : ndarray, shape (4, 4)
        The 3-2-1 frame (base into work), mm.
    rps_residuals_mm : dict of str to ndarray, shape (3,)
        Per locating point, ``T_work_base p_base - nominal`` (:class:`WorkpieceResult`).
    """

    base_mm: FloatArray
    work_mm: FloatArray
    compensated_mm: FloatArray
    deviation_mm: FloatArray
    point_ok: NDArray[np.bool_]
    ok: bool
    T_work_base: FloatArray
    rps_residuals_mm: dict[str, FloatArray]


def judge_product(
    p_sensor_mm: FloatArray,
    T_sensor: FloatArray,
    flexible: Sequence[int],
    T_base_flange: FloatArray,
    nominal_work_mm: FloatArray,
    tolerance_mm: FloatArray,
    datum: Mapping[str, int],
    offsets_mm: FloatArray | None = None,
    robots: Sequence[RobotCalibration | None] | None = None,
    joints_deg: Sequence[Sequence[float] | None] | None = None,
    method: str = WORKPIECE_METHOD,
) -> ProductJudgement:
    """Judge one product's n points (steps 1-6 of the module docstring).

    Parameters
    ----------
    p_sensor_mm : ndarray, shape (n, 3)
        Each point's reading in its sensor's frame, mm.
    T_sensor : ndarray, shape (n, 4, 4)
        Each point's sensor calibration: ``T_flange_sensor`` for a flexible point,
        ``T_base_sensor`` for a stationary one.
    flexible : sequence of int, length m
        The indices of the flexible points, ascending.
    T_base_flange : ndarray, shape (m, 4, 4)
        The flange pose the robot reported at each flexible reading (a rigid transform).
    nominal_work_mm, tolerance_mm : ndarray, shape (n, 3)
        Each point's nominal (work frame) and +/- tolerance per axis, mm.
    datum : mapping of str to int
        The locating points: RPS role (``"A"``, ``"B"``, ``"C"``) to point index.
    offsets_mm : ndarray, shape (n, 3), optional
        The CMM offsets (Eq. 24) added in compensation; none: zeros.
    robots : sequence of RobotCalibration or None, length m, optional
        Per flexible point, the robot calibration in force for its sensor (the same
        object for the readings of one sensor), or ``None``: the reported pose is used.
    joints_deg : sequence of (6,) or None, length m, optional
        Per flexible point, the joints the robot reported with the pose.
    method : {"so3", "penalty"}
        The 3-2-1 solve (:func:`~backend.engine.workpiece.solve_321`).

    Raises
    ------
    ReadingError
        A robot calibration gives no flange pose for a reading (``point``, ``part``); the
        locating points give no workpiece frame (``point`` ``None``).
    InputError
        A robot calibration refuses the poses as a whole; bad offsets.
    """
    p = np.asarray(p_sensor_mm, dtype=float)
    n = len(p)
    flange = _flange_poses(np.asarray(T_base_flange, dtype=float), flexible, robots, joints_deg)
    base = np.empty((n, 3))
    stationary = np.ones(n, dtype=bool)
    if len(flexible):
        stationary[flexible] = False
        base[flexible] = base_from_flexible(flange, T_sensor[flexible], p[flexible])
    base[stationary] = base_from_stationary(T_sensor[stationary], p[stationary])
    nominal = np.asarray(nominal_work_mm, dtype=float)
    try:
        frame = solve_321(
            {role: nominal[k] for role, k in datum.items()},
            {role: base[k] for role, k in datum.items()},
            method=method,
        )
    except InputError as exc:
        raise ReadingError(
            f"the locating points give no workpiece frame: {exc.message}", "p_sensor_mm", None
        ) from exc
    work = transform_points(frame.T_work_base, base)
    compensated = compensate(work, np.zeros((n, 3)) if offsets_mm is None else offsets_mm)
    deviation = compensated - nominal
    point_ok = np.all(np.abs(deviation) <= tolerance_mm, axis=1)
    return ProductJudgement(
        base_mm=base,
        work_mm=work,
        compensated_mm=compensated,
        deviation_mm=deviation,
        point_ok=point_ok,
        ok=bool(point_ok.all()),
        T_work_base=frame.T_work_base,
        rps_residuals_mm=frame.residuals_mm,
    )


def _flange_poses(
    T_reported: FloatArray,
    flexible: Sequence[int],
    robots: Sequence[RobotCalibration | None] | None,
    joints_deg: Sequence[Sequence[float] | None] | None,
) -> FloatArray:
    """Step 1: the flange poses (m, 4, 4), through each sensor's robot calibration (one
    batch per calibration) where one is in force."""
    if robots is None:
        return T_reported
    joints: Sequence[Sequence[float] | None] = joints_deg or [None] * len(T_reported)
    out = T_reported
    for robot in {id(r): r for r in robots if r is not None}.values():
        mine = [j for j, r in enumerate(robots) if r is robot]
        if out is T_reported:
            out = T_reported.copy()
        try:
            out[mine] = robot.T_base_flange_at(T_reported[mine], [joints[j] for j in mine])
        except InputError:
            # Name the reading: redo them one at a time.
            for j in mine:
                try:
                    robot.T_base_flange_at(T_reported[j : j + 1], [joints[j]])
                except InputError as exc:
                    part = "joints_deg" if joints[j] is not None else "T_base_flange"
                    raise ReadingError(
                        f"the robot calibration gives no flange pose: {exc.message}",
                        f"{part}[{j}]",
                        flexible[j],
                        part,
                    ) from exc
            raise
    return out
