"""Calibration engine: median time and error against ground truth of each solve.

Each solve runs beside the paper's method and, for target poses, OpenCV's
``cv2.solvePnP`` on the same data in the same run. Data are the seeded synthetic cells of
``tests/utils/synthetic.py``: a KR16-class arm (with DH errors where stated), sphere scans
in the paper's layout (4 translation + 6 rotation scans, centres 0.03 mm noise, 0.02 mm
repeatability), a 5 x 7 hole target seen by two distorted cameras (0.1 px noise), 3-2-1
locating points and 58 points x 30 products.

The hand-eye is also measured on the simulated cell (``backend/sim``, the station's paper
cell): its taught scan poses, the laser stripes rendered by the simulator and fitted by
``sphere_fit``, the hand-eye against the simulator's truth, with an ideal robot (joint noise
only) and with the simulator's default kinematic errors (stripes only, no images), on the
bench's seeds 0-29 and on further seeds 30-129, which the targets of the issue (stated for
"any seed") also cover but the bench's 30-seed rows do not show.

The default hand-eye returns either its joint refinement or the paper's solution
(``HandEyeResult.solution``); the rows "joint refinement alone" show the refinement it
chooses from, the notes how often the paper's solution was returned.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from typing import Any

import cv2
import numpy as np

from backend.engine import handeye, handeye_paper
from backend.engine.accuracy import evaluate_accuracy
from backend.engine.compensation import offsets_from_products
from backend.engine.frames import invert, transform_from_rt, transform_points
from backend.engine.handeye import solve_flexible
from backend.engine.stationary import solve_stationary, target_pose
from backend.engine.workpiece import solve_321
from backend.sim.cell import SimParams
from backend.sim.driver import SimDriver
from backend.sim.robot import RobotErrors
from backend.sim.study import sphere_centres
from backend.station.captures import capture_sphere_scans
from backend.station.config import load_station
from tests.utils.synthetic import (
    DIST_FLEX,
    DIST_STAT,
    K_FLEX,
    K_STAT,
    SphereScans,
    products,
    project,
    rotation_error_deg,
    rps_points,
    sphere_scans,
    target_capture,
    translation_error_mm,
)

SEEDS = 30
#: Further simulated-cell seeds (30 .. 30 + FURTHER_SEEDS - 1), reported beside the bench's.
FURTHER_SEEDS = 100
REPEATS = 15

Row = tuple[str, str, tuple[float, float], str, str]


def median_ms(fn: Callable[[], Any], repeats: int = REPEATS) -> tuple[float, float]:
    """Median and best of ``repeats`` runs, ms (the best shows the cost without the
    other processes on a shared machine)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times)), 1e3 * float(np.min(times))


def naive_joint(d: SphereScans) -> np.ndarray:
    """Joint least squares of every fixed-point equation with equal weights (no pose
    correlation), from the paper's start: the refinement the issue warns about."""
    R, t, x = d.T_base_flange[:, :3, :3], d.T_base_flange[:, :3, 3], d.centres_sensor_mm
    trans = [i for i, m in enumerate(d.motions) if m == "translation"]
    W = np.eye(3 * len(x))
    R_F = handeye_paper.paper_rotation(R[trans[0]], t[trans], x[trans])
    T_F, C = handeye.translation_and_centre(R, t, x, R_F, W)
    R_F, T_F, _ = handeye._gauss_newton(R, t, x, R_F, T_F, C, W)
    return transform_from_rt(R_F, T_F)


def joint_alone(T: np.ndarray, x: np.ndarray, motions: list[str]) -> np.ndarray:
    """The default's joint refinement, without its choice against the paper's solution."""
    R, t = T[:, :3, :3], T[:, :3, 3]
    trans = [i for i, m in enumerate(motions) if m == "translation"]
    R_F, T_F, *_ = handeye._default(R, t, x, trans)
    return transform_from_rt(R_F, T_F)


def comparison_note(errors: np.ndarray, paper: np.ndarray, chose_paper: int | None) -> str:
    """Median change against the paper, seeds worse, worst ratio, paper's solution returned."""
    ratio = errors / paper
    change = 100 * (np.median(errors) / np.median(paper) - 1)
    note = (
        f"median {abs(change):.0f}% {'below' if change < 0 else 'above'} the paper's, worse on"
        f" {int(np.sum(ratio > 1 + 1e-12))}/{len(paper)} seeds (worst x{ratio.max():.2f})"
    )
    if chose_paper is not None:
        note += f", paper's solution returned on {chose_paper}/{len(paper)}"
    return note


