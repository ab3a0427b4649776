"""The wizard's words: step titles and instructions, and the markdown of every table and
result it shows (built from the wizard's state and the API's answers, nothing fetched)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from backend.engine.frames import FloatArray, invert, rotation_angle_deg, xyzabc_from_transform
from frontend.wizard.state import RobotStep, WizardState

STEPS = (
    "Start",
    "Sphere scans",
    "Hand-eye",
    "Target",
    "Review and activate",
    "Done",
    "Robot calibration",
)
INSTRUCTIONS = {
    0: "Enter the station's API URL and your **technician key**, then press **Connect**. "
    "Without a key the cell is shown read-only.",
    1: "Keep the workspace clear: the robot moves to each scan pose by itself. Press "
    "**Propose scan plan** (add extra scans if you like), then **Scan sphere** for each scan "
    "or **Scan all**. A scan marked *bad* must be retaken before solving; one near the "
    "sphere's equator is best retaken towards the cap, else the solve uses it within its "
    "laser plane only.",
    2: "Check the hand-eye result: the residual of each scan, the uncertainty and the "
    "change from the calibration in force. Go **Back** to retake scans if it looks wrong.",
    3: "**Mount the two-sided target** on the rod of the flexible sensor, tick *Target "
    "mounted*, then capture each stationary sensor (**Capture next sensor** or **Capture "
    "all sensors**): the robot holds the target over the sensor and both cameras take an "
    "image. Then **Solve stationary sensors**.",
    4: "Compare every sensor's calibration in force with the new one (new frames in green "
    "in 3D). Give a reason and press **Activate**; you will be asked to confirm.",
    5: "The new calibrations are in force. Remove the target from the rod.",
    6: "Calibrate the robot itself with the hand-eye (beyond the paper). Keep the workspace "
    "clear: the robot visits about 60 poses over both spheres. Press **Plan robot scans** "
    "and check the expected accuracy, then **Run robot scans**. Enter the **certified "
    "distance** of the two sphere centres from their certificate and press **Solve robot "
    "calibration**. Then activate it, or take it on to the target step to recalibrate "
    "the stationary sensors with the corrected robot. **Back to nominal robot** takes the "
    "robot model out of force after showing the loss it predicts (give a reason first).",
}


def fmt_pose(T: Any) -> str:
    """``x y z | a b c`` of a pose (mm, deg), for the tables."""
    v = xyzabc_from_transform(np.asarray(T, dtype=float))
    return f"{v[0]:.2f} {v[1]:.2f} {v[2]:.2f} / {v[3]:.3f} {v[4]:.3f} {v[5]:.3f}"


def pose_change(T_old: Any, T_new: Any) -> tuple[float, float]:
    """How far ``T_new`` is from ``T_old``: translation (mm) and rotation (deg)."""
    A, B = np.asarray(T_old, dtype=float), np.asarray(T_new, dtype=float)
    return float(np.linalg.norm(B[:3, 3] - A[:3, 3])), rotation_angle_deg((invert(A) @ B)[:3, :3])


def title_text(step: int, robot_step: int) -> str:
    if step == robot_step:
        return f"### {STEPS[step]} (beyond the paper)"
    return f"### Step {step} of 5: {STEPS[step]}"


def scans_table(s: WizardState) -> str:
    if not s.scans:
        return "No scan plan yet."
    done = sum(scan.capture is not None for scan in s.scans)
    taken = sum(scan.takes for scan in s.scans)
    rows = [
        f"**Scans {done} / {len(s.scans)}, {taken} stripes taken**",
        "",
        "| # | motion | points | fit RMS mm | |",
    ]
    rows.append("|---|---|---|---|---|")
    for i, scan in enumerate(s.scans):
        c = scan.capture
        if c is None:
            rows.append(f"| {i + 1} | {scan.motion} | | | pending |")
            continue
        rms = f"{c['fit']['fit_rms_mm']:.4f}" if c["fit"] else "-"
        if c["bad"]:
            verdict = f"bad: {c['problem']}"
        elif c.get("use") == "in-plane centre":
            verdict = "retake it towards the cap if you can: near the equator, in-plane only"
        else:
            verdict = "ok"
        rows.append(f"| {i + 1} | {scan.motion} | {c['n_points']} | {rms} | {verdict} |")
    return "\n".join(rows)


NOMINAL_ROBOT = "the nominal robot (the controller's own kinematics)"


def robot_model_label(layer: Mapping[str, Any] | None, robot_model_id: int | None) -> str:
    """``robot model #N (identified <date>, flange ±x mm)``, or the nominal robot."""
    if robot_model_id is None:
        return NOMINAL_ROBOT
    models = {m["id"]: m for m in (layer or {}).get("data", [])}
    model = models.get(robot_model_id)
    if model is None:
        return f"robot model #{robot_model_id}"
    return (
        f"robot model #{robot_model_id} ({model['source']} {str(model['created_at'])[:10]}, "
        f"flange ±{model['expected_flange_error_mm']:.3f} mm)"
    )


