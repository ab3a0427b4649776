"""``hvi sim export``: a full calibration set of the simulated cell, as files.

Layout of ``DIR``::

    flexible.json            hvi solve flexible: the ten sphere scans with their profiles
    stationary/S01.json      hvi solve stationary, one per stationary sensor; its
    stationary/S01_flex.png  images beside it (front face by the flexible sensor,
    stationary/S01.png       back face by S01); T_flange_flex is flexible.json's answer
    workpiece.json           hvi solve workpiece: the RPS points of the first product
    products/P0001.json      raw readings of a product, as the PLC bridge posts them
    products/P0001_cmm.json  the CMM's reading of the same part (work frame)
    captures/calibration/    the same captures in the file driver's layout
    captures/P0001/          (backend/station/file_driver.py), with station.yaml
    truth.json               the simulator's truth: hand-eye, mounts, spheres, parts

Every JSON file is the contract's input (``../shared/CONTRACT.md``); paths inside are
relative to the file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from backend.engine import contract
from backend.engine.frames import FloatArray, as_nested_list
from backend.engine.unification import base_from_stationary
from backend.sim.cell import PointReading, SimParams
from backend.sim.driver import SimDriver
from backend.station.captures import (
    PointCapture,
    capture_product,
    capture_sphere_scans,
    capture_stationary,
)
from backend.station.config import FACE_TOWARD_CAMERA, StationConfig, load_station
from backend.station.file_driver import FileRecorder


def _profile_json(profile: FloatArray) -> list[list[float] | None]:
    return [None if not np.all(np.isfinite(row)) else [float(v) for v in row] for row in profile]


def _write_json(path: Path, body: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(body, indent=1) + "\n", encoding="utf-8")


def _write_station(directory: Path, station: StationConfig) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    text = yaml.safe_dump(station.model_dump(mode="json"), sort_keys=False, width=100)
    (directory / "station.yaml").write_text(text, encoding="utf-8")


def product_json(serial: str, readings: list[PointCapture]) -> dict[str, Any]:
    """A product's raw readings as the PLC bridge posts them."""
    return {
        "serial": serial,
        "readings": [
            PointReading(r.point, r.sensor, r.p_sensor_mm, r.T_base_flange).as_json()
            for r in readings
        ],
    }


def export_calibration_set(
    directory: Path,
    seed: int,
    n_products: int = 3,
    station: StationConfig | None = None,
    params: SimParams | None = None,
) -> dict[str, Any]:
    """Write the simulated cell's calibration set to ``directory``; returns a summary.

    The flexible hand-eye used in the stationary files is the engine's answer to
    ``flexible.json`` (the project's default method), as a technician's would be.
    """
    station = station or load_station()
    directory = Path(directory)
    driver = SimDriver(station, seed, params)
    calibration_dir = directory / "captures" / "calibration"
    _write_station(calibration_dir, station)
    recorder = FileRecorder(driver, calibration_dir)

    scans = capture_sphere_scans(recorder)
    flexible_body = {
        "sphere_radius_mm": station.spheres[0].radius_mm,
        "scans": [
            {
                "T_base_flange": as_nested_list(s.T_base_flange),
                "motion": s.motion,
                "profile_mm": _profile_json(s.profile_mm),
            }
            for s in scans
        ],
    }
    _write_json(directory / "flexible.json", flexible_body)
    flexible = contract.solve("flexible", flexible_body, directory)

    target = station.target
    flex = station.flexible_sensor
    T_base_sensor: dict[str, FloatArray] = {}
    for sensor in station.stationary_sensors:
        capture = capture_stationary(recorder, sensor.name)
        folder = directory / "stationary"
        folder.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(folder / f"{sensor.name}_flex.png"), capture.flex_image)
        cv2.imwrite(str(folder / f"{sensor.name}.png"), capture.stationary_image)
        body = {
            "T_base_flange": as_nested_list(capture.T_base_flange),
            "T_flange_flex": flexible["T_flange_sensor"],
            "target": {
                "holes_front_mm": [list(h) for h in target.holes_front_mm],
                "holes_back_mm": [list(h) for h in target.holes_back_mm],
                "T_front_back": as_nested_list(target.T_front_back_array()),
            },
            "flex": {
                "K": as_nested_list(flex.K_array()),
                "dist": list(flex.dist),
                "image": f"{sensor.name}_flex.png",
                "face_toward_camera": FACE_TOWARD_CAMERA,
            },
            "stationary": {
                "K": as_nested_list(sensor.K_array()),
                "dist": list(sensor.dist),
                "image": f"{sensor.name}.png",
                "face_toward_camera": FACE_TOWARD_CAMERA,
            },
        }
        _write_json(folder / f"{sensor.name}.json", body)
        answer = contract.solve("stationary", body, folder)
        T_base_sensor[sensor.name] = np.asarray(answer["T_base_sensor"], dtype=float)

    products_truth = {}
    for k in range(n_products):
        serial = f"P{k + 1:04d}"
        product_dir = directory / "captures" / serial
        _write_station(product_dir, station)
        clamped = driver.cell.load_product(serial, k + 1)
        readings = capture_product(FileRecorder(driver, product_dir))
        driver.unload_product()
        _write_json(directory / "products" / f"{serial}.json", product_json(serial, readings))
        cmm = driver.cell.cmm_measure(serial, k + 1)
        _write_json(
            directory / "products" / f"{serial}_cmm.json",
            {"serial": serial, "cmm_mm": {n: [float(c) for c in v] for n, v in cmm.items()}},
        )
        products_truth[serial] = {
            "seed": k + 1,
            "T_base_work": as_nested_list(clamped.T_base_work),
            "points_work_mm": {
                n: [float(c) for c in v]
                for n, v in zip(driver.cell.panels.names, clamped.part.points_work_mm, strict=True)
            },
        }
        if k == 0:
            by_name = {r.point: r for r in readings}
            measured = {}
            for role in ("A", "B", "C"):
                r = by_name[station.rps_point(role).name]
                p = base_from_stationary(T_base_sensor[r.sensor], r.p_sensor_mm)
                measured[role] = [float(v) for v in np.asarray(p)]
            nominal = {
                role: list(station.rps_point(role).nominal_work_mm) for role in ("A", "B", "C")
            }
            _write_json(
                directory / "workpiece.json",
                {"nominal_work_mm": nominal, "measured_base_mm": measured},
            )

    truth = {"seed": seed, **driver.cell.truth.as_json(), "products": products_truth}
    _write_json(directory / "truth.json", truth)
    return {
        "directory": str(directory),
        "seed": seed,
        "stationary_sensors": len(T_base_sensor),
        "products": n_products,
        "hand_eye_residual_rms_mm": flexible["residual_rms_mm"],
    }
