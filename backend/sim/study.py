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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.engine.accuracy import evaluate_accuracy
from backend.engine.compensation import offsets_from_products
from backend.engine.frames import FloatArray, rotation_between_deg
from backend.engine.handeye import HandEyeResult, solve_flexible
from backend.engine.holes import hole_centres_from_image
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.engine.stationary import StationaryResult, solve_stationary
from backend.engine.unification import work_from_flexible, work_from_stationary
from backend.engine.workpiece import solve_321
from backend.sim.cell import CellTruth, SimParams
from backend.station.captures import (
    PointCapture,
    SphereScan,
    StationaryCapture,
    capture_product,
    capture_sphere_scans,
    capture_stationary,
)
from backend.station.config import StationConfig, load_station
from backend.station.sim_driver import SimDriver

METHODS = ("paper", "default")
#: The 3-2-1 solver each method uses: the paper's penalty (Eq. 5) or the engine's SO(3) one.
WORKPIECE_METHOD = {"paper": "penalty", "default": "so3"}

#: Table 1 of the paper (174 vectors, 30 products after compensation).
PAPER_TABLE_1 = {
    "deviation_bins": [37, 82, 49, 6, 0],
    "correlation_bins": [28, 58, 63, 10, 15],
}


@dataclass(frozen=True)
class CellCalibration:
    """One global calibration of the cell (flexible hand-eye and every stationary sensor)."""

    method: str
    flexible: HandEyeResult
    stationary: dict[str, StationaryResult]

    @property
    def T_flange_flex(self) -> FloatArray:
        return self.flexible.T_flange_sensor

    def T_base_sensor(self, sensor: str) -> FloatArray:
        return self.stationary[sensor].T_base_sensor


@dataclass(frozen=True)
class TargetHoles:
    """Hole centres (raw pixels) found in one stationary capture's two images."""

    px_flex: FloatArray
    px_stationary: FloatArray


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


def find_target_holes(
    station: StationConfig, captures: Sequence[StationaryCapture]
) -> dict[str, TargetHoles]:
    """The hole centres of every stationary capture (front face by flex, back by sensor)."""
    target = station.target
    flex = station.flexible_sensor
    out = {}
    for capture in captures:
        sensor = station.sensor(capture.sensor)
        px_flex = hole_centres_from_image(
            capture.flex_image,
            flex.K_array(),
            flex.dist_array(),
            target.holes_front_mm,
            "flex.image",
        ).centres_px
        px_stat = hole_centres_from_image(
            capture.stationary_image,
            sensor.K_array(),
            sensor.dist_array(),
            target.holes_back_mm,
            "stationary.image",
        ).centres_px
        out[capture.sensor] = TargetHoles(px_flex, px_stat)
    return out


def calibrate(
    station: StationConfig,
    scans: Sequence[SphereScan],
    centres_sensor_mm: FloatArray,
    captures: Sequence[StationaryCapture],
    holes: Mapping[str, TargetHoles],
    method: str,
) -> CellCalibration:
    """The cell's global calibration by ``method`` from its captures (section 3)."""
    flexible = solve_flexible(
        np.stack([s.T_base_flange for s in scans]),
        centres_sensor_mm,
        [s.motion for s in scans],
        method=method,
    )
    target = station.target
    flex = station.flexible_sensor
    stationary = {}
    for capture in captures:
        sensor = station.sensor(capture.sensor)
        stationary[capture.sensor] = solve_stationary(
            capture.T_base_flange,
            flexible.T_flange_sensor,
            np.asarray(target.holes_front_mm),
            np.asarray(target.holes_back_mm),
            target.T_front_back_array(),
            flex.K_array(),
            flex.dist_array(),
            holes[capture.sensor].px_flex,
            sensor.K_array(),
            sensor.dist_array(),
            holes[capture.sensor].px_stationary,
            method=method,
        )
    return CellCalibration(method, flexible, stationary)


def hybrid_work_points(
    station: StationConfig,
    calibration: CellCalibration,
    readings: Sequence[PointCapture],
    workpiece_method: str,
) -> FloatArray:
    """One product's feature points in its work frame, ``(P, 3)`` mm (Eq. 1-5).

    The RPS points, unified in the base frame, fix the work frame by the 3-2-1 rule; every
    point is then mapped by Eq. 1 (flexible) or Eq. 2 (stationary).
    """
    identity = np.eye(4)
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
    station: StationConfig, calibration: CellCalibration, truth: CellTruth
) -> dict[str, Any]:
    """How far a calibration is from the simulator's truth (mm, deg)."""
    he = calibration.T_flange_flex
    stationary = {}
    for name, T_true in truth.T_base_sensor.items():
        T = calibration.T_base_sensor(name)
        # The error that matters: where the sensor puts a point at its stand-off.
        standoff = np.array([0.0, 0.0, station.sensor(name).standoff_mm, 1.0])
        stationary[name] = float(np.linalg.norm((T @ standoff - T_true @ standoff)[:3]))
    values = np.array(list(stationary.values()))
    return {
        "hand_eye_translation_mm": float(np.linalg.norm(he[:3, 3] - truth.T_flange_flex[:3, 3])),
        "hand_eye_rotation_deg": rotation_between_deg(he[:3, :3], truth.T_flange_flex[:3, :3]),
        "hand_eye_residual_rms_mm": calibration.flexible.residual_rms_mm,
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


def run_study(
    seed: int,
    n_compensate: int = 10,
    n_evaluate: int = 30,
    methods: Sequence[str] = METHODS,
    station: StationConfig | None = None,
    params: SimParams | None = None,
) -> dict[str, Any]:
    """Calibrate, compensate and evaluate a simulated cell; a JSON-safe report.

    Returns
    -------
    dict
        ``{"seed", "n_compensate", "n_evaluate", "points", "paper_table_1",
        "methods": {method: {"calibration": errors vs truth, "offsets_mm",
        "before": accuracy answer, "after": accuracy answer}}}``; the accuracy answers are
        the contract's (``hvi solve accuracy``) for the evaluation products, without and
        with the compensation offsets.
    """
    station = station or load_station()
    driver = SimDriver(station, seed, params)
    scans = capture_sphere_scans(driver)
    captures = [capture_stationary(driver, s.name) for s in station.stationary_sensors]
    centres = sphere_centres(station, scans)
    holes = find_target_holes(station, captures)

    readings, cmm = [], []
    for serial, product_seed, day in _product_plan(n_compensate, n_evaluate):
        driver.load_product(serial, product_seed, day)
        readings.append(capture_product(driver))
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
        calibration = calibrate(station, scans, centres, captures, holes, method)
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
        report["methods"][method] = {
            "calibration": calibration_errors(station, calibration, driver.cell.truth),
            "offsets_mm": [[float(v) for v in row] for row in offsets],
            "before": before.as_contract(),
            "after": after.as_contract(),
        }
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
    """The study as text: per method, the paper's Table 1 next to before and after."""
    vectors = 3 * len(report["points"])
    lines = [
        f"Simulated cell, seed {report['seed']}: offsets from {report['n_compensate']} "
        f"products, evaluated on {report['n_evaluate']} more ({len(report['points'])} points, "
        f"{vectors} vectors). Paper: Table 1 (174 vectors, 30 products)."
    ]
    paper = report["paper_table_1"]
    for method, result in report["methods"].items():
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
    return "\n".join(lines)
