"""Step 1, sphere scans (paper section 3.1): the station's scan plan (4 translation-only and
6 pose-changing scans, more on request), each scan a robot move and a fitted stripe, a
bad one retaken; the scans go to a new ``flexible`` session solving the hand-eye
``T_flange_sensor`` (Eq. 9-14)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from frontend.wizard import texts
from frontend.wizard.api import ApiError
from frontend.wizard.state import Scan
from frontend.wizard.thumbnails import THUMB_W, stripe_plot

if TYPE_CHECKING:
    from frontend.wizard.app import Wizard


@dataclass
class SphereScansGui:
    folder: Any
    extra_in: viser.GuiNumberHandle[int]
    plan_btn: viser.GuiButtonHandle
    scan_btn: viser.GuiButtonHandle
    scan_all_btn: viser.GuiButtonHandle
    retake_in: viser.GuiDropdownHandle[str]
    retake_btn: viser.GuiButtonHandle
    stripe_img: viser.GuiImageHandle
    scans_md: viser.GuiMarkdownHandle
    solve_btn: viser.GuiButtonHandle
    robot_btn: viser.GuiButtonHandle


def build(g: viser.GuiApi) -> SphereScansGui:
    with g.add_folder("Sphere scans") as folder:
        return SphereScansGui(
            folder,
            extra_in=g.add_number("Extra scans", initial_value=0, min=0, max=40, step=1),
            plan_btn=g.add_button("Propose scan plan"),
            scan_btn=g.add_button("Scan sphere"),
            scan_all_btn=g.add_button("Scan all"),
            retake_in=g.add_dropdown("Scan to retake", options=("-",)),
            retake_btn=g.add_button("Retake scan"),
            stripe_img=g.add_image(np.full((240, THUMB_W, 3), 255, np.uint8), label="Stripe"),
            scans_md=g.add_markdown(""),
            solve_btn=g.add_button("Solve hand-eye"),
            robot_btn=g.add_button("Robot calibration (60 scans)"),
        )


class SphereScans:
    """Plan, take and retake the scans; solve the hand-eye."""

    def __init__(self, wizard: Wizard, gui: SphereScansGui, robot_step: int) -> None:
        self.w, self.gui = wizard, gui
        act = wizard._action
        gui.plan_btn.on_click(lambda _: act("Planning", self.propose_plan))
        gui.scan_btn.on_click(lambda _: act("Scanning", self.scan_next))
        gui.scan_all_btn.on_click(lambda _: act("Scanning", self.scan_all))
        gui.retake_btn.on_click(lambda _: act("Retaking", self.retake_selected))
        gui.solve_btn.on_click(lambda _: act("Solving", self.solve_hand_eye))
        gui.robot_btn.on_click(lambda _: wizard.go(robot_step))

    def buttons(self) -> list[viser.GuiButtonHandle]:
        g = self.gui
        return [g.plan_btn, g.scan_btn, g.scan_all_btn, g.retake_btn, g.solve_btn, g.robot_btn]

    def render(self, connected: bool) -> None:
        g, s = self.gui, self.w.state
        g.plan_btn.disabled = g.robot_btn.disabled = not connected
        taken = [scan.capture is not None for scan in s.scans]
        g.scan_btn.disabled = g.scan_all_btn.disabled = not s.scans or all(taken)
        g.retake_btn.disabled = not any(taken)
        g.solve_btn.disabled = not s.scans or not all(
            scan.capture is not None and not scan.capture["bad"] for scan in s.scans
        )
        g.scans_md.content = texts.scans_table(s)

    def propose_plan(self) -> None:
        """Ask the station for the scan plan (taught scans plus ``Extra scans``)."""
        plan = self.w._api().scan_plan(int(self.gui.extra_in.value))
        s = self.w.state
        s.radius_mm = float(plan["radius_mm"])
        s.scans = [Scan(p["motion"], p["T_base_flange"]) for p in plan["scans"]]
        s.hand_eye = None
        s.previews.clear()
        s.started_at = time.monotonic()
        self.w.cell.clear_stripes()
        self.gui.retake_in.options = tuple(f"scan {i + 1}" for i in range(len(s.scans)))

    def take_scan(self, index: int) -> None:
        """Move to scan ``index``'s pose and take its stripe (again, for a retake)."""
        w = self.w
        api, scan = w._api(), w.state.scans[index]
        api.move(scan.T_base_flange)
        w.refresh_scene(quiet=True)
        capture = api.capture_profile(w.state.flexible)
        scan.capture = capture
        scan.takes += 1
        # A new stripe makes the hand-eye, and the previews made with it, stale.
        w.state.hand_eye = None
        w.state.previews.clear()
        self.gui.stripe_img.image = stripe_plot(capture)
        sensor_pose = w.sensor_pose(w.state.flexible, w.design_pose(w.state.flexible))
        T_base_sensor = np.asarray(capture["T_base_flange"]) @ sensor_pose
        w.cell.draw_stripe(
            index, T_base_sensor, capture["profile_mm"], capture["fit"], capture["bad"]
        )
        if capture["bad"]:
            w.notify(f"Scan {index + 1} is bad", f"{capture['problem']}: retake it", "orange")
        elif capture.get("use") == "in-plane centre":
            # Usable (the solve takes its in-plane centre), but a retake is the first advice.
            w.notify(f"Scan {index + 1} is near the sphere's equator", capture["advice"], "orange")
        w._render()

    def scan_next(self) -> None:
        pending = [i for i, scan in enumerate(self.w.state.scans) if scan.capture is None]
        if pending:
            self.take_scan(pending[0])

    def scan_all(self) -> None:
        for i, scan in enumerate(self.w.state.scans):
            if scan.capture is None:
                self.take_scan(i)

    def retake_selected(self) -> None:
        choice = str(self.gui.retake_in.value)
        if choice.startswith("scan "):
            self.take_scan(int(choice.split()[1]) - 1)

    def solve_hand_eye(self) -> None:
        """Store the scans in a new ``flexible`` session and solve the hand-eye."""
        w = self.w
        api, s = w._api(), w.state
        if not s.scans or any(scan.capture is None or scan.capture["bad"] for scan in s.scans):
            raise ApiError("take every scan (none bad) before solving")
        run = api.create_session(s.station, "flexible")
        for scan in s.scans:
            assert scan.capture is not None
            body = {
                "T_base_flange": scan.capture["T_base_flange"],
                "motion": scan.motion,
                "profile_mm": scan.capture["profile_mm"],
            }
            if scan.capture.get("joints_deg") is not None:
                body["joints_deg"] = scan.capture["joints_deg"]
            api.add_scan(run["id"], body)
        made = api.solve_session(run["id"])
        s.hand_eye = made[0]
        s.previews.clear()
        active = s.active.get(s.flexible)
        s.hand_eye_diff = api.difference(active["id"], made[0]["id"]) if active else None
        w.hand_eye.gui.hand_eye_md.content = texts.hand_eye_text(s)
        s.step = 2
