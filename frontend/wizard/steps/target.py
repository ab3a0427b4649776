"""Step 3, target (paper section 3.2): the two-sided target on the rod; per stationary
sensor one robot move and two images (flexible camera: front face; stationary: back face),
kept by the cell as a draft, with the holes found drawn and the reprojection error; the
cell previews each sensor's pose (Eq. 23) from its drafts with the new hand-eye, as the
stationary session will solve it (corrected flange poses with a robot calibration)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from frontend.wizard import texts
from frontend.wizard.api import ApiError
from frontend.wizard.state import Capture
from frontend.wizard.thumbnails import THUMB_W, holes_overlay

if TYPE_CHECKING:
    from frontend.wizard.app import Wizard


@dataclass
class TargetGui:
    folder: Any
    mounted_in: viser.GuiCheckboxHandle
    capture_btn: viser.GuiButtonHandle
    capture_all_btn: viser.GuiButtonHandle
    recapture_in: viser.GuiDropdownHandle[str]
    recapture_btn: viser.GuiButtonHandle
    flex_img: viser.GuiImageHandle
    stat_img: viser.GuiImageHandle
    targets_md: viser.GuiMarkdownHandle
    solve_btn: viser.GuiButtonHandle


def build(g: viser.GuiApi) -> TargetGui:
    blank = np.full((270, THUMB_W, 3), 255, np.uint8)
    with g.add_folder("Target") as folder:
        return TargetGui(
            folder,
            mounted_in=g.add_checkbox("Target mounted", initial_value=False),
            capture_btn=g.add_button("Capture next sensor"),
            capture_all_btn=g.add_button("Capture all sensors"),
            recapture_in=g.add_dropdown("Sensor to capture again", options=("-",)),
            recapture_btn=g.add_button("Capture again"),
            flex_img=g.add_image(blank, label="Flexible camera (front face)"),
            stat_img=g.add_image(blank, label="Stationary camera (back face)"),
            targets_md=g.add_markdown(""),
            solve_btn=g.add_button("Solve stationary sensors"),
        )


class Target:
    """Mount the target, capture each stationary sensor, preview the solve."""

    def __init__(self, wizard: Wizard, gui: TargetGui) -> None:
        self.w, self.gui = wizard, gui
        act = wizard._action
        gui.mounted_in.on_update(lambda _: self.mount_target(bool(gui.mounted_in.value)))
        gui.capture_btn.on_click(lambda _: act("Capturing", self.capture_next))
        gui.capture_all_btn.on_click(lambda _: act("Capturing", self.capture_all))
        gui.recapture_btn.on_click(lambda _: act("Capturing", self.recapture_selected))
        gui.solve_btn.on_click(lambda _: act("Solving", self.solve_targets))

    def buttons(self) -> list[viser.GuiButtonHandle]:
        g = self.gui
        return [g.capture_btn, g.capture_all_btn, g.recapture_btn, g.solve_btn]

    def render(self) -> None:
        g, s = self.gui, self.w.state
        mounted = bool(g.mounted_in.value)
        remaining = [t for t in s.targets if t not in s.captures]
        g.capture_btn.disabled = g.capture_all_btn.disabled = not mounted or not remaining
        g.recapture_btn.disabled = not mounted or not s.captures
        g.solve_btn.disabled = not s.captures
        g.targets_md.content = texts.targets_table(s)

    def mount_target(self, mounted: bool) -> None:
        """The technician has mounted (or removed) the target: show it on the rod in 3D
        (mounted: the "mount the target first" refusal is answered, and taken down)."""
        if mounted:
            self.w.clear_warnings()
        self.w.cell.target_mounted = mounted
        self.w.cell.set_visible("/base/flange/sensor/target", mounted)
        self.w._render()

    def plan_targets(self) -> None:
        plan = self.w._api().target_plan()
        s = self.w.state
        s.targets = [t["sensor"] for t in plan["sensors"]]
        s.target_poses = {t["sensor"]: t["T_base_flange"] for t in plan["sensors"]}
        self.gui.recapture_in.options = tuple(s.targets)

    def capture_target(self, sensor: str) -> None:
        """One robot move, two images: the target over ``sensor`` (a draft in the cell)."""
        w = self.w
        api, s = w._api(), w.state
        if not self.gui.mounted_in.value:
            raise ApiError("mount the target on the rod first (tick Target mounted)")
        api.move(s.target_poses[sensor])
        w.refresh_scene(quiet=True)
        draft = api.capture_target(sensor)
        flex, stationary = draft["flex"], draft["stationary"]
        s.captures[sensor] = Capture(
            sensor, draft["draft"], draft["T_base_flange"], flex, stationary, draft["joints_deg"]
        )
        s.previews.pop(sensor, None)
        self.gui.flex_img.image = holes_overlay(flex)
        self.gui.stat_img.image = holes_overlay(stationary)
        for capture in (flex, stationary):
            if capture["problem"]:
                w.notify(f"{capture['sensor']}: holes not found", str(capture["problem"]), "orange")
        w._render()

    def capture_next(self) -> None:
        remaining = [t for t in self.w.state.targets if t not in self.w.state.captures]
        if remaining:
            self.capture_target(remaining[0])

    def capture_all(self) -> None:
        for sensor in self.w.state.targets:
            if sensor not in self.w.state.captures:
                self.capture_target(sensor)

    def recapture_selected(self) -> None:
        if str(self.gui.recapture_in.value) in self.w.state.target_poses:
            self.capture_target(str(self.gui.recapture_in.value))

    def solve_targets(self) -> None:
        """Preview each stationary sensor's pose with the new hand-eye (stores nothing)."""
        s = self.w.state
        assert s.hand_eye is not None
        for sensor, capture in s.captures.items():
            if sensor not in s.previews:
                (preview,) = self.w._api().preview_targets(s.hand_eye["id"], [capture.draft])
                s.previews[sensor] = preview
