"""Steps 4 and 5, review and activate, then done: every sensor's calibration in force
against the new one (both frames in 3D); activation asks a reason and a confirmation,
records the stationary session from the cell's drafts, solves and activates (audited),
and rolls back what it activated if any call fails."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from backend.engine.frames import FloatArray
from frontend.wizard import texts
from frontend.wizard.api import ApiError
from frontend.wizard.dialogs import confirm

if TYPE_CHECKING:
    from frontend.wizard.app import Wizard


@dataclass
class ReviewGui:
    folder: Any
    review_md: viser.GuiMarkdownHandle
    reason_in: viser.GuiTextHandle
    activate_btn: viser.GuiButtonHandle


@dataclass
class DoneGui:
    folder: Any
    done_md: viser.GuiMarkdownHandle
    again_btn: viser.GuiButtonHandle


def build(g: viser.GuiApi) -> tuple[ReviewGui, DoneGui]:
    with g.add_folder("Review") as folder:
        review = ReviewGui(
            folder,
            g.add_markdown(""),
            g.add_text("Reason", initial_value=""),
            g.add_button("Activate"),
        )
    with g.add_folder("Done") as folder:
        done = DoneGui(folder, g.add_markdown(""), g.add_button("Start a new recalibration"))
    return review, done


class Review:
    """Compare, confirm, activate (and roll back on failure); the done step's summary."""

    def __init__(self, wizard: Wizard, gui: ReviewGui, done: DoneGui) -> None:
        self.w, self.gui, self.done = wizard, gui, done
        gui.activate_btn.on_click(lambda _: self.ask_activation())
        done.again_btn.on_click(lambda _: wizard._action("Restarting", wizard.start.restart))

    def buttons(self) -> list[viser.GuiButtonHandle]:
        return [self.gui.activate_btn, self.done.again_btn]

    def render(self) -> None:
        s = self.w.state
        self.gui.activate_btn.disabled = s.hand_eye is None or not s.previews or bool(s.activated)
        self.done.again_btn.disabled = False

    def show(self) -> None:
        """Entering the review: the table, and the new frames in 3D."""
        s = self.w.state
        self.gui.review_md.content = "\n\n".join(
            [texts.review_table(s, self.new_poses()), texts.robot_layer_text(s, s.hand_eye)]
        )
        self.w.cell.draw_new_frames(self.new_poses(), self.w.state.flexible)

    def new_poses(self) -> dict[str, FloatArray]:
        """Each sensor's new pose: the hand-eye's ``T_flange_sensor``, else ``T_base_sensor``."""
        s = self.w.state
        poses: dict[str, FloatArray] = {}
        if s.hand_eye is not None:
            poses[s.flexible] = np.asarray(s.hand_eye["T"], dtype=float)
        for sensor, preview in s.previews.items():
            poses[sensor] = np.asarray(preview["T_base_sensor"], dtype=float)
        return poses

    def ask_activation(self) -> None:
        """The confirmation dialog: what will be activated, and why."""
        why = str(self.gui.reason_in.value).strip()
        if not why:
            self.w.notify("A reason is needed", "say why these calibrations go in force", "red")
            return
        self.w.clear_warnings()  # the reason is given now
        confirm(
            self.w.gui,
            "Activate the new calibrations?",
            f"{len(self.new_poses())} sensors get a new calibration in force, audited with "
            f"the reason *{why}*.",
            lambda: self.w._action("Activating", lambda: self.activate(why)),
            "Confirm activation",
        )

    def activate(self, why: str) -> None:
        """Activate the hand-eye, record the target drafts in a stationary session and solve
        them against it, activate each stationary sensor; on any failure roll back what
        this call activated."""
        w = self.w
        api, s = w._api(), w.state
        assert s.hand_eye is not None
        done: list[str] = []
        model_before = api.robot_models(s.station)["in_force_id"]
        try:
            api.activate(s.hand_eye["id"], why)
            done.append(s.flexible)
            s.activated[s.flexible] = s.hand_eye["id"]
            run = api.create_session(s.station, "stationary")
            api.record_targets(run["id"], [c.draft for c in s.captures.values()])
            made = self._by_sensor(api.solve_session(run["id"]))
            for sensor, calibration in made.items():
                api.activate(calibration["id"], why)
                done.append(sensor)
                s.activated[sensor] = calibration["id"]
        except ApiError:
            self._undo(done, why, model_before)
            s.activated = {}
            raise
        w.finish(
            f"{len(s.activated)} calibrations in force",
            list({*s.active, *s.activated}),
            w.cell.clear_new_frames,
        )

    def _by_sensor(self, made: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
        """The session's new calibrations by sensor name (from each sensor's history)."""
        api, s = self.w._api(), self.w.state
        ids = {c["id"]: c for c in made}
        found = {}
        for sensor in s.captures:
            for calibration in api.history(s.station, sensor)["calibrations"]:
                if calibration["id"] in ids:
                    found[sensor] = ids[calibration["id"]]
        if len(found) != len(made):
            raise ApiError("the solve answered calibrations of sensors not captured")
        return found

    def _undo(self, sensors: list[str], why: str, model_before: int | None) -> None:
        api, s = self.w._api(), self.w.state
        if s.flexible in sensors and api.robot_models(s.station)["in_force_id"] != model_before:
            # A robot calibration's activation put its robot model in force too: back too.
            try:
                api.rollback_robot_model(s.station, f"wizard: activation failed ({why})")
            except ApiError as exc:
                self.w._error(exc)
        for sensor in reversed(sensors):
            if sensor not in s.active:
                self.w.notify(
                    "Not rolled back",
                    f"{sensor} had no calibration in force before; its new one stays",
                    "red",
                )
                continue
            try:
                api.rollback(s.station, sensor, f"wizard: activation failed ({why})")
            except ApiError as exc:
                self.w._error(exc)

    def show_done(self) -> None:
        self.done.done_md.content = texts.done_text(self.w.state)
