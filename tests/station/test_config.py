"""The station YAML: the default paper cell, and every refusal names its field."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from backend.engine.errors import InputError
from backend.station.config import PAPER_CELL_PATH, load_station, station_from_dict


@pytest.fixture(scope="module")
def document() -> dict[str, Any]:
    return yaml.safe_load(PAPER_CELL_PATH.read_text(encoding="utf-8"))


def test_paper_cell_is_the_papers_station() -> None:
    station = load_station()
    assert station.robot.model == "KUKA KR16-2"
    assert len(station.points) == 58
    kinds = {s.name: s.kind for s in station.sensors}
    assert sum(kinds[p.sensor] == "flexible" for p in station.points) == 48
    assert sum(kinds[p.sensor] == "stationary" for p in station.points) == 10
    assert len(station.stationary_sensors) == 10
    roles = {p.rps: p for p in station.points if p.rps}
    assert (roles["A"].kind, roles["B"].kind, roles["C"].kind) == ("slot", "hole", "plane")
    assert all(kinds[p.sensor] == "stationary" for p in roles.values())
    assert {p.tolerance_mm for p in station.points} == {2.0}
    target = station.target
    assert (target.rows, target.cols, len(target.holes_front_mm)) == (5, 7, 35)
    diameters = sorted(h[2] for h in target.holes_front_mm)
    assert diameters[-1] > diameters[-2] == diameters[0]
    assert len(station.spheres) == 2
    motions = [p.motion for p in station.spheres[0].scan_poses]
    assert motions.count("translation") == 4 and motions.count("rotation") == 6
    assert all(s.calibration_pose_xyzabc is not None for s in station.stationary_sensors)
    assert station.rps_point("B").name == roles["B"].name


def _broken(document: dict[str, Any], edit: Any) -> dict[str, Any]:
    doc = yaml.safe_load(yaml.safe_dump(document))
    edit(doc)
    return doc


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (
            lambda d: d["sensors"][0].update(K=[[0, 0, 1], [0, 1, 1], [0, 0, 1]]),
            "sensors[0].K",
            "fx",
        ),
        (
            lambda d: d["points"][0].update(sensor="nope"),
            "points[0].sensor",
            "unknown sensor 'nope'",
        ),
        (
            lambda d: d["points"][0].pop("taught_pose_xyzabc"),
            "points[0].taught_pose_xyzabc",
            "needs taught_pose_xyzabc",
        ),
        (lambda d: d["points"][0].update(rps="A"), "points[0].rps", "measured by stationary"),
        (lambda d: d["points"][-1].update(rps="A"), "points", "rps A, B and C"),
        (lambda d: d["sensors"][1].update(kind="flexible"), "sensors", "exactly one flexible"),
        (lambda d: d["sensors"][2].update(name="S01"), "sensors[2].name", "used twice"),
        (lambda d: d["robot"]["joints"].pop(), "robot.joints", "6"),
        (
            lambda d: d["sensors"][0]["laser_plane"].update(normal=[0, 0, 2]),
            "sensors[0].laser_plane.normal",
            "unit",
        ),
        (lambda d: d["points"][1].update(name="P01"), "points[1].name", "used twice"),
        (lambda d: d["target"]["holes_back_mm"].pop(), "target", "same holes"),
        (lambda d: d.update(colour="red"), "colour", "Extra"),
    ],
)
def test_refusals_name_their_field(
    document: dict[str, Any], edit: Any, field: str, message: str
) -> None:
    with pytest.raises(InputError) as info:
        station_from_dict(_broken(document, edit))
    assert info.value.field == field
    assert message in info.value.message


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(InputError) as info:
        load_station(tmp_path / "missing.yaml")
    assert info.value.field == "path" and "cannot read" in info.value.message
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: [unclosed\n", encoding="utf-8")
    with pytest.raises(InputError, match="not valid YAML"):
        load_station(bad)
    bad.write_text("- a list\n", encoding="utf-8")
    with pytest.raises(InputError, match="mapping"):
        load_station(bad)
