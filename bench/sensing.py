"""Sensing: hole centres from images and sphere centres from stripes, against exact truth.

1. Hole centres: 1600 x 1200 renders of a 9 x 7 hole target (one larger hole) at varied
   tilts, with blur, vignetting, noise and lens distortion (``backend.sim.render``, exact
   truth). Ours (``hole_centres_from_image``) beside OpenCV's ``cv2.findCirclesGrid`` on
   the same images in the same run: centre error median and p95 against the truth, time
   per image (the best of 5 runs of each image, wall and CPU; median over the images).
2. Sphere centres: stripes of about 300 points with 0.01 mm noise and 1 % reflections on
   a 12.7 mm sphere; centre error median, p95 and max, time per stripe.

3. Scan use (issue 17): sets of 10-15 rendered scans (``backend.sim.stripes``) of which 1-3
   are near the sphere's equator or partial arcs, solved by the default through the
   contract, against the same sets without those scans: hand-eye error (T_F mm, R_F deg).

Targets (issue 4): hole median error <= half of findCirclesGrid's and p95 < 0.05 px, one
image < 100 ms; sphere centre error < 0.02 mm in < 2 ms. Issue 17: with the equator-near or
partial stripes the default's hand-eye error no more than 10 % worse than without them.
"""

from __future__ import annotations

import statistics
import time

import cv2
import numpy as np

from backend.engine.frames import rot_x, rot_y, rot_z, transform_from_rt
from backend.engine.holes import hole_centres_from_image
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.sim.render import laser_stripe_on_sphere, render_target_image, true_hole_centres_px

COLS, ROWS = 9, 7
PITCH, HOLE, MARKER = 12.0, 5.0, 7.5
K = np.array([[3000.0, 0.0, 799.5], [0.0, 3000.0, 599.5], [0.0, 0.0, 1.0]])
SIZE = (1600, 1200)
DIST = np.array([-0.12, 0.08, 0.0005, -0.0005, 0.0])


def _target() -> tuple[np.ndarray, np.ndarray]:
    holes = np.array(
        [[c * PITCH, r * PITCH, HOLE] for r in range(ROWS) for c in range(COLS)], dtype=float
    )
    holes[0, 2] = MARKER
    w, h = (COLS - 1) * PITCH, (ROWS - 1) * PITCH
    outline = np.array([[-10.0, -10.0], [w + 10, -10.0], [w + 10, h + 10], [-10.0, h + 10]])
    return holes, outline


