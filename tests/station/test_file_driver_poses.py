"""A recording's poses in the three makers' forms: ``pose.txt`` (KUKA), ``pose_xyzwpr.txt``
(FANUC), ``pose_xyzq.txt`` (ABB) replay the same steps; malformed files are refused."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import (
    transform_from_xyzabc,
    xyzq_from_transform,
    xyzwpr_from_transform,
)
from backend.sim.driver import SimDriver
from backend.station.file_driver import FileDriver, FileRecorder, read_pose_file
from tests.station.test_drivers import PARAMS, STATION

FORMS = {"pose_xyzwpr.txt": xyzwpr_from_transform, "pose_xyzq.txt": xyzq_from_transform}


def _recording(directory: Path) -> list[np.ndarray]:
    """Steps at the first sphere's scan poses; the poses as recorded (pose.txt)."""
    recorder = FileRecorder(SimDriver(STATION, 3, PARAMS), directory)
    sensor = STATION.flexible_sensor.name
    for scan in STATION.spheres[0].scan_poses[:4]:
        recorder.move_to_pose(transform_from_xyzabc(scan.pose_xyzabc))
        recorder.capture_profile(sensor)
    steps = sorted((directory / "steps").iterdir())
    return [transform_from_xyzabc(np.loadtxt(step / "pose.txt")) for step in steps]


def test_fanuc_and_abb_pose_files_replay_the_recorded_steps(tmp_path: Path) -> None:
    recorded = _recording(tmp_path / "kuka")
    shutil.copytree(tmp_path / "kuka", tmp_path / "mixed")
    steps = sorted((tmp_path / "mixed" / "steps").iterdir())
    names = list(FORMS)
    for k, (step, T) in enumerate(zip(steps, recorded, strict=True)):
        name = names[k % 2]
        (step / "pose.txt").unlink()
        (step / name).write_text(" ".join(f"{v:.12f}" for v in FORMS[name](T)) + "\n")
    kuka, mixed = FileDriver(tmp_path / "kuka", STATION), FileDriver(tmp_path / "mixed", STATION)
    assert [s.T_base_flange is not None for s in mixed.steps] == [True] * len(recorded)
    sensor = STATION.flexible_sensor.name
    for T in recorded:
        mixed.move_to_pose(T)
        kuka.move_to_pose(T)
        assert mixed.current_step is not None and kuka.current_step is not None
        assert mixed.current_step.name == kuka.current_step.name
        assert np.abs(mixed.read_flange_pose() - T).max() < 1e-9
        np.testing.assert_array_equal(mixed.capture_profile(sensor), kuka.capture_profile(sensor))


def _step(tmp_path: Path) -> Path:
    step = tmp_path / "steps" / "001"
    step.mkdir(parents=True)
    return step


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("pose_xyzwpr.txt", "1000 0 1000 0 90\n", "must hold 6 finite numbers"),
        ("pose_xyzwpr.txt", "1000 0 1000 0 90 w\n", "must hold 6 numbers"),
        ("pose_xyzwpr.txt", "1000 0 1000 0 nan 0\n", "must hold 6 finite numbers"),
        ("pose_xyzq.txt", "1000 0 1000 1 0 0\n", "must hold 7 finite numbers"),
        ("pose_xyzq.txt", "1000 0 1000 1 0 0 0 0\n", "must hold 7 finite numbers"),
        ("pose_xyzq.txt", "1000 0 1000 1 1 0 0\n", "unit length"),
        ("pose_xyzq.txt", "1000 0 1000 0 0 0 0\n", "unit length"),
    ],
)
def test_a_malformed_pose_file_is_refused_naming_it(
    tmp_path: Path, name: str, text: str, message: str
) -> None:
    step = _step(tmp_path)
    (step / name).write_text(text)
    with pytest.raises(InputError, match=message) as info:
        FileDriver(tmp_path, STATION)
    assert info.value.field == str(step / name)


def test_two_pose_files_in_a_step_are_refused(tmp_path: Path) -> None:
    step = _step(tmp_path)
    (step / "pose.txt").write_text("1000 0 1000 0 90 0\n")
    (step / "pose_xyzq.txt").write_text("1000 0 1000 1 0 0 0\n")
    with pytest.raises(InputError, match=r"pose\.txt and pose_xyzq\.txt") as info:
        FileDriver(tmp_path, STATION)
    assert info.value.field == str(step)


def test_the_forms_read_one_pose_alike(tmp_path: Path) -> None:
    step = _step(tmp_path)
    assert read_pose_file(step) is None
    (step / "pose.txt").write_text("1000 -20 900 30 -60 170\n")
    T = read_pose_file(step)
    assert T is not None
    (step / "pose.txt").unlink()
    (step / "pose_xyzwpr.txt").write_text("1000 -20 900 170 -60 30\n")
    assert np.array_equal(read_pose_file(step), T)
    (step / "pose_xyzwpr.txt").unlink()
    # A quaternion printed with 4 decimals is normalised.
    q = np.round(xyzq_from_transform(T)[3:], 4)
    (step / "pose_xyzq.txt").write_text("1000 -20 900 " + " ".join(map(str, q)) + "\n")
    T_q = read_pose_file(step)
    assert T_q is not None
    assert np.abs(T_q - T).max() < 1e-3
    assert np.abs(T_q[:3, :3].T @ T_q[:3, :3] - np.eye(3)).max() < 1e-15
