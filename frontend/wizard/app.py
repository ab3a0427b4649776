"""The technician's recalibration wizard: one :class:`Wizard` per browser.

A technician who replaced a sensor recalibrates the cell alone (paper section 3.2.2):

0. **Start**: the API's URL and a technician key, entered once. Without a key the cell
   is shown read-only (``GET /cell/state`` needs none).
1. **Sphere scans** (section 3.1): the station proposes the scan plan (the paper's 4
   translation-only and 6 pose-changing scans, more on request); each scan moves the
   robot and takes a stripe, shown with its fitted circle and residual; a bad scan is
   retaken. The scans go to a new ``flexible`` calibration session, which solves the
   hand-eye ``T_flange_sensor`` (Eq. 9-14): a new, inactive calibration.
2. **Hand-eye**: the result, per-scan residuals, uncertainty, warnings, and the change
   against the active calibration (mm, deg).
3. **Target** (section 3.2): mount the two-sided target; per stationary sensor one robot
   move and two images (flexible camera: front face; stationary: back face) with the holes
   found drawn on them and the reprojection error; the cell keeps each capture as a draft,
   and previews the solve from the drafts with the new hand-eye (Eq. 23,
   ``/cell/target-drafts/preview``): the wizard neither fits nor solves.
4. **Review and activate**: every sensor's active against new pose, both frames in 3D;
   activation asks for a reason and a confirmation, then stores and activates (audited).
5. **Done**: what was activated and how long the recalibration took.
6. **Robot calibration** (beyond the paper, reached from steps 1 and 2): the station
   plans about 60 scans of both standard spheres (joint sets chosen for the
   identifiability of the robot's kinematic errors) and shows the condition number and
   the flange accuracy to expect, with the planned poses in 3D; the cell runs the plan
   (progress per scan); the solve with the spheres' certified centre distance gives a
   ``robot`` calibration of the flexible sensor (its jointly identified hand-eye) with
   its residuals and the parameter combinations kept and dropped. The technician either
   activates it alone, or takes it on to the target step, which then solves the
   stationary sensors with the corrected flange poses (Eq. 23).

Each step is a module of :mod:`frontend.wizard.steps` (its GUI handles and actions), the
step order is :mod:`frontend.wizard.machine`, the words :mod:`frontend.wizard.texts`.

Nothing is written to the store before a step's end: scans and captures live in this
wizard (the target images in the cell, as drafts) until they are solved or activated, so
a browser closed mid-way leaves at most a solved, inactive hand-eye calibration
(complete, never half); the robot step keeps its plan in a ``robot`` session from the
start, and its scans once they are solved. The calls run in the wizard's server process,
so an activation started finishes even if the browser closes; if any of its calls fails,
what it already activated is rolled back (audited).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from backend.engine.frames import FloatArray
from frontend.wizard import machine, texts
from frontend.wizard.api import ApiError, StationApi
from frontend.wizard.machine import ROBOT_STEP
from frontend.wizard.scene import CellScene
from frontend.wizard.state import WizardState
from frontend.wizard.steps import drift, hand_eye, review, robot, sphere_scans, start, target

__all__ = ["ROBOT_STEP", "Wizard", "serve"]

#: The frames the technician may show or hide (scene nodes, their children follow).
TOGGLED_NODES = (
    "/base/links",
    "/base/flange",
    "/base/flange/sensor",
    "/base/flange/sensor/target",
    "/base/sphere1",
    "/base/sphere2",
    "/base/work",
    *(f"/base/S{i:02d}" for i in range(1, 11)),
    "/base/stripes",
    "/base/new",
    "/base/plan",
)


@dataclass
class ShellGui:
    """What every step shows: status, the frames' toggles, title, progress, Back / Next."""

    status: viser.GuiMarkdownHandle
    robot_md: viser.GuiMarkdownHandle
    toggles: dict[str, viser.GuiCheckboxHandle]
    title: viser.GuiMarkdownHandle
    progress: Any
    instructions: viser.GuiMarkdownHandle
    back_btn: viser.GuiButtonHandle
    next_btn: viser.GuiButtonHandle


