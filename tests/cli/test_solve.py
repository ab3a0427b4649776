"""``hvi solve KIND FILE.json``: every command, valid and invalid files, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from backend.cli import app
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
