"""Step 0, start: the API's URL and a technician key; offline mode (a recording) or the
simulated cell."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import viser

from frontend.wizard.api import ApiError, StationApi
from frontend.wizard.state import WizardState

if TYPE_CHECKING:
    from frontend.wizard.app import Wizard


#: What the key field shows for each character of the key (viser has no password field).
MASK = "\u2022"


@dataclass
class StartGui:
    url_in: viser.GuiTextHandle
    key_in: viser.GuiTextHandle
    connect_btn: viser.GuiButtonHandle
    upload_btn: viser.GuiUploadButtonHandle
    sim_btn: viser.GuiButtonHandle


def build(g: viser.GuiApi, api_url: str) -> StartGui:
    with g.add_folder("Station"):
        url_in = g.add_text("API URL", initial_value=api_url)
        key_in = g.add_text(
            "Technician key", initial_value="", hint="Paste the key: it is shown as dots."
        )
        connect_btn = g.add_button("Connect")
    with g.add_folder("Offline mode", expand_by_default=False):
        g.add_markdown(
            "Calibrate from a recording made on a real cell (a zip of the recorded "
            "folder: `steps/001/pose.txt`, `flex.csv`, `S01.png`, ...)."
        )
        upload_btn = g.add_upload_button("Upload recording (zip)", mime_type=".zip")
        sim_btn = g.add_button("Use the simulated cell")
    return StartGui(url_in, key_in, connect_btn, upload_btn, sim_btn)


class Start:
    """Connect, and switch between the simulated cell and a replayed recording."""

    def __init__(self, wizard: Wizard, gui: StartGui) -> None:
        self.w, self.gui = wizard, gui
        self.key = ""
        gui.key_in.on_update(lambda _: self._take_key())
        gui.connect_btn.on_click(lambda _: wizard._action("Connecting", self.connect))
        gui.upload_btn.on_upload(
            lambda _: wizard._action(
                "Loading the recording",
                lambda: self.use_recording(gui.upload_btn.value.name, gui.upload_btn.value.content),
            )
        )
        gui.sim_btn.on_click(lambda _: wizard._action("Switching", self.use_simulated))

    def _take_key(self) -> None:
        """Keep what is pasted or typed into the key field and show it as dots: typing at
        the end adds to the kept key, backspace takes from it, anything else replaces it."""
        shown = str(self.gui.key_in.value)
        mask = MASK * len(self.key)
        if shown == mask:
            return
        if shown.startswith(mask):
            self.key += shown[len(mask) :]
        elif mask.startswith(shown):
            self.key = self.key[: len(shown)]
        else:
            self.key = shown.replace(MASK, "")
        self.gui.key_in.value = MASK * len(self.key)  # type: ignore[misc]

    def buttons(self) -> list[viser.GuiButtonHandle | viser.GuiUploadButtonHandle]:
        return [self.gui.connect_btn, self.gui.upload_btn, self.gui.sim_btn]

    def render(self, connected: bool) -> None:
        self.gui.upload_btn.disabled = self.gui.sim_btn.disabled = not connected
        self.gui.connect_btn.disabled = False

    def connect(self) -> None:
        """Check the key (the technician's ``/cell/connect``) and read the calibrations in
        force; the station is imported into the store if it is not there yet."""
        w = self.w
        api = StationApi(str(self.gui.url_in.value), self.key)
        try:
            answer = api.connect()
        except ApiError:
            api.close()
            raise
        if w.api is not None:
            w.api.close()
        w.api = api
        w.viewer = StationApi(api.base_url)
        w.state.station = answer["station"]
        cell = api.cell_state()
        w.cell_static = cell
        w.state.flexible = next(s["name"] for s in cell["sensors"] if s["kind"] == "flexible")
        w.read_active([s["name"] for s in cell["sensors"]])
        w.refresh_scene()
        w.notify("Connected", f"station {answer['station']} ({answer['mode']} cell)", "green")
        w.state.step = 1

    def use_recording(self, name: str, content: bytes) -> None:
        """Offline mode: replay an uploaded recording (zip) instead of the simulated cell."""
        answer = self.w._api().use_recording(content)
        self.restart()
        self.w.notify("Offline mode", f"replaying {name}: {answer['steps']} recorded steps", "blue")

    def use_simulated(self) -> None:
        self.w._api().use_simulated()
        self.restart()
        self.w.notify("Simulated cell", "the wizard drives the simulated cell", "blue")

    def restart(self) -> None:
        """Forget this browser's captures and start again from the scans."""
        w = self.w
        old = w.state
        w.state = WizardState(
            step=1,
            station=old.station,
            flexible=old.flexible,
            active=old.active,
            robot_layer=old.robot_layer,
        )
        w.cell.clear_stripes()
        w.cell.clear_new_frames()
        w.cell.clear_plan()
        w.robot.gui.plan_md.content = w.robot.gui.result_md.content = ""
        # A new round gives its own reasons.
        for reason in (w.review.gui.reason_in, w.robot.gui.reason_in, w.drift.gui.reason_in):
            reason.value = ""  # type: ignore[misc]
        w.target.gui.mounted_in.value = False  # type: ignore[misc]
        w.target.mount_target(False)
        if w.api is not None:
            w.cell_static = w.api.cell_state()
        w.refresh_scene()
