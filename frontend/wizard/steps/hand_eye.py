"""Step 2, hand-eye: the new ``T_flange_sensor`` (Eq. 9-14), its residuals, uncertainty,
warnings and change from the calibration in force (the text: :func:`texts.hand_eye_text`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import viser

if TYPE_CHECKING:
    from frontend.wizard.app import Wizard


@dataclass
class HandEyeGui:
    folder: Any
    hand_eye_md: viser.GuiMarkdownHandle
    robot_btn: viser.GuiButtonHandle


def build(g: viser.GuiApi) -> HandEyeGui:
    with g.add_folder("Hand-eye result") as folder:
        hand_eye_md = g.add_markdown("")
        robot_btn = g.add_button("Calibrate the robot too (60 scans)")
    return HandEyeGui(folder, hand_eye_md, robot_btn)


class HandEye:
    """Shows the result; on to the robot calibration from here."""

    def __init__(self, wizard: Wizard, gui: HandEyeGui, robot_step: int) -> None:
        self.w, self.gui = wizard, gui
        gui.robot_btn.on_click(lambda _: wizard.go(robot_step))

    def buttons(self) -> list[viser.GuiButtonHandle]:
        return [self.gui.robot_btn]

    def render(self, connected: bool) -> None:
        self.gui.robot_btn.disabled = not connected
