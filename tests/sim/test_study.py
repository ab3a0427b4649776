"""``hvi sim export`` and ``hvi sim study`` on a reduced cell (three stationary sensors,
quarter-resolution cameras) so that they run in seconds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from backend.cli import app
from backend.engine import contract
from backend.sim.study import format_report, run_study
from backend.station.config import StationConfig, load_station
from backend.station.file_driver import FileDriver

FULL = load_station()
RPS_SENSORS = {FULL.rps_point(role).sensor for role in "ABC"}


def reduced() -> StationConfig:
    return FULL.model_copy(
        update={
            "sensors": tuple(
                s for s in FULL.sensors if s.kind == "flexible" or s.name in RPS_SENSORS
            ),
            "points": tuple(
                p for p in FULL.points if p.sensor == "flex" or p.sensor in RPS_SENSORS
            ),
        }
    )


@pytest.fixture(scope="module")
def station_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("station") / "reduced.yaml"
    path.write_text(yaml.safe_dump(reduced().model_dump(mode="json"), sort_keys=False))
    return path


def test_export_writes_a_solvable_calibration_set(tmp_path: Path, station_yaml: Path) -> None:
    out = tmp_path / "set"
    result = CliRunner().invoke(
        app,
        [
            "sim",
            "export",
            str(out),
            "--seed",
            "4",
            "--products",
            "1",
            "--station",
            str(station_yaml),
            "--image-scale",
            "0.25",
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["stationary_sensors"] == 3
    truth = json.loads((out / "truth.json").read_text())
    flexible = contract.solve("flexible", json.loads((out / "flexible.json").read_text()), out)
    T_truth = np.array(truth["T_flange_flex"])
    assert np.linalg.norm(np.array(flexible["T_flange_sensor"])[:3, 3] - T_truth[:3, 3]) < 3.0
    for name in RPS_SENSORS:
        body = json.loads((out / "stationary" / f"{name}.json").read_text())
        assert (out / "stationary" / body["stationary"]["image"]).exists()
        answer = contract.solve("stationary", body, out / "stationary")
        error = (
            np.array(answer["T_base_sensor"])[:3, 3] - np.array(truth["T_base_sensor"][name])[:3, 3]
        )
        assert np.linalg.norm(error) < 8.0
    workpiece = contract.solve("workpiece", json.loads((out / "workpiece.json").read_text()), out)
    assert set(workpiece["residuals_mm"]) == {"A", "B", "C"}
    product = json.loads((out / "products" / "P0001.json").read_text())
    assert len(product["readings"]) == len(reduced().points)
    cmm = json.loads((out / "products" / "P0001_cmm.json").read_text())["cmm_mm"]
    np.testing.assert_allclose(
        cmm["P01"], truth["products"]["P0001"]["points_work_mm"]["P01"], atol=0.03
    )
    replay = FileDriver(out / "captures" / "calibration")
    assert replay.station.name == "paper_cell"
    assert len(replay.steps) == 10 + 3


def test_study_reproduces_the_papers_finding_in_kind() -> None:
    report = run_study(3, 10, 12, methods=("default",), station=reduced().with_image_scale(0.25))
    result = report["methods"]["default"]
    before = np.abs([v["mean_deviation_mm"] for v in result["before"]["per_vector"]])
    after = np.abs([v["mean_deviation_mm"] for v in result["after"]["per_vector"]])
    # Systematic deviations of millimetres before compensation, tenths after.
    assert np.median(before) > 0.3 and before.max() > 1.0
    assert np.mean(after <= 0.3) > 0.8 and after.max() < 0.6
    assert sum(b["count"] for b in result["after"]["deviation_bins"]) == len(before)
    assert result["calibration"]["hand_eye_translation_mm"] < 3.0


def test_study_cli_is_deterministic_for_a_seed(station_yaml: Path) -> None:
    argv = [
        "sim",
        "study",
        "--seed",
        "2",
        "--compensate",
        "3",
        "--evaluate",
        "3",
        "--json",
        "--station",
        str(station_yaml),
        "--image-scale",
        "0.2",
        "--no-robot",
    ]
    first, second = CliRunner().invoke(app, argv), CliRunner().invoke(app, argv)
    assert first.exit_code == 0, first.output
    assert first.output == second.output
    report = json.loads(first.output)
    assert set(report["methods"]) == {"paper", "default"}
    assert {"deviation_bins", "correlation_bins", "per_vector", "offsets_mm"} <= set(
        report["methods"]["paper"]["after"]
    )
    text = format_report(report)
    assert "== method paper" in text and "[0, 0.1]" in text and "37  21.26%" in text
    bad = CliRunner().invoke(app, ["sim", "study", "--station", "/nonexistent.yaml"])
    assert bad.exit_code == 2
    assert json.loads(bad.output)["field"] == "path"


def test_study_with_the_robot_calibration_needs_no_cmm_offsets() -> None:
    report = run_study(
        5,
        3,
        4,
        methods=("default", "robot"),
        station=reduced().with_image_scale(0.2),
        robot_scans=24,
    )
    robot, default = report["methods"]["robot"], report["methods"]["default"]
    info = robot["robot"]
    assert info["scans_used"] >= 22 and info["residual_rms_mm"] < 0.05
    # The arm's periodic transmission error (issue 20, 2-6 mdeg per joint) is more than 24
    # scans determine: 0.103 mm median on this seed, against 0.1 before the arm had it.
    assert info["point_error_mm"]["identified"]["median"] < 0.15
    assert info["held_out_rms_mm"] is not None and info["terms"][0] == "geometry"
    assert "held-out RMS" in format_report(report)
    assert info["point_error_mm"]["nominal"]["median"] > 0.7
    before = np.abs([v["mean_deviation_mm"] for v in robot["before"]["per_vector"]])
    paper_flow = np.abs([v["mean_deviation_mm"] for v in default["before"]["per_vector"]])
    # Without any CMM offset, at the paper flow's compensated level (tenths), far below
    # the paper flow's own uncompensated deviations.
    assert np.mean(before <= 0.5) >= 0.95
    assert np.median(before) < 0.5 * np.median(paper_flow)
    text = format_report(report)
    assert "robot calibration (issue 9), NO CMM offsets" in text and "robot no CMM" in text
