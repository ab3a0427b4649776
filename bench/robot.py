"""Robot calibration from sphere scans (issue 9) on the simulated cell.

Per cell seed (each its own robot: geometric errors, joint noise, compliance under gravity):

1. the paper's flow gives the starting hand-eye (10 scans of sphere 1, ``solve_flexible``);
2. :func:`plan_scans` plans 60 scans of both spheres (its predicted accuracy is printed);
3. the scans are taken on the cell (:func:`capture_robot_scans`) and identified
   (:func:`identify_robot`, certified sphere distance), timed as the median of 3 repeats;
   the geometric model alone (``compliance=False``) is identified beside it as a baseline;
4. over 200 random reachable work poses (``random_work_joints``: joints inside the limits,
   flange in the working region), the position error against the true arm of the flange
   (in the hand-eye's gauge: flange and hand-eye are only determined together) and of the
   sensor's working point (its stand-off), after the best rigid registration of the base
   frame, for the nominal model with the paper flow's hand-eye ("before") and the
   identified ones ("after").

Targets (issue 9): identification of 60 scans under 10 s; flange position error over random
poses below 0.2 mm median.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from backend.engine.handeye import solve_flexible
from backend.engine.kinematics import chain_from_config
from backend.engine.robot_calibration import identify_robot, random_work_joints
from backend.engine.robot_scan_plan import plan_scans
from backend.sim.cell import CellTruth
from backend.sim.driver import SimDriver
from backend.sim.robot import KinematicModel, robot_accuracy
from backend.sim.study import sphere_centres
from backend.station.captures import capture_robot_scans, capture_sphere_scans
from backend.station.config import load_station

SEEDS = (0, 1, 2, 3, 4)
N_SCANS = 60
N_POSES = 200
REPEATS = 3
TARGET_SECONDS = 10.0
TARGET_FLANGE_MM = 0.2


def _stats(values: np.ndarray) -> tuple[float, float]:
    return float(np.median(values)), float(np.percentile(values, 95))


def _accuracy(
    truth: CellTruth, T: np.ndarray, X: np.ndarray, Q: np.ndarray, standoff_mm: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """(flange, working point) errors as (median, p95), mm."""
    a = robot_accuracy(truth.robot, truth.T_flange_flex, T, X, Q, standoff_mm)
    return _stats(a.flange_mm), _stats(a.point_mm)


def main() -> None:
    station = load_station()
    nominal = chain_from_config(station.robot)
    model = KinematicModel.from_config(station.robot)
    flex = station.flexible_sensor
    pair = (station.spheres[0].name, station.spheres[1].name)
    spheres = [(s.name, np.asarray(s.centre_base_mm), s.radius_mm) for s in station.spheres[:2]]
    rows = []
    times: list[float] = []
    rigid_times: list[float] = []
    after_flange: list[float] = []
    print(
        f"{N_SCANS} planned scans per seed, {N_POSES} random work poses, errors in mm after "
        "base registration (median / p95); time = median of "
        f"{REPEATS} identifications"
    )
    header = (
        f"{'seed':>4} {'cond':>6} {'pred':>6} {'used':>4} {'rms':>6} {'t id s':>7} "
        f"{'t geo s':>7} | {'flange before':>14} {'geo only':>13} {'after':>13} | "
        f"{'point before':>13} {'geo only':>13} {'after':>13}"
    )
    print(header)
    for seed in SEEDS:
        driver = SimDriver(station, seed)
        paper_scans = capture_sphere_scans(driver)
        he = solve_flexible(
            np.stack([s.T_base_flange for s in paper_scans]),
            sphere_centres(station, paper_scans),
            [s.motion for s in paper_scans],
        )
        X0 = he.T_flange_sensor
        plan = plan_scans(
            nominal, X0, spheres, flex.laser_plane.as_tuple(), flex.standoff_mm, N_SCANS, seed
        )
        scans = capture_robot_scans(driver, plan)
        distance = driver.cell.certified_sphere_distance_mm(*pair)
        seconds = []
        for _ in range(REPEATS):
            start = time.perf_counter()
            cal = identify_robot(nominal, scans, X0, distance, sphere_pair=pair)
            seconds.append(time.perf_counter() - start)
        start = time.perf_counter()
        rigid = identify_robot(nominal, scans, X0, distance, sphere_pair=pair, compliance=False)
        rigid_times.append(time.perf_counter() - start)
        times.append(statistics.median(seconds))
        truth = driver.cell.truth
        Q = random_work_joints(nominal, N_POSES, seed + 500)

        before = _accuracy(truth, model.flange_poses(Q), X0, Q, flex.standoff_mm)
        geo = _accuracy(
            truth, rigid.flange_poses_from_joints(Q), rigid.T_flange_sensor, Q, flex.standoff_mm
        )
        after = _accuracy(
            truth, cal.flange_poses_from_joints(Q), cal.T_flange_sensor, Q, flex.standoff_mm
        )
        after_flange.append(after[0][0])
        rows.append((before, geo, after))

        def pair_text(v: tuple[float, float]) -> str:
            return f"{v[0]:.3f} / {v[1]:.3f}"

        print(
            f"{seed:>4} {plan.condition_number:>6.0f} {plan.expected_flange_error_mm:>6.3f} "
            f"{len(scans):>4} {cal.residual_rms_mm:>6.4f} {times[-1]:>7.2f} "
            f"{rigid_times[-1]:>7.2f} | {pair_text(before[0]):>14} {pair_text(geo[0]):>13} "
            f"{pair_text(after[0]):>13} | {pair_text(before[1]):>13} {pair_text(geo[1]):>13} "
            f"{pair_text(after[1]):>13}",
            flush=True,
        )
    print(
        "cond: plan's condition number; pred: plan's predicted flange error (median std); "
        "geo only: geometric model without joint compliance (baseline)"
    )
    median_time = statistics.median(times)
    worst_flange = max(after_flange)
    median_flange = statistics.median(after_flange)
    print(
        f"identification of {N_SCANS} scans: median {median_time:.2f} s over seeds "
        f"(geometric only {statistics.median(rigid_times):.2f} s)"
    )
    print(
        f"flange error after: median over seeds of the per-seed median {median_flange:.3f} mm, "
        f"worst seed {worst_flange:.3f} mm (before: "
        f"{statistics.median(r[0][0][0] for r in rows):.3f} mm)"
    )
    verdict = "MET" if median_time < TARGET_SECONDS else "MISSED"
    print(f"target identification < {TARGET_SECONDS:g} s for {N_SCANS} scans: {verdict}")
    verdict = "MET" if worst_flange < TARGET_FLANGE_MM else "MISSED"
    print(f"target flange error < {TARGET_FLANGE_MM:g} mm median (every seed): {verdict}")


if __name__ == "__main__":
    main()
