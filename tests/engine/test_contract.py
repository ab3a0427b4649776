"""The solver contract at the engine: every command, valid and invalid bodies."""

from __future__ import annotations

import base64
import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.engine.contract import solve
from backend.engine.errors import InputError
from tests.utils.bodies import (
    accuracy_body,
    flexible_body,
    msa_body,
    stationary_body,
    workpiece_body,
)


def answer(kind: str, body: dict[str, Any], base_dir: Path | None = None) -> dict[str, Any]:
    result = solve(kind, body, base_dir)
    json.dumps(result, allow_nan=False)  # JSON-safe: raises on NaN or infinity
    return result


def refused(kind: str, body: Any, field: str, message: str, base_dir: Path | None = None) -> None:
    with pytest.raises(InputError, match=message) as info:
        solve(kind, body, base_dir)
    assert info.value.field == field


# --- flexible ---------------------------------------------------------------------


@pytest.mark.parametrize("method", [None, "paper", "default"])
def test_flexible_from_centres(method) -> None:
    body, data = flexible_body(seed=1, method=method)
    result = answer("flexible", body)
    assert np.allclose(result["T_flange_sensor"], data.T_flange_sensor, atol=1e-6)
    assert np.allclose(result["sphere_centre_base_mm"], data.sphere_centre_base_mm, atol=1e-6)
    assert np.allclose(result["centres_sensor_mm"], data.centres_sensor_mm)
    assert len(result["residuals_mm"]) == 10 and result["residual_rms_mm"] < 1e-6
    assert result["centre_side"] is None
    assert result["warnings"] == []
    assert result["method"] == (method or "default")
    # Which solution the default returned, and why; the paper's method is its own.
    assert result["solution"] in ({"paper"} if method == "paper" else {"paper", "joint"})
    assert isinstance(result["solution_note"], str)
    assert len(result["std_translation_mm"]) == 3 and len(result["std_rotation_deg"]) == 3


def test_flexible_reports_a_given_centre_side() -> None:
    body, _ = flexible_body(seed=1)
    body["centre_side"] = [0, -2, 0]
    assert answer("flexible", body)["centre_side"] == [0.0, -1.0, 0.0]


def test_flexible_profiles_with_the_side_undetermined_keep_the_better_side() -> None:
    # The laser plane is the sensor's x-z plane (through its origin): a stripe alone
    # cannot tell the side, so both are solved and the consistent one (-y) kept.
    body, data = flexible_body(seed=2, profiles=True)
    result = answer("flexible", body)
    assert np.allclose(result["centre_side"], [0.0, -1.0, 0.0], atol=1e-12)
    assert np.allclose(result["T_flange_sensor"], data.T_flange_sensor, atol=1e-6)
    assert np.allclose(result["centres_sensor_mm"], data.centres_sensor_mm, atol=1e-6)
    assert result["warnings"] == []


def test_flexible_profiles_follow_a_given_centre_side() -> None:
    body, data = flexible_body(seed=2, profiles=True)
    body["centre_side"] = [0.0, -1.0, 0.0]
    result = answer("flexible", body)
    assert np.allclose(result["T_flange_sensor"], data.T_flange_sensor, atol=1e-6)
    body["centre_side"] = [0.0, 1.0, 0.0]
    wrong = answer("flexible", body)
    assert wrong["centre_side"] == [0.0, 1.0, 0.0]
    assert wrong["residual_rms_mm"] > 1.0


