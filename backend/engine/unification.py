"""Unification of sensor readings into the base and work frames (the paper's Eq. 1-2).

A point measured by the flexible sensor maps through the robot (Eq. 1),
``P_w1 = T_work_base T_base_flange T_flange_sensor P_f``; one measured by a stationary
sensor through that sensor's global calibration (Eq. 2), ``P_w2 = T_work_base
T_base_sensor P_s``. Points are arrays whose last axis is (x, y, z), mm.
"""

from __future__ import annotations

from backend.engine.frames import FloatArray, transform_points


def base_from_flexible(
    T_base_flange: FloatArray, T_flange_sensor: FloatArray, p_sensor: FloatArray
) -> FloatArray:
    """Flexible-sensor points (..., 3) in the base frame: ``T_base_flange T_flange_sensor p``."""
    return transform_points(T_base_flange @ T_flange_sensor, p_sensor)


def base_from_stationary(T_base_sensor: FloatArray, p_sensor: FloatArray) -> FloatArray:
    """Stationary-sensor points (..., 3) in the base frame: ``T_base_sensor p``."""
    return transform_points(T_base_sensor, p_sensor)


def work_from_flexible(
    T_work_base: FloatArray,
    T_base_flange: FloatArray,
    T_flange_sensor: FloatArray,
    p_sensor: FloatArray,
) -> FloatArray:
    """Eq. 1: flexible-sensor points (..., 3) in the work frame."""
    return transform_points(T_work_base @ T_base_flange @ T_flange_sensor, p_sensor)


def work_from_stationary(
    T_work_base: FloatArray, T_base_sensor: FloatArray, p_sensor: FloatArray
) -> FloatArray:
    """Eq. 2: stationary-sensor points (..., 3) in the work frame."""
    return transform_points(T_work_base @ T_base_sensor, p_sensor)