def handeye_rows(name: str, **options: Any) -> list[Row]:
    data = [sphere_scans(seed, **options) for seed in range(SEEDS)]
    solvers: dict[str, Callable[[SphereScans], np.ndarray]] = {
        "paper (Eq. 9-14)": lambda d: (
            solve_flexible(d.T_base_flange, d.centres_sensor_mm, d.motions, "paper").T_flange_sensor
        ),
        "default": lambda d: (
            solve_flexible(d.T_base_flange, d.centres_sensor_mm, d.motions).T_flange_sensor
        ),
        "joint refinement alone": lambda d: joint_alone(
            d.T_base_flange, d.centres_sensor_mm, list(d.motions)
        ),
        "naive joint LS": naive_joint,
    }
    chose_paper = sum(
        solve_flexible(d.T_base_flange, d.centres_sensor_mm, d.motions).solution == "paper"
        for d in data
    )
    errors = {
        label: np.array(
            [
                [
                    translation_error_mm(solver(d), d.T_flange_sensor),
                    rotation_error_deg(solver(d), d.T_flange_sensor),
                ]
                for d in data
            ]
        )
        for label, solver in solvers.items()
    }
    paper = errors["paper (Eq. 9-14)"][:, 0]
    abs_mm = np.median([d.absolute_error_mm for d in data])
    rows = []
    for label, solver in solvers.items():
        e = errors[label]
        ms = median_ms(partial(solver, data[0]))
        note = (
            ""
            if label.startswith("paper")
            else comparison_note(e[:, 0], paper, chose_paper if label == "default" else None)
        )
        rows.append(
            (
                f"hand-eye, {name} (robot abs. error {abs_mm:.2f} mm)",
                label,
                ms,
                f"{np.median(e[:, 0]):.3f} mm / {np.median(e[:, 1]):.3f} deg",
                note,
            )
        )
    return rows


def simulated_cell_errors(ideal: bool, seeds: range) -> dict[str, Any]:
    """Per seed of the simulated cell: translation / rotation errors of the paper's method,
    the default and its joint refinement alone, what the default returned, and the
    default's excess over the paper in units of its own reported std (norm of
    ``std_translation_mm``)."""
    station = load_station()
    robot = (
        RobotErrors(
            0.0, 0.0, 0.0, compliance_rad_per_nm=(0.0,) * 6, transmission_amplitude_deg=(0.0, 0.0)
        )
        if ideal
        else None
    )
    params = replace(SimParams(), robot=robot) if robot else SimParams()
    errors: dict[str, list[list[float]]] = {"paper": [], "default": [], "joint": []}
    excess, chose_paper = [], 0
    first = None
    for seed in seeds:
        driver = SimDriver(station, seed=seed, params=params)
        scans = capture_sphere_scans(driver)
        centres = sphere_centres(station, scans)
        T = np.stack([s.T_base_flange for s in scans])
        motions = [s.motion for s in scans]
        if first is None:
            first = (T, centres, motions)
        truth = driver.cell.truth.T_flange_flex
        results = {m: solve_flexible(T, centres, motions, m) for m in ("paper", "default")}
        found = {m: r.T_flange_sensor for m, r in results.items()}
        found["joint"] = joint_alone(T, centres, motions)
        for m, T_found in found.items():
            errors[m].append(
                [translation_error_mm(T_found, truth), rotation_error_deg(T_found, truth)]
            )
        chose_paper += results["default"].solution == "paper"
        std = float(np.linalg.norm(results["default"].std_translation_mm))
        excess.append((errors["default"][-1][0] - errors["paper"][-1][0]) / std)
    return {
        "errors": {m: np.array(e) for m, e in errors.items()},
        "excess": max(excess),
        "chose_paper": chose_paper,
        "first": first,
    }


