"""Robot calibration from sphere scans (issues 9 and 20) on the simulated cell.

Per cell seed, on two robots that differ only by their gear trains (the same geometric
errors, compliance and joint noise): one with the simulator's default periodic
transmission error (2-6 millidegrees per joint, one and two cycles a turn, random phases)
and one without it (amplitude 0). Each fitted sphere centre gets extra isotropic noise of
:data:`CENTRE_NOISE_MM` RMS (3D) beyond the simulator's own (stripe noise, joint
repeatability); the identification is told ``noise_mm`` = :data:`NOISE_MM` per axis.

1. the paper's flow gives the starting hand-eye (10 scans of sphere 1, ``solve_flexible``);
2. the plans: today's (60 scans, planned for geometry + compliance) and the new ones (60
   and 120 scans, planned with the transmission terms too); a plan depends only on the
   seed, so both robots are scanned on the same plans;
3. "today": geometry + compliance identified from today's plan (``transmission=False``);
   "new": the model chosen by cross-validation (``transmission=True``) from the new plans;
4. over 200 random reachable work poses (``random_work_joints``), the position error of
   the sensor's working point (its stand-off) against the true arm after the best rigid
   registration of the base frame: median / p95, mm; the held-out (5-fold) scan RMS of
   each answer and its model-mismatch verdict; identification time of 120 scans.

Targets (issue 20): with the transmission error, new model median <= 0.08 mm and p95 <=
0.2 mm; without it, the new model no worse than today's; identification of 120 scans
under 10 s.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, replace

import numpy as np

from backend.engine.handeye import solve_flexible
from backend.engine.kinematics import chain_from_config
from backend.engine.robot_calibration import (
    RobotCalibration,
    RobotScan,
    identify_robot,
    random_work_joints,
)
from backend.engine.robot_scan_plan import ScanPlan, plan_scans
from backend.sim.cell import SimParams
from backend.sim.driver import SimDriver
from backend.sim.robot import RobotErrors, robot_accuracy
from backend.sim.study import sphere_centres
from backend.station.captures import capture_robot_scans, capture_sphere_scans
from backend.station.config import load_station

SEEDS = (0, 1, 2, 3, 4)
N_POSES = 200
#: Extra centre noise, RMS of the 3D error, mm (per axis this over sqrt(3)).
CENTRE_NOISE_MM = 0.03
#: The per-axis centre noise the identification is told (the extra and the simulator's own).
NOISE_MM = 0.02
TARGET_MEDIAN_MM = 0.08
TARGET_P95_MM = 0.2
TARGET_SECONDS = 10.0
ROBOTS = {
    "transmission 2-6 mdeg": RobotErrors(),
    "no transmission": RobotErrors(transmission_amplitude_deg=(0.0, 0.0)),
}


@dataclass
class Answer:
    median: float
    p95: float
    held_out: float
    limit_ratio: float
    mismatch: bool
    terms: str
    seconds: float


def _noisy(scans: list[RobotScan], seed: int) -> list[RobotScan]:
    rng = np.random.default_rng([seed, 77])
    sigma = CENTRE_NOISE_MM / np.sqrt(3.0)
    return [
        replace(s, centre_sensor_mm=np.asarray(s.centre_sensor_mm) + rng.normal(0.0, sigma, 3))
        for s in scans
    ]


def main() -> None:
    station = load_station()
    nominal = chain_from_config(station.robot)
    flex = station.flexible_sensor
    pair = (station.spheres[0].name, station.spheres[1].name)
    spheres = [(s.name, np.asarray(s.centre_base_mm), s.radius_mm) for s in station.spheres[:2]]
    plane = flex.laser_plane.as_tuple()
    configs = (("today 60", 60, False), ("new 60", 60, True), ("new 120", 120, True))
    print(
        f"working-point error over {N_POSES} random work poses after base registration, "
        "median / p95 mm; held-out = 5-fold CV scan RMS mm (* = model-mismatch verdict), "
        "/lim = held-out over the verdict's limit; "
        f"extra centre noise {CENTRE_NOISE_MM} mm RMS, noise_mm={NOISE_MM}"
    )
    print(
        f"{'seed':>4} {'robot':<22} {'nominal':>13} | "
        + " | ".join(
            f"{name:<8} {'point':>13} {'held':>7} {'/lim':>4} {'s':>5}" for name, _, _ in configs
        )
        + " | terms of new 120"
    )
    results: dict[str, dict[str, list[Answer]]] = {r: {c[0]: [] for c in configs} for r in ROBOTS}
    for seed in SEEDS:
        X0 = None
        plans: dict[str, ScanPlan] = {}
        for robot_name, errors in ROBOTS.items():
            driver = SimDriver(station, seed, replace(SimParams(), robot=errors))
            if X0 is None:
                paper_scans = capture_sphere_scans(driver)
                X0 = solve_flexible(
                    np.stack([s.T_base_flange for s in paper_scans]),
                    sphere_centres(station, paper_scans),
                    [s.motion for s in paper_scans],
                ).T_flange_sensor
                for name, n, tr in configs:
                    plans[name] = plan_scans(
                        nominal,
                        X0,
                        spheres,
                        plane,
                        flex.standoff_mm,
                        n,
                        seed,
                        n_candidates=max(600, 10 * n),
                        transmission=tr,
                    )
            distance = driver.cell.certified_sphere_distance_mm(*pair)
            truth = driver.cell.truth
            Q = random_work_joints(nominal, N_POSES, seed + 500)
            nominal_point = robot_accuracy(
                truth.robot, truth.T_flange_flex, nominal.flange_poses(Q), X0, Q, flex.standoff_mm
            ).point_mm
            cells = []
            cal: RobotCalibration | None = None
            for name, _, tr in configs:
                scans = _noisy(capture_robot_scans(driver, plans[name]), seed)
                start = time.perf_counter()
                cal = identify_robot(
                    nominal,
                    scans,
                    X0,
                    distance,
                    sphere_pair=pair,
                    noise_mm=NOISE_MM,
                    transmission=tr,
                )
                seconds = time.perf_counter() - start
                point = robot_accuracy(
                    truth.robot,
                    truth.T_flange_flex,
                    cal.flange_poses_from_joints(Q),
                    cal.T_flange_sensor,
                    Q,
                    flex.standoff_mm,
                ).point_mm
                answer = Answer(
                    float(np.median(point)),
                    float(np.percentile(point, 95)),
                    float(cal.held_out_rms_mm or 0.0),
                    float(cal.held_out_rms_mm or 0.0) / float(cal.mismatch_threshold_mm or 1.0),
                    cal.model_mismatch,
                    "+".join(cal.terms),
                    seconds,
                )
                results[robot_name][name].append(answer)
                cells.append(
                    f"{'':<8} {answer.median:.3f} / {answer.p95:.3f} "
                    f"{answer.held_out:>6.4f}{'*' if answer.mismatch else ' '} "
                    f"{answer.limit_ratio:>4.2f} {seconds:>5.1f}"
                )
            assert cal is not None
            print(
                f"{seed:>4} {robot_name:<22} "
                f"{np.median(nominal_point):.3f} / {np.percentile(nominal_point, 95):.3f} | "
                + " | ".join(cells)
                + f" | {'+'.join(cal.terms)}",
                flush=True,
            )
    print()
    for robot_name in ROBOTS:
        for name, _, _ in configs:
            a = results[robot_name][name]
            print(
                f"{robot_name:<22} {name:<8}: median of medians "
                f"{statistics.median(x.median for x in a):.3f} mm (worst "
                f"{max(x.median for x in a):.3f}), worst p95 {max(x.p95 for x in a):.3f} mm, "
                f"held-out {min(x.held_out for x in a):.4f}-{max(x.held_out for x in a):.4f} "
                f"mm, mismatch on {sum(x.mismatch for x in a)}/{len(a)}, identification "
                f"median {statistics.median(x.seconds for x in a):.1f} s"
            )
    with_t = results["transmission 2-6 mdeg"]["new 120"]
    worst_median = max(x.median for x in with_t)
    worst_p95 = max(x.p95 for x in with_t)
    verdict = "MET" if worst_median <= TARGET_MEDIAN_MM and worst_p95 <= TARGET_P95_MM else "MISSED"
    print(
        f"target with transmission error (new 120, every seed): median <= {TARGET_MEDIAN_MM} "
        f"and p95 <= {TARGET_P95_MM} mm: {verdict} (worst {worst_median:.3f} / {worst_p95:.3f})"
    )
    today = results["no transmission"]["today 60"]
    new = results["no transmission"]["new 120"]
    worse = [
        s for s, a, b in zip(SEEDS, today, new, strict=True) if b.median > 1.1 * a.median + 0.005
    ]
    print(
        "target without transmission error: new 120 no worse than today 60 (median within "
        f"10 % + 0.005 mm): {'MET' if not worse else 'MISSED on seeds ' + str(worse)}"
    )
    seconds = statistics.median(x.seconds for r in ROBOTS for x in results[r]["new 120"])
    print(
        f"target identification of 120 scans < {TARGET_SECONDS:g} s: "
        f"{'MET' if seconds < TARGET_SECONDS else 'MISSED'} (median {seconds:.1f} s)"
    )


if __name__ == "__main__":
    main()