def test_flexible_degenerate_sets_fail_with_their_cause() -> None:
    body, _ = flexible_body(seed=1, method="paper", n_translation=2, n_rotation=6)
    refused("flexible", body, "scans", "at least 3 translation scans")
    body, _ = flexible_body(seed=1, n_translation=4, n_rotation=0)
    refused("flexible", body, "scans", "rotations too small")


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (lambda b: b.pop("scans"), "scans", "required"),
        (lambda b: b.update(scans=[]), "scans", "non-empty list"),
        (lambda b: b.update(scans={"a": 1}), "scans", "non-empty list"),
        (lambda b: b["scans"].__setitem__(2, 5), "scans[2]", "JSON object"),
        (lambda b: b["scans"][3].pop("centre_mm"), "scans[3]", "exactly one of"),
        (lambda b: b["scans"][3].update(profile_mm=[[0, 0, 1]]), "scans[3]", "exactly one of"),
        (lambda b: b["scans"][1].update(motion="jump"), "scans[1].motion", "translation"),
        (lambda b: b["scans"][1].pop("motion"), "scans[1].motion", "required"),
        (lambda b: b["scans"][4].update(centre_mm=[1, 2]), "scans[4].centre_mm", "shape"),
        (lambda b: b["scans"][4].update(centre_mm=[1, "a", 2]), "scans[4].centre_mm", "numbers"),
        (lambda b: b["scans"][5].pop("T_base_flange"), "scans[5].T_base_flange", "required"),
        (
            lambda b: b["scans"][0].update(T_base_flange={"xyzabc": [1, 2]}),
            "scans[0].T_base_flange.xyzabc",
            "shape",
        ),
        (
            lambda b: b["scans"][1].update(T_base_flange=[[1, 0, 0, 0]] * 4),
            "scans[1].T_base_flange",
            "last row",
        ),
        (lambda b: b.update(method="best"), "method", "unknown method"),
        (lambda b: b.update(centre_side=[0, 0, 0]), "centre_side", "not be zero"),
    ],
)
def test_flexible_bad_bodies_name_the_field(edit, field, message) -> None:
    body, _ = flexible_body(seed=1)
    edit(body)
    refused("flexible", body, field, message)


def test_flexible_profiles_need_a_radius() -> None:
    body, _ = flexible_body(seed=2, profiles=True)
    body.pop("sphere_radius_mm")
    refused("flexible", body, "sphere_radius_mm", "required")
    body["sphere_radius_mm"] = -3
    refused("flexible", body, "sphere_radius_mm", "positive")
    body["sphere_radius_mm"] = 12.7
    body["scans"][0]["profile_mm"][0] = [1, 2]
    refused("flexible", body, "scans[0].profile_mm[0]", "shape")


# --- stationary -------------------------------------------------------------------


@pytest.mark.parametrize("method", [None, "default"])
def test_stationary_from_hole_centres(method) -> None:
    body, c = stationary_body(seed=1)
    if method:
        body["method"] = method
    result = answer("stationary", body)
    assert np.allclose(result["T_base_sensor"], c.T_base_sensor, atol=1e-6)
    assert np.allclose(result["T_flex_front"], c.T_flex_front, atol=1e-6)
    assert np.allclose(result["T_sensor_back"], c.T_sensor_back, atol=1e-6)
    assert np.allclose(result["hole_centres_px"]["flex"], c.px_flex)
    assert np.allclose(result["hole_centres_px"]["stationary"], c.px_stat)
    assert set(result["reprojection_rms_px"]) == {"flex", "stationary"}
    assert result["reprojection_rms_px"]["flex"] < 1e-6
    assert result["warnings"] == []


def test_stationary_paper_method_ignores_distortion() -> None:
    body, _ = stationary_body(seed=1)
    body["method"] = "paper"
    result = answer("stationary", body)
    assert result["method"] == "paper"
    assert result["reprojection_rms_px"]["flex"] > 0.1


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (lambda b: b.pop("target"), "target", "required"),
        (lambda b: b.pop("T_flange_flex"), "T_flange_flex", "required"),
        (
            lambda b: b["target"].update(holes_back_mm=[[0, 0, 5]] * 3),
            "target.holes_back_mm",
            "same",
        ),
        (lambda b: b["target"].update(holes_front_mm=[[0, 0]]), "target.holes_front_mm", "shape"),
        (lambda b: b["flex"].update(K=[[1, 0], [0, 1]]), "flex.K", "shape"),
        (
            lambda b: b["stationary"].update(K=[[0, 0, 1], [0, 1, 1], [0, 0, 1]]),
            "stationary.K",
            "fx",
        ),
        (lambda b: b["flex"].update(dist=[0.1, "x"]), "flex.dist", "numbers"),
        (lambda b: b["flex"].update(dist=[0.1, 0.2]), "flex.dist", "dist must be"),
        (lambda b: b["flex"].pop("hole_centres_px"), "flex", "exactly one of"),
        (lambda b: b["flex"].update(image="x.png"), "flex", "exactly one of"),
        (
            lambda b: b["stationary"].update(hole_centres_px=[[1, 2]] * 5),
            "stationary.hole_centres_px",
            "shape",
        ),
        (lambda b: b.update(method="magic"), "method", "unknown method"),
        (lambda b: b["flex"].update(face_toward_camera="yes"), "flex.face_toward_camera", "true"),
        (lambda b: b["flex"].update(face_toward_camera=1), "flex.face_toward_camera", "true"),
        (
            lambda b: b["stationary"].update(face_toward_camera=0),
            "stationary.face_toward_camera",
            "true or false",
        ),
        (
            lambda b: b["stationary"].update(face_toward_camera=[True]),
            "stationary.face_toward_camera",
            "true or false",
        ),
    ],
)
def test_stationary_bad_bodies_name_the_field(edit, field, message) -> None:
    body, _ = stationary_body(seed=1)
    edit(body)
    refused("stationary", body, field, message)


