"""Contract bodies (``../shared/CONTRACT.md``) built from seeded synthetic ground truth."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from backend.engine.frames import as_nested_list, xyzabc_from_transform
from tests.utils.synthetic import (
    DIST_FLEX,
    DIST_STAT,
    K_FLEX,
    K_STAT,
    SphereScans,
    TargetCapture,
    products,
    rps_points,
    sphere_scans,
    stripe_on_sphere,
    target_capture,
)

SPHERE_RADIUS_MM = 12.7


def flexible_body(
    seed: int = 0, method: str | None = None, profiles: bool = False, **scan_options: Any
) -> tuple[dict[str, Any], SphereScans]:
    """Scans with ``centre_mm`` (or ``profile_mm`` stripes), poses alternately as 4x4
    lists and KUKA ``xyzabc``."""
    if profiles:
        scan_options.setdefault("centre_y_offset_mm", -7.0)
    data = sphere_scans(seed, **scan_options)
    scans = []
    for k, (T, motion, x) in enumerate(
        zip(data.T_base_flange, data.motions, data.centres_sensor_mm, strict=True)
    ):
        pose: Any = (
            as_nested_list(T) if k % 2 else {"xyzabc": [float(v) for v in xyzabc_from_transform(T)]}
        )
        scan: dict[str, Any] = {"T_base_flange": pose, "motion": motion}
        if profiles:
            scan["profile_mm"] = stripe_on_sphere(x, SPHERE_RADIUS_MM)
        else:
            scan["centre_mm"] = [float(v) for v in x]
        scans.append(scan)
    body: dict[str, Any] = {"sphere_radius_mm": SPHERE_RADIUS_MM, "scans": scans}
    if method is not None:
        body["method"] = method
    return body, data


def stationary_body(
    seed: int = 0, pixel_noise: float = 0.0
) -> tuple[dict[str, Any], TargetCapture]:
    c = target_capture(seed, pixel_noise)
    body = {
        "T_base_flange": as_nested_list(c.T_base_flange),
        "T_flange_flex": as_nested_list(c.T_flange_flex),
        "target": {
            "holes_front_mm": c.holes_front_mm.tolist(),
            "holes_back_mm": c.holes_back_mm.tolist(),
            "T_front_back": as_nested_list(c.T_front_back),
        },
        "flex": {
            "K": K_FLEX.tolist(),
            "dist": DIST_FLEX.tolist(),
            "hole_centres_px": c.px_flex.tolist(),
        },
        "stationary": {
            "K": K_STAT.tolist(),
            "dist": DIST_STAT.tolist(),
            "hole_centres_px": c.px_stat.tolist(),
        },
    }
    return body, c


def workpiece_body(seed: int = 0, noise_mm: float = 0.0) -> tuple[dict[str, Any], np.ndarray]:
    nominal, measured, T_work_base = rps_points(seed, noise_mm)
    body = {
        "nominal_work_mm": {k: v.tolist() for k, v in nominal.items()},
        "measured_base_mm": {k: v.tolist() for k, v in measured.items()},
    }
    return body, T_work_base


def accuracy_body(
    seed: int = 0, n_products: int = 30, n_points: int = 58, offsets: bool = False
) -> tuple[dict[str, Any], np.ndarray]:
    hybrid, cmm, bias = products(seed, n_products, n_points, 0.4, 0.3, 0.08)
    body: dict[str, Any] = {
        "points": [f"P{k:02d}" for k in range(n_points)],
        "hybrid_mm": hybrid.tolist(),
        "cmm_mm": cmm.tolist(),
    }
    if offsets:
        body["offsets_mm"] = (-bias).tolist()
    return body, bias


def msa_body(study: str, seed: int = 0) -> dict[str, Any]:
    """A seeded MSA body: a Type-1 study of 50 repeats (s = 0.004 mm, bias 0.002 mm
    against a 0.5 mm tolerance: capable), or a 10 x 3 R&R (part spread 0.05 mm,
    repeatability 0.005 mm against 0.4 mm)."""
    rng = np.random.default_rng(seed)
    if study == "type1":
        values = 12.502 + 0.004 * rng.standard_normal(50)
        return {
            "study": "type1",
            "values_mm": values.tolist(),
            "reference_mm": 12.5,
            "tolerance_mm": 0.5,
        }
    parts = 25.0 + 0.05 * rng.standard_normal(10)
    table = parts[:, None] + 0.005 * rng.standard_normal((10, 3))
    return {"study": "grr", "values_mm": table.tolist(), "tolerance_mm": 0.4}


#: A valid body of a kind and the check its answer must pass.
Solve = tuple[str, dict[str, Any], Callable[[dict[str, Any]], None]]


def valid_solve(case: str) -> Solve:
    """One of :data:`VALID_SOLVES`: ``(kind, body, check)``, the same whichever door
    (``POST /api/v1/solve/{kind}`` or ``hvi solve KIND FILE``) takes the body."""
    if case.startswith("flexible"):
        method = case.removeprefix("flexible").strip("_") or None
        body, scans = flexible_body(seed=1, method=method)

        def check(answer: dict[str, Any]) -> None:
            np.testing.assert_allclose(answer["T_flange_sensor"], scans.T_flange_sensor, atol=1e-6)
            assert len(answer["residuals_mm"]) == len(body["scans"])
            assert answer["method"] == (method or "default")

        return "flexible", body, check
    if case == "stationary":
        body, c = stationary_body(seed=1)

        def check(answer: dict[str, Any]) -> None:
            np.testing.assert_allclose(answer["T_base_sensor"], c.T_base_sensor, atol=1e-6)

        return "stationary", body, check
    if case == "stationary_noisy":
        body, c = stationary_body(seed=2, pixel_noise=0.1)

        def check(answer: dict[str, Any]) -> None:
            error = np.array(answer["T_base_sensor"])[:3, 3] - c.T_base_sensor[:3, 3]
            assert np.linalg.norm(error) < 1.0
            assert 0.05 < answer["reprojection_rms_px"]["stationary"] < 0.2

        return "stationary", body, check
    if case == "workpiece":
        body, T_work_base = workpiece_body(seed=1)

        def check(answer: dict[str, Any]) -> None:
            np.testing.assert_allclose(answer["T_work_base"], T_work_base, atol=1e-8)

        return "workpiece", body, check
    if case == "accuracy":
        body, _ = accuracy_body(seed=4, n_products=30, n_points=58)

        def check(answer: dict[str, Any]) -> None:
            # One deviation per point and axis.
            assert sum(b["count"] for b in answer["deviation_bins"]) == 58 * 3
            assert len(answer["per_vector"]) == 58 * 3
            assert len(answer["offsets_mm"]) == 58

        return "accuracy", body, check
    if case in ("msa_type1", "msa_grr"):
        body = msa_body(case.removeprefix("msa_"), seed=3)

        def check(answer: dict[str, Any]) -> None:
            values = np.asarray(body["values_mm"])
            if body["study"] == "type1":
                assert answer["n"] == 50
                assert np.isclose(answer["std_mm"], np.std(values, ddof=1))
                assert answer["capable"] is True
            else:
                assert (answer["parts"], answer["repeats"]) == (10, 3)
                ev = np.sqrt(np.var(values, axis=1, ddof=1).mean())
                assert np.isclose(answer["ev_mm"], ev)
                assert answer["verdict"] == "acceptable"  # 100 * 6 * 0.0049 / 0.4 = 7.4 %

        return "msa", body, check
    raise KeyError(case)


#: The cases of :func:`valid_solve` (built when a test asks, not when it is collected).
VALID_SOLVES = (
    "flexible",
    "flexible_paper",
    "stationary",
    "stationary_noisy",
    "workpiece",
    "accuracy",
    "msa_type1",
    "msa_grr",
)
