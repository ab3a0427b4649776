"""The accuracy study of section 4.3 on the simulated cell.

1. Calibrate the cell with the engine: the flexible sensor's hand-eye from the sphere scans
   (Eq. 6-14, sphere centres fitted to the laser profiles), then every stationary sensor
   from one target capture (Eq. 15-23, hole centres found in the images).
2. Measure ``n_compensate`` products (the first day, right after the calibration) with the
   hybrid system and with the CMM: coordinates in the work frame of each product by the
   3-2-1 rule (Eq. 1-5); offsets per point by Eq. 24.
3. Measure ``n_evaluate`` more, one a day for the following month, and judge them against
   their CMM results before and after Eq. 25's compensation: the contract's accuracy answer
   (Table 1 bins, Eq. 26 correlations, Lilliefors per vector).

The calibration runs once per method: ``"paper"`` (Eq. 9-14 and 19 exactly, the 3-2-1
frame by Eq. 5's penalty) and ``"default"`` (the project's most accurate solvers); the
captures and products are the same for both.

Beyond the paper (``docs/robot_calibration.md``), method ``"robot"`` calibrates the robot
itself: a scan plan of both spheres (:func:`backend.engine.robot_scan_plan.plan_scans`), the scans
(:func:`backend.station.captures.capture_robot_scans`) and the joint identification of the
arm, the hand-eye and the sphere centres with the certified centre distance
(:func:`backend.engine.robot_calibration.identify_robot`). Unification (Eq. 1) then uses the
corrected flange pose of every flexible reading, and each stationary sensor (Eq. 23) the
corrected flange pose of its calibration capture; its "before" answer is the one without
any CMM offset.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from backend.engine.accuracy import evaluate_accuracy
from backend.engine.compensation import offsets_from_products
from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, rotation_between_deg
from backend.engine.handeye import HandEyeResult, solve_flexible
from backend.engine.kinematics import chain_from_config
from backend.engine.robot_calibration import (
    RobotCalibration,
    identify_robot,
    random_work_joints,
)
from backend.engine.robot_scan_plan import plan_scans
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.engine.stationary import StationaryResult, solve_stationary
from backend.engine.unification import work_from_flexible, work_from_stationary
from backend.engine.workpiece import solve_321
from backend.sim.cell import CellTruth, SimParams
from backend.sim.driver import SimDriver
from backend.sim.robot import robot_accuracy
from backend.station.captures import (
    ROBOT_SCANS,
    PointCapture,
    SphereScan,
    StationaryCapture,
    TargetHoles,
    capture_product,
    capture_robot_scans,
    capture_sphere_scans,
    capture_stationary,
    find_target_holes,
)
from backend.station.config import StationConfig, load_station
from backend.station.driver import DriverProxy, StationDriver

METHODS = ("paper", "default")
#: The 3-2-1 solver each method uses: the paper's penalty (Eq. 5) or the engine's SO(3) one.
WORKPIECE_METHOD = {"paper": "penalty", "default": "so3", "robot": "so3"}

#: Table 1 of the paper (174 vectors, 30 products after compensation).
PAPER_TABLE_1 = {
    "deviation_bins": [37, 82, 49, 6, 0],
    "correlation_bins": [28, 58, 63, 10, 15],
}


class JointLog(DriverProxy):
    """A driver that also records the joints at every flange pose it reports.

    A reported ``T_base_flange`` does not tell which wrist branch the controller took
    (a KRC's ``$POS_ACT`` carries it in its Status/Turn bits); the robot calibration's
    corrected pose depends on it. Passes everything to ``driver``.
    """

    def __init__(self, driver: StationDriver) -> None:
        super().__init__(driver)
        self._joints: dict[bytes, FloatArray] = {}

    def read_flange_pose(self) -> FloatArray:
        T = self.driver.read_flange_pose()
        self._joints[np.ascontiguousarray(T, dtype=float).tobytes()] = self.driver.read_joints()
        return T

    def joints_of(self, T_base_flange: FloatArray) -> list[list[float] | None]:
        """The joints (6 floats, deg) recorded with each of the reported poses
        (N, 4, 4); ``None`` for a pose not reported through this driver."""
        keys = [np.ascontiguousarray(T).tobytes() for T in np.asarray(T_base_flange, dtype=float)]
        return [None if k not in self._joints else self._joints[k].tolist() for k in keys]


@dataclass(frozen=True)
class CellCalibration:
    """One global calibration of the cell (flexible hand-eye and every stationary sensor)."""

    method: str
    flexible: HandEyeResult
    stationary: dict[str, StationaryResult]
    #: The robot calibration: corrected flange poses and its joint hand-eye.
    robot: RobotCalibration | None = None
    #: The joints the controller stood at for a reported flange pose (the wrist branch a
    #: pose alone does not tell), when they were read.
    joints_log: JointLog | None = None

    @property
    def T_flange_flex(self) -> FloatArray:
        if self.robot is not None:
            return self.robot.T_flange_sensor
        return self.flexible.T_flange_sensor

    def corrected_flange_poses(self, T_base_flange: FloatArray) -> FloatArray:
        """Reported flange poses (N, 4, 4) as the calibration sees them (unchanged
        without a robot calibration): the robot model's one rule,
        :meth:`~backend.engine.robot_calibration.RobotCalibration.T_base_flange_at`, with
        the joints logged at each pose."""
        if self.robot is None:
            return T_base_flange
        joints = None if self.joints_log is None else self.joints_log.joints_of(T_base_flange)
        return self.robot.T_base_flange_at(T_base_flange, joints)

    def T_base_sensor(self, sensor: str) -> FloatArray:
        return self.stationary[sensor].T_base_sensor


def sphere_centres(station: StationConfig, scans: Sequence[SphereScan]) -> FloatArray:
    """Sphere centre of each scan's profile, flexible sensor frame, ``(N, 3)`` mm."""
    flex = station.flexible_sensor
    radius = station.spheres[0].radius_mm
    return np.array(
        [
            sphere_centre_from_profile(
                s.profile_mm, radius, laser_plane=flex.laser_plane.as_tuple()
            ).centre_mm
            for s in scans
        ]
    )


def calibrate(
    station: StationConfig,
    scans: Sequence[SphereScan],
    centres_sensor_mm: FloatArray,
    captures: Sequence[StationaryCapture],
    holes: Mapping[str, TargetHoles],
    method: str,
    robot: RobotCalibration | None = None,
    joints_log: JointLog | None = None,
) -> CellCalibration:
    """The cell's global calibration by ``method`` from its captures (section 3).

    With a robot calibration (method ``"robot"``), each stationary sensor is solved from the
    corrected flange pose of its capture and the robot calibration's hand-eye (Eq. 23), by
    the default solvers.
    """
    solver = "default" if method == "robot" else method
    flexible = solve_flexible(
        np.stack([s.T_base_flange for s in scans]),
        centres_sensor_mm,
        [s.motion for s in scans],
        method=solver,
    )
    T_flange_flex = flexible.T_flange_sensor if robot is None else robot.T_flange_sensor
    target = station.target
    flex = station.flexible_sensor
    stationary = {}
    for capture in captures:
        sensor = station.sensor(capture.sensor)
        T_base_flange = capture.T_base_flange
        if robot is not None:
            T_base_flange = CellCalibration(
                method, flexible, {}, robot, joints_log
            ).corrected_flange_poses(capture.T_base_flange[None])[0]
        stationary[capture.sensor] = solve_stationary(
            T_base_flange,
            T_flange_flex,
            np.asarray(target.holes_front_mm),
            np.asarray(target.holes_back_mm),
            target.T_front_back_array(),
            flex.K_array(),
            flex.dist_array(),
            holes[capture.sensor].px_flex,
            sensor.K_array(),
            sensor.dist_array(),
            holes[capture.sensor].px_stationary,
            method=solver,
        )
    return CellCalibration(method, flexible, stationary, robot, joints_log)


def hybrid_work_points(
    station: StationConfig,
    calibration: CellCalibration,
    readings: Sequence[PointCapture],
    workpiece_method: str,
) -> FloatArray:
    """One product's feature points in its work frame, ``(P, 3)`` mm (Eq. 1-5).

    The RPS points, unified in the base frame, fix the work frame by the 3-2-1 rule; every
    point is then mapped by Eq. 1 (flexible) or Eq. 2 (stationary). With a robot
    calibration, Eq. 1 takes the corrected flange pose of each flexible reading.
    """
    identity = np.eye(4)
    flexible = [r for r in readings if r.T_base_flange is not None]
    if calibration.robot is not None and flexible:
        corrected = calibration.corrected_flange_poses(
            np.stack([np.asarray(r.T_base_flange) for r in flexible])
        )
        fixed = {
            r.point: replace(r, T_base_flange=T) for r, T in zip(flexible, corrected, strict=True)
        }
        readings = [fixed.get(r.point, r) for r in readings]
    by_name = {r.point: r for r in readings}

    def in_frame(T_work_base: FloatArray, r: PointCapture) -> FloatArray:
        if r.T_base_flange is not None:
            return np.asarray(
                work_from_flexible(
                    T_work_base, r.T_base_flange, calibration.T_flange_flex, r.p_sensor_mm
                )
            )
        return np.asarray(
            work_from_stationary(T_work_base, calibration.T_base_sensor(r.sensor), r.p_sensor_mm)
        )

    nominal, measured = {}, {}
    for role in ("A", "B", "C"):
        point = station.rps_point(role)
        nominal[role] = np.asarray(point.nominal_work_mm, dtype=float)
        measured[role] = in_frame(identity, by_name[point.name])
    T_work_base = solve_321(nominal, measured, method=workpiece_method).T_work_base
    return np.array([in_frame(T_work_base, by_name[p.name]) for p in station.points])


def calibration_errors(
    station: StationConfig,
    calibration: CellCalibration,
    truth: CellTruth,
    T_true_base: FloatArray | None = None,
) -> dict[str, Any]:
    """How far a calibration is from the simulator's truth (mm, deg).

    ``T_true_base`` maps the calibration's base frame into the true one (a robot
    calibration's base frame is its own, see ``docs/robot_calibration.md``); identity by
    default.
    """
    he = calibration.T_flange_flex
    G = np.eye(4) if T_true_base is None else T_true_base
    stationary = {}
    for name, T_true in truth.T_base_sensor.items():
        T = G @ calibration.T_base_sensor(name)
        # The error that matters: where the sensor puts a point at its stand-off.
        standoff = np.array([0.0, 0.0, station.sensor(name).standoff_mm, 1.0])
        stationary[name] = float(np.linalg.norm((T @ standoff - T_true @ standoff)[:3]))
    values = np.array(list(stationary.values()))
    residual = (
        calibration.flexible.residual_rms_mm
        if calibration.robot is None
        else calibration.robot.residual_rms_mm
    )
    return {
        "hand_eye_translation_mm": float(np.linalg.norm(he[:3, 3] - truth.T_flange_flex[:3, 3])),
        "hand_eye_rotation_deg": rotation_between_deg(he[:3, :3], truth.T_flange_flex[:3, :3]),
        "hand_eye_residual_rms_mm": residual,
        "stationary_error_at_standoff_mm": stationary,
        "stationary_error_mean_mm": float(values.mean()),
        "stationary_error_max_mm": float(values.max()),
    }


def _product_plan(n_compensate: int, n_evaluate: int) -> list[tuple[str, int, float]]:
    """``(serial, seed, day)`` of each product: compensation ones hourly on day 0, then one
    a day for the follow-up."""
    plan = [(f"C{i + 1:03d}", i + 1, i / 24.0) for i in range(n_compensate)]
    plan += [(f"E{j + 1:03d}", 1000 + j + 1, float(j + 1)) for j in range(n_evaluate)]
    return plan


def calibrate_robot(
    station: StationConfig,
    driver: SimDriver,
    T_flange_sensor0: FloatArray,
    n_scans: int = ROBOT_SCANS,
    seed: int = 0,
) -> tuple[RobotCalibration, dict[str, Any]]:
    """Plan, scan and identify the robot; the calibration and a JSON summary.

    The plan starts from the design sphere centres and ``T_flange_sensor0`` (the paper's
    flow's hand-eye), choosing from ``10 n_scans`` candidates per sphere (at least 200);
    the certified distance is the cell's certificate. The summary holds the plan's
    predictions, what the scans gave, the identification's figures and its accuracy
    against the simulator's truth over 200 random work poses (working point at the
    stand-off, and flange in the hand-eye's gauge; median and p95, mm).
    """
    if len(station.spheres) < 2:
        raise InputError("the robot calibration needs two standard spheres", "spheres")
    nominal = chain_from_config(station.robot)
    flex = station.flexible_sensor
    pair = (station.spheres[0].name, station.spheres[1].name)
    spheres = [
        (s.name, np.asarray(s.centre_base_mm, dtype=float), s.radius_mm)
        for s in station.spheres[:2]
    ]
    started = time.perf_counter()
    plan = plan_scans(
        nominal,
        T_flange_sensor0,
        spheres,
        flex.laser_plane.as_tuple(),
        flex.standoff_mm,
        n_scans,
        seed,
        n_candidates=max(200, 10 * n_scans),
    )
    plan_s = time.perf_counter() - started
    skipped: list[int] = []
    scans = capture_robot_scans(driver, plan, skipped)
    distance = driver.cell.certified_sphere_distance_mm(*pair)
    started = time.perf_counter()
    robot = identify_robot(nominal, scans, T_flange_sensor0, distance, sphere_pair=pair)
    identify_s = time.perf_counter() - started
    truth = driver.cell.truth
    Q = random_work_joints(nominal, 200, seed + 1000)
    before = robot_accuracy(
        truth.robot,
        truth.T_flange_flex,
        nominal.flange_poses(Q),
        T_flange_sensor0,
        Q,
        flex.standoff_mm,
    )
    after = robot_accuracy(
        truth.robot,
        truth.T_flange_flex,
        robot.flange_poses_from_joints(Q),
        robot.T_flange_sensor,
        Q,
        flex.standoff_mm,
    )

    def stats(values: FloatArray) -> dict[str, float]:
        return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95))}

    summary = {
        "T_true_base": [[float(v) for v in row] for row in after.T_true_model],
        "plan": {
            "scans": len(plan.spheres),
            "candidates": plan.candidates,
            "condition_number": plan.condition_number,
            "noise_amplification": plan.noise_amplification,
            "expected_flange_error_mm": plan.expected_flange_error_mm,
            "seconds": plan_s,
        },
        "scans_used": len(scans),
        "scans_skipped": skipped,
        "certified_distance_mm": distance,
        "identification_seconds": identify_s,
        "residual_rms_mm": robot.residual_rms_mm,
        "held_out_rms_mm": robot.held_out_rms_mm,
        "mismatch_threshold_mm": robot.mismatch_threshold_mm,
        "model_mismatch": robot.model_mismatch,
        "terms": robot.terms,
        "model_selection": robot.as_json()["model_selection"],
        "condition_number": robot.condition_number,
        "kept": len(robot.kept),
        "dropped": robot.dropped,
        "expected_flange_error_mm": robot.expected_flange_error_mm,
        "expected_point_error_mm": robot.expected_point_error_mm,
        "warnings": robot.warnings,
        "point_error_mm": {"nominal": stats(before.point_mm), "identified": stats(after.point_mm)},
        "flange_error_mm": {
            "nominal": stats(before.flange_mm),
            "identified": stats(after.flange_mm),
        },
    }
    return robot, summary