def simulated_cell_rows(ideal: bool) -> tuple[list[Row], dict[str, float]]:
    """Hand-eye on the simulated cell, paper against default, per seed (bench's seeds and
    further seeds).

    Besides the seeds on which the default is worse, the note gives the largest excess of
    its error over the paper's in units of its own reported standard deviation.
    """
    name = "ideal robot (joint noise only)" if ideal else "kinematic errors (simulator's default)"
    rows: list[Row] = []
    summary: dict[str, float] = {}
    for seeds, tag in (
        (range(SEEDS), ""),
        (range(SEEDS, SEEDS + FURTHER_SEEDS), f", seeds {SEEDS}-{SEEDS + FURTHER_SEEDS - 1}"),
    ):
        found = simulated_cell_errors(ideal, seeds)
        e = found["errors"]
        paper = e["paper"][:, 0]
        for m, label in (
            ("paper", "paper (Eq. 9-14)"),
            ("default", "default"),
            ("joint", "joint refinement alone"),
        ):
            if m == "paper":
                note = ""
            elif m == "default":
                note = comparison_note(e[m][:, 0], paper, found["chose_paper"]) + (
                    f", by at most {max(found['excess'], 0.0):.2f} of its own std"
                )
            else:
                note = comparison_note(e[m][:, 0], paper, None)
            T0, x0, motions0 = found["first"]
            if tag:
                ms = (float("nan"), float("nan"))
            elif m == "joint":
                ms = median_ms(partial(joint_alone, T0, x0, motions0))
            else:
                ms = median_ms(partial(solve_flexible, T0, x0, motions0, m))
            error = f"{np.median(e[m][:, 0]):.3f} mm / {np.median(e[m][:, 1]):.3f} deg"
            rows.append((f"hand-eye on the simulated cell, {name}{tag}", label, ms, error, note))
        ratio = e["default"][:, 0] / paper
        key = "further_" if tag else ""
        summary[key + "change_pct"] = 100 * (np.median(e["default"][:, 0]) / np.median(paper) - 1)
        summary[key + "worse"] = float(np.sum(ratio > 1 + 1e-12))
        summary[key + "worst"] = float(ratio.max())
        summary[key + "excess"] = float(found["excess"])
    return rows, summary


def handeye_general_rows() -> list[Row]:
    data = [sphere_scans(seed, 0, 10, 0.03, 0.02) for seed in range(SEEDS)]
    e = np.array(
        [
            [
                translation_error_mm(r.T_flange_sensor, d.T_flange_sensor),
                rotation_error_deg(r.T_flange_sensor, d.T_flange_sensor),
            ]
            for d in data
            for r in [solve_flexible(d.T_base_flange, d.centres_sensor_mm, d.motions)]
        ]
    )
    d0 = data[0]
    ms = median_ms(lambda: solve_flexible(d0.T_base_flange, d0.centres_sensor_mm, d0.motions))
    return [
        (
            "hand-eye, 10 scans all poses differ",
            "default (linear start)",
            ms,
            f"{np.median(e[:, 0]):.3f} mm / {np.median(e[:, 1]):.3f} deg",
            "paper: not solvable (needs 3 translation scans)",
        )
    ]


def _pnp(holes: np.ndarray, px: np.ndarray, K: np.ndarray, dist: np.ndarray, flag: int):
    obj = np.column_stack([holes[:, :2], np.zeros(len(holes))])
    _, rvec, tvec = cv2.solvePnP(obj, px, K, dist, flags=flag)
    R = np.asarray(cv2.Rodrigues(rvec)[0], dtype=float)
    return transform_from_rt(R, np.asarray(tvec, dtype=float).ravel())


def stationary_rows(distorted: bool) -> list[Row]:
    captures = [target_capture(seed, pixel_noise=0.1) for seed in range(SEEDS)]
    zero = np.zeros(5)
    dist_flex, dist_stat = (DIST_FLEX, DIST_STAT) if distorted else (zero, zero)
    cases = []
    for seed, c in enumerate(captures):
        if distorted:
            px_flex, px_stat = c.px_flex, c.px_stat
        else:
            rng = np.random.default_rng(seed)
            px_flex = project(c.T_flex_front, c.holes_front_mm, K_FLEX, zero)
            px_stat = project(c.T_sensor_back, c.holes_back_mm, K_STAT, zero)
            px_flex = px_flex + rng.normal(0, 0.1, px_flex.shape)
            px_stat = px_stat + rng.normal(0, 0.1, px_stat.shape)
        cases.append((c, px_flex, px_stat))

    def ours(method: str):
        def run(case):
            c, px_flex, px_stat = case
            return solve_stationary(
                c.T_base_flange,
                c.T_flange_flex,
                c.holes_front_mm,
                c.holes_back_mm,
                c.T_front_back,
                K_FLEX,
                dist_flex,
                px_flex,
                K_STAT,
                dist_stat,
                px_stat,
                method,
            ).T_base_sensor

        return run

    def opencv(flag: int):
        def run(case):
            c, px_flex, px_stat = case
            T_flex_front = _pnp(c.holes_front_mm, px_flex, K_FLEX, dist_flex, flag)
            T_sensor_back = _pnp(c.holes_back_mm, px_stat, K_STAT, dist_stat, flag)
            return (
                c.T_base_flange
                @ c.T_flange_flex
                @ T_flex_front
                @ invert(T_sensor_back @ invert(c.T_front_back))
            )

        return run

    solvers = {
        "paper (DLT + Eq. 19)": ours("paper"),
        "default (+ LM, distortion)": ours("default"),
        "cv2.solvePnP ITERATIVE": opencv(cv2.SOLVEPNP_ITERATIVE),
        "cv2.solvePnP IPPE": opencv(cv2.SOLVEPNP_IPPE),
    }
    label = "stationary (Eq. 23), " + ("distorted lenses" if distorted else "no distortion")
    rows = []
    for name, solver in solvers.items():
        e = np.array(
            [
                [
                    translation_error_mm(solver(case), case[0].T_base_sensor),
                    rotation_error_deg(solver(case), case[0].T_base_sensor),
                ]
                for case in cases
            ]
        )
        ms = median_ms(partial(solver, cases[0]))
        rows.append(
            (label, name, ms, f"{np.median(e[:, 0]):.3f} mm / {np.median(e[:, 1]):.3f} deg", "")
        )
    return rows


