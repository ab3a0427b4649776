"""The master-part check's estimate (backend/engine/master_check.py) on seeded synthetic
truth: a master of 30 flexible points and three stationary sensors (one point, two points,
four points), re-seated on every load, each sensor moved by a known motion."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import rotation_from_rotvec, transform_from_rt
from backend.engine.master_check import (
    fit_seating,
    reference_from_loads,
    solve_master_check,
)

N_FLEX = 30
#: Sensor of each stationary point: S01 one point, S02 two, S03 four.
STATIONARY = ["S01", "S02", "S02", "S03", "S03", "S03", "S03"]
BOUNDS = {"shift_bound_mm": 0.25, "rotation_bound_deg": 0.05, "fit_limit_mm": 0.15}


def _master(seed: int = 0) -> tuple[np.ndarray, list[str], list[str], np.ndarray]:
    rng = np.random.default_rng(seed)
    flex = rng.uniform([200.0, -600.0, 0.0], [1800.0, 600.0, 120.0], (N_FLEX, 3))
    s01 = [[560.0, -280.0, 40.0]]
    s02 = [[1740.0, -310.0, 40.0], [1700.0, -250.0, 60.0]]
    s03 = [[1190.0, 440.0, 40.0], [1230.0, 460.0, 45.0], [1210.0, 400.0, 80.0],
           [1170.0, 430.0, 70.0]]  # fmt: skip
    ref = np.vstack([flex, s01, s02, s03])
    names = [f"P{i + 1:02d}" for i in range(len(ref))]
    sensors = ["flex"] * N_FLEX + STATIONARY
    return ref, names, sensors, np.array([s == "flex" for s in sensors])


def _seated(points: np.ndarray, rng: np.random.Generator, scale_ppm: float = 0.0) -> np.ndarray:
    """The part re-seated (0.2 mm, 0.01 deg) and grown by ``scale_ppm`` about its middle."""
    T = transform_from_rt(
        rotation_from_rotvec(np.radians(rng.normal(0.0, 0.01, 3))), rng.normal(0.0, 0.2, 3)
    )
    middle = points.mean(axis=0)
    grown = middle + (points - middle) * (1.0 + scale_ppm * 1e-6)
    return grown @ T[:3, :3].T + T[:3, 3]


def _moved(points: np.ndarray, translation: list[float], rotation_deg: list[float]) -> np.ndarray:
    centre = points.mean(axis=0)
    R = rotation_from_rotvec(np.radians(rotation_deg))
    return centre + (points - centre) @ R.T + np.asarray(translation)


def _loads(ref: np.ndarray, sensors: list[str], moves: dict, n: int, noise: float, seed: int):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        load = ref.copy()
        for sensor, (t, w) in moves.items():
            idx = [i for i, s in enumerate(sensors) if s == sensor]
            load[idx] = _moved(ref[idx], t, w)
        load = _seated(load, rng, scale_ppm=60.0)
        out.append(load + rng.normal(0.0, noise, load.shape))
    return np.stack(out)


def _by_sensor(check):
    return {s.sensor: s for s in check.sensors}


def test_a_known_shift_per_sensor_is_recovered_exactly_without_noise() -> None:
    ref, names, sensors, flexible = _master()
    moves = {
        "S01": ([0.05, -0.03, 0.02], [0.0, 0.0, 0.0]),
        "S02": ([-0.04, 0.02, 0.06], [0.0, 0.0, 0.0]),
        "S03": ([0.03, 0.01, -0.05], [0.02, -0.01, 0.015]),
    }
    loads = _loads(ref, sensors, moves, 2, 0.0, seed=1)
    check = solve_master_check(ref, loads, names, sensors, flexible, 0.05, **BOUNDS)
    got = _by_sensor(check)
    # the seating is a small-angle fit: what it leaves is second order (1e-6 mm)
    assert check.flexible_residual_rms_mm < 1e-4
    for sensor, (t, _) in moves.items():
        np.testing.assert_allclose(got[sensor].translation_mm, t, atol=2e-4)
    # S03's four points fix the rotation too; S01's one point fixes no rotation, S02's two
    # all but the turn about their line
    np.testing.assert_allclose(got["S03"].rotation_deg, moves["S03"][1], atol=2e-4)
    assert got["S03"].fixed == ("tx", "ty", "tz", "rx", "ry", "rz") and got["S03"].dropped == ()
    assert got["S01"].fixed == ("tx", "ty", "tz") and got["S01"].dropped == ("rx", "ry", "rz")
    np.testing.assert_array_equal(got["S01"].rotation_deg, 0.0)
    assert got["S02"].fixed == ("tx", "ty", "tz") and len(got["S02"].dropped) == 1
    assert got["S02"].dropped[0].startswith("rotation about [")
    line = ref[N_FLEX + 1] - ref[N_FLEX + 2]
    text = got["S02"].dropped[0][len("rotation about [") : -1]
    axis = np.array([float(v) for v in text.split(",")])
    assert abs(abs(axis @ line) / np.linalg.norm(line) - 1.0) < 1e-3
    # the correction undoes the motion: applied to the moved points it gives the reference
    s03 = [i for i, s in enumerate(sensors) if s == "S03"]
    moved = _moved(ref[s03], *moves["S03"])
    T = got["S03"].T_correction
    np.testing.assert_allclose(moved @ T[:3, :3].T + T[:3, 3], ref[s03], atol=2e-4)
    assert check.verdict == "out" and check.plausible and check.reason == ""
    assert [got[s].verdict for s in ("S01", "S02", "S03")] == ["out", "out", "out"]


def test_with_noise_the_shift_is_found_within_the_noise_and_a_still_sensor_is_ok() -> None:
    ref, names, sensors, flexible = _master(3)
    moves = {"S01": ([0.12, -0.08, 0.05], [0.0, 0.0, 0.0])}
    reference = reference_from_loads(_loads(ref, sensors, {}, 5, 0.02, seed=4), flexible)
    loads = _loads(ref, sensors, moves, 4, 0.02, seed=5)
    check = solve_master_check(reference, loads, names, sensors, flexible, 0.05, **BOUNDS)
    got = _by_sensor(check)
    # 0.02 mm per reading: a point's mean over 4 loads against 5 is 0.013 mm per axis,
    # the seating's share at the point about as much: within 4 sigma
    np.testing.assert_allclose(got["S01"].translation_mm, moves["S01"][0], atol=0.06)
    assert got["S01"].verdict == "out" and got["S01"].plausible
    assert got["S02"].verdict == got["S03"].verdict == "ok"
    assert got["S02"].shift_mm < 0.05 and got["S03"].shift_mm < 0.05
    assert got["S01"].load_scatter_mm is not None and 0.01 < got["S01"].load_scatter_mm < 0.04
    assert 0.01 < check.flexible_residual_rms_mm < 0.06


def test_a_knock_is_refused_and_raises_the_alarm_while_the_others_stay_plausible() -> None:
    ref, names, sensors, flexible = _master()
    moves = {
        "S01": ([0.3, 0.4, 0.0], [0.0, 0.0, 0.0]),  # a knock: 0.5 mm
        "S02": ([0.06, 0.0, 0.0], [0.0, 0.0, 0.0]),  # warmth
        "S03": ([0.0, 0.0, 0.0], [0.0, 0.1, 0.0]),  # turned 0.1 deg
    }
    check = solve_master_check(
        ref, _loads(ref, sensors, moves, 1, 0.0, 2), names, sensors, flexible, 0.05, **BOUNDS
    )
    got = _by_sensor(check)
    assert not got["S01"].plausible and "S01 moved 0.500 mm" in got["S01"].reason
    assert got["S02"].plausible and got["S02"].verdict == "out"
    assert not got["S03"].plausible and "S03 turned 0.100 deg" in got["S03"].reason
    assert not check.plausible and "S01 moved" in check.reason and "S03 turned" in check.reason


def test_a_master_that_does_not_seat_is_refused_whole() -> None:
    ref, names, sensors, flexible = _master()
    loads = _loads(ref, sensors, {"S02": ([0.06, 0.0, 0.0], [0.0, 0.0, 0.0])}, 1, 0.0, 2)
    loads[0, 3] += [0.0, 0.0, 1.5]  # one flexible point 1.5 mm off: not the master
    check = solve_master_check(ref, loads, names, sensors, flexible, 0.05, **BOUNDS)
    assert not check.plausible and "after its seating" in check.reason
    assert not any(s.plausible for s in check.sensors)
    far = _loads(ref, sensors, {}, 1, 0.0, 2) + np.array([2.0, 0.0, 0.0])
    check = solve_master_check(ref, far, names, sensors, flexible, 0.05, **BOUNDS)
    assert not check.plausible and "not seated" in check.reason


def test_flexible_points_on_a_line_do_not_fix_the_seating() -> None:
    ref, _, _, flexible = _master()
    ref[:N_FLEX, 1:] = [-585.0, 85.0]
    with pytest.raises(InputError) as err:
        fit_seating(ref, ref + 0.01, flexible)
    assert err.value.field == "flexible"


def test_bad_inputs_name_their_field() -> None:
    ref, names, sensors, flexible = _master()
    loads = ref[None]
    for kwargs, field in (
        ({"reference_mm": ref[:, :2]}, "reference_mm"),
        ({"loads_mm": ref}, "loads_mm"),
        ({"loads_mm": np.where(np.isnan(loads), 0, np.nan)}, "loads_mm"),
        ({"flexible": flexible[:-1]}, "flexible"),
        ({"points": names[:-1]}, "points"),
        ({"limit_mm": 0.0}, "limit_mm"),
        ({"shift_bound_mm": -1.0}, "shift_bound_mm"),
    ):
        args = {"reference_mm": ref, "loads_mm": loads, "points": names, "sensor_of": sensors,
                "flexible": flexible, "limit_mm": 0.05, **BOUNDS, **kwargs}  # fmt: skip
        with pytest.raises(InputError) as err:
            solve_master_check(**args)
        assert err.value.field == field
