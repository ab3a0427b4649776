"""Sphere centre from one stripe: exact truth from the renderer, robustness, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.sim.render import laser_stripe_on_sphere

R = 12.7
K = np.array([[1200.0, 0.0, 640.0], [0.0, 1200.0, 512.0], [0.0, 0.0, 1.0]])
SIZE = (1280, 1024)
PLANE_XZ = (np.array([0.0, 1.0, 0.0]), 0.0)  # a sensor with its origin in the laser plane


def _stripe(centre, plane=PLANE_XZ, noise=0.0, outliers=0.0, seed=0, n=300):
    return laser_stripe_on_sphere(
        np.asarray(centre, float), R, plane, K, SIZE, n, noise, outliers, seed
    )


def test_noise_free_stripe_gives_the_exact_centre() -> None:
    centre = np.array([3.0, 6.5, 160.0])
    fit = sphere_centre_from_profile(_stripe(centre), R, centre_side=np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(fit.centre_mm, centre, atol=1e-6)
    assert fit.offset_mm == pytest.approx(6.5, abs=1e-6)
    assert fit.circle_radius_mm == pytest.approx(np.sqrt(R**2 - 6.5**2), abs=1e-6)
    assert fit.fit_rms_mm < 1e-6
    assert fit.side_determined


@pytest.mark.parametrize("seed", range(6))
def test_noise_and_reflections_within_20_microns(seed: int) -> None:
    rng = np.random.default_rng(seed)
    centre = np.array([rng.uniform(-5, 5), rng.uniform(4.0, 8.0), rng.uniform(140, 170)])
    profile = _stripe(centre, noise=0.01, outliers=0.01, seed=seed)
    fit = sphere_centre_from_profile(profile, R, centre_side=np.array([0.0, 1.0, 0.0]))
    assert np.linalg.norm(fit.centre_mm - centre) < 0.02
    assert fit.fit_rms_mm == pytest.approx(0.01, rel=0.3)  # outliers do not inflate it


def test_stand_background_and_null_points_are_ignored() -> None:
    centre = np.array([0.0, 5.0, 150.0])
    arc = _stripe(centre, noise=0.01, outliers=0.02, seed=4)
    # The stand below the sphere and a wall behind it, both in the laser plane (y = 0).
    t = np.linspace(0.0, 1.0, 60)
    stand = np.column_stack([np.full(60, 4.0) + 0.5 * t, np.zeros(60), 158.0 + 30.0 * t])
    wall = np.column_stack([np.linspace(-40, 40, 80), np.zeros(80), np.full(80, 185.0)])
    profile = np.vstack([wall[:40], arc, stand, np.full((10, 3), np.nan), wall[40:]])
    fit = sphere_centre_from_profile(profile, R, centre_side=np.array([0.0, 1.0, 0.0]))
    assert np.linalg.norm(fit.centre_mm - centre) < 0.02
    assert fit.n_points_used <= np.sum(np.isfinite(arc[:, 0]))


def test_null_points_as_none_items() -> None:
    centre = np.array([1.0, 7.0, 150.0])
    rows = [None if np.isnan(p[0]) else list(p) for p in _stripe(centre)]
    fit = sphere_centre_from_profile(rows, R, centre_side=np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(fit.centre_mm, centre, atol=1e-6)


def test_known_laser_plane_gives_the_same_centre() -> None:
    centre = np.array([-2.0, 6.0, 155.0])
    profile = _stripe(centre, noise=0.01, seed=2)
    fitted = sphere_centre_from_profile(profile, R, centre_side=np.array([0.0, 1.0, 0.0]))
    known = sphere_centre_from_profile(
        profile, R, centre_side=np.array([0.0, 1.0, 0.0]), laser_plane=PLANE_XZ
    )
    np.testing.assert_allclose(known.plane_normal, [0.0, 1.0, 0.0])
    assert np.linalg.norm(known.centre_mm - centre) < 0.02
    assert np.linalg.norm(known.centre_mm - fitted.centre_mm) < 0.02


def test_side_far_from_origin_when_the_plane_is_off_it() -> None:
    # Plane y = -40: the sensor origin is on its +y side, so the centre lies at y < -40.
    plane = (np.array([0.0, 1.0, 0.0]), -40.0)
    centre = np.array([0.0, -46.0, 150.0])
    fit = sphere_centre_from_profile(_stripe(centre, plane=plane), R)
    assert fit.side_determined
    np.testing.assert_allclose(fit.centre_mm, centre, atol=1e-6)


def test_side_undetermined_when_the_origin_is_in_the_plane() -> None:
    centre = np.array([0.0, -6.0, 150.0])
    fit = sphere_centre_from_profile(_stripe(centre), R)
    assert not fit.side_determined
    np.testing.assert_allclose(fit.centre_mm @ fit.plane_normal, 6.0, atol=1e-6)  # +normal
    np.testing.assert_allclose(fit.centre_on_side(np.array([0.0, -1.0, 0.0])), centre, atol=1e-6)
    given = sphere_centre_from_profile(_stripe(centre), R, centre_side=np.array([0, -2.0, 0.3]))
    np.testing.assert_allclose(given.centre_mm, centre, atol=1e-6)


def test_refuses_a_too_short_arc() -> None:
    profile = _stripe([0.0, 6.0, 150.0])
    seen = np.flatnonzero(np.isfinite(profile[:, 0]))
    short = profile[seen[: len(seen) // 6]]
    with pytest.raises(InputError, match="arc too short") as err:
        sphere_centre_from_profile(short, R, field="scans[2].profile_mm")
    assert err.value.field == "scans[2].profile_mm"


def test_refuses_a_stripe_near_the_equator() -> None:
    with pytest.raises(InputError, match="equator"):
        sphere_centre_from_profile(_stripe([0.0, 0.6, 150.0]), R)


def test_refuses_a_stripe_near_the_rim() -> None:
    with pytest.raises(InputError, match="rim"):
        sphere_centre_from_profile(_stripe([0.0, 12.4, 150.0]), R)


def test_refuses_a_circle_larger_than_the_sphere() -> None:
    profile = _stripe([0.0, 5.0, 150.0])  # r = 11.67 mm
    with pytest.raises(InputError, match="exceeds the sphere radius 11"):
        sphere_centre_from_profile(profile, 11.0)


def test_refuses_too_few_points_and_bad_input() -> None:
    with pytest.raises(InputError, match="at least 12"):
        sphere_centre_from_profile(np.full((40, 3), np.nan), R)
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        sphere_centre_from_profile(np.zeros((20, 2)), R)
    with pytest.raises(InputError, match="positive"):
        sphere_centre_from_profile(_stripe([0.0, 5.0, 150.0]), -1.0)
    line = np.column_stack([np.linspace(0, 10, 30), np.zeros(30), np.full(30, 100.0)])
    with pytest.raises(InputError, match="collinear"):
        sphere_centre_from_profile(line, R)


def test_refuses_points_off_the_given_laser_plane() -> None:
    profile = _stripe([0.0, 5.0, 150.0])
    wrong_plane = (np.array([0.0, 1.0, 0.0]), 2.0)
    with pytest.raises(InputError, match=r"2\.000 mm \(median\) off the laser plane"):
        sphere_centre_from_profile(profile, R, laser_plane=wrong_plane)
    tilted = profile.copy()
    tilted[:, 1] += 0.5 * np.nan_to_num(profile[:, 0])  # no longer one plane: not a stripe
    with pytest.raises(InputError, match="off the laser plane"):
        sphere_centre_from_profile(tilted, R, laser_plane=PLANE_XZ)


def test_refuses_a_side_lying_in_the_plane() -> None:
    with pytest.raises(InputError, match="lies in the laser plane") as err:
        sphere_centre_from_profile(_stripe([0.0, 5.0, 150.0]), R, centre_side=np.array([1.0, 0, 0]))
    assert err.value.field == "centre_side"


# --------------------------------------------------- what real profiles hold (issue 17)

SIDE = np.array([0.0, 1.0, 0.0])


def test_gaps_in_the_arc_leave_the_centre_within_20_microns() -> None:
    centre = np.array([2.0, 6.0, 155.0])
    profile = _stripe(centre, noise=0.01, outliers=0.01, seed=7, n=360)
    seen = np.flatnonzero(np.isfinite(profile[:, 0]))
    for start in (len(seen) // 5, len(seen) // 2, 4 * len(seen) // 5):  # three dropouts
        profile[seen[start : start + 25]] = np.nan
    fit = sphere_centre_from_profile(profile, R, centre_side=SIDE)
    assert np.linalg.norm(fit.centre_mm - centre) < 0.02


def test_partial_arc_one_side_of_the_sphere_only() -> None:
    centre = np.array([-1.0, 5.5, 150.0])
    profile = _stripe(centre, noise=0.01, seed=8, n=360)
    profile[profile[:, 0] > centre[0] + 2.0] = np.nan  # a shadow hides part of the arc
    fit = sphere_centre_from_profile(profile, R, centre_side=SIDE)
    assert 60.0 <= fit.arc_span_deg < 130.0
    # A short arc fixes its circle's centre well, its radius (and so the offset along the
    # normal, y) less well: 0.02 mm in the plane, 0.05 mm in all.
    assert np.linalg.norm((fit.centre_mm - centre)[[0, 2]]) < 0.02
    assert np.linalg.norm(fit.centre_mm - centre) < 0.05


def test_a_second_sphere_in_view_does_not_pull_the_first() -> None:
    centre = np.array([0.0, 6.0, 150.0])
    other = np.array([24.0, 4.0, 165.0])  # a second, partly seen sphere beside it
    main = _stripe(centre, noise=0.01, seed=9, n=360)
    second = _stripe(other, noise=0.01, seed=10, n=360)
    second = second[np.isfinite(second[:, 0]) & (second[:, 0] > 16.0)]
    fit = sphere_centre_from_profile(np.vstack([main, second]), R, centre_side=SIDE)
    assert np.linalg.norm(fit.centre_mm - centre) < 0.02
    assert fit.n_points_used <= np.sum(np.isfinite(main[:, 0]))


def test_a_profile_of_a_few_thousand_points() -> None:
    centre = np.array([1.5, 6.5, 160.0])
    arc = _stripe(centre, noise=0.01, outliers=0.01, seed=11, n=3000)
    wall = np.column_stack([np.linspace(-60, 60, 1000), np.zeros(1000), np.full(1000, 200.0)])
    fit = sphere_centre_from_profile(np.vstack([arc, wall]), R, centre_side=SIDE)
    assert np.linalg.norm(fit.centre_mm - centre) < 0.02


def test_a_row_partly_nan_is_refused_naming_the_row() -> None:
    profile = _stripe(np.array([0.0, 6.0, 150.0]))
    k = int(np.flatnonzero(np.isfinite(profile[:, 0]))[5])
    profile[k, 2] = np.nan
    with pytest.raises(InputError, match=r"row .* partly missing") as err:
        sphere_centre_from_profile(profile, R, field="scans[1].profile_mm")
    assert err.value.field == f"scans[1].profile_mm[{k}]"


def test_near_the_equator_the_in_plane_centre_is_returned_when_asked() -> None:
    centre = np.array([1.0, 0.6, 150.0])  # the plane 0.6 mm from the centre: ratio 0.05
    profile = _stripe(centre, noise=0.01, seed=12, n=360)
    with pytest.raises(InputError, match="equator"):
        sphere_centre_from_profile(profile, R, centre_side=SIDE)
    fit = sphere_centre_from_profile(profile, R, in_plane_near_equator=True)
    assert not fit.offset_determined and not fit.side_determined
    # Within the plane (x, z) the centre is the sphere's; off it, the plane (y = 0).
    np.testing.assert_allclose(fit.centre_mm[[0, 2]], centre[[0, 2]], atol=0.02)
    assert abs(fit.centre_mm[1]) < 1e-9
    np.testing.assert_allclose(np.abs(fit.plane_normal), [0.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("partial", [False, True])
def test_the_centre_covariance_describes_the_errors(partial: bool) -> None:
    # Over 120 noisy stripes the errors' Mahalanobis distance under each fit's own full
    # covariance averages 3 (one per direction), where the trace alone would not: a cap
    # stripe's error is nearly one-dimensional (the offset against the circle's depth).
    rng = np.random.default_rng(21 + partial)
    squared, squared_trace = [], []
    for k in range(120):
        centre = np.array([rng.uniform(-6, 6), 6.0 + rng.uniform(-1, 1), rng.uniform(135, 165)])
        profile = _stripe(centre, noise=0.01, outliers=0.01, seed=300 + k)
        if partial:
            profile[profile[:, 0] > centre[0] + 2.0] = np.nan
        fit = sphere_centre_from_profile(profile, R, centre_side=SIDE)
        e = fit.centre_mm - centre
        assert fit.centre_covariance_mm2 is not None
        assert np.trace(fit.centre_covariance_mm2) / 3.0 == pytest.approx(fit.centre_variance_mm2)
        squared.append(e @ np.linalg.solve(fit.centre_covariance_mm2, e))
        squared_trace.append(e @ e / fit.centre_variance_mm2)
    assert 2.5 < np.mean(squared) < 3.5
    # The trace's isotropic model misjudges most errors: its distances scatter far more.
    assert np.var(squared_trace) > 2.0 * np.var(squared)
