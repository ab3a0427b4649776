"""The robot step's drift check (issue 15; ``docs/robot_calibration.md``, Drift check): the
station's short fixed plan over both spheres run on the cell, checked against the robot
model in force; the verdict against the station's limit, the residuals and the proposed
update are shown, and **Apply update** puts it in force behind a confirmation (audited)."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import viser

from frontend.wizard.api import ApiError
from frontend.wizard.dialogs import confirm

if TYPE_CHECKING:
    from frontend.wizard.app import Wizard

#: How often the wizard reads the running scans' progress, s.
POLL_S = 0.5


@dataclass
class DriftGui:
    folder: Any
    check_btn: viser.GuiButtonHandle
    result_md: viser.GuiMarkdownHandle
    reason_in: viser.GuiTextHandle
    apply_btn: viser.GuiButtonHandle


def build(g: viser.GuiApi) -> DriftGui:
    with g.add_folder("Drift check") as folder:
        return DriftGui(
            folder,
            check_btn=g.add_button("Drift check"),
            result_md=g.add_markdown("Scan both spheres and check the robot model in force."),
            reason_in=g.add_text("Reason for the update", initial_value=""),
            apply_btn=g.add_button("Apply update"),
        )


def update_text(check: Mapping[str, Any]) -> str:
    """The update a check proposes, one line."""
    e = check["estimate"]
    zeros = " ".join(f"{e[f'A{j}.zero']:+.4f}" for j in range(1, 7))
    offset = " ".join(f"{v:+.3f}" for v in check["sensor_offset_mm"])
    return (
        f"joint zeros A1..A6 {zeros} deg; links {e['growth']:+.1f} ppm; "
        f"sensor readings moved {offset} mm"
    )


def check_text(check: Mapping[str, Any]) -> str:
    """Verdict, residuals, the proposed update and its fate."""
    verdict = "**OUT**" if check["verdict"] == "out" else "**ok**"
    result = check["result"]
    residuals = ", ".join(f"{r:.3f}" for r in result["residuals_mm"])
    lines = [
        f"Drift check {check['id']}: {verdict}: {check['residual_rms_mm']:.3f} mm RMS "
        f"(max {check['residual_max_mm']:.3f}) against the {check['limit_mm']:g} mm limit",
        "",
        f"Residuals per scan (mm): {residuals}",
        "",
        f"Proposed update: {update_text(check)}; it leaves "
        f"{check['residual_rms_after_mm']:.3f} mm RMS",
    ]
    if result.get("dropped"):
        lines += ["", "Not identifiable from these scans: " + "; ".join(result["dropped"])]
    if check["alarm"]:
        lines += ["", f"**Alarm**: {check['alarm']}"]
    elif check["applied"]:
        lines += ["", f"In force: robot model {check['applied_robot_model_id']}"]
    return "\n".join(lines)


class Drift:
    """Run a drift check on the cell; apply its update."""

    def __init__(self, wizard: Wizard, gui: DriftGui) -> None:
        self.w, self.gui = wizard, gui
        self.check: dict[str, Any] | None = None
        gui.check_btn.on_click(lambda _: wizard._action("Checking", self.run_check))
        gui.apply_btn.on_click(lambda _: self.ask_apply())

    def buttons(self) -> list[viser.GuiButtonHandle]:
        return [self.gui.check_btn, self.gui.apply_btn]

    def render(self, connected: bool) -> None:
        c = self.check
        self.gui.check_btn.disabled = not connected
        self.gui.apply_btn.disabled = c is None or c["applied"] or not c["plausible"]

    def run_check(self) -> None:
        """The plan's scans on the cell (in the background, with progress), then the check."""
        w = self.w
        api, station = w._api(), w.state.station
        plan = api.drift_plan(station)
        started = api.start_robot_scans(plan["joints_deg"], plan["spheres"])
        scans: list[dict[str, Any]] = []
        while True:
            answer = api.robot_scans(started["run"], since=len(scans))
            scans += answer["scans"]
            self.gui.result_md.content = f"Drift check: scan {len(scans)} / {len(plan['spheres'])}"
            if answer["finished"]:
                break
            time.sleep(POLL_S)
        if answer["error"]:
            error = answer["error"]
            raise ApiError(f"the scans stopped: {error['error']}", 0, error.get("field", ""))
        good = [
            {"sphere": s["sphere"], "joints_deg": s["joints_deg"], "profile_mm": s["profile_mm"]}
            for s in scans
            if not s["bad"]
        ]
        self.check = api.drift_check(station, good)
        self.gui.result_md.content = check_text(self.check)
        w.refresh_scene(quiet=True)

    def ask_apply(self) -> None:
        """Confirm, then put the proposed update in force."""
        check = self.check
        if check is None:
            return
        why = str(self.gui.reason_in.value).strip()
        if not why:
            self.w.notify("A reason is needed", "say why the drift update goes in force", "red")
            return
        self.w.clear_warnings()  # the reason is given now
        confirm(
            self.w.gui,
            "Apply the drift update?",
            f"Drift check {check['id']} proposes: {update_text(check)}. A new robot model "
            f"(from robot model {check['robot_model_id']}) and the hand-eye it moves go in "
            f"force, audited with the reason *{why}*; the residual RMS goes from "
            f"{check['residual_rms_mm']:.3f} to {check['residual_rms_after_mm']:.3f} mm.",
            lambda: self.w._action("Applying", lambda: self.apply(why)),
            "Apply update",
        )

    def apply(self, why: str) -> None:
        """Put the update in force."""
        check = self.check
        if check is None:
            raise ApiError("run a drift check first")
        self.check = self.w._api().apply_drift(self.w.state.station, check["id"], why)
        self.gui.result_md.content = check_text(self.check)
        self.w.notify(
            "Drift update in force",
            f"robot model {self.check['applied_robot_model_id']} from drift check {check['id']}",
            "green",
        )