class Wizard:
    """The recalibration wizard of one browser (its own GUI, scene and state).

    Parameters
    ----------
    gui, scene : viser.GuiApi, viser.SceneApi
        This client's GUI and scene (``client.gui``, ``client.scene``).
    notify : callable
        ``notify(title, body, color)``: a notification in this client's browser.
    api_url : str
        The API's URL proposed in the start step.
    clear_warnings : callable, optional
        ``clear_warnings(title=None)`` removes the warnings and errors shown so far (those
        titled ``title`` only, if given); called as each action starts, as the target is
        ticked mounted and as a confirmation opens with its reason given, and for the
        "Busy" notes as the action they waited for ends, so a warning does not outlive
        what answers it (:class:`Notifications`).
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        scene: viser.SceneApi,
        notify: Callable[[str, str, str], None],
        api_url: str,
        poll_s: float = 1.0,
        clear_warnings: Callable[..., None] = lambda title=None: None,
    ) -> None:
        self.gui = gui
        self.cell = CellScene(scene)
        self.notify = notify
        self.clear_warnings = clear_warnings
        self.state = WizardState()
        self.api: StationApi | None = None
        self.cell_static: dict[str, Any] | None = None
        self.viewer = StationApi(api_url)
        self._busy = threading.Lock()
        self._closed = threading.Event()
        self._poll_s = poll_s
        self._build(api_url)
        self.refresh_scene()
        self._poller = threading.Thread(target=self._poll, daemon=True)
        self._poller.start()

    # --- plumbing --------------------------------------------------------------------
    def close(self) -> None:
        """The browser has gone: stop polling (a running action still finishes)."""
        self._closed.set()

    def _poll(self) -> None:
        while not self._closed.wait(self._poll_s):
            try:
                self.refresh_scene(quiet=True)
            except Exception:
                return

    def _error(self, exc: ApiError) -> None:
        self.notify("The station refused", str(exc), "red")

    def _action(self, label: str, fn: Callable[[], None]) -> None:
        """Run ``fn`` unless another action of this browser runs; API errors notify."""
        if not self._busy.acquire(blocking=False):
            self.notify(BUSY, f"wait for the current action to finish ({label})", "yellow")
            return
        self.clear_warnings()
        self.shell.status.content = f"*{label}...*"
        self._render()
        try:
            fn()
        except ApiError as exc:
            self._error(exc)
        finally:
            self._busy.release()
            self.clear_warnings(BUSY)  # what the notes asked to wait for is done
            self.shell.status.content = self._status_text()
            self._render()

    def _api(self) -> StationApi:
        if self.api is None:
            raise ApiError("connect with a technician key first")
        return self.api

    def refresh_scene(self, quiet: bool = False) -> None:
        """Fetch the cell's state and redraw what moved."""
        try:
            state = (self.api or self.viewer).cell_state()
        except ApiError as exc:
            if not quiet:
                self._error(exc)
            return
        poses = {name: np.asarray(c["T"]) for name, c in self.state.active.items()}
        self.cell.draw(state, poses)
        self.shell.robot_md.content = (
            f"**{state['robot']['model']}** ({state['mode']} cell), joints "
            + " ".join(f"{q:.1f}" for q in state["robot"]["joints_deg"])
            + " deg"
        )

    def read_active(self, sensors: list[str]) -> None:
        """The calibrations in force of ``sensors`` (from each one's history) and the
        station's robot layer."""
        api, s = self._api(), self.state
        s.active = {}
        for sensor in sensors:
            history = api.history(s.station, sensor)
            active_id = history["active_id"]
            for calibration in history["calibrations"]:
                if calibration["id"] == active_id:
                    s.active[sensor] = calibration
        s.robot_layer = api.robot_models(s.station)

    def design_pose(self, sensor: str) -> FloatArray:
        """The station YAML's design pose of ``sensor`` (where the 3D view puts it uncalibrated)."""
        assert self.cell_static is not None
        config = next(c for c in self.cell_static["sensors"] if c["name"] == sensor)
        return np.asarray(config["design_pose"], dtype=float)

    def sensor_pose(self, sensor: str, default: FloatArray) -> FloatArray:
        """The calibration in force of ``sensor``, else ``default``."""
        active = self.state.active.get(sensor)
        return np.asarray(active["T"], dtype=float) if active else default

    def finish(self, note: str, sensors: list[str], clear: Callable[[], None]) -> None:
        """An activation done: re-read the calibrations in force, ``clear`` the new
        frames or plan drawn, show the done step."""
        s = self.state
        if s.started_at is not None:
            s.elapsed_s = time.monotonic() - s.started_at
        self.read_active(sensors)
        clear()
        self.refresh_scene()
        self.review.show_done()
        self.notify("Activated", note, "green")
        s.step = machine.DONE_STEP

    # --- GUI -------------------------------------------------------------------------
    def _build(self, api_url: str) -> None:
        g = self.gui
        g.add_markdown("## Recalibration wizard")
        status = g.add_markdown("Read-only view: connect with a technician key.")
        start_gui = start.build(g, api_url)
        with g.add_folder("Frames", expand_by_default=False):
            robot_md = g.add_markdown("")
            toggles = {}
            for node in TOGGLED_NODES:
                box = g.add_checkbox(node, initial_value=True)
                box.on_update(self._toggler(node, box))
                toggles[node] = box
        title = g.add_markdown("")
        progress = g.add_progress_bar(0.0)
        instructions = g.add_markdown("")
        scans_gui = sphere_scans.build(g)
        hand_eye_gui = hand_eye.build(g)
        target_gui = target.build(g)
        review_gui, done_gui = review.build(g)
        robot_gui = robot.build(g)
        with robot_gui.folder:
            drift_gui = drift.build(g)
        back_btn = g.add_button("Back")
        next_btn = g.add_button("Next")
        self.shell = ShellGui(
            status, robot_md, toggles, title, progress, instructions, back_btn, next_btn
        )
        self.start = start.Start(self, start_gui)
        self.sphere_scans = sphere_scans.SphereScans(self, scans_gui, ROBOT_STEP)
        self.hand_eye = hand_eye.HandEye(self, hand_eye_gui, ROBOT_STEP)
        self.target = target.Target(self, target_gui)
        self.review = review.Review(self, review_gui, done_gui)
        self.robot = robot.Robot(self, robot_gui)
        self.drift = drift.Drift(self, drift_gui)
        self.folders = {
            1: scans_gui.folder,
            2: hand_eye_gui.folder,
            3: target_gui.folder,
            4: review_gui.folder,
            5: done_gui.folder,
            ROBOT_STEP: robot_gui.folder,
        }
        back_btn.on_click(lambda _: self.back())
        next_btn.on_click(lambda _: self.go(self.state.step + 1))
        self._render()

    def _toggler(self, node: str, box: viser.GuiCheckboxHandle) -> Callable[[Any], None]:
        return lambda _: self.toggle(node, bool(box.value))

    def toggle(self, node: str, visible: bool) -> None:
        """Show or hide one frame's node (its children follow)."""
        self.cell.set_visible(node, visible)

    def _status_text(self) -> str:
        if self.api is None:
            return "Read-only view: connect with a technician key."
        return f"Connected to **{self.state.station}** at {self.api.base_url}."

    def can_advance(self) -> bool:
        """Whether the current step is complete."""
        return machine.can_advance(self.state, self.api is not None)

    def show_progress(self) -> None:
        self.shell.progress.value = round(machine.progress(self.state, self.api is not None), 1)

    def _render(self) -> None:
        """Show the current step: its title, instructions, progress, controls."""
        s, shell = self.state, self.shell
        connected = self.api is not None
        shell.title.content = texts.title_text(s.step, ROBOT_STEP)
        shell.instructions.content = texts.INSTRUCTIONS[s.step]
        self.show_progress()
        for step, folder in self.folders.items():
            folder.visible = step == s.step
        shell.back_btn.disabled = s.step in (0, machine.DONE_STEP)
        shell.next_btn.disabled = not self.can_advance()
        shell.next_btn.visible = s.step < 4
        self.start.render(connected)
        self.sphere_scans.render(connected)
        self.hand_eye.render(connected)
        self.target.render()
        self.review.render()
        self.robot.render(connected)
        self.drift.render(connected)
        if self._busy.locked():
            # One action at a time per browser: everything waits for the running one.
            for button in self._buttons():
                button.disabled = True

    def _buttons(self) -> list[Any]:
        return [
            *self.start.buttons(),
            *self.sphere_scans.buttons(),
            *self.hand_eye.buttons(),
            *self.target.buttons(),
            *self.review.buttons(),
            *self.robot.buttons(),
            *self.drift.buttons(),
            self.shell.back_btn,
            self.shell.next_btn,
        ]

    def go(self, step: int) -> None:
        """Move to ``step`` (Back, Next) as :func:`machine.destination` allows."""
        s = self.state
        to = machine.destination(s, step, self.api is not None)
        if to is None:
            return
        if to == ROBOT_STEP:
            s.robot.back_to = s.step
        s.step = to
        if to == 3 and not s.targets:
            self._action("Planning", self.target.plan_targets)
        if to == 4:
            self.review.show()
        self._render()

    def back(self) -> None:
        """Back one step (from the robot calibration: to the step it was entered from)."""
        if self.state.step == ROBOT_STEP:
            self.state.step = machine.back_of(self.state)
            self._render()
            return
        self.go(machine.back_of(self.state))


