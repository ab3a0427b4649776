"""Drift checks over a simulated month (issue 15) on the simulated cell.

Per cell seed: the 60-scan robot calibration on day 0 (``backend.sim.study.calibrate_robot``
from the design hand-eye), then one drift check a day on days 0-30: the shop set to the
day (``SimDriver.set_day``: the robot warm, the sensors drifted), the 10-scan plan of
:func:`plan_drift_check` scanned from home and back (:func:`capture_robot_scans`), solved
(:func:`solve_drift_check`, limit 0.05 mm, the bounds cumulative since the day-0 model) and
its update applied when the check is out and plausible. Reported: the robot time of a check
(the simulator's motion time model), the solve time (median), the checks out and applied,
and the error of the working point (the stand-off) over 200 random work poses against the
warm truth (base frame registered, the sensor's reading drift included), for the day-0 model
alone ("identified only") and the model in force after the day's check ("watched").

Targets (issue 15): a check under 60 s of robot time, its solve under 1 s.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from backend.engine.drift_check import plan_drift_check, solve_drift_check
from backend.engine.robot_calibration import RobotCalibration, random_work_joints
from backend.sim.driver import SimDriver
from backend.sim.robot import _registered
from backend.sim.study import calibrate_robot
from backend.station.captures import capture_robot_scans

SEEDS = (0, 1, 2)
DAYS = 31
LIMIT_MM = 0.05


def _point_error(
    driver: SimDriver, model: RobotCalibration, Q: np.ndarray, delta_k: float
) -> float:
    """Median working-point error (mm) of ``model`` against the warm truth at ``Q``."""
    cell = driver.cell
    flex = cell.station.flexible_sensor
    x = np.array([0.0, 0.0, flex.standoff_mm])
    reading = x + delta_k * cell.sensors[flex.name].thermal_drift_mm_per_k
    T_true = cell.robot._true.flange_poses(Q) @ cell.truth.T_flange_flex
    T_model = model.flange_poses_from_joints(Q) @ model.T_flange_sensor
    p_true = T_true[:, :3, :3] @ x + T_true[:, :3, 3]
    p_model = T_model[:, :3, :3] @ reading + T_model[:, :3, 3]
    return float(np.median(np.linalg.norm(_registered(p_true, p_model) - p_true, axis=1)))


def month(seed: int) -> dict[str, float]:
    driver = SimDriver(seed=seed)
    station = driver.station
    flex = station.flexible_sensor
    home = np.asarray(station.robot.home_deg, dtype=float)
    identified, _ = calibrate_robot(station, driver, flex.design_pose(), 60, seed)
    started = time.perf_counter()
    plan = plan_drift_check(
        identified,
        {s.name: s.radius_mm for s in station.spheres},
        flex.laser_plane.as_tuple(),
        flex.standoff_mm,
        start_deg=home,
    )
    plan_s = time.perf_counter() - started
    Q = random_work_joints(identified.nominal, 200, seed + 7)
    model = identified
    robot_s, solve_s, before, after, out, applied = [], [], [], [], 0, 0
    for day in range(DAYS):
        delta_k = driver.set_day(float(day))
        t0 = driver.robot_time_s
        driver.move_to_joints(home)
        scans = capture_robot_scans(driver, plan)
        driver.move_to_joints(home)
        robot_s.append(driver.robot_time_s - t0)
        started = time.perf_counter()
        check = solve_drift_check(model, scans, LIMIT_MM, reference=identified)
        solve_s.append(time.perf_counter() - started)
        before.append(_point_error(driver, identified, Q, delta_k))
        if check.verdict == "out":
            out += 1
            if check.plausible:
                applied += 1
                model = check.updated
        after.append(_point_error(driver, model, Q, delta_k))
    return {
        "condition": plan.conditioning.condition_number,
        "plan_s": plan_s,
        "robot_min": min(robot_s),
        "robot_max": max(robot_s),
        "solve": statistics.median(solve_s),
        "out": out,
        "applied": applied,
        "id_median": statistics.median(before),
        "id_max": max(before),
        "watch_median": statistics.median(after),
        "watch_max": max(after),
    }


def main() -> None:
    print(
        "| seed | plan cond. | plan s | robot time s | solve s (median) | out / applied of 31 "
        "| working point, identified only: median / worst day | watched: median / worst day |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for seed in SEEDS:
        r = month(seed)
        print(
            f"| {seed} | {r['condition']:.0f} | {r['plan_s']:.2f} | {r['robot_min']:.1f}-"
            f"{r['robot_max']:.1f} | {r['solve']:.3f} | {r['out']:.0f} / {r['applied']:.0f} | "
            f"{r['id_median']:.3f} / {r['id_max']:.3f} | {r['watch_median']:.3f} / "
            f"{r['watch_max']:.3f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
