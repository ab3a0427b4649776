"""judge_product on seeded synthetic ground truth: a known cell (flange, sensor and part
poses) makes the raw readings of a product with known deviations; the judgement must give
them back, the frame, the compensation and the verdicts exactly."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, invert, transform_from_xyzabc, transform_points
from backend.engine.judging import ReadingError, judge_product
from backend.engine.unification import base_from_flexible, base_from_stationary

#: Locating points A, B, C (stationary), then two stationary and three flexible points.
NOMINAL = np.array(
    [
        [100.0, 50.0, 0.0],
        [900.0, 60.0, 0.0],
        [500.0, 700.0, 0.0],
        [820.0, 560.0, -15.0],
        [200.0, 650.0, 5.0],
        [300.0, 300.0, 20.0],
        [650.0, 420.0, 35.0],
        [450.0, 120.0, 12.0],
    ]
)
DATUM = {"A": 0, "B": 1, "C": 2}
FLEXIBLE = [5, 6, 7]
TOLERANCE = np.full((8, 3), 0.5)
#: Deviations (work frame, mm): none on the locating points, one point out of tolerance.
DEVIATION = np.array(
    [
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0],
        [0.2, -0.1, 0.3],
        [0.0, 0.7, 0.0],
        [0.1, 0.1, -0.1],
        [-0.4, 0.2, 0.0],
        [0.0, 0.0, 0.45],
    ]
)


def _cell(seed: int) -> dict[str, Any]:
    """A cell with its truth, and one product's readings at nominal + DEVIATION."""
    rng = np.random.default_rng(seed)

    def pose(centre: list[float], spread: float) -> FloatArray:
        xyz = np.array(centre) + rng.uniform(-spread, spread, 3)
        return transform_from_xyzabc(np.concatenate([xyz, rng.uniform(-30, 30, 3)]))

    T_base_work = pose([200.0, -400.0, 100.0], 20.0)
    T_flange_sensor = pose([10.0, -5.0, 150.0], 5.0)
    T_sensor = np.stack(
        [T_flange_sensor if k in FLEXIBLE else pose([100.0 * k, 200.0, -300.0], 50.0)
         for k in range(len(NOMINAL))]
    )  # fmt: skip
    T_base_flange = np.stack([pose([800.0, 100.0 * k, 900.0], 50.0) for k in FLEXIBLE])
    p_base = transform_points(T_base_work, NOMINAL + DEVIATION)
    p_sensor = np.empty_like(p_base)
    for k in range(len(NOMINAL)):
        T_base_sensor = (
            T_base_flange[FLEXIBLE.index(k)] @ T_sensor[k] if k in FLEXIBLE else T_sensor[k]
        )
        p_sensor[k] = transform_points(invert(T_base_sensor), p_base[k])
    return {
        "T_base_work": T_base_work,
        "p_base": p_base,
        "args": (p_sensor, T_sensor, FLEXIBLE, T_base_flange, NOMINAL, TOLERANCE, DATUM),
    }


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_product_gives_back_its_known_deviations_and_verdicts(seed: int) -> None:
    cell = _cell(seed)
    judged = judge_product(*cell["args"])
    assert judged.base_mm == pytest.approx(cell["p_base"], abs=1e-9)
    assert judged.T_work_base @ cell["T_base_work"] == pytest.approx(np.eye(4), abs=1e-9)
    assert judged.work_mm == pytest.approx(NOMINAL + DEVIATION, abs=1e-9)
    assert judged.deviation_mm == pytest.approx(DEVIATION, abs=1e-9)
    assert np.array_equal(judged.compensated_mm, judged.work_mm)  # no offsets: as measured
    assert judged.point_ok.tolist() == [True, True, True, True, False, True, True, True]
    assert judged.ok is False
    assert set(judged.rps_residuals_mm) == {"A", "B", "C"}