def test_stationary_hole_centres_must_agree_with_the_face_side() -> None:
    # Both cameras of the synthetic capture see their face from its +z side.
    body, c = stationary_body(seed=1)
    assert c.T_flex_front[2, 2] < 0 and c.T_sensor_back[2, 2] < 0
    body["flex"]["face_toward_camera"] = body["stationary"]["face_toward_camera"] = True
    assert np.allclose(answer("stationary", body)["T_base_sensor"], c.T_base_sensor, atol=1e-6)
    for name, face in (("flex", "front"), ("stationary", "back")):
        wrong = copy.deepcopy(body)
        wrong[name]["face_toward_camera"] = False
        refused(
            "stationary",
            wrong,
            f"{name}.face_toward_camera",
            f"put the {face} face's \\+z axis pointing towards the camera, but "
            "face_toward_camera says away from it",
        )


def test_stationary_image_inputs_are_read_or_refused(tmp_path: Path) -> None:
    body, _ = stationary_body(seed=1)
    body["flex"].pop("hole_centres_px")
    body["flex"]["image"] = "flex.png"
    refused("stationary", copy.deepcopy(body), "flex.image", "image_base64")
    refused("stationary", copy.deepcopy(body), "flex.image", "cannot read", tmp_path)
    (tmp_path / "flex.png").write_bytes(b"not a png")
    refused("stationary", copy.deepcopy(body), "flex.image", "not a readable image", tmp_path)
    body["flex"].pop("image")
    body["flex"]["image_base64"] = "%%%"
    refused("stationary", copy.deepcopy(body), "flex.image_base64", "base64")
    body["flex"]["image_base64"] = base64.b64encode(b"garbage").decode()
    refused("stationary", body, "flex.image_base64", "not a readable image")


# --- workpiece ----------------------------------------------------------------------


@pytest.mark.parametrize("method", [None, "penalty", "so3"])
def test_workpiece(method) -> None:
    body, T_work_base = workpiece_body(seed=1)
    if method:
        body["method"] = method
    result = answer("workpiece", body)
    assert np.allclose(result["T_work_base"], T_work_base, atol=1e-8)
    assert set(result["residuals_mm"]) == {"A", "B", "C"}
    assert np.allclose(result["residuals_mm"]["B"], 0.0, atol=1e-8)


def test_workpiece_with_chosen_axes() -> None:
    body, T_work_base = workpiece_body(seed=2)
    body["axes"] = {"A": "yz", "B": "xyz", "C": "z"}
    assert np.allclose(answer("workpiece", body)["T_work_base"], T_work_base, atol=1e-8)
    body["axes"] = {"A": "z", "B": "xyz", "C": "z"}
    refused("workpiece", body, "axes", "six degrees")
    body["axes"] = {"A": 3, "B": "xyz", "C": "z"}
    refused("workpiece", body, "axes.A", "string")


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (lambda b: b.pop("nominal_work_mm"), "nominal_work_mm", "required"),
        (lambda b: b.update(measured_base_mm=[1, 2, 3]), "measured_base_mm", "JSON object"),
        (lambda b: b["measured_base_mm"].pop("B"), "measured_base_mm.B", "missing"),
        (lambda b: b["nominal_work_mm"].update(C=[1, None, 2]), "nominal_work_mm.C", "finite"),
        (lambda b: b["nominal_work_mm"].update(D=[1, 1, 2]), "nominal_work_mm.D", "A, B and C"),
        (lambda b: b.update(method="lsq"), "method", "unknown method"),
    ],
)
def test_workpiece_bad_bodies_name_the_field(edit, field, message) -> None:
    body, _ = workpiece_body(seed=1)
    edit(body)
    refused("workpiece", body, field, message)