def run_study(
    seed: int,
    n_compensate: int = 10,
    n_evaluate: int = 30,
    methods: Sequence[str] = (*METHODS, "robot"),
    station: StationConfig | None = None,
    params: SimParams | None = None,
    robot_scans: int = ROBOT_SCANS,
) -> dict[str, Any]:
    """Calibrate, compensate and evaluate a simulated cell; a JSON-safe report.

    Method ``"robot"`` adds the robot calibration to the default method's flow;
    its scans are taken after the paper's captures, so the other methods' data are the
    same with or without it.

    Returns
    -------
    dict
        ``{"seed", "n_compensate", "n_evaluate", "points", "paper_table_1",
        "methods": {method: {"calibration": errors vs truth, "offsets_mm",
        "before": accuracy answer, "after": accuracy answer}}}``; the accuracy answers are
        the contract's (``hvi solve accuracy``) for the evaluation products, without and
        with the compensation offsets. Method ``"robot"`` also has ``"robot"``: the
        summary of :func:`calibrate_robot`; its ``"before"`` is the answer without any CMM
        offset.
    """
    station = station or load_station()
    driver = SimDriver(station, seed, params)
    log = JointLog(driver)
    scans = capture_sphere_scans(log)
    captures = [capture_stationary(log, s.name) for s in station.stationary_sensors]
    centres = sphere_centres(station, scans)
    holes = find_target_holes(station, captures)
    robot: RobotCalibration | None = None
    robot_summary: dict[str, Any] = {}
    if "robot" in methods:
        seed_calibration = calibrate(station, scans, centres, captures, holes, "default")
        robot, robot_summary = calibrate_robot(
            station, driver, seed_calibration.T_flange_flex, robot_scans, seed
        )

    readings, cmm = [], []
    for serial, product_seed, day in _product_plan(n_compensate, n_evaluate):
        driver.load_product(serial, product_seed, day)
        readings.append(capture_product(log))
        driver.unload_product()
        values = driver.cell.cmm_measure(serial, product_seed)
        cmm.append([values[p.name] for p in station.points])
    cmm_mm = np.array(cmm)
    names = [p.name for p in station.points]

    report: dict[str, Any] = {
        "seed": seed,
        "n_compensate": n_compensate,
        "n_evaluate": n_evaluate,
        "points": names,
        "paper_table_1": PAPER_TABLE_1,
        "methods": {},
    }
    for method in methods:
        calibration = calibrate(
            station,
            scans,
            centres,
            captures,
            holes,
            method,
            robot if method == "robot" else None,
            log,
        )
        hybrid = np.array(
            [
                hybrid_work_points(station, calibration, r, WORKPIECE_METHOD[method])
                for r in readings
            ]
        )
        comp, evaluation = slice(0, n_compensate), slice(n_compensate, None)
        offsets = offsets_from_products(hybrid[comp], cmm_mm[comp])
        before = evaluate_accuracy(names, hybrid[evaluation], cmm_mm[evaluation], None)
        after = evaluate_accuracy(names, hybrid[evaluation], cmm_mm[evaluation], offsets)
        gauge = None
        if method == "robot":
            gauge = np.asarray(robot_summary["T_true_base"], dtype=float)
        report["methods"][method] = {
            "calibration": calibration_errors(station, calibration, driver.cell.truth, gauge),
            "offsets_mm": [[float(v) for v in row] for row in offsets],
            "before": before.as_contract(),
            "after": after.as_contract(),
        }
        if method == "robot":
            report["methods"][method]["robot"] = robot_summary
    return report


