"""Station YAML poses in the three makers' forms: every ``<name>_xyzabc`` of the paper's
cell rewritten as ``<name>_xyzwpr`` (FANUC) or ``<name>_xyzq`` (ABB) reads to the same
station; old files stay valid; malformed or doubled poses are refused naming the key.
Through ``POST /stations``: ``tests/api/test_pose_forms.py``."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import yaml

from backend.engine.errors import InputError
from backend.engine.frames import (
    transform_from_xyzabc,
    transform_from_xyzwpr,
    xyzq_from_transform,
)
from backend.station.config import PAPER_CELL_PATH, load_station, station_from_dict

PAPER = yaml.safe_load(PAPER_CELL_PATH.read_text(encoding="utf-8"))


def _rewrite(node: Any, form: str) -> tuple[Any, int]:
    """``node`` with every ``*_xyzabc`` pose written in ``form``; and how many."""
    if isinstance(node, list):
        done = [_rewrite(item, form) for item in node]
        return [d for d, _ in done], sum(n for _, n in done)
    if not isinstance(node, dict):
        return node, 0
    out: dict[str, Any] = {}
    count = 0
    for key, value in node.items():
        if key.endswith("_xyzabc") and isinstance(value, list):
            x, y, z, a, b, c = value
            # FANUC's W/P/R of a pose are KUKA's A/B/C reversed.
            written = (
                [x, y, z, c, b, a]
                if form == "xyzwpr"
                else [float(v) for v in xyzq_from_transform(transform_from_xyzabc(value))]
            )
            out[key.removesuffix("xyzabc") + form] = written
            count += 1
        else:
            out[key], n = _rewrite(value, form)
            count += n
    return out, count


def _poses(node: Any, path: str = "") -> dict[str, np.ndarray]:
    """Every ``*_xyzabc`` of a validated station as a transform, by its path."""
    if isinstance(node, list | tuple) and node and isinstance(node[0], dict):
        return {
            k: v for i, item in enumerate(node) for k, v in _poses(item, f"{path}[{i}]").items()
        }
    if not isinstance(node, dict):
        return {}
    found: dict[str, np.ndarray] = {}
    for key, value in node.items():
        if key.endswith("_xyzabc") and value is not None:
            found[f"{path}.{key}"] = transform_from_xyzabc(value)
        else:
            found.update(_poses(value, f"{path}.{key}"))
    return found


def test_an_old_file_reads_as_before() -> None:
    assert station_from_dict(copy.deepcopy(PAPER)) == load_station()


@pytest.mark.parametrize("form", ["xyzwpr", "xyzq"])
def test_every_pose_of_the_paper_cell_in_another_form_reads_the_same(form: str) -> None:
    rewritten, count = _rewrite(copy.deepcopy(PAPER), form)
    want = _poses(load_station().model_dump())
    assert count == len(want) > 30  # taught, scan, design, calibration, target, panel poses
    got_station = station_from_dict(rewritten)
    got = _poses(got_station.model_dump())
    assert got.keys() == want.keys()
    worst = max(float(np.abs(got[k] - want[k]).max()) for k in want)
    assert worst < 1e-12
    if form == "xyzwpr":  # FANUC's angles are KUKA's reversed: read exactly
        assert got_station == load_station()
        point = next(p for p in rewritten["points"] if "taught_pose_xyzwpr" in p)
        T = transform_from_xyzwpr(point["taught_pose_xyzwpr"])
        assert (
            np.abs(
                T - transform_from_xyzabc(got_station.point(point["name"]).taught_pose_xyzabc)
            ).max()
            == 0
        )
    flexible_points = [p for p in got_station.points if p.taught_pose_xyzabc is not None]
    assert len(flexible_points) == sum(1 for p in PAPER["points"] if "taught_pose_xyzabc" in p)


def _flexible_point(document: dict[str, Any]) -> int:
    return next(i for i, p in enumerate(document["points"]) if "taught_pose_xyzabc" in p)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("taught_pose_xyzwpr", [0, 0, 0, 0, 0], "expected shape"),
        ("taught_pose_xyzwpr", [0, 0, 0, 0, 0, 0, 0], "expected shape"),
        ("taught_pose_xyzwpr", [0, 0, 0, 0, 0, "a"], "list of numbers"),
        ("taught_pose_xyzwpr", [0, 0, 0, 0, True, 0], "list of numbers"),
        ("taught_pose_xyzwpr", [0, 0, 0, 0, float("nan"), 0], "NaN"),
        ("taught_pose_xyzwpr", "0 0 0 0 0 0", "list of numbers"),
        ("taught_pose_xyzq", [0, 0, 0, 1, 0, 0], "expected shape"),
        ("taught_pose_xyzq", [0, 0, 0, 1, 1, 0, 0], r"unit length: \|q\| = 1.41421"),
        ("taught_pose_xyzq", [0, 0, 0, 0, 0, 0, 0], "unit length"),
        ("taught_pose_xyzq", [0, 0, 0, 1, 0, 0, "0"], "list of numbers"),
    ],
)
def test_a_malformed_pose_is_refused_naming_its_key(key: str, value: Any, message: str) -> None:
    document = copy.deepcopy(PAPER)
    i = _flexible_point(document)
    del document["points"][i]["taught_pose_xyzabc"]
    document["points"][i][key] = value
    with pytest.raises(InputError, match=message) as info:
        station_from_dict(document)
    assert info.value.field == f"points[{i}].{key}"


@pytest.mark.parametrize("other", ["xyzwpr", "xyzq"])
def test_two_forms_of_one_pose_are_refused(other: str) -> None:
    document = copy.deepcopy(PAPER)
    i = _flexible_point(document)
    document["points"][i][f"taught_pose_{other}"] = [0, 0, 0, 1, 0, 0, 0][: 6 + (other == "xyzq")]
    with pytest.raises(InputError, match="one pose form only") as info:
        station_from_dict(document)
    assert info.value.field == f"points[{i}].taught_pose_{other}"
    both = copy.deepcopy(PAPER)
    del both["target"]["design_T_flex_front_xyzabc"]
    both["target"]["design_T_flex_front_xyzwpr"] = [0] * 6
    both["target"]["design_T_flex_front_xyzq"] = [0, 0, 0, 1, 0, 0, 0]
    with pytest.raises(InputError, match="xyzwpr and design_T_flex_front_xyzq") as info:
        station_from_dict(both)
    assert info.value.field.startswith("target.design_T_flex_front_xyz")


def test_unknown_forms_and_a_missing_pose_are_refused() -> None:
    document = copy.deepcopy(PAPER)
    i = _flexible_point(document)
    document["points"][i]["taught_pose_xyzrpy"] = document["points"][i].pop("taught_pose_xyzabc")
    with pytest.raises(InputError, match="Extra inputs") as info:
        station_from_dict(document)
    assert info.value.field == f"points[{i}].taught_pose_xyzrpy"
    del document["points"][i]["taught_pose_xyzrpy"]
    with pytest.raises(InputError, match=r"taught_pose_xyzwpr \(FANUC\)") as info:
        station_from_dict(document)
    assert info.value.field == f"points[{i}].taught_pose_xyzabc"