# --- accuracy -----------------------------------------------------------------------


def test_accuracy() -> None:
    body, bias = accuracy_body(seed=1, n_products=12, n_points=20, offsets=True)
    result = answer("accuracy", body)
    assert [b["range_mm"] for b in result["deviation_bins"]] == [
        [0.0, 0.1],
        [0.1, 0.2],
        [0.2, 0.3],
        [0.3, 0.5],
        [0.5, None],
    ]
    assert sum(b["count"] for b in result["deviation_bins"]) == 60
    assert sum(b["count"] for b in result["correlation_bins"]) == 60
    assert len(result["per_vector"]) == 60
    assert (result["per_vector"][4]["point"], result["per_vector"][4]["axis"]) == ("P01", "y")
    # Compensated by the true bias, the mean deviations are noise only.
    assert max(abs(v["mean_deviation_mm"]) for v in result["per_vector"]) < 0.1
    assert np.allclose(result["offsets_mm"], -bias, atol=0.1)


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (lambda b: b.pop("points"), "points", "required"),
        (lambda b: b["points"].__setitem__(2, 7), "points[2]", "non-empty string"),
        (lambda b: b.update(hybrid_mm=b["hybrid_mm"][0]), "hybrid_mm", "shape"),
        (lambda b: b.update(cmm_mm=b["cmm_mm"][:3]), "cmm_mm", "shape"),
        (lambda b: b.update(offsets_mm=[[0, 0, 0]]), "offsets_mm", "shape"),
        (lambda b: b["points"].__setitem__(1, "P00"), "points", "unique"),
    ],
)
def test_accuracy_bad_bodies_name_the_field(edit, field, message) -> None:
    body, _ = accuracy_body(seed=1, n_products=5, n_points=4)
    edit(body)
    refused("accuracy", body, field, message)


def test_unknown_kind_and_non_object_body() -> None:
    refused("calibrate", {}, "kind", "unknown command")
    refused("workpiece", [1, 2], "", "JSON object")


# --- any body: an answer or an InputError, never another exception ------------------

STRANGE_VALUES = [
    None,
    True,
    0,
    -1,
    1e308,
    1e8,
    -5e8,
    1e-12,
    "x",
    "",
    [],
    {},
    [1],
    [[1, 2, 3]],
    {"xyzabc": [0] * 6},
    [[0] * 4] * 4,
    [None, None, None],
    [0, 0, 0],
]
BASES = {
    "flexible": flexible_body(seed=1)[0],
    "stationary": stationary_body(seed=1)[0],
    "workpiece": workpiece_body(seed=1)[0],
    "accuracy": accuracy_body(seed=1, n_products=6, n_points=4)[0],
    "msa_type1": msa_body("type1", seed=1),
    "msa_grr": msa_body("grr", seed=1),
}


def _paths(value: Any, path: tuple = ()) -> list[tuple]:
    out = [path]
    if isinstance(value, dict):
        for key, item in value.items():
            out += _paths(item, (*path, key))
    elif isinstance(value, list):
        for i, item in enumerate(value[:5]):
            out += _paths(item, (*path, i))
    return out


@pytest.mark.parametrize("kind", list(BASES))
@given(data=st.data())
@settings(max_examples=60, deadline=None)
def test_mutated_bodies_get_an_answer_or_an_input_error(kind: str, data: st.DataObject) -> None:
    body = copy.deepcopy(BASES[kind])
    path = data.draw(st.sampled_from(_paths(body)[1:]))
    target = body
    for key in path[:-1]:
        target = target[key]
    if data.draw(st.booleans()) and isinstance(target, dict):
        target.pop(path[-1])
    else:
        target[path[-1]] = copy.deepcopy(data.draw(st.sampled_from(STRANGE_VALUES)))
    try:
        json.dumps(solve(kind.partition("_")[0], body), allow_nan=False)
    except InputError as exc:
        assert isinstance(exc.field, str) and exc.message
