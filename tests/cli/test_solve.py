"""``hvi solve KIND FILE.json``: every command, valid and invalid files, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from backend.cli import app
from backend.engine.holes import dot_grid_holes_mm
from tests.utils.bodies import VALID_SOLVES, stationary_body, valid_solve

runner = CliRunner()


def run(tmp_path: Path, kind: str, body: Any, name: str = "body.json") -> tuple[int, Any]:
    path = tmp_path / name
    path.write_text(body if isinstance(body, str) else json.dumps(body))
    result = runner.invoke(app, ["solve", kind, str(path)])
    assert "Traceback" not in result.output
    return result.exit_code, json.loads(result.stdout)


@pytest.mark.parametrize("case", VALID_SOLVES)
def test_valid_files_are_solved(tmp_path: Path, case: str) -> None:
    kind, body, check = valid_solve(case)
    code, answer = run(tmp_path, kind, body)
    assert code == 0
    check(answer)


def test_image_paths_are_relative_to_the_file(tmp_path: Path) -> None:
    body, _ = stationary_body(seed=1)
    body["flex"].pop("hole_centres_px")
    body["flex"]["image"] = "captures/flex.png"
    (tmp_path / "captures").mkdir()
    (tmp_path / "captures" / "flex.png").write_bytes(b"\x89PNG broken")
    code, answer = run(tmp_path, "stationary", body)
    # The file was found next to body.json (it is just not a PNG).
    assert code == 2
    assert answer == {"error": "not a readable image (PNG expected)", "field": "flex.image"}


@pytest.mark.parametrize(
    ("kind", "body", "field"),
    [
        ("flexible", {"scans": []}, "scans"),
        ("stationary", {"T_base_flange": {"xyzabc": [0, 0, 0, 0, 0]}}, "T_base_flange.xyzabc"),
        ("workpiece", {"nominal_work_mm": {}}, "measured_base_mm"),
        ("accuracy", {"points": ["a"], "hybrid_mm": [[[0, 0]]], "cmm_mm": []}, "hybrid_mm"),
        (
            "msa",
            {"study": "grr", "values_mm": [[1, 2], [3, "x"]], "tolerance_mm": 1},
            "values_mm[1][1]",
        ),
        ("msa", '{"study": "type1", "values_mm": [NaN], "reference_mm": 0}', "values_mm[0]"),
        ("calibrate", {}, "kind"),
        ("workpiece", [1, 2, 3], ""),
        ("workpiece", '{"nominal_work_mm": {"A": [NaN, 0, 0]}}', "nominal_work_mm.A[0]"),
        ("workpiece", "{not json", "file"),
    ],
)
def test_bad_input_exits_2_with_the_field(tmp_path: Path, kind, body, field) -> None:
    code, answer = run(tmp_path, kind, body)
    assert code == 2
    assert set(answer) == {"error", "field"}
    assert answer["field"] == field


def test_a_missing_file_exits_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["solve", "workpiece", str(tmp_path / "nothing.json")])
    assert result.exit_code == 2
    assert json.loads(result.stdout)["field"] == "file"


def test_the_installed_command_answers_without_a_traceback(tmp_path: Path) -> None:
    path = tmp_path / "wp.json"
    path.write_text(json.dumps({"nominal_work_mm": {"A": [0, 0, 0]}}))
    done = subprocess.run(
        [sys.executable, "-m", "backend", "solve", "workpiece", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    assert json.loads(done.stdout) == {
        "error": "this field is required",
        "field": "measured_base_mm",
    }
    assert "Traceback" not in done.stderr


REALDATA = Path(__file__).resolve().parents[2].parent / "shared" / "realdata" / "circlegrid-10x10"


@pytest.mark.skipif(
    not (REALDATA / "images").is_dir(), reason=f"real photographs not found at {REALDATA}"
)
def test_a_real_photograph_of_a_square_dot_grid_needs_the_face_side(tmp_path: Path) -> None:
    # 10 x 10 dots at 25.4 mm, the big one at the origin (REALDATA/SOURCE.md); both cameras
    # given the same photograph of the print, seen from its printed (+z) side.
    holes = dot_grid_holes_mm(10, 10, 25.4, 12.7, 25.4)
    K = [[542.324, 0.0, 320.474], [0.0, 543.515, 226.039], [0.0, 0.0, 1.0]]
    image = str(REALDATA / "images" / "5.png")
    eye = np.eye(4).tolist()
    body: dict[str, Any] = {
        "T_base_flange": eye,
        "T_flange_flex": eye,
        "target": {
            "holes_front_mm": holes.tolist(),
            "holes_back_mm": holes.tolist(),
            "T_front_back": eye,
        },
        "flex": {"K": K, "image": image},
        "stationary": {"K": K, "image": image},
    }
    code, answer = run(tmp_path, "stationary", body)
    assert code == 2 and answer["field"] == "flex.image"
    assert "ambiguous" in answer["error"] and "face_toward_camera" in answer["error"]
    body["flex"]["face_toward_camera"] = body["stationary"]["face_toward_camera"] = True
    code, answer = run(tmp_path, "stationary", body)
    assert code == 0, answer
    found = np.array(answer["hole_centres_px"]["flex"])
    assert found == pytest.approx(np.array(answer["hole_centres_px"]["stationary"]))
    np.testing.assert_allclose(answer["T_base_sensor"], eye, atol=1e-9)
    grey = cv2.cvtColor(cv2.imread(image), cv2.COLOR_BGR2GRAY)
    ok, theirs = cv2.findCirclesGrid(grey, (10, 10), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    assert ok
    theirs = theirs.reshape(-1, 2)
    theirs = theirs[np.linalg.norm(found[:, None] - theirs[None], axis=2).argmin(axis=1)]

    def homography_rms(uv: np.ndarray) -> float:
        H, _ = cv2.findHomography(holes[:, :2], uv, 0)
        q = np.column_stack([holes[:, :2], np.ones(len(holes))]) @ H.T
        return float(np.sqrt(np.mean(np.sum((q[:, :2] / q[:, 2:] - uv) ** 2, axis=1))))

    assert homography_rms(found) <= homography_rms(theirs)
    body["stationary"]["face_toward_camera"] = "true"
    code, answer = run(tmp_path, "stationary", body)
    assert (code, answer["field"]) == (2, "stationary.face_toward_camera")
