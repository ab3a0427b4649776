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


def _hand_eye_error(body: dict, truth: np.ndarray | None = None) -> tuple[float, float, float]:
    """T_F error (mm), R_F error (deg) and the answer's T_F std (norm, mm) of the default."""
    from backend.engine.contract import solve
    from backend.engine.frames import rotation_between_deg
    from backend.sim.stripes import T_FLANGE_SENSOR

    truth = T_FLANGE_SENSOR if truth is None else truth
    answer = solve("flexible", body)
    T = np.array(answer["T_flange_sensor"])
    return (
        float(np.linalg.norm(T[:3, 3] - truth[:3, 3])),
        float(rotation_between_deg(T[:3, :3], truth[:3, :3])),
        float(np.linalg.norm(answer["std_translation_mm"])),
    )


def synthetic_scan_use_sets(n_sets: int = 24) -> list[tuple[str, list[str], list[int]]]:
    """The bench's synthetic sets: (kind, kinds of the n scans, the 1-3 odd ones)."""
    rng = np.random.default_rng(17)
    sets = []
    for k in range(n_sets):
        kind = "equator" if k % 2 == 0 else "partial"
        n = int(rng.integers(10, 16))
        bad = sorted(int(i) for i in rng.choice(n, size=int(rng.integers(1, 4)), replace=False))
        sets.append((kind, [kind if i in bad else "cap" for i in range(n)], bad))
    return sets


def simulated_cell_scan_use_sets(n_sets: int = 16):
    """Per set of the simulated cell (seed k): (kind, contract body of 10-15 scans of
    sphere1 through the flexible sensor's stripes, the 1-3 scans aimed near the equator or
    cut by the image border, the true hand-eye). The poses are the cell's scan plan (the
    taught 10 and shifted repeats); the odd scans are :func:`aimed_flange_pose`'s."""
    from backend.engine.frames import as_nested_list, transform_from_xyzabc
    from backend.services.cell import EXTRA_SCAN_SHIFTS_MM
    from backend.sim.cell import SimParams
    from backend.sim.driver import SimDriver
    from backend.sim.stripes import aimed_flange_pose
    from backend.station.config import load_station

    station = load_station()
    sphere = station.spheres[0]
    taught = [(p.motion, transform_from_xyzabc(p.pose_xyzabc)) for p in sphere.scan_poses]
    rng = np.random.default_rng(171)
    for k in range(n_sets):
        kind = "equator" if k % 2 == 0 else "partial"
        n = int(rng.integers(10, 16))
        bad = sorted(int(i) for i in rng.choice(n, size=int(rng.integers(1, 4)), replace=False))
        plan = list(taught)
        for j in range(n - len(taught)):
            motion, T = taught[j % len(taught)]
            shifted = T.copy()
            shifted[:3, 3] += np.asarray(EXTRA_SCAN_SHIFTS_MM[0])
            plan.append((motion, shifted))
        driver = SimDriver(station, seed=k, params=SimParams())
        scans = []
        for i, (motion, T) in enumerate(plan):
            pose = aimed_flange_pose(driver.cell, T, kind) if i in bad else T
            driver.move_to_pose(pose)
            profile = driver.capture_profile(station.flexible_sensor.name)
            scans.append(
                {
                    "T_base_flange": as_nested_list(driver.read_flange_pose()),
                    "motion": motion,
                    "profile_mm": [
                        None if np.isnan(p[0]) else [float(v) for v in p] for p in profile
                    ],
                }
            )
        body = {"sphere_radius_mm": float(sphere.radius_mm), "scans": scans}
        yield kind, body, bad, driver.cell.truth.T_flange_flex


def _scan_use_summary(name: str, rows: list[tuple[str, float]]) -> None:
    for kind in ("equator", "partial"):
        r = np.array([ratio for k, ratio in rows if k == kind])
        print(
            f"    {name} {kind}: median {np.median(r):.3f}, worst {r.max():.3f}, "
            f"> 1.10 in {int(np.sum(r > 1.1))} of {len(r)}"
        )


