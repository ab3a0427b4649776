"""Unification of sensor readings into the base and work frames (the paper's Eq. 1-2).

A point measured by the flexible sensor maps through the robot (Eq. 1),
``P_w1 = T_work_base T_base_flange T_flange_sensor P_f``; one measured by a stationary
sensor through that sensor's global calibration (Eq. 2), ``P_w2 = T_work_base
T_base_sensor P_s``. Points are arrays whose last axis is (x, y, z), mm; the transforms
are one (4, 4) for all of them, or one per point, (N, 4, 4) with points (N, 3) (a
product's readings, each through its own flange pose).
"""

from __future__ import annotations

import numpy as np

from backend.engine.frames import FloatArray, transform_points


def _apply(T_a_b: FloatArray, p_b: FloatArray) -> FloatArray:
    """``p_a = T_a_b p_b`` for one transform (4, 4), or per point for (N, 4, 4) and (N, 3)."""
    if T_a_b.ndim == 2:
        return transform_points(T_a_b, p_b)
    return np.einsum("nij,nj->ni", T_a_b[:, :3, :3], p_b) + T_a_b[:, :3, 3]


def base_from_flexible(
    T_base_flange: FloatArray, T_flange_sensor: FloatArray, p_sensor: FloatArray
) -> FloatArray:
    """Flexible-sensor points (..., 3) in the base frame: ``T_base_flange T_flange_sensor p``."""
    return _apply(T_base_flange @ T_flange_sensor, p_sensor)


def base_from_stationary(T_base_sensor: FloatArray, p_sensor: FloatArray) -> FloatArray:
    """Stationary-sensor points (..., 3) in the base frame: ``T_base_sensor p``."""
    return _apply(T_base_sensor, p_sensor)


def work_from_flexible(
    T_work_base: FloatArray,
    T_base_flange: FloatArray,
    T_flange_sensor: FloatArray,
    p_sensor: FloatArray,
) -> FloatArray:
    """Eq. 1: flexible-sensor points (..., 3) in the work frame."""
    return _apply(T_work_base @ T_base_flange @ T_flange_sensor, p_sensor)


def work_from_stationary(
    T_work_base: FloatArray, T_base_sensor: FloatArray, p_sensor: FloatArray
) -> FloatArray:
    """Eq. 2: stationary-sensor points (..., 3) in the work frame."""
    return _apply(T_work_base @ T_base_sensor, p_sensor)