def _bin_label(entry: Mapping[str, Any]) -> str:
    lo, hi = entry.get("range_mm", entry.get("range", (None, None)))
    if hi is None:
        return f"> {lo:g}"
    if lo is None:
        return f"< {hi:g}"
    return f"[{lo:g}, {hi:g}]"


def _cell(count: int, total: int) -> str:
    return f"{count:>4} {100.0 * count / total:6.2f}%"


def format_report(report: Mapping[str, Any]) -> str:
    """The study as text: per method, the paper's Table 1 next to before and after; for
    the robot calibration, its figures and its bins without CMM offsets beside the paper's
    flow (before and after the offsets)."""
    vectors = 3 * len(report["points"])
    lines = [
        f"Simulated cell, seed {report['seed']}: offsets from {report['n_compensate']} "
        f"products, evaluated on {report['n_evaluate']} more ({len(report['points'])} points, "
        f"{vectors} vectors). Paper: Table 1 (174 vectors, 30 products)."
    ]
    paper = report["paper_table_1"]
    methods = report["methods"]
    for method, result in methods.items():
        if method == "robot":
            continue
        cal = result["calibration"]
        lines += [
            "",
            f"== method {method}: hand-eye off by {cal['hand_eye_translation_mm']:.3f} mm and "
            f"{cal['hand_eye_rotation_deg']:.4f} deg; stationary sensors off by "
            f"{cal['stationary_error_mean_mm']:.2f} mm mean, "
            f"{cal['stationary_error_max_mm']:.2f} mm max (at their stand-off)",
        ]
        for key, title in (("deviation_bins", "|deviation| (mm)"), ("correlation_bins", "r")):
            lines.append(f"{title:<18} {'paper':>13} {'before':>13} {'after':>13}")
            paper_total = sum(paper[key])
            for k, entry in enumerate(result["after"][key]):
                cells = [
                    _cell(paper[key][k], paper_total),
                    _cell(result["before"][key][k]["count"], vectors),
                    _cell(entry["count"], vectors),
                ]
                lines.append(f"{_bin_label(entry):<18} " + " ".join(f"{c:>13}" for c in cells))
    if "robot" in methods:
        lines += _format_robot(methods, paper, vectors)
    return "\n".join(lines)


