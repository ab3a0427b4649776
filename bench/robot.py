"""Robot calibration from sphere scans (issues 9 and 20) on the simulated cell.

Per cell seed, on two robots that differ only by their gear trains (the same geometric
errors, compliance and joint noise): one with the simulator's default periodic
transmission error (2-6 millidegrees per joint, one and two cycles a turn, random phases)
and one without it (amplitude 0). Each fitted sphere centre gets extra isotropic noise of
:data:`CENTRE_NOISE_MM` RMS (3D) beyond the simulator's own (stripe noise, joint
repeatability); the identification is told ``noise_mm`` = :data:`NOISE_MM` per axis.
Each plan's scans are taken once and identified under :data:`DRAWS` draws of that extra
noise (draw 0 is the one earlier runs of this bench used): one draw is a coin toss at
these error levels (seed 4 without the error: 0.019-0.061 mm median from the same scans),
so the comparisons are of each seed's mean over the draws.

1. the paper's flow gives the starting hand-eye (10 scans of sphere 1, ``solve_flexible``);
2. the plans: today's (60 scans, planned for geometry + compliance) and the new ones (60
   and 120 scans, planned with the transmission terms too); a plan depends only on the
   seed, so both robots are scanned on the same plans;
3. "today": geometry + compliance identified from today's plan (``transmission=False``);
   "new": the model chosen by cross-validation (``transmission=True``) from the new plans;
4. over 200 random reachable work poses (``random_work_joints``), the position error of
   the sensor's working point (its stand-off) against the true arm after the best rigid
   registration of the base frame: median / p95, mm, per draw; per seed their mean over
   the draws and the worst draw; the held-out (5-fold) scan RMS of each answer and its
   model-mismatch verdict; the families taken; identification time of 120 scans.

Targets (issue 20): with the transmission error, new model (120 scans) median <= 0.08 mm
and p95 <= 0.2 mm on every seed (mean over the draws; the worst draw is printed beside);
without it, the new model no worse than today's on every seed (mean median within 10 % +
0.005 mm of today's), and no transmission family taken; identification of 120 scans under
10 s.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, replace

import numpy as np

from backend.engine.handeye import solve_flexible
from backend.engine.kinematics import chain_from_config
from backend.engine.robot_calibration import (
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

SEEDS = (0, 1, 2, 3, 4, 5, 6, 7)
#: Draws of the extra centre noise per plan and robot.
DRAWS = 5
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
    taken: int


@dataclass
class Cell:
    """One seed, robot and plan over the draws."""

    answers: list[Answer]

    @property
    def median(self) -> float:
        return float(np.mean([a.median for a in self.answers]))

    @property
    def p95(self) -> float:
        return float(np.mean([a.p95 for a in self.answers]))

    @property
    def worst_median(self) -> float:
        return max(a.median for a in self.answers)

    @property
    def worst_p95(self) -> float:
        return max(a.p95 for a in self.answers)


def _noisy(scans: list[RobotScan], seed: int, draw: int = 0) -> list[RobotScan]:
    rng = np.random.default_rng([seed, 77] if draw == 0 else [seed, 77, draw])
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
        f"mean over {DRAWS} noise draws of the median / p95 mm (worst draw's in brackets); "
        "held = mean held-out 5-fold CV scan RMS mm, /lim = its ratio to the verdict's limit, "
        "mm = draws with the model-mismatch verdict, tk = draws taking a transmission family; "
        f"extra centre noise {CENTRE_NOISE_MM} mm RMS, noise_mm={NOISE_MM}"
    )
    print(
        f"{'seed':>4} {'robot':<22} {'nominal':>13} | "
        + " | ".join(
            f"{name:<8} {'point (worst)':>27} {'held':>6} {'/lim':>4} {'mm':>2} {'tk':>2} {'s':>4}"
            for name, _, _ in configs
        )
    )
    results: dict[str, dict[str, list[Cell]]] = {r: {c[0]: [] for c in configs} for r in ROBOTS}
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
            for name, _, tr in configs:
                taken_scans = capture_robot_scans(driver, plans[name])
                answers = []
                for draw in range(DRAWS):
                    start = time.perf_counter()
                    cal = identify_robot(
                        nominal,
                        _noisy(taken_scans, seed, draw),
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
                    held = float(cal.held_out_rms_mm or 0.0)
                    answers.append(
                        Answer(
                            float(np.median(point)),
                            float(np.percentile(point, 95)),
                            held,
                            held / float(cal.mismatch_threshold_mm or 1.0),
                            cal.model_mismatch,
                            "+".join(cal.terms),
                            seconds,
                            len(cal.terms) - 2,
                        )
                    )
                cell = Cell(answers)
                results[robot_name][name].append(cell)
                cells.append(
                    f"{'':<8} {cell.median:.3f} / {cell.p95:.3f} "
                    f"({cell.worst_median:.3f} / {cell.worst_p95:.3f}) "
                    f"{np.mean([a.held_out for a in answers]):.4f} "
                    f"{np.mean([a.limit_ratio for a in answers]):>4.2f} "
                    f"{sum(a.mismatch for a in answers):>2} "
                    f"{sum(a.taken > 0 for a in answers):>2} "
                    f"{statistics.median(a.seconds for a in answers):>4.1f}"
                )
            print(
                f"{seed:>4} {robot_name:<22} "
                f"{np.median(nominal_point):.3f} / {np.percentile(nominal_point, 95):.3f} | "
                + " | ".join(cells),
                flush=True,
            )
    print()
    for robot_name in ROBOTS:
        for name, _, _ in configs:
            c = results[robot_name][name]
            a = [x for cell in c for x in cell.answers]
            print(
                f"{robot_name:<22} {name:<8}: median of seed means "
                f"{statistics.median(x.median for x in c):.3f} mm (worst seed "
                f"{max(x.median for x in c):.3f}, worst draw {max(x.median for x in a):.3f}), "
                f"worst seed p95 {max(x.p95 for x in c):.3f} mm (worst draw "
                f"{max(x.p95 for x in a):.3f}), held-out {min(x.held_out for x in a):.4f}-"
                f"{max(x.held_out for x in a):.4f} mm, mismatch on {sum(x.mismatch for x in a)}/"
                f"{len(a)}, transmission taken on {sum(x.taken > 0 for x in a)}/{len(a)}, "
                f"identification median {statistics.median(x.seconds for x in a):.1f} s"
            )
    with_t = results["transmission 2-6 mdeg"]["new 120"]
    missed = [
        s
        for s, c in zip(SEEDS, with_t, strict=True)
        if c.median > TARGET_MEDIAN_MM or c.p95 > TARGET_P95_MM
    ]
    draws_ok = sum(
        a.median <= TARGET_MEDIAN_MM and a.p95 <= TARGET_P95_MM for c in with_t for a in c.answers
    )
    print(
        f"target with transmission error (new 120, every seed's mean over the draws): median <= "
        f"{TARGET_MEDIAN_MM} and p95 <= {TARGET_P95_MM} mm: "
        f"{'MET' if not missed else 'MISSED on seeds ' + str(missed)} (worst seed "
        f"{max(c.median for c in with_t):.3f} / {max(c.p95 for c in with_t):.3f}; single draws "
        f"meeting both: {draws_ok}/{DRAWS * len(SEEDS)})"
    )
    today = results["no transmission"]["today 60"]
    new = results["no transmission"]["new 120"]
    ratios = [b.median / a.median for a, b in zip(today, new, strict=True)]
    p95_ratios = [b.p95 / a.p95 for a, b in zip(today, new, strict=True)]
    worse = [
        s for s, a, b in zip(SEEDS, today, new, strict=True) if b.median > 1.1 * a.median + 0.005
    ]
    false_terms = sum(x.taken > 0 for c in new for x in c.answers)
    print(
        "target without transmission error: new 120 no worse than today 60 (mean median within "
        f"10 % + 0.005 mm): {'MET' if not worse else 'MISSED on seeds ' + str(worse)}; "
        "ratio new/today per seed, median "
        + " ".join(f"{r:.2f}" for r in ratios)
        + ", p95 "
        + " ".join(f"{r:.2f}" for r in p95_ratios)
        + f"; transmission families taken on {false_terms}/{DRAWS * len(SEEDS)} draws"
    )
    times = [x.seconds for r in ROBOTS for c in results[r]["new 120"] for x in c.answers]
    seconds = statistics.median(times)
    print(
        f"target identification of 120 scans < {TARGET_SECONDS:g} s: "
        f"{'MET' if max(times) < TARGET_SECONDS else 'MISSED'} (median {seconds:.1f} s, "
        f"max {max(times):.1f} s)"
    )


if __name__ == "__main__":
    main()