def target_pose_rows() -> list[Row]:
    captures = [target_capture(seed, pixel_noise=0.1) for seed in range(SEEDS)]
    solvers = {
        "default target_pose": lambda c: (
            target_pose(c.holes_front_mm, c.px_flex, K_FLEX, DIST_FLEX).T_cam_face
        ),
        "paper (DLT + Eq. 19)": lambda c: (
            target_pose(c.holes_front_mm, c.px_flex, K_FLEX, DIST_FLEX, "paper").T_cam_face
        ),
        "cv2.solvePnP ITERATIVE": lambda c: _pnp(
            c.holes_front_mm, c.px_flex, K_FLEX, DIST_FLEX, cv2.SOLVEPNP_ITERATIVE
        ),
        "cv2.solvePnP IPPE": lambda c: _pnp(
            c.holes_front_mm, c.px_flex, K_FLEX, DIST_FLEX, cv2.SOLVEPNP_IPPE
        ),
    }
    rows = []
    for name, solver in solvers.items():
        e = np.array(
            [
                [
                    translation_error_mm(solver(c), c.T_flex_front),
                    rotation_error_deg(solver(c), c.T_flex_front),
                ]
                for c in captures
            ]
        )
        ms = median_ms(partial(solver, captures[0]))
        rows.append(
            (
                "target pose, flex camera (35 holes)",
                name,
                ms,
                f"{np.median(e[:, 0]):.4f} mm / {np.median(e[:, 1]):.4f} deg",
                "",
            )
        )
    return rows


def workpiece_rows() -> list[Row]:
    data = [rps_points(seed, 0.05) for seed in range(SEEDS)]
    rows = []
    for method in ("penalty", "so3"):
        errors = []
        for nominal, measured, T_true in data:
            T = solve_321(nominal, measured, method).T_work_base
            errors.append(
                max(
                    np.linalg.norm(
                        transform_points(T, np.asarray(p)) - transform_points(T_true, np.asarray(p))
                    )
                    for p in measured.values()
                )
            )
        ms = median_ms(partial(solve_321, data[0][0], data[0][1], method))
        label = "paper Eq. 5 (penalty, LM)" if method == "penalty" else "SO(3), no penalty"
        rows.append(
            (
                "workpiece 3-2-1 (0.05 mm noise)",
                label,
                ms,
                f"{np.median(errors):.3f} mm at the points",
                "",
            )
        )
    exact_nominal, exact_measured, _ = rps_points(0)
    a = solve_321(exact_nominal, exact_measured, "penalty").T_work_base
    b = solve_321(exact_nominal, exact_measured, "so3").T_work_base
    gap = max(
        np.linalg.norm(transform_points(a, np.asarray(p)) - transform_points(b, np.asarray(p)))
        for p in exact_measured.values()
    )
    rows[-1] = (*rows[-1][:4], f"penalty vs SO(3) on exact data: {gap:.1e} mm")
    return rows


def accuracy_rows() -> list[Row]:
    """As in the paper's section 4.3: offsets from 10 products (Eq. 24), then 30 later
    products compensated (Eq. 25) and compared with the CMM, the cell having drifted by
    0.15 mm per vector since the offsets were taken."""
    hybrid, cmm, _ = products(0, 40, 58, bias_mm=3.0, part_sigma_mm=0.2, noise_mm=0.08)
    names = [f"P{k:02d}" for k in range(58)]
    offsets = offsets_from_products(hybrid[:10], cmm[:10])
    drift = np.random.default_rng(1).normal(0.0, 0.15, (58, 3))
    later, later_cmm = hybrid[10:] + drift, cmm[10:]
    ms = median_ms(lambda: evaluate_accuracy(names, later, later_cmm, offsets))
    result = evaluate_accuracy(names, later, later_cmm, offsets)
    return [
        (
            "accuracy, 58 points x 30 products",
            "Eq. 24-26, Table 1, Lilliefors",
            ms,
            f"|d| bins {list(result.deviation_counts)}, r bins {list(result.correlation_counts)}",
            "offsets from 10 earlier products; bias 3 mm, drift 0.15 mm, noise 0.08 mm",
        )
    ]