def solved_through(s: WizardState, calibration: Mapping[str, Any]) -> int | None:
    """The robot model a hand-eye calibration goes with: a robot calibration's own (the
    one identified with it, in force with it once activated), else the one it was solved
    through (``None``: the nominal robot)."""
    if calibration["kind"] == "robot":
        own = [
            m["id"]
            for m in (s.robot_layer or {}).get("data", [])
            if m["calibration_id"] == calibration["id"] and m["source"] == "identified"
        ]
        return own[0] if own else None
    value = calibration["result"].get("robot_model_id")
    return None if value is None else int(value)


def robot_layer_text(s: WizardState, calibration: Mapping[str, Any] | None) -> str:
    """Which robot model the new hand-eye ``calibration`` uses, what is in force, and the
    warning when they differ (two gauges mixed); without a calibration, the station's own
    warning about the hand-eye in force."""
    layer = s.robot_layer or {}
    in_force = layer.get("in_force_id")
    rows = [f"Robot model in force: **{robot_model_label(layer, in_force)}**", ""]
    if calibration is not None:
        through = solved_through(s, calibration)
        if calibration["kind"] == "robot":
            rows += [
                f"Identified with it: **{robot_model_label(layer, through)}**, put in force "
                "together with this hand-eye",
                "",
            ]
        else:
            rows += [f"Hand-eye solved through **{robot_model_label(layer, through)}**", ""]
            if through != in_force:
                rows += [
                    f"Warning: this hand-eye was solved through "
                    f"{robot_model_label(layer, through)}, but "
                    f"{robot_model_label(layer, in_force)} is in force: solve it again",
                    "",
                ]
    else:
        # The station as it is (the robot step): its hand-eye in force against the model.
        rows += [f"Warning: {warning}" for warning in layer.get("warnings", [])]
    return "\n".join(rows).strip()


def nominal_confirm_text(preview: Mapping[str, Any], why: str) -> str:
    """The back-to-nominal dialog's body: the predicted loss, stated."""
    f = preview["flange_difference_mm"]
    e = preview["flange_error_mm"]
    rows = [
        f"Robot model #{preview['robot_model_id']} goes out of force; the controller's own "
        "kinematics take its place, audited with the reason "
        f"*{why}*.",
        "",
        f"Predicted loss: the flange moves by **{f['median']:.3f} mm** (median; rms "
        f"{f['rms']:.3f}, max {f['max']:.3f} mm) over {preview['poses']} "
        f"{preview['poses_from']}; flange error {e['before']:.3f} mm before, about "
        f"{e['after']:.3f} mm after.",
    ]
    p = preview.get("point_difference_mm")
    if p is not None:
        rows += [
            "",
            f"With the hand-eye in force, the flexible sensor's points move by "
            f"**{p['median']:.3f} mm** (median, max {p['max']:.3f} mm) until it is solved "
            "again through the nominal robot.",
        ]
    return "\n".join(rows)