def bench_scan_use(n_sets: int = 24, draws: int = 10, cell_sets: int = 16) -> None:
    """Issue 17's target: the default's hand-eye error with 1-3 equator-near or partial
    stripes among 10-15 against the same set without them, set by set.

    Synthetic sets (:func:`backend.sim.stripes.flexible_scans`, exact poses, stripe noise
    0.01 mm): the ratio of one draw, and of the RMS error over ``draws`` noise draws of the
    same poses (what the extra scans do on average, not by the luck of one draw), with the
    ratio of the answers' own T_F std. Simulated cell (:func:`simulated_cell_scan_use_sets`,
    the robot's errors, stripes rendered by the cell): one draw per set (seed)."""
    from backend.sim.stripes import SPHERE_RADIUS_MM, flexible_scans

    print(
        f"scan use: {n_sets} synthetic sets of 10-15 scans, 1-3 of them near the equator or "
        f"partial; T_F error with / without them ({draws} noise draws each)"
    )
    print(
        f"  {'set':>3} {'kind':<8}{'n':>3}{'odd':>4}{'one draw':>10}{'RMS with':>10}"
        f"{'without':>9}{'RMS ratio':>10}{'std ratio':>10}"
    )
    single, rms, std = [], [], []
    body = {"sphere_radius_mm": SPHERE_RADIUS_MM, "centre_side": [0, 1, 0]}
    for k, (kind, kinds, bad) in enumerate(synthetic_scan_use_sets(n_sets)):
        errors = []
        for draw in [None, *range(draws)]:
            scans, _ = flexible_scans(kinds, seed=1000 + k, noise_seed=draw)
            with_them = _hand_eye_error({**body, "scans": scans})
            without = _hand_eye_error(
                {**body, "scans": [s for i, s in enumerate(scans) if i not in bad]}
            )
            errors.append((with_them, without))
        e = np.array(errors)  # (1 + draws, with/without, t/r/std)
        one = e[0, 0, 0] / e[0, 1, 0]
        rms_with, rms_without = np.sqrt(np.mean(e[1:, :, 0] ** 2, axis=0))
        std_ratio = float(np.mean(e[1:, 0, 2]) / np.mean(e[1:, 1, 2]))
        single.append((kind, one))
        rms.append((kind, rms_with / rms_without))
        std.append((kind, std_ratio))
        print(
            f"  {k:>3} {kind:<8}{len(kinds):>3}{len(bad):>4}{one:>10.3f}{rms_with:>10.4f}"
            f"{rms_without:>9.4f}{rms_with / rms_without:>10.3f}{std_ratio:>10.3f}"
        )
    _scan_use_summary("one draw", single)
    _scan_use_summary("RMS over draws", rms)
    _scan_use_summary("reported std", std)

    print(f"scan use on the simulated cell: {cell_sets} sets (seeds), T_F error with / without")
    print(f"  {'seed':>4} {'kind':<8}{'n':>3}{'odd':>4}{'with mm':>9}{'without':>9}{'ratio':>7}")
    cell = []
    for k, (kind, cell_body, bad, truth) in enumerate(simulated_cell_scan_use_sets(cell_sets)):
        with_them = _hand_eye_error(cell_body, truth)
        without = _hand_eye_error(
            {**cell_body, "scans": [s for i, s in enumerate(cell_body["scans"]) if i not in bad]},
            truth,
        )
        cell.append((kind, with_them[0] / without[0], with_them[0], without[0]))
        print(
            f"  {k:>4} {kind:<8}{len(cell_body['scans']):>3}{len(bad):>4}{with_them[0]:>9.4f}"
            f"{without[0]:>9.4f}{with_them[0] / without[0]:>7.3f}"
        )
    _scan_use_summary("simulated cell", [(k, r) for k, r, _, _ in cell])
    for kind in ("equator", "partial"):
        e = np.array([(w, wo) for k, _, w, wo in cell if k == kind])
        print(
            f"    simulated cell {kind}: RMS over the sets {np.sqrt(np.mean(e[:, 0] ** 2)):.4f} "
            f"with, {np.sqrt(np.mean(e[:, 1] ** 2)):.4f} mm without"
        )
    print("  (target: no worse than without by more than 10 %)")


def main() -> None:
    bench_holes()
    bench_spheres()
    bench_scan_use()


if __name__ == "__main__":
    main()
