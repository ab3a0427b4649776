"""The paper cell's taught poses do what they are taught for (backend/sim/design.py)."""

from __future__ import annotations

import numpy as np

from backend.engine.frames import invert, transform_from_xyzabc
from backend.sim.design import KR16_2, Planner, laser_plane, target_holes
from backend.station.config import load_station

STATION = load_station()
T_BASE_WORK = transform_from_xyzabc(STATION.panel.design_T_base_work_xyzabc)
PLANNER = Planner(KR16_2)


def test_every_flexible_point_is_at_the_stand_off_of_a_reachable_pose() -> None:
    T_flange_flex = STATION.flexible_sensor.design_pose()
    for point in STATION.points:
        if point.taught_pose_xyzabc is None:
            continue
        T_base_flange = transform_from_xyzabc(point.taught_pose_xyzabc)
        assert PLANNER.reachable(T_base_flange, 0.0), point.name
        p_base = T_BASE_WORK[:3, :3] @ point.nominal_work_mm + T_BASE_WORK[:3, 3]
        T_sensor_base = invert(T_base_flange @ T_flange_flex)
        p_sensor = T_sensor_base[:3, :3] @ p_base + T_sensor_base[:3, 3]
        np.testing.assert_allclose(p_sensor, [0.0, 0.0, 250.0], atol=0.05)


def test_calibration_poses_show_the_target_to_both_sensors() -> None:
    T_flex_front = transform_from_xyzabc(STATION.target.design_T_flex_front_xyzabc)
    T_front_back = STATION.target.T_front_back_array()
    T_flange_flex = STATION.flexible_sensor.design_pose()
    for sensor in STATION.stationary_sensors:
        T_base_back = sensor.calibration_pose() @ T_flange_flex @ T_flex_front @ T_front_back
        T_sensor_back = invert(sensor.design_pose()) @ T_base_back
        # The back face's centre at the stationary sensor's stand-off, facing it.
        np.testing.assert_allclose(T_sensor_back[:3, 3], [0.0, 0.0, 250.0], atol=0.1)
        assert T_sensor_back[2, 2] < -0.99


def test_laser_plane_and_target() -> None:
    plane = laser_plane()
    normal = np.asarray(plane["normal"])
    assert abs(normal @ [0.0, 0.0, 250.0] - plane["d_mm"]) < 1e-9
    assert abs(normal @ [0.0, -100.0, 0.0] - plane["d_mm"]) < 1e-9
    front, back, T_front_back = target_holes()
    p_front = T_front_back[:3, :3] @ np.column_stack([np.array(back)[:, :2], np.zeros(35)]).T
    p_front = p_front.T + T_front_back[:3, 3]
    np.testing.assert_allclose(p_front[:, :2], np.array(front)[:, :2], atol=1e-6)
    np.testing.assert_allclose(p_front[:, 2], -8.0, atol=1e-9)
    assert sum(h[2] > 6.0 for h in front) == 1