def hand_eye_text(s: WizardState) -> str:
    he = s.hand_eye
    assert he is not None
    result = he["result"]
    rows = [
        f"**Calibration {he['id']}** (session {he['session_id']}, not active yet)",
        "",
        f"T_flange_sensor x y z / a b c: `{fmt_pose(he['T'])}`",
        "",
        robot_layer_text(s, he),
        "",
        f"Residual RMS **{result['residual_rms_mm']:.4f} mm**",
        "",
        "Uncertainty (1 sigma): translation "
        + " ".join(f"{v:.4f}" for v in result.get("std_translation_mm", []))
        + " mm, rotation "
        + " ".join(f"{v:.4f}" for v in result.get("std_rotation_deg", []))
        + " deg",
        "",
    ]
    if s.hand_eye_diff:
        d = s.hand_eye_diff
        rows += [
            f"Change from calibration {d['a']} in force: "
            f"**{d['translation_norm_mm']:.3f} mm, {d['rotation_deg']:.4f} deg**",
            "",
        ]
    else:
        rows += ["No hand-eye calibration in force yet: this is the first.", ""]
    warnings = result.get("warnings") or []
    rows += [
        "Warnings: " + ("; ".join(warnings) if warnings else "none"),
        "",
        "| scan | motion | residual mm |",
        "|---|---|---|",
    ]
    # How the solve used each scan (issue 17): a left-out or in-plane scan says so; a
    # retake is still the first advice (the default only makes the best of what it has).
    usage = {u["scan"]: u for u in result.get("scans_used") or []}
    for i, (scan, r) in enumerate(zip(s.scans, result["residuals_mm"], strict=False)):
        use = usage.get(i, {})
        reason = str(use.get("reason", ""))
        if r is None or use.get("used") is False:
            why = reason if reason.startswith("left out") else f"left out ({reason})"
            rows.append(f"| {i + 1} | {scan.motion} | retake it: {why} |")
        elif use.get("fixes") == "in-plane centre":
            rows.append(f"| {i + 1} | {scan.motion} | {r:.4f} (retake it: in-plane only) |")
        else:
            rows.append(f"| {i + 1} | {scan.motion} | {r:.4f} |")
    return "\n".join(rows)


def targets_table(s: WizardState) -> str:
    if not s.targets:
        return ""
    rows = [
        f"**Sensors captured {len(s.captures)} / {len(s.targets)}, solved {len(s.previews)}**",
        "",
        "| sensor | flex px | stationary px | solved |",
        "|---|---|---|---|",
    ]
    for sensor in s.targets:
        c = s.captures.get(sensor)
        if c is None:
            rows.append(f"| {sensor} | | | pending |")
            continue
        f, st = c.flex["reprojection_rms_px"], c.stationary["reprojection_rms_px"]
        fs = "-" if f is None else f"{f:.3f}"
        ss = "-" if st is None else f"{st:.3f}"
        p = s.previews.get(sensor)
        solved = (
            "-"
            if p is None
            else "rms " + " / ".join(f"{v:.3f}" for v in p["reprojection_rms_px"].values())
        )
        rows.append(f"| {sensor} | {fs} | {ss} | {solved} |")
    return "\n".join(rows)


def review_table(s: WizardState, new_poses: Mapping[str, FloatArray]) -> str:
    rows = [
        "| sensor | in force x y z mm | new x y z mm | change mm | change deg |",
        "|---|---|---|---|---|",
    ]
    for sensor, T_new in new_poses.items():
        active = s.active.get(sensor)
        new = " ".join(f"{v:.1f}" for v in T_new[:3, 3])
        if active is None:
            rows.append(f"| {sensor} | none | {new} | | |")
            continue
        old = " ".join(f"{v:.1f}" for v in np.asarray(active["T"])[:3, 3])
        dt, dr = pose_change(active["T"], T_new)
        rows.append(f"| {sensor} | {old} | {new} | {dt:.2f} | {dr:.3f} |")
    return "\n".join(rows)


def done_text(s: WizardState) -> str:
    rows = ["| sensor | calibration in force |", "|---|---|"]
    rows += [f"| {sensor} | {cid} |" for sensor, cid in s.activated.items()]
    took = "" if s.elapsed_s is None else f"Recalibration took **{s.elapsed_s:.0f} s**."
    return "\n".join([took, "", *rows])