#: The colours of notes that warn: the next action removes them.
WARNING_COLOURS = frozenset({"red", "orange", "yellow"})
#: The title of the note a click gets while another action of its browser runs.
BUSY = "Busy"


class Notifications:
    """A browser's notifications (``notify(title, body, color)``), with the warnings kept
    so that :meth:`clear_warnings` can take them down once the next action starts."""

    def __init__(self, client: Any) -> None:
        self.client = client
        self.warnings: list[tuple[str, Any]] = []
        self._lock = threading.Lock()  # an action's thread and the browser's both notify

    def __call__(self, title: str, body: str, color: str) -> None:
        tint: Any = color
        handle = self.client.add_notification(title, body, color=tint, with_close_button=True)
        if color in WARNING_COLOURS:
            with self._lock:
                self.warnings.append((title, handle))

    def clear_warnings(self, title: str | None = None) -> None:
        """Take down the warnings shown (those titled ``title``, if given)."""
        kept: list[tuple[str, Any]] = []
        gone: list[tuple[str, Any]] = []
        with self._lock:
            for warning in self.warnings:
                (gone if title is None or warning[0] == title else kept).append(warning)
            self.warnings = kept
        for _, handle in gone:
            handle.remove()


def serve(host: str, port: int, api_url: str) -> viser.ViserServer:
    """Start the wizard's viser server; each browser that connects gets its own wizard."""
    server = viser.ViserServer(host=host, port=port, label="HVI recalibration wizard")
    server.gui.configure_theme(control_width="large")
    # Look at the cell (metres) from the front right, above the panel.
    server.initial_camera.position = (3.0, -2.4, 2.2)
    server.initial_camera.look_at = (1.0, 0.0, 0.4)
    wizards: dict[int, Wizard] = {}

    @server.on_client_connect
    def _(client: viser.ClientHandle) -> None:
        notes = Notifications(client)
        wizards[client.client_id] = Wizard(
            client.gui, client.scene, notes, api_url, clear_warnings=notes.clear_warnings
        )

    @server.on_client_disconnect
    def _(client: viser.ClientHandle) -> None:
        wizard = wizards.pop(client.client_id, None)
        if wizard is not None:
            wizard.close()

    return server
