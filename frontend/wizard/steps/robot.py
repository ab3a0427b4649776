"""Step 6, robot calibration (beyond the paper, entered from steps 1 and 2): about 60
scans of both standard spheres planned for the identifiability of the robot's kinematic
errors (condition number and expected flange accuracy shown, the poses in 3D), run on the
cell with progress, solved with the spheres' certified centre distance into a ``robot``
calibration of the flexible sensor; activated alone, or taken on to the target step."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from frontend.wizard import texts
from frontend.wizard.api import ApiError
from frontend.wizard.dialogs import confirm
from frontend.wizard.state import RobotStep

if TYPE_CHECKING:
    from frontend.wizard.app import Wizard

#: How often the wizard reads a running robot scan plan's progress, s.
ROBOT_POLL_S = 0.5


@dataclass
class RobotGui:
    folder: Any
    n_in: viser.GuiNumberHandle[int]
    plan_btn: viser.GuiButtonHandle
    plan_md: viser.GuiMarkdownHandle
    run_btn: viser.GuiButtonHandle
    scans_md: viser.GuiMarkdownHandle
    distance_in: viser.GuiNumberHandle[float]
    solve_btn: viser.GuiButtonHandle
    result_md: viser.GuiMarkdownHandle
    reason_in: viser.GuiTextHandle
    activate_btn: viser.GuiButtonHandle
    target_btn: viser.GuiButtonHandle
    layer_md: viser.GuiMarkdownHandle
    nominal_btn: viser.GuiButtonHandle


def build(g: viser.GuiApi) -> RobotGui:
    with g.add_folder("Robot calibration") as folder:
        return RobotGui(
            folder,
            n_in=g.add_number("Scans", initial_value=60, min=12, max=200, step=1),
            plan_btn=g.add_button("Plan robot scans"),
            plan_md=g.add_markdown(""),
            run_btn=g.add_button("Run robot scans"),
            scans_md=g.add_markdown(""),
            distance_in=g.add_number(
                "Certified distance mm", initial_value=0.0, min=0.0, max=100_000.0, step=0.001
            ),
            solve_btn=g.add_button("Solve robot calibration"),
            result_md=g.add_markdown(""),
            reason_in=g.add_text("Reason for the robot calibration", initial_value=""),
            activate_btn=g.add_button("Activate robot calibration"),
            target_btn=g.add_button("Recalibrate the stationary sensors with it"),
            layer_md=g.add_markdown(""),
            nominal_btn=g.add_button("Back to nominal robot"),
        )


class Robot:
    """Plan, run, solve; activate alone or on to the target step."""

    def __init__(self, wizard: Wizard, gui: RobotGui) -> None:
        self.w, self.gui = wizard, gui
        act = wizard._action
        gui.plan_btn.on_click(lambda _: act("Planning", self.plan_robot))
        gui.run_btn.on_click(lambda _: act("Scanning", self.run_robot_scans))
        gui.solve_btn.on_click(lambda _: act("Solving", self.solve_robot))
        gui.activate_btn.on_click(lambda _: self.ask_robot_activation())
        gui.target_btn.on_click(lambda _: self.robot_to_targets())
        gui.nominal_btn.on_click(lambda _: act("Predicting", self.ask_back_to_nominal))

    def buttons(self) -> list[viser.GuiButtonHandle]:
        g = self.gui
        return [g.plan_btn, g.run_btn, g.solve_btn, g.activate_btn, g.target_btn, g.nominal_btn]

    def render(self, connected: bool) -> None:
        g, s = self.gui, self.w.state
        r = s.robot
        g.plan_btn.disabled = not connected
        g.run_btn.disabled = r.plan is None or r.calibration is not None
        good = [scan for scan in r.scans if not scan["bad"]]
        g.solve_btn.disabled = not r.finished or not good
        g.activate_btn.disabled = r.calibration is None or bool(s.activated)
        g.target_btn.disabled = r.calibration is None or bool(s.activated)
        g.scans_md.content = texts.robot_scans_text(r)
        layer = s.robot_layer or {}
        g.layer_md.content = texts.robot_layer_text(s, None)
        g.nominal_btn.disabled = not connected or layer.get("in_force_id") is None

    def plan_robot(self) -> None:
        """A new ``robot`` session and its scan plan (from the new hand-eye of step 2 if
        there is one, else the one in force): its accuracy shown, its poses in 3D."""
        w = self.w
        api, s = w._api(), w.state
        back_to = s.robot.back_to
        run = api.create_session(s.station, "robot")
        new = s.hand_eye
        start = new["id"] if new is not None and new["kind"] != "robot" else None
        plan = api.robot_plan(run["id"], int(self.gui.n_in.value), start)
        s.robot = RobotStep(session_id=run["id"], plan=plan, back_to=back_to)
        if s.started_at is None:
            s.started_at = time.monotonic()
        self.gui.plan_md.content = texts.plan_text(plan)
        self.gui.result_md.content = ""
        w.cell.clear_stripes()
        w.cell.draw_plan(plan["plan"]["T_base_flange"], plan["plan"]["spheres"])

    def run_robot_scans(self) -> None:
        """Run the plan on the cell, showing each scan as it comes (progress bar, table,
        stripes in 3D)."""
        w = self.w
        api, r = w._api(), w.state.robot
        if r.plan is None:
            raise ApiError("plan the robot scans first")
        plan = r.plan["plan"]
        started = api.start_robot_scans(plan["joints_deg"], plan["spheres"])
        r.run, r.scans, r.finished = started["run"], [], False
        while True:
            answer = api.robot_scans(started["run"], since=len(r.scans))
            for scan in answer["scans"]:
                r.scans.append(scan)
                self._draw_robot_scan(scan)
            w.show_progress()
            self.gui.scans_md.content = texts.robot_scans_text(r)
            if answer["finished"]:
                break
            time.sleep(ROBOT_POLL_S)
        r.finished = True
        w.refresh_scene(quiet=True)
        if answer["error"]:
            r.finished = False
            error = answer["error"]
            raise ApiError(f"the scan plan stopped: {error['error']}", 0, error.get("field", ""))

    def _draw_robot_scan(self, scan: Mapping[str, Any]) -> None:
        w = self.w
        hand_eye, flexible = w.state.hand_eye, w.state.flexible
        T_flange_sensor = (
            np.asarray(hand_eye["T"], dtype=float)
            if hand_eye is not None
            else w.sensor_pose(flexible, w.design_pose(flexible))
        )
        T_base_sensor = np.asarray(scan["T_base_flange"], dtype=float) @ T_flange_sensor
        w.cell.draw_stripe(
            int(scan["index"]), T_base_sensor, scan["profile_mm"], scan["fit"], scan["bad"]
        )

    def solve_robot(self) -> None:
        """Store the good scans in the robot session (stripes, fitted there) and solve with
        the certified distance; show the result and the change from the one in force."""
        api, s = self.w._api(), self.w.state
        r = s.robot
        if r.session_id is None or not r.finished:
            raise ApiError("run the robot scans before solving")
        distance = float(self.gui.distance_in.value)
        if not distance > 0:
            raise ApiError(
                "enter the certified distance of the sphere centres (mm, from the certificate)",
                0,
                "certified_distance_mm",
            )
        for scan in r.scans:
            if scan["bad"] or scan.get("stored"):
                continue
            api.add_robot_scan(
                r.session_id,
                {
                    "sphere": scan["sphere"],
                    "joints_deg": scan["joints_deg"],
                    "T_base_flange": scan["T_base_flange"],
                    "profile_mm": scan["profile_mm"],
                },
            )
            scan["stored"] = True
        made = api.solve_session(r.session_id, distance)
        r.calibration = made[0]
        s.robot_layer = api.robot_models(s.station)  # with the robot model just identified
        active = s.active.get(s.flexible)
        r.diff = api.difference(active["id"], made[0]["id"]) if active else None
        self.gui.result_md.content = texts.robot_text(r.calibration, r.diff)

    def ask_robot_activation(self) -> None:
        """Confirm, then put the robot calibration in force alone (audited)."""
        why = str(self.gui.reason_in.value).strip()
        if not why:
            self.w.notify(
                "A reason is needed", "say why the robot calibration goes in force", "red"
            )
            return
        self.w.clear_warnings()  # the reason is given now
        calibration = self.w.state.robot.calibration
        if calibration is None:
            return
        confirm(
            self.w.gui,
            "Activate the robot calibration?",
            f"The flexible sensor gets robot calibration {calibration['id']} in force "
            f"(hand-eye and robot model together), audited with the reason *{why}*. The "
            "stationary sensors keep theirs: recalibrate them to take the corrected "
            "robot into Eq. 23.",
            lambda: self.w._action("Activating", lambda: self.activate_robot(why)),
            "Confirm activation",
        )

    def activate_robot(self, why: str) -> None:
        """Put the robot calibration in force for the flexible sensor."""
        w = self.w
        api, s = w._api(), w.state
        calibration = s.robot.calibration
        if calibration is None:
            raise ApiError("solve the robot calibration first")
        api.activate(calibration["id"], why)
        s.activated = {s.flexible: calibration["id"]}
        w.finish(
            f"robot calibration {calibration['id']} in force",
            list(s.active) or [s.flexible],
            w.cell.clear_plan,
        )

    def ask_back_to_nominal(self) -> None:
        """Predict the loss of going back to the nominal robot (the station's preview),
        then confirm with that loss stated before acting."""
        why = str(self.gui.reason_in.value).strip()
        if not why:
            self.w.notify(
                "A reason is needed", "say why the nominal robot goes back in force", "red"
            )
            return
        w = self.w
        preview = w._api().nominal_preview(w.state.station)
        loss = round(float(preview["flange_difference_mm"]["median"]), 3)
        confirm(
            w.gui,
            "Back to the nominal robot?",
            texts.nominal_confirm_text(preview, why),
            lambda: w._action("Going back", lambda: self.back_to_nominal(why, loss)),
            f"Accept the loss of {loss:.3f} mm",
        )

    def back_to_nominal(self, why: str, loss_mm: float) -> None:
        """Put the nominal robot in force, the predicted loss confirmed (audited)."""
        w = self.w
        api, s = w._api(), w.state
        api.back_to_nominal(s.station, why, loss_mm)
        s.robot_layer = api.robot_models(s.station)
        w.notify("Nominal robot in force", f"flange moved by {loss_mm:.3f} mm (median)", "orange")
        w._render()

    def robot_to_targets(self) -> None:
        """Take the robot calibration on as the new hand-eye: the target step solves the
        stationary sensors with it (corrected flange poses), the review activates all."""
        w = self.w
        s = w.state
        if s.robot.calibration is None:
            return
        s.hand_eye = s.robot.calibration
        s.hand_eye_diff = s.robot.diff
        s.previews.clear()
        w.cell.clear_plan()
        s.step = 3
        if not s.targets:
            w._action("Planning", w.target.plan_targets)
        w._render()