def robot_scans_text(r: RobotStep) -> str:
    if r.plan is None:
        return "No robot scan plan yet."
    total = len(r.plan["plan"]["spheres"])
    bad = [scan for scan in r.scans if scan["bad"]]
    text = f"**Robot scans {len(r.scans)} / {total}**, {len(bad)} bad (left out of the solve)"
    if bad:
        text += "\n\n" + "; ".join(
            f"scan {scan['index'] + 1}: {scan['problem']}" for scan in bad[:5]
        )
    return text


def plan_text(plan: Mapping[str, Any]) -> str:
    p = plan["plan"]
    spheres = p["spheres"]
    counts = ", ".join(f"{n} x {name}" for name, n in sorted(_count(spheres).items()))
    start = plan["hand_eye_calibration_id"]
    return "\n".join(
        [
            f"**Plan: {len(spheres)} scans** ({counts}), starting from "
            + (f"hand-eye calibration {start}" if start is not None else "the design pose"),
            "",
            f"Condition number **{p['condition_number']:.1f}**, noise amplification "
            f"{p['noise_amplification']:.3g}",
            "",
            f"Expected flange position error after calibration: "
            f"**{p['expected_flange_error_mm']:.3f} mm** (median over random poses)",
        ]
    )


def _count(names: list[str]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for name in names:
        counts[name] = counts.get(name, 0) + 1
    return counts


def _model_rows(r: Mapping[str, Any]) -> list[str]:
    """The robot model's terms, why each candidate was (not) taken, and the held-out
    verdict (absent from calibrations solved before the model selection)."""
    held = r.get("held_out_rms_mm")
    if held is None:
        return []
    rows = [
        "Model: **" + " + ".join(r.get("terms") or ["geometry"]) + "**",
        "",
    ]
    for e in r.get("model_selection") or []:
        verdict = "taken" if e.get("taken") else "not taken"
        rows += [f"- {e['family']}: {verdict} ({e.get('reason', '')})"]
    if r.get("model_selection"):
        rows.append("")
    threshold = r.get("mismatch_threshold_mm")
    rows.append(
        f"Held-out scan RMS **{held:.4f} mm** ({r.get('held_out_folds', 0)}-fold "
        "cross-validation)" + ("" if threshold is None else f", limit {threshold:.4f} mm")
    )
    rows.append("")
    if r.get("model_mismatch"):
        rows += [
            f"**Model mismatch**: the held-out error {held:.4f} mm stays above the limit; "
            "this arm has an error the model cannot describe (or a sphere moved, or the "
            "labels are wrong). Check the spheres and rescan before using it.",
            "",
        ]
    return rows


def robot_text(calibration: Mapping[str, Any], diff: Mapping[str, Any] | None) -> str:
    r = calibration["result"]
    residuals = np.asarray(r["residuals_mm"], dtype=float)
    rows = [
        f"**Robot calibration {calibration['id']}** (session {calibration['session_id']}, "
        "not active yet)",
        "",
        f"T_flange_sensor x y z / a b c: `{fmt_pose(calibration['T'])}`",
        "",
        f"Residual RMS **{r['residual_rms_mm']:.4f} mm** over {len(residuals)} scans "
        f"(max {np.max(residuals) if len(residuals) else 0.0:.4f} mm)",
        "",
        f"Condition number {r['condition_number']:.1f}; expected flange error "
        f"**{r['expected_flange_error_mm']:.3f} mm**",
        "",
        *_model_rows(r),
        f"Kept ({len(r['kept'])}): " + (", ".join(r["kept"]) or "none"),
        "",
        f"Dropped ({len(r['dropped'])}, not determined by these scans): "
        + (", ".join(r["dropped"]) or "none"),
        "",
    ]
    if diff:
        rows += [
            f"Hand-eye change from calibration {diff['a']} in force: "
            f"**{diff['translation_norm_mm']:.3f} mm, {diff['rotation_deg']:.4f} deg**",
            "",
        ]
        if diff.get("flange"):
            f = diff["flange"]
            rows += [
                f"Flange moved by the robot model over the {f['poses']} scan poses: median "
                f"**{f['median_mm']:.3f} mm**, max {f['max_mm']:.3f} mm",
                "",
            ]
    warnings = calibration.get("warnings") or []
    rows.append("Warnings: " + ("; ".join(warnings) if warnings else "none"))
    return "\n".join(rows)