def test_it_is_unification_per_point_then_the_frame() -> None:
    p_sensor, T_sensor, flexible, T_base_flange, *_ = _cell(0)["args"]
    judged = judge_product(*_cell(0)["args"])
    for k in range(len(NOMINAL)):
        if k in flexible:
            one = base_from_flexible(T_base_flange[flexible.index(k)], T_sensor[k], p_sensor[k])
        else:
            one = base_from_stationary(T_sensor[k], p_sensor[k])
        assert judged.base_mm[k] == pytest.approx(one, abs=1e-12)
    assert judged.work_mm == pytest.approx(
        transform_points(judged.T_work_base, judged.base_mm), abs=0
    )


def test_compensation_adds_each_points_offset_and_is_judged_after_it() -> None:
    offsets = np.zeros((len(NOMINAL), 3))
    offsets[4] = [0.0, -0.7, 0.0]  # the CMM says point 4 reads 0.7 mm high in y
    plain = judge_product(*_cell(0)["args"])
    judged = judge_product(*_cell(0)["args"], offsets_mm=offsets)
    assert np.array_equal(judged.compensated_mm, plain.work_mm + offsets)
    assert judged.deviation_mm[4] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert judged.ok is True


class _ShiftedRobot:
    """A robot calibration whose chain is off by a known shift along base x: the flange
    really is ``T_shift @ T_reported`` whatever the joints."""

    def __init__(self, shift_mm: float) -> None:
        self.T_shift = transform_from_xyzabc([shift_mm, 0, 0, 0, 0, 0])
        self.calls: list[Any] = []

    def T_base_flange_at(self, T_reported: FloatArray, joints_deg: Any = None) -> FloatArray:
        self.calls.append(joints_deg)
        return self.T_shift @ T_reported


def test_a_robot_calibration_moves_the_flexible_points_by_its_known_error() -> None:
    plain = judge_product(*_cell(0)["args"])
    robot = _ShiftedRobot(1.0)
    joints = [None, (0.0, -90.0, 90.0, 0.0, 10.0, 0.0), None]
    judged = judge_product(*_cell(0)["args"], robots=[robot] * 3, joints_deg=joints)  # type: ignore[list-item]
    assert robot.calls == [joints]  # one batch, every pose with its joints (or none)
    moved = judged.T_work_base[:3, :3] @ [1.0, 0.0, 0.0]
    for k in range(len(NOMINAL)):
        expected = plain.work_mm[k] + (moved if k in FLEXIBLE else 0.0)
        assert judged.work_mm[k] == pytest.approx(expected, abs=1e-9)
    assert judged.T_work_base == pytest.approx(plain.T_work_base, abs=1e-12)


@pytest.mark.parametrize(
    ("joints", "part"),
    [([None, None, None], "T_base_flange"), ([None, (0.0,) * 6, None], "joints_deg")],
)
def test_a_pose_the_robot_calibration_refuses_names_its_point(joints: Any, part: str) -> None:
    class RefusesPoint6(_ShiftedRobot):
        def T_base_flange_at(self, T_reported: FloatArray, joints_deg: Any = None) -> FloatArray:
            # The batch, and then point 6's pose alone.
            if len(T_reported) > 1 or np.allclose(T_reported[0], _cell(0)["args"][3][1]):
                raise InputError("no inverse kinematics for this pose", "T_reported")
            return T_reported

    with pytest.raises(ReadingError) as refused:
        judge_product(*_cell(0)["args"], robots=[RefusesPoint6(0.0)] * 3, joints_deg=joints)  # type: ignore[list-item]
    assert (refused.value.point, refused.value.part) == (6, part)
    assert refused.value.message.startswith("the robot calibration gives no flange pose")


def test_locating_points_that_fix_no_frame_fail_the_readings_as_a_whole() -> None:
    p_sensor, T_sensor, flexible, T_base_flange, nominal, tolerance, datum = _cell(0)["args"]
    collinear = nominal.copy()
    collinear[2] = (collinear[0] + collinear[1]) / 2  # C on the line AB
    with pytest.raises(ReadingError) as refused:
        judge_product(p_sensor, T_sensor, flexible, T_base_flange, collinear, tolerance, datum)
    assert refused.value.point is None
    assert "give no workpiece frame" in refused.value.message