def main() -> None:
    rows: list[Row] = []
    rows += handeye_rows("ideal robot", centre_noise_mm=0.03, repeatability_mm=0.02)
    rows += handeye_rows(
        "DH errors 0.5 mm/0.05 deg",
        centre_noise_mm=0.03,
        repeatability_mm=0.02,
        kinematic_length_mm=0.5,
        kinematic_angle_deg=0.05,
    )
    rows += handeye_rows(
        "DH errors 1 mm/0.1 deg",
        centre_noise_mm=0.03,
        repeatability_mm=0.02,
        kinematic_length_mm=1.0,
        kinematic_angle_deg=0.1,
    )
    rows += handeye_general_rows()
    sim_ideal, ideal = simulated_cell_rows(ideal=True)
    sim_errors, errors = simulated_cell_rows(ideal=False)
    rows += sim_ideal + sim_errors
    rows += stationary_rows(distorted=True)
    rows += stationary_rows(distorted=False)
    rows += target_pose_rows()
    rows += workpiece_rows()
    rows += accuracy_rows()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"{SEEDS} seeds per row; time = median (best) of {REPEATS} runs on one data set, "
        f"load average {load:.1f} on {os.cpu_count()} cores; error = median over seeds "
        "(translation / rotation against ground truth)"
    )
    widths = [max(len(r[0]) for r in rows), max(len(r[1]) for r in rows), 15, 30]
    header = ("solve", "method", "time ms", "error", "note")
    print(
        f"{header[0]:<{widths[0]}}  {header[1]:<{widths[1]}}  {header[2]:>{widths[2]}}  "
        f"{header[3]:<{widths[3]}}  {header[4]}"
    )
    for solve, method, (median, best), error, note in rows:
        timing = f"{median:.2f} ({best:.2f})" if np.isfinite(median) else "-"
        print(
            f"{solve:<{widths[0]}}  {method:<{widths[1]}}  {timing:>{widths[2]}}  "
            f"{error:<{widths[3]}}  {note}"
        )
    # Every 10-scan hand-eye case counts, the slowest of them decides (a real robot has
    # kinematic errors, which cost the default's weighting loop more iterations).
    handeye_times = [
        (r[2], r[0]) for r in rows if r[1].startswith("default") and r[0].startswith("hand-eye")
    ]
    slowest, slowest_case = max(
        (t for t in handeye_times if np.isfinite(t[0][0])), key=lambda t: t[0][0]
    )
    targets = [
        ("hand-eye from 10 scans, ideal robot", 5.0, handeye_times[0][0]),
        (f"hand-eye from 10 scans, slowest case ({slowest_case})", 5.0, slowest),
        (
            "stationary from hole centres",
            5.0,
            next(r[2] for r in rows if r[1].startswith("default (+ LM")),
        ),
        ("accuracy 58 x 30", 50.0, rows[-1][2]),
    ]
    for name, limit, (median, best) in targets:
        verdict = "MET" if median < limit else ("MET when idle" if best < limit else "MISSED")
        print(
            f"target {name} < {limit:g} ms: median {median:.2f} ms, best {best:.2f} ms: {verdict}"
        )
    further = f"seeds {SEEDS}-{SEEDS + FURTHER_SEEDS - 1}"
    for key, seeds in (("", f"seeds 0-{SEEDS - 1}"), ("further_", further)):
        gain = -ideal[key + "change_pct"]
        print(
            f"target simulated cell, ideal robot, {seeds}: default's median translation error "
            f">= 30% below the paper's: {gain:.0f}% below: {'MET' if gain >= 30 else 'MISSED'}"
        )
        worse = int(ideal[key + "worse"] + errors[key + "worse"])
        n = SEEDS if not key else FURTHER_SEEDS
        print(
            f"target simulated cell, {seeds}: default no worse than the paper on any seed: "
            f"worse on {int(ideal[key + 'worse'])}/{n} (ideal, worst x{ideal[key + 'worst']:.2f})"
            f" and {int(errors[key + 'worse'])}/{n} (kinematic errors, worst "
            f"x{errors[key + 'worst']:.2f}) seeds: {'MET' if worse == 0 else 'MISSED'}"
        )


if __name__ == "__main__":
    main()