def _poses(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(11)
    middle = np.array([(COLS - 1) * PITCH / 2, (ROWS - 1) * PITCH / 2, 0.0])
    out = []
    for _ in range(n):
        R = rot_x(180.0 + rng.uniform(-35, 35)) @ rot_y(rng.uniform(-35, 35))
        R = R @ rot_z(rng.uniform(-180, 180))
        shift = np.array([rng.uniform(-15, 15), rng.uniform(-10, 10), rng.uniform(380, 460)])
        out.append(transform_from_rt(R, -R @ middle + shift))
    return out


def _timed(fn, repeats: int = 5):
    """Result and the best (wall, CPU) seconds of ``repeats`` runs: the machines are
    shared, so the least disturbed run is the fairest."""
    wall, cpu, result = [], [], None
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return result, (min(wall), min(cpu))


def bench_holes(n_images: int = 8) -> None:
    holes, outline = _target()
    ours_err, cv_err, ours_t, cv_t = [], [], [], []
    failures = 0
    for k, T in enumerate(_poses(n_images)):
        image = render_target_image(
            K, DIST, T, holes, SIZE, outline, k, blur_px=1.0, noise_sigma=2.0, vignetting=0.3
        )
        truth = true_hole_centres_px(K, DIST, T, holes)
        det, t = _timed(lambda image=image: hole_centres_from_image(image, K, DIST, holes))
        ours_err.append(np.linalg.norm(det.centres_px - truth, axis=1))
        ours_t.append(t)
        (found, centres), t = _timed(
            lambda image=image: cv2.findCirclesGrid(
                image, (COLS, ROWS), flags=cv2.CALIB_CB_SYMMETRIC_GRID
            )
        )
        cv_t.append(t)
        if not found:
            failures += 1
            continue
        centres = centres.reshape(-1, 2)
        nearest = np.linalg.norm(truth[:, None] - centres[None], axis=2).argmin(axis=1)
        cv_err.append(np.linalg.norm(truth - centres[nearest], axis=1))
    ours = np.concatenate(ours_err)
    theirs = np.concatenate(cv_err) if cv_err else np.array([np.nan])
    print(f"hole centres: {n_images} images {SIZE[0]}x{SIZE[1]}, {len(holes)} holes each,")
    print("  tilts to 35 deg, blur 1 px, noise 2 grey levels, vignetting 30 %, distortion")
    print(
        f"  {'method':<24}{'median px':>10}{'p95 px':>10}{'max px':>10}"
        f"{'ms/image':>10}{'CPU ms':>8}"
    )
    for name, e, t in (
        ("hole_centres_from_image", ours, ours_t),
        ("cv2.findCirclesGrid", theirs, cv_t),
    ):
        print(
            f"  {name:<24}{np.median(e):>10.4f}{np.percentile(e, 95):>10.4f}"
            f"{np.max(e):>10.4f}{1e3 * statistics.median(w for w, _ in t):>10.1f}"
            f"{1e3 * statistics.median(c for _, c in t):>8.1f}"
        )
    if failures:
        print(f"  (cv2.findCirclesGrid found no grid in {failures} of {n_images} images)")
    ratio = float(np.median(ours) / np.median(theirs))
    print(f"  ours / OpenCV median error: {ratio:.2f} (target <= 0.5); p95 target < 0.05 px")


def bench_spheres(n_stripes: int = 200) -> None:
    R = 12.7
    K_laser = np.array([[1200.0, 0.0, 640.0], [0.0, 1200.0, 512.0], [0.0, 0.0, 1.0]])
    plane = (np.array([0.0, 1.0, 0.0]), 0.0)
    rng = np.random.default_rng(5)
    errors, times, counts = [], [], []
    for k in range(n_stripes):
        centre = np.array([rng.uniform(-5, 5), rng.uniform(4.0, 8.0), rng.uniform(140, 170)])
        # 360 rows over 1.2 x the circle's width: about 300 of them on the arc.
        profile = laser_stripe_on_sphere(
            centre, R, plane, K_laser, (1280, 1024), 360, 0.01, 0.01, k
        )
        counts.append(int(np.sum(np.isfinite(profile[:, 0]))))
        fit, t = _timed(
            lambda profile=profile: sphere_centre_from_profile(
                profile, R, centre_side=np.array([0.0, 1.0, 0.0])
            )
        )
        errors.append(float(np.linalg.norm(fit.centre_mm - centre)))
        times.append(t)
    e = np.array(errors)
    print(
        f"sphere centres: {n_stripes} stripes of {int(np.median(counts))} points (median), "
        "noise 0.01 mm, 1 % reflections, R 12.7 mm"
    )
    print(
        f"  error median {np.median(e):.4f} mm, p95 {np.percentile(e, 95):.4f} mm, "
        f"max {e.max():.4f} mm (target < 0.02)"
    )
    print(
        f"  {1e3 * statistics.median(w for w, _ in times):.2f} ms/stripe wall, "
        f"{1e3 * statistics.median(c for _, c in times):.2f} ms CPU (target < 2)"
    )


def _hand_eye_error(body: dict) -> tuple[float, float]:
    from backend.engine.contract import solve
    from backend.engine.frames import rotation_between_deg
    from backend.sim.stripes import T_FLANGE_SENSOR

    T = np.array(solve("flexible", body)["T_flange_sensor"])
    return (
        float(np.linalg.norm(T[:3, 3] - T_FLANGE_SENSOR[:3, 3])),
        float(rotation_between_deg(T[:3, :3], T_FLANGE_SENSOR[:3, :3])),
    )


def bench_scan_use(n_sets: int = 24) -> None:
    from backend.sim.stripes import SPHERE_RADIUS_MM, flexible_scans

    rng = np.random.default_rng(17)
    rows = {"equator": [], "partial": []}
    for k in range(n_sets):
        kind = "equator" if k % 2 == 0 else "partial"
        n = int(rng.integers(10, 16))
        bad = sorted(int(i) for i in rng.choice(n, size=int(rng.integers(1, 4)), replace=False))
        kinds = [kind if i in bad else "cap" for i in range(n)]
        scans, _ = flexible_scans(kinds, seed=1000 + k)
        body = {"sphere_radius_mm": SPHERE_RADIUS_MM, "centre_side": [0, 1, 0]}
        with_them = _hand_eye_error({**body, "scans": scans})
        without = _hand_eye_error(
            {**body, "scans": [s for i, s in enumerate(scans) if i not in bad]}
        )
        rows[kind].append((with_them, without))
    print(f"scan use: {n_sets} sets of 10-15 scans, 1-3 of them near the equator or partial")
    print(
        f"  {'stripes':<10}{'sets':>5}{'T_F mm with':>13}{'without':>9}{'ratio':>7}"
        f"{'R_F deg with':>14}{'without':>9}{'ratio':>7}"
    )
    for kind, pairs in rows.items():
        a = np.array(pairs)  # (sets, with/without, t/r)
        t_with, t_without = np.median(a[:, 0, 0]), np.median(a[:, 1, 0])
        r_with, r_without = np.median(a[:, 0, 1]), np.median(a[:, 1, 1])
        print(
            f"  {kind:<10}{len(a):>5}{t_with:>13.4f}{t_without:>9.4f}{t_with / t_without:>7.3f}"
            f"{r_with:>14.4f}{r_without:>9.4f}{r_with / r_without:>7.3f}"
        )
        worse = np.mean(a[:, 0, 0] > 1.1 * a[:, 1, 0])
        print(f"    sets whose T_F error is > 10 % worse with them: {100 * worse:.0f} %")
    print("  (medians over the sets; target: ratio <= 1.10)")


def main() -> None:
    bench_holes()
    bench_spheres()
    bench_scan_use()


if __name__ == "__main__":
    main()
