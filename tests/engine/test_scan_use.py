"""Each scan used for what it fixes (issue 17): the default leaves out or down-weights a
stripe it cannot use fully instead of refusing the set; the paper's method keeps its rules.

Scan sets from :mod:`backend.sim.stripes` (rendered stripes, exact truth).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from backend.engine import contract
from backend.engine.errors import InputError
from backend.engine.frames import rotation_between_deg
from backend.sim.stripes import SPHERE_RADIUS_MM, T_FLANGE_SENSOR, flexible_scans

CAP = ["cap"] * 12


def _solve(scans, method=None, side=(0.0, 1.0, 0.0)):
    body = {"sphere_radius_mm": SPHERE_RADIUS_MM, "scans": scans}
    if side is not None:
        body["centre_side"] = list(side)
    if method is not None:
        body["method"] = method
    answer = contract.solve("flexible", body)
    json.dumps(answer, allow_nan=False)
    return answer


def _hand_eye_error(answer) -> tuple[float, float]:
    T = np.array(answer["T_flange_sensor"])
    return (
        float(np.linalg.norm(T[:3, 3] - T_FLANGE_SENSOR[:3, 3])),
        rotation_between_deg(T[:3, :3], T_FLANGE_SENSOR[:3, :3]),
    )


def _usage(answer) -> dict[int, dict]:
    used = {u["scan"]: u for u in answer["scans_used"]}
    assert sorted(used) == list(range(len(answer["residuals_mm"])))
    return used


def test_equator_stripes_join_in_plane_and_the_paper_refuses() -> None:
    kinds = list(CAP)
    kinds[5] = kinds[9] = "equator"
    scans, truth = flexible_scans(kinds, seed=1)
    with pytest.raises(InputError, match="equator") as err:
        _solve(scans, "paper")
    assert err.value.field == "scans[5].profile_mm"
    answer = _solve(scans)
    used = _usage(answer)
    for i in (5, 9):
        assert used[i]["used"] and used[i]["fixes"] == "in-plane centre"
        assert "equator" in used[i]["reason"]
        assert any(
            w.startswith(f"scan {i} used within its laser plane only") for w in answer["warnings"]
        )
    for i in set(range(12)) - {5, 9}:
        assert used[i]["fixes"] == "centre" and used[i]["weight"] > 0.0
    # Every centre, the equator ones' too (their offset solved with the hand-eye).
    centres = np.array(answer["centres_sensor_mm"])
    assert np.linalg.norm(centres - truth, axis=1).max() < 0.05
    t_err, r_err = _hand_eye_error(answer)
    assert t_err < 0.1 and r_err < 0.05


def test_the_answer_is_the_same_whether_or_not_the_side_is_given() -> None:
    kinds = list(CAP)
    kinds[2] = "equator"
    scans, _ = flexible_scans(kinds, seed=2)
    given, found = _solve(scans), _solve(scans, side=None)
    np.testing.assert_allclose(given["T_flange_sensor"], found["T_flange_sensor"], atol=1e-9)
    np.testing.assert_allclose(found["centre_side"], [0.0, 1.0, 0.0], atol=1e-9)


def test_a_stripe_with_too_few_points_is_left_out_named() -> None:
    kinds = list(CAP)
    kinds[3] = "few"
    scans, truth = flexible_scans(kinds, seed=3)
    with pytest.raises(InputError, match="at least 12 needed") as err:
        _solve(scans, "paper")
    assert err.value.field == "scans[3].profile_mm"
    answer = _solve(scans)
    used = _usage(answer)
    assert used[3] == {
        "scan": 3,
        "used": False,
        "fixes": None,
        "weight": 0.0,
        "reason": "stripe has 8 measured points, at least 12 needed",
    }
    assert answer["centres_sensor_mm"][3] is None and answer["residuals_mm"][3] is None
    assert any(
        w.startswith("scan 3 left out: stripe has 8") and "retake" in w for w in answer["warnings"]
    )
    kept = [i for i in range(12) if i != 3]
    np.testing.assert_allclose(
        np.array([answer["centres_sensor_mm"][i] for i in kept]), truth[kept], atol=0.02
    )
    # The same as the set without that scan.
    without = _solve([s for i, s in enumerate(scans) if i != 3])
    np.testing.assert_allclose(answer["T_flange_sensor"], without["T_flange_sensor"], atol=1e-9)


def test_partial_arcs_and_cluttered_profiles_all_solve_within_20_microns() -> None:
    kinds = ["cap", "clutter", "cap", "partial", "cap", "clutter", "partial", "cap"]
    kinds += ["clutter", "cap", "partial", "cap"]
    scans, truth = flexible_scans(kinds, seed=4)
    answer = _solve(scans)
    assert all(u["fixes"] == "centre" for u in answer["scans_used"])
    centres = np.array(answer["centres_sensor_mm"])
    error = centres - truth
    for i, kind in enumerate(kinds):
        # A partial arc fixes the centre within its plane (x, z) to 0.02 mm.
        e = error[i, [0, 2]] if kind == "partial" else error[i]
        assert np.linalg.norm(e) < 0.02, (i, kind, error[i])
    t_err, r_err = _hand_eye_error(answer)
    assert t_err < 0.1 and r_err < 0.05


def test_refused_only_below_the_minimum_naming_the_scans() -> None:
    kinds = ["cap", "few", "equator", "cap", "few", "cap", "equator", "few"]
    scans, _ = flexible_scans(kinds, seed=5)
    with pytest.raises(InputError) as err:
        _solve(scans)
    message = err.value.message
    assert message.startswith(
        "only 3 of 8 scans give a whole sphere centre, the method needs at least 4"
    )
    for i in (1, 4, 7):
        assert f"scan {i} left out: stripe has 8 measured points" in message
    for i in (2, 6):
        assert f"scan {i} near the equator" in message
    assert err.value.field == "scans[1].profile_mm"


def test_a_row_partly_null_is_refused_naming_the_row() -> None:
    scans, _ = flexible_scans(CAP, seed=6)
    rows = scans[4]["profile_mm"]
    k = next(k for k, row in enumerate(rows) if row is not None)
    rows[k] = [rows[k][0], None, rows[k][2]]
    for method in (None, "paper"):
        with pytest.raises(InputError, match=r"row .* partly missing.*whole null row") as err:
            _solve(scans, method)
        assert err.value.field == f"scans[4].profile_mm[{k}]"
    rows[k] = [rows[k][0], float("nan"), rows[k][2]]
    with pytest.raises(InputError, match="partly missing") as err:
        _solve(scans)
    assert err.value.field == f"scans[4].profile_mm[{k}]"


def test_stripes_are_weighted_by_their_fit_variance() -> None:
    kinds = list(CAP)
    kinds[6] = kinds[10] = "partial"
    scans, _ = flexible_scans(kinds, seed=7)
    used = _usage(_solve(scans))
    cap = np.median([used[i]["weight"] for i in range(12) if kinds[i] == "cap"])
    # A short arc's centre is the less certain (its radius, so its offset): it weighs less.
    for i in (6, 10):
        assert used[i]["used"] and used[i]["fixes"] == "centre"
        assert used[i]["weight"] < 0.5 * cap


def test_the_fit_variance_follows_the_noise() -> None:
    from backend.engine.sphere_fit import sphere_centre_from_profile
    from backend.sim.render import laser_stripe_on_sphere
    from backend.sim.stripes import IMAGE_SIZE, K_LASER, PLANE_XZ

    centre = np.array([0.0, 6.0, 150.0])
    var = []
    for noise in (0.01, 0.02):
        profile = laser_stripe_on_sphere(
            centre, SPHERE_RADIUS_MM, PLANE_XZ, K_LASER, IMAGE_SIZE, 300, noise, 0.0, 3
        )
        var.append(sphere_centre_from_profile(profile, SPHERE_RADIUS_MM).centre_variance_mm2)
    assert var[1] / var[0] == pytest.approx(4.0, rel=0.25)
