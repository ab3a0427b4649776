"""Hand-eye from sphere scans (section 3.1): exact recovery, noise bounds, degeneracies."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.engine.errors import InputError
from backend.engine.frames import (
    invert,
    rot_z,
    rotation_from_abc,
    transform_from_rt,
    transform_points,
)
from backend.engine.handeye import (
    METHODS,
    PAPER_RISK,
    probability_farther,
    robot_error_test,
    solve_flexible,
)
from tests.utils.synthetic import (
    random_rotation,
    rotation_error_deg,
    sphere_scans,
    translation_error_mm,
)


def scans_from_poses(T_base_flange, T_flange_sensor, centre_base):
    """Exact centres (sensor frame) of a sphere at ``centre_base`` seen from each pose."""
    return np.array(
        [transform_points(invert(T @ T_flange_sensor), centre_base) for T in T_base_flange]
    )


@pytest.fixture(scope="module")
def exact():
    return sphere_scans(seed=3)


@pytest.mark.parametrize("method", METHODS)
def test_exact_scans_recover_the_truth(exact, method) -> None:
    result = solve_flexible(exact.T_base_flange, exact.centres_sensor_mm, exact.motions, method)
    assert np.allclose(result.T_flange_sensor, exact.T_flange_sensor, atol=1e-6)
    assert np.allclose(result.sphere_centre_base_mm, exact.sphere_centre_base_mm, atol=1e-6)
    assert result.residual_rms_mm < 1e-6
    assert result.residuals_mm.shape == (10,)
    assert result.warnings == ()
    assert result.method == method


def test_default_solves_sets_where_every_pose_differs() -> None:
    data = sphere_scans(seed=5, n_translation=0, n_rotation=10)
    result = solve_flexible(data.T_base_flange, data.centres_sensor_mm, data.motions)
    assert np.allclose(result.T_flange_sensor, data.T_flange_sensor, atol=1e-6)
    with pytest.raises(InputError, match="at least 3 translation scans") as info:
        solve_flexible(data.T_base_flange, data.centres_sensor_mm, data.motions, "paper")
    assert info.value.field == "scans"


@pytest.mark.parametrize(
    ("method", "bound_mm", "bound_deg"), [("paper", 3.0, 1.0), ("default", 1.0, 0.3)]
)
def test_noisy_scans_stay_within_bounds(method, bound_mm, bound_deg) -> None:
    # 0.03 mm centre noise, 0.02 mm repeatability, sensor 300 mm from the sphere: R_F's
    # error times that lever dominates T_F's. Worst of 5 seeds: paper 2.3 mm / 0.72 deg,
    # the default's joint solution 0.45 mm / 0.13 deg; where the default returns the
    # paper's solution it is the paper's bound that holds.
    for seed in range(5):
        data = sphere_scans(seed, centre_noise_mm=0.03, repeatability_mm=0.02)
        result = solve_flexible(data.T_base_flange, data.centres_sensor_mm, data.motions, method)
        error_mm = translation_error_mm(result.T_flange_sensor, data.T_flange_sensor)
        error_deg = rotation_error_deg(result.T_flange_sensor, data.T_flange_sensor)
        if result.solution == "paper":
            bound_mm, bound_deg = 3.0, 1.0
        else:
            bound_mm, bound_deg = 1.0, 0.3
            assert method == "default"
        assert error_mm < bound_mm
        assert error_deg < bound_deg
        assert 0.01 < result.residual_rms_mm < 0.2
        assert np.all(result.std_translation_mm > 0) and np.all(result.std_rotation_deg > 0)
        if method == "default":
            assert error_mm < 3.0 * np.linalg.norm(result.std_translation_mm)
            assert error_deg < 3.0 * np.linalg.norm(result.std_rotation_deg)


def _errors(seeds, **options) -> tuple[dict[str, np.ndarray], list[str]]:
    """Translation errors (seeds,) of each method, and what the default returned on each
    seed."""
    errors: dict[str, list[float]] = {method: [] for method in METHODS}
    solutions = []
    for seed in seeds:
        data = sphere_scans(seed, **options)
        for method in METHODS:
            result = solve_flexible(
                data.T_base_flange, data.centres_sensor_mm, data.motions, method
            )
            errors[method].append(
                translation_error_mm(result.T_flange_sensor, data.T_flange_sensor)
            )
            if method == "default":
                solutions.append(result.solution)
    return {method: np.array(e) for method, e in errors.items()}, solutions


def test_default_beats_the_paper_where_the_robot_is_ideal() -> None:
    errors, solutions = _errors(range(12), centre_noise_mm=0.03, repeatability_mm=0.02)
    paper, default = errors["paper"], errors["default"]
    assert np.median(default) <= 0.7 * np.median(paper)
    assert np.all(default <= paper * (1 + 1e-9))  # on each of these seeds
    assert "joint" in solutions and "paper" in solutions


def test_default_does_not_degrade_with_kinematic_errors() -> None:
    errors, _ = _errors(
        range(12),
        centre_noise_mm=0.03,
        repeatability_mm=0.02,
        kinematic_length_mm=0.5,
        kinematic_angle_deg=0.05,
    )
    paper, default = errors["paper"], errors["default"]
    assert np.all(default <= paper * (1 + 1e-9))
    assert np.median(default) <= np.median(paper)


def test_the_default_returns_the_papers_solution_where_the_robot_error_dominates() -> None:
    data = sphere_scans(
        0,
        centre_noise_mm=0.03,
        repeatability_mm=0.02,
        kinematic_length_mm=1.0,
        kinematic_angle_deg=0.1,
    )
    args = (data.T_base_flange, data.centres_sensor_mm, data.motions)
    paper, default = solve_flexible(*args, "paper"), solve_flexible(*args)
    assert default.solution == "paper" and default.method == "default"
    assert np.array_equal(default.T_flange_sensor, paper.T_flange_sensor)
    assert np.array_equal(default.residuals_mm, paper.residuals_mm)
    assert "the robot's pose error dominates the noise" in default.solution_note
    assert paper.solution == "paper" and paper.solution_note == ""


def test_the_default_keeps_its_joint_solution_where_the_paper_is_weak() -> None:
    # Seed 12: Eq. 11's differences nearly collinear, so the paper's R_F is weak about
    # their line and its T_F several times the joint solution's error.
    data = sphere_scans(seed=12, centre_noise_mm=0.03, repeatability_mm=0.02)
    args = (data.T_base_flange, data.centres_sensor_mm, data.motions)
    paper, default = solve_flexible(*args, "paper"), solve_flexible(*args)
    assert default.solution == "joint"
    assert default.solution_note.startswith("joint solution (probability")
    error = translation_error_mm(default.T_flange_sensor, data.T_flange_sensor)
    assert error < 0.5 * translation_error_mm(paper.T_flange_sensor, data.T_flange_sensor)


def test_probability_farther_matches_its_monte_carlo() -> None:
    rng = np.random.default_rng(4)
    cov = np.diag([0.04, 0.01, 0.09])
    T_F = np.array([1.0, 2.0, 3.0])
    assert probability_farther(T_F, cov, T_F) == 0.5
    assert probability_farther(T_F, cov, T_F + np.array([5.0, 0.0, 0.0])) < 1e-12
    for offset in ([0.2, 0.0, 0.0], [0.1, 0.1, -0.3], [0.0, 0.05, 0.0]):
        other = T_F + np.asarray(offset)
        truth = T_F + rng.multivariate_normal(np.zeros(3), cov, 200_000)
        farther = np.linalg.norm(truth - T_F, axis=1) > np.linalg.norm(truth - other, axis=1)
        assert abs(probability_farther(T_F, cov, other) - farther.mean()) < 0.005


def test_robot_error_test_tells_noise_from_a_robots_pose_error() -> None:
    stats = {}
    for name, options in (
        ("noise", {}),
        ("robot", {"kinematic_length_mm": 1.0, "kinematic_angle_deg": 0.1}),
    ):
        data = sphere_scans(3, centre_noise_mm=0.03, repeatability_mm=0.02, **options)
        T, x = data.T_base_flange, data.centres_sensor_mm
        R, t = T[:, :3, :3], T[:, :3, 3]
        translation = [i for i, m in enumerate(data.motions) if m == "translation"]
        truth = data.T_flange_sensor
        stats[name] = robot_error_test(
            R, t, x, translation, truth[:3, :3], truth[:3, 3], data.sphere_centre_base_mm
        )
    f_noise, critical = stats["noise"]
    f_robot, _ = stats["robot"]
    assert f_noise < critical < f_robot


def test_the_default_explains_why_it_has_no_paper_solution_to_compare() -> None:
    data = sphere_scans(seed=5, n_translation=0, n_rotation=10, centre_noise_mm=0.03)
    result = solve_flexible(data.T_base_flange, data.centres_sensor_mm, data.motions)
    assert result.solution == "joint"
    assert "the paper's method does not apply: the paper's method needs at least 3" in (
        result.solution_note
    )


def test_paper_risk_is_a_probability() -> None:
    assert 0.0 < PAPER_RISK < 0.5


def test_an_outlier_scan_is_named_and_down_weighted() -> None:
    data = sphere_scans(seed=2, n_translation=4, n_rotation=8, centre_noise_mm=0.02)
    centres = data.centres_sensor_mm.copy()
    centres[7] += [3.0, 0.0, 0.0]
    result = solve_flexible(data.T_base_flange, centres, data.motions)
    assert any("scan 7 disagrees" in w for w in result.warnings)
    assert translation_error_mm(result.T_flange_sensor, data.T_flange_sensor) < 1.0
    # The paper's method, with no guard against the bad scan, is not offered instead.
    assert result.solution == "joint" and "scan(s) 7 far off" in result.solution_note


@given(
    seed=st.integers(0, 2**32 - 1),
    lever=st.floats(50.0, 500.0),
)
@settings(max_examples=25, deadline=None)
def test_random_hand_eyes_and_random_poses_are_recovered(seed: int, lever: float) -> None:
    rng = np.random.default_rng(seed)
    T_flange_sensor = transform_from_rt(random_rotation(rng), rng.uniform(-1, 1, 3) * lever)
    centre = rng.uniform(-1000.0, 1000.0, 3)
    poses = np.array(
        [transform_from_rt(random_rotation(rng), rng.uniform(-800, 800, 3)) for _ in range(8)]
    )
    x = scans_from_poses(poses, T_flange_sensor, centre)
    result = solve_flexible(poses, x, ["rotation"] * 8)
    assert np.allclose(result.T_flange_sensor, T_flange_sensor, atol=1e-6)
    assert np.allclose(result.sphere_centre_base_mm, centre, atol=1e-6)


# --- degenerate scan sets -----------------------------------------------------------


def layout(translations, rotations_abc):
    """Flange poses: translation scans at one orientation, rotation scans at others."""
    R0 = rotation_from_abc(0.0, 0.0, 180.0)
    base = np.array([1000.0, 0.0, 700.0])
    poses = [transform_from_rt(R0, base + np.asarray(d)) for d in translations]
    poses += [
        transform_from_rt(R0 @ rotation_from_abc(*abc), base + np.array([10.0 * k, 5.0, 0.0]))
        for k, abc in enumerate(rotations_abc)
    ]
    motions = ["translation"] * len(translations) + ["rotation"] * len(rotations_abc)
    T_flange_sensor = transform_from_rt(rotation_from_abc(-1.0, 50.0, 0.5), [-46.0, -4.5, 413.0])
    centre = transform_points(poses[0] @ T_flange_sensor, np.array([0.0, 0.0, 300.0]))
    return np.array(poses), scans_from_poses(poses, T_flange_sensor, centre), motions


GOOD_T = [[0, 0, 0], [40, 0, 0], [0, 40, 0], [30, 30, 20]]
GOOD_R = [(20, 0, 0), (0, 20, 0), (0, 0, 20), (15, -15, 10)]


def test_the_layout_helper_is_solvable() -> None:
    poses, x, motions = layout(GOOD_T, GOOD_R)
    for method in METHODS:
        assert solve_flexible(poses, x, motions, method).residual_rms_mm < 1e-6


def test_too_few_translation_scans_for_the_paper() -> None:
    poses, x, motions = layout(GOOD_T[:2], GOOD_R)
    with pytest.raises(InputError, match=r"at least 3 translation scans \(Eq. 10\), got 2"):
        solve_flexible(poses, x, motions, "paper")
    result = solve_flexible(poses, x, motions)
    assert any("only 2 translation scan" in w for w in result.warnings)
    assert result.residual_rms_mm < 1e-6


def test_three_translation_scans_are_too_few_for_eq11_as_printed() -> None:
    # Eq. 11 centres the differences against scan 1: with three scans both columns
    # become +-(x_3 - x_2) / 2 and R_F about that line is free.
    poses, x, motions = layout(GOOD_T[:3], GOOD_R)
    with pytest.raises(InputError, match="three translation scans leave one direction"):
        solve_flexible(poses, x, motions, "paper")
    result = solve_flexible(poses, x, motions)
    assert result.residual_rms_mm < 1e-6 and result.warnings == ()


def test_nearly_collinear_eq11_differences_warn() -> None:
    # Seed 12: four translations spread well, but the three Eq. 11 keeps nearly on a line.
    data = sphere_scans(seed=12, centre_noise_mm=0.03)
    result = solve_flexible(data.T_base_flange, data.centres_sensor_mm, data.motions, "paper")
    assert any("nearly collinear (spread 0.045" in w for w in result.warnings)
    default = solve_flexible(data.T_base_flange, data.centres_sensor_mm, data.motions)
    assert not any("collinear" in w for w in default.warnings)


def test_weakly_determined_sets_warn() -> None:
    # Five general poses for 15 linear unknowns, 0.1 mm centre noise: std of T_F ~3 mm.
    data = sphere_scans(seed=0, n_translation=0, n_rotation=5, centre_noise_mm=0.1)
    result = solve_flexible(data.T_base_flange, data.centres_sensor_mm, data.motions)
    assert any(w.startswith("the scans determine the hand-eye poorly") for w in result.warnings)


def test_collinear_translations() -> None:
    poses, x, motions = layout([[0, 0, 0], [20, 0, 0], [40, 0, 0], [60, 0, 0]], GOOD_R)
    with pytest.raises(InputError, match="collinear translations"):
        solve_flexible(poses, x, motions, "paper")
    result = solve_flexible(poses, x, motions)
    assert any("collinear translations" in w for w in result.warnings)
    assert result.residual_rms_mm < 1e-6


def test_tiny_translations() -> None:
    poses, x, motions = layout([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], GOOD_R)
    with pytest.raises(InputError, match="tiny translations"):
        solve_flexible(poses, x, motions, "paper")
    assert any("tiny translations" in w for w in solve_flexible(poses, x, motions).warnings)


@pytest.mark.parametrize("method", METHODS)
def test_rotations_too_small(method) -> None:
    poses, x, motions = layout(GOOD_T, [(0.3, 0, 0), (0, 0.3, 0), (0, 0, 0.2)])
    with pytest.raises(InputError, match="rotations too small"):
        solve_flexible(poses, x, motions, method)


def test_small_rotations_warn() -> None:
    poses, x, motions = layout(GOOD_T, [(5, 0, 0), (0, 5, 0), (0, 0, 4)])
    result = solve_flexible(poses, x, motions)
    assert any("rotations small" in w for w in result.warnings)


@pytest.mark.parametrize("method", METHODS)
def test_rotations_all_about_one_axis(method) -> None:
    poses, x, motions = layout(GOOD_T, [(20, 0, 0), (-25, 0, 0), (40, 0, 0)])
    with pytest.raises(InputError, match="all about one axis"):
        solve_flexible(poses, x, motions, method)


def test_translation_set_with_changing_orientation() -> None:
    poses, x, motions = layout(GOOD_T, GOOD_R)
    poses[2, :3, :3] = poses[2, :3, :3] @ rot_z(0.05)
    # Re-measure scan 2 at its true pose, so only the labelling is wrong.
    T_flange_sensor = solve_flexible(*layout(GOOD_T, GOOD_R)).T_flange_sensor
    centre = transform_points(poses[0] @ T_flange_sensor, x[0])
    x[2] = transform_points(invert(poses[2] @ T_flange_sensor), centre)
    with pytest.raises(InputError, match=r"turned 0\.05 deg") as info:
        solve_flexible(poses, x, motions, "paper")
    assert info.value.field == "scans[2].T_base_flange"
    result = solve_flexible(poses, x, motions)
    assert any("do not share one flange orientation" in w for w in result.warnings)
    assert np.allclose(result.T_flange_sensor, T_flange_sensor, atol=1e-6)


def test_duplicated_scans_warn() -> None:
    poses, x, motions = layout(GOOD_T, GOOD_R)
    poses = np.concatenate([poses, poses[5:6]])
    x = np.concatenate([x, x[5:6]])
    result = solve_flexible(poses, x, [*motions, "rotation"])
    assert "scans 5 and 8 are duplicates: they add no information" in result.warnings


def test_bad_arguments_name_their_field() -> None:
    poses, x, motions = layout(GOOD_T, GOOD_R)
    with pytest.raises(InputError, match="unknown method") as info:
        solve_flexible(poses, x, motions, "magic")
    assert info.value.field == "method"
    with pytest.raises(InputError, match="one pose") as info:
        solve_flexible(poses, x[:-1], motions)
    assert info.value.field == "scans"
    with pytest.raises(InputError, match="motion must be") as info:
        solve_flexible(poses, x, [*motions[:-1], "wobble"])
    assert info.value.field == "scans[7].motion"
    bad = x.copy()
    bad[1, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        solve_flexible(poses, bad, motions)
    with pytest.raises(InputError, match="at least 4 scans"):
        solve_flexible(poses[:3], x[:3], motions[:3])


# ------------------------------------------ scans fixing the centre in-plane (issue 17)


def test_in_plane_scans_recover_the_truth_exactly(exact) -> None:
    """Two scans move their centre 3 mm along an arbitrary plane normal (what a stripe
    near the equator knows): the default solves their offsets with the hand-eye."""
    n_scans = len(exact.centres_sensor_mm)
    x = exact.centres_sensor_mm.copy()
    normals = {n_scans - 1: np.array([0.0, 1.0, 0.0]), 2: np.array([0.6, 0.0, 0.8])}
    for i, n in normals.items():
        x[i] = x[i] + 3.0 * n
    result = solve_flexible(exact.T_base_flange, x, exact.motions, in_plane=normals)
    assert np.allclose(result.T_flange_sensor, exact.T_flange_sensor, atol=1e-6)
    assert np.allclose(result.sphere_centre_base_mm, exact.sphere_centre_base_mm, atol=1e-6)
    assert result.centres_sensor_mm is not None
    assert np.allclose(result.centres_sensor_mm, exact.centres_sensor_mm, atol=1e-6)
    assert result.residual_rms_mm < 1e-6
    with pytest.raises(InputError, match="whole sphere centres only"):
        solve_flexible(exact.T_base_flange, x, exact.motions, "paper", in_plane=normals)


def test_too_few_whole_centres_are_refused_naming_the_in_plane_scans(exact) -> None:
    n_scans = len(exact.centres_sensor_mm)
    normals = {i: np.array([0.0, 0.0, 1.0]) for i in range(n_scans - 3)}
    with pytest.raises(InputError, match="only 3 scan") as err:
        solve_flexible(
            exact.T_base_flange, exact.centres_sensor_mm, exact.motions, in_plane=normals
        )
    assert "scan(s) 0, 1, 2" in err.value.message and err.value.field == "scans"


def test_scan_numbers_of_a_subset_are_relabelled() -> None:
    from backend.engine.handeye import relabel_scans

    index = [0, 2, 5, 7]
    assert relabel_scans("scan 1 disagrees", index) == "scan 2 disagrees"
    assert relabel_scans("scans 0 and 3 are duplicates", index) == "scans 0 and 7 are duplicates"
    assert relabel_scans("scan(s) 1, 2 far off", index) == "scan(s) 2, 5 far off"
    assert relabel_scans("scans[3].T_base_flange", index) == "scans[7].T_base_flange"
    assert relabel_scans("4 scans, span 3 mm", index) == "4 scans, span 3 mm"


def test_an_in_plane_scan_far_off_the_others_is_down_weighted(exact) -> None:
    rng = np.random.default_rng(4)
    x = exact.centres_sensor_mm + rng.normal(0.0, 0.01, exact.centres_sensor_mm.shape)
    normals = {2: np.array([0.0, 0.0, 1.0]), 5: np.array([0.0, 1.0, 0.0])}
    x[5] += [2.0, 0.0, 0.0]  # 2 mm off within its plane: a bad stripe
    result = solve_flexible(exact.T_base_flange, x, exact.motions, in_plane=normals)
    assert result.scan_weights is not None
    assert result.scan_weights[5] < 0.01 and result.scan_weights[2] == 1.0
    assert "scan 5 disagrees with the others (down-weighted as an outlier)" in result.warnings
    assert translation_error_mm(result.T_flange_sensor, exact.T_flange_sensor) < 0.1