def _within(bins: Sequence[Mapping[str, Any]], vectors: int) -> str:
    inside = sum(int(b["count"]) for b in bins[:-1])
    return f"{inside}/{vectors} = {100.0 * inside / vectors:.1f}%"


def _format_robot(methods: Mapping[str, Any], paper: Mapping[str, Any], vectors: int) -> list[str]:
    result = methods["robot"]
    info = result["robot"]
    cal = result["calibration"]
    plan = info["plan"]
    point, flange = info["point_error_mm"], info["flange_error_mm"]
    lines = [
        "",
        f"== robot calibration (issue 9), NO CMM offsets: {info['scans_used']} scans of "
        f"{plan['scans']} planned (condition number {plan['condition_number']:.0f}, "
        f"expected flange error {plan['expected_flange_error_mm']:.3f} mm); identified in "
        f"{info['identification_seconds']:.1f} s, residual RMS {info['residual_rms_mm']:.4f} mm, "
        f"{info['kept']} parameters kept, {len(info['dropped'])} combinations dropped",
        f"   model {' + '.join(info['terms'])}; held-out RMS {info['held_out_rms_mm']:.4f} mm "
        f"(5-fold CV; limit {info['mismatch_threshold_mm']:.4f} mm"
        + (", MODEL MISMATCH)" if info["model_mismatch"] else ")"),
        f"   over 200 random work poses (base frame registered), median / p95 mm: working "
        f"point {point['nominal']['median']:.3f} / {point['nominal']['p95']:.3f} nominal -> "
        f"{point['identified']['median']:.3f} / {point['identified']['p95']:.3f} identified; "
        f"flange {flange['nominal']['median']:.3f} / {flange['nominal']['p95']:.3f} -> "
        f"{flange['identified']['median']:.3f} / {flange['identified']['p95']:.3f}",
        f"   stationary sensors off by {cal['stationary_error_mean_mm']:.2f} mm mean, "
        f"{cal['stationary_error_max_mm']:.2f} mm max (at their stand-off, base frame "
        "registered)",
    ]
    flows = [(m, methods[m]) for m in ("paper", "default") if m in methods]
    header = [f"{'paper':>13}"]
    for m, _ in flows:
        header += [f"{m + ' before':>15}", f"{m + ' +CMM':>15}"]
    header.append(f"{'robot no CMM':>15}")
    key = "deviation_bins"
    lines.append(f"{'|deviation| (mm)':<18} " + " ".join(header))
    paper_total = sum(paper[key])
    for k, entry in enumerate(result["before"][key]):
        cells = [f"{_cell(paper[key][k], paper_total):>13}"]
        for _, flow in flows:
            cells += [
                f"{_cell(flow['before'][key][k]['count'], vectors):>15}",
                f"{_cell(flow['after'][key][k]['count'], vectors):>15}",
            ]
        cells.append(f"{_cell(entry['count'], vectors):>15}")
        lines.append(f"{_bin_label(entry):<18} " + " ".join(cells))
    within = [f"robot no CMM {_within(result['before'][key], vectors)}"]
    for m, flow in flows:
        within.append(f"{m} before {_within(flow['before'][key], vectors)}")
        within.append(f"{m} +CMM {_within(flow['after'][key], vectors)}")
    lines.append("within +-0.5 mm: " + "; ".join(within) + " (target: >= 95% without CMM)")
    return lines
