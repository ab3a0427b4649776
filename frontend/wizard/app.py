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
   found drawn on them and the reprojection error; the solve is previewed with the new
   hand-eye through the stateless ``/solve/stationary`` (Eq. 23).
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

Nothing is written to the store before a step's end: scans and captures live in this
wizard until they are solved or activated, so a browser closed mid-way leaves at most a
solved, inactive hand-eye calibration (complete, never half); the robot step keeps its
plan in a ``robot`` session from the start, and its scans once they are solved. The calls run in the
wizard's server process, so an activation started finishes even if the browser closes;
if any of its calls fails, what it already activated is rolled back (audited).
"""

from __future__ import annotations

import base64
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import viser

from backend.engine.frames import (
    FloatArray,
    as_nested_list,
    invert,
    rotation_angle_deg,
    xyzabc_from_transform,
)
from backend.engine.robot_calibration import RobotCalibration
from frontend.wizard.api import ApiError, StationApi
from frontend.wizard.scene import CellScene

STEPS = (
    "Start",
    "Sphere scans",
    "Hand-eye",
    "Target",
    "Review and activate",
    "Done",
    "Robot calibration",
)
#: The step off the linear path: robot calibration, entered from steps 1 and 2.
ROBOT_STEP = 6
INSTRUCTIONS = {
    0: "Enter the station's API URL and your **technician key**, then press **Connect**. "
    "Without a key the cell is shown read-only.",
    1: "Keep the workspace clear: the robot moves to each scan pose by itself. Press "
    "**Propose scan plan** (add extra scans if you like), then **Scan sphere** for each scan "
    "or **Scan all**. A scan marked *bad* must be retaken before solving.",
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
    "the stationary sensors with the corrected robot.",
}
#: How often the wizard reads a running robot scan plan's progress, s.
ROBOT_POLL_S = 0.5
#: Thumbnail width of the images shown in the GUI, px.
THUMB_W = 360


@dataclass
class Scan:
    """One planned sphere scan and, once taken, its capture."""

    motion: str
    T_base_flange: list[list[float]]
    capture: dict[str, Any] | None = None
    takes: int = 0


@dataclass
class Capture:
    """One stationary sensor's target capture: the flange pose, both images and the
    joints the controller reported (``None`` where a recording has none)."""

    sensor: str
    T_base_flange: list[list[float]]
    flex: dict[str, Any]
    stationary: dict[str, Any]
    joints_deg: list[float] | None = None


@dataclass
class RobotStep:
    """The robot calibration step: its session, plan, scans taken, and the result."""

    session_id: int | None = None
    plan: dict[str, Any] | None = None
    run: int | None = None
    scans: list[dict[str, Any]] = field(default_factory=list)
    finished: bool = False
    calibration: dict[str, Any] | None = None
    diff: dict[str, Any] | None = None
    back_to: int = 1


@dataclass
class WizardState:
    """Everything one browser's wizard holds (nothing of it is stored until activation)."""

    step: int = 0
    station: str = ""
    flexible: str = ""
    radius_mm: float = 0.0
    scans: list[Scan] = field(default_factory=list)
    hand_eye: dict[str, Any] | None = None
    hand_eye_diff: dict[str, Any] | None = None
    active: dict[str, dict[str, Any]] = field(default_factory=dict)
    targets: list[str] = field(default_factory=list)
    target_poses: dict[str, list[list[float]]] = field(default_factory=dict)
    captures: dict[str, Capture] = field(default_factory=dict)
    previews: dict[str, dict[str, Any]] = field(default_factory=dict)
    activated: dict[str, int] = field(default_factory=dict)
    started_at: float | None = None
    elapsed_s: float | None = None
    robot: RobotStep = field(default_factory=RobotStep)


def fmt_pose(T: Any) -> str:
    """``x y z | a b c`` of a pose (mm, deg), for the tables."""
    v = xyzabc_from_transform(np.asarray(T, dtype=float))
    return f"{v[0]:.2f} {v[1]:.2f} {v[2]:.2f} / {v[3]:.3f} {v[4]:.3f} {v[5]:.3f}"


def pose_change(T_old: Any, T_new: Any) -> tuple[float, float]:
    """How far ``T_new`` is from ``T_old``: translation (mm) and rotation (deg)."""
    A, B = np.asarray(T_old, dtype=float), np.asarray(T_new, dtype=float)
    return float(np.linalg.norm(B[:3, 3] - A[:3, 3])), rotation_angle_deg((invert(A) @ B)[:3, :3])


def decode_png(image_base64: str) -> np.ndarray:
    """An 8-bit grey image from the API's base64 PNG."""
    data = np.frombuffer(base64.b64decode(image_base64), dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ApiError("the station sent an image that is not a PNG")
    return np.asarray(image)


def holes_overlay(capture: Mapping[str, Any], width: int = THUMB_W) -> np.ndarray:
    """The capture as an RGB thumbnail with the holes found drawn (green), or a red
    border when none were found."""
    grey = decode_png(capture["image_base64"])
    rgb = cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)
    scale = width / rgb.shape[1]
    rgb = cv2.resize(rgb, (width, round(rgb.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    centres = capture.get("hole_centres_px")
    if centres:
        for k, (u, v) in enumerate(centres):
            # Pixel-centre convention: pixel (0, 0)'s centre is at (0, 0) in both images.
            p = (round((u + 0.5) * scale - 0.5), round((v + 0.5) * scale - 0.5))
            cv2.circle(rgb, p, 6 if k == 0 else 4, (0, 220, 0), 1, cv2.LINE_AA)
    else:
        cv2.rectangle(rgb, (0, 0), (rgb.shape[1] - 1, rgb.shape[0] - 1), (230, 0, 0), 4)
    return rgb


def stripe_plot(capture: Mapping[str, Any], size: tuple[int, int] = (THUMB_W, 240)) -> np.ndarray:
    """The stripe in its laser plane (yellow, red if bad) with the fitted circle (blue)."""
    w, h = size
    image = np.full((h, w, 3), 255, dtype=np.uint8)
    points = np.array([p for p in capture["profile_mm"] if p is not None], dtype=float)
    fit = capture.get("fit")
    if len(points) == 0:
        cv2.putText(image, "no stripe", (10, h // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (200, 0, 0))
        return image
    centre = np.asarray(fit["circle_centre_mm"]) if fit else points.mean(axis=0)
    normal = np.asarray(fit["plane_normal"]) if fit else np.array([0.0, -1.0, 0.0])
    a = np.cross(normal, [0.0, 0.0, 1.0])
    a = a / np.linalg.norm(a) if np.linalg.norm(a) > 1e-9 else np.array([1.0, 0.0, 0.0])
    b = np.cross(normal, a)
    uv = np.column_stack([(points - centre) @ a, (points - centre) @ b])
    radius = float(fit["circle_radius_mm"]) if fit else float(np.max(np.abs(uv)) or 1.0)
    scale = 0.42 * min(w, h) / radius

    def px(q: np.ndarray) -> tuple[int, int]:
        return round(w / 2 + q[0] * scale), round(h / 2 - q[1] * scale)

    if fit:
        cv2.circle(image, px(np.zeros(2)), round(radius * scale), (0, 120, 255), 1, cv2.LINE_AA)
    color = (230, 40, 40) if capture.get("bad") else (230, 170, 0)
    for q in uv:
        cv2.circle(image, px(q), 1, color, -1)
    return image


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
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        scene: viser.SceneApi,
        notify: Callable[[str, str, str], None],
        api_url: str,
        poll_s: float = 1.0,
    ) -> None:
        self.gui = gui
        self.cell = CellScene(scene)
        self.notify = notify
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
            self.notify("Busy", f"wait for the current action to finish ({label})", "yellow")
            return
        self.status.content = f"*{label}...*"
        self._render()
        try:
            fn()
        except ApiError as exc:
            self._error(exc)
        finally:
            self._busy.release()
            self.status.content = self._status_text()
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
        self.robot_md.content = (
            f"**{state['robot']['model']}** ({state['mode']} cell), joints "
            + " ".join(f"{q:.1f}" for q in state["robot"]["joints_deg"])
            + " deg"
        )

    # --- GUI -------------------------------------------------------------------------
    def _build(self, api_url: str) -> None:
        g = self.gui
        g.add_markdown("## Recalibration wizard")
        self.status = g.add_markdown("Read-only view: connect with a technician key.")
        with g.add_folder("Station"):
            self.url_in = g.add_text("API URL", initial_value=api_url)
            self.key_in = g.add_text("Technician key", initial_value="")
            self.connect_btn = g.add_button("Connect")
            self.connect_btn.on_click(lambda _: self._action("Connecting", self.connect))
        with g.add_folder("Offline mode", expand_by_default=False):
            g.add_markdown(
                "Calibrate from a recording made on a real cell (a zip of the recorded "
                "folder: `steps/001/pose.txt`, `flex.csv`, `S01.png`, ...)."
            )
            self.upload_btn = g.add_upload_button("Upload recording (zip)", mime_type=".zip")
            self.upload_btn.on_upload(
                lambda _: self._action(
                    "Loading the recording",
                    lambda: self.use_recording(
                        self.upload_btn.value.name, self.upload_btn.value.content
                    ),
                )
            )
            self.sim_btn = g.add_button("Use the simulated cell")
            self.sim_btn.on_click(lambda _: self._action("Switching", self.use_simulated))
        with g.add_folder("Frames", expand_by_default=False):
            self.robot_md = g.add_markdown("")
            self.toggles: dict[str, viser.GuiCheckboxHandle] = {}
            for node in (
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
            ):
                box = g.add_checkbox(node, initial_value=True)
                box.on_update(self._toggler(node, box))
                self.toggles[node] = box
        self.title = g.add_markdown("")
        self.progress = g.add_progress_bar(0.0)
        self.instructions = g.add_markdown("")
        self.folders: dict[int, Any] = {}
        with g.add_folder("Sphere scans") as folder:
            self.folders[1] = folder
            self.extra_in = g.add_number("Extra scans", initial_value=0, min=0, max=40, step=1)
            self.plan_btn = g.add_button("Propose scan plan")
            self.plan_btn.on_click(lambda _: self._action("Planning", self.propose_plan))
            self.scan_btn = g.add_button("Scan sphere")
            self.scan_btn.on_click(lambda _: self._action("Scanning", self.scan_next))
            self.scan_all_btn = g.add_button("Scan all")
            self.scan_all_btn.on_click(lambda _: self._action("Scanning", self.scan_all))
            self.retake_in = g.add_dropdown("Scan to retake", options=("-",))
            self.retake_btn = g.add_button("Retake scan")
            self.retake_btn.on_click(lambda _: self._action("Retaking", self.retake_selected))
            self.stripe_img = g.add_image(np.full((240, THUMB_W, 3), 255, np.uint8), label="Stripe")
            self.scans_md = g.add_markdown("")
            self.solve_he_btn = g.add_button("Solve hand-eye")
            self.solve_he_btn.on_click(lambda _: self._action("Solving", self.solve_hand_eye))
            self.robot_btn_1 = g.add_button("Robot calibration (60 scans)")
            self.robot_btn_1.on_click(lambda _: self.go(ROBOT_STEP))
        with g.add_folder("Hand-eye result") as folder:
            self.folders[2] = folder
            self.hand_eye_md = g.add_markdown("")
            self.robot_btn_2 = g.add_button("Calibrate the robot too (60 scans)")
            self.robot_btn_2.on_click(lambda _: self.go(ROBOT_STEP))
        with g.add_folder("Target") as folder:
            self.folders[3] = folder
            self.mounted_in = g.add_checkbox("Target mounted", initial_value=False)
            self.mounted_in.on_update(lambda _: self.mount_target(bool(self.mounted_in.value)))
            self.capture_btn = g.add_button("Capture next sensor")
            self.capture_btn.on_click(lambda _: self._action("Capturing", self.capture_next))
            self.capture_all_btn = g.add_button("Capture all sensors")
            self.capture_all_btn.on_click(lambda _: self._action("Capturing", self.capture_all))
            self.recapture_in = g.add_dropdown("Sensor to capture again", options=("-",))
            self.recapture_btn = g.add_button("Capture again")
            self.recapture_btn.on_click(
                lambda _: self._action("Capturing", self.recapture_selected)
            )
            blank = np.full((270, THUMB_W, 3), 255, np.uint8)
            self.flex_img = g.add_image(blank, label="Flexible camera (front face)")
            self.stat_img = g.add_image(blank, label="Stationary camera (back face)")
            self.targets_md = g.add_markdown("")
            self.solve_st_btn = g.add_button("Solve stationary sensors")
            self.solve_st_btn.on_click(lambda _: self._action("Solving", self.solve_targets))
        with g.add_folder("Review") as folder:
            self.folders[4] = folder
            self.review_md = g.add_markdown("")
            self.reason_in = g.add_text("Reason", initial_value="")
            self.activate_btn = g.add_button("Activate")
            self.activate_btn.on_click(lambda _: self.ask_activation())
        with g.add_folder("Done") as folder:
            self.folders[5] = folder
            self.done_md = g.add_markdown("")
            self.again_btn = g.add_button("Start a new recalibration")
            self.again_btn.on_click(lambda _: self._action("Restarting", self.restart))
        with g.add_folder("Robot calibration") as folder:
            self.folders[ROBOT_STEP] = folder
            self.robot_n_in = g.add_number("Scans", initial_value=60, min=12, max=200, step=1)
            self.robot_plan_btn = g.add_button("Plan robot scans")
            self.robot_plan_btn.on_click(lambda _: self._action("Planning", self.plan_robot))
            self.robot_plan_md = g.add_markdown("")
            self.robot_run_btn = g.add_button("Run robot scans")
            self.robot_run_btn.on_click(lambda _: self._action("Scanning", self.run_robot_scans))
            self.robot_scans_md = g.add_markdown("")
            self.distance_in = g.add_number(
                "Certified distance mm", initial_value=0.0, min=0.0, max=100_000.0, step=0.001
            )
            self.robot_solve_btn = g.add_button("Solve robot calibration")
            self.robot_solve_btn.on_click(lambda _: self._action("Solving", self.solve_robot))
            self.robot_result_md = g.add_markdown("")
            self.robot_reason_in = g.add_text("Reason for the robot calibration", initial_value="")
            self.robot_activate_btn = g.add_button("Activate robot calibration")
            self.robot_activate_btn.on_click(lambda _: self.ask_robot_activation())
            self.robot_target_btn = g.add_button("Recalibrate the stationary sensors with it")
            self.robot_target_btn.on_click(lambda _: self.robot_to_targets())
        self.back_btn = g.add_button("Back")
        self.back_btn.on_click(lambda _: self.back())
        self.next_btn = g.add_button("Next")
        self.next_btn.on_click(lambda _: self.go(self.state.step + 1))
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
        s = self.state
        if s.step == 0:
            return self.api is not None
        if s.step == 1:
            return s.hand_eye is not None
        if s.step == 2:
            return True
        if s.step == 3:
            return bool(s.previews) and set(s.previews) == set(s.captures)
        return False

    def _progress(self) -> float:
        s = self.state
        if s.step == 1:
            done = sum(scan.capture is not None and not scan.capture["bad"] for scan in s.scans)
            return 100.0 * done / len(s.scans) if s.scans else 0.0
        if s.step == 3:
            return 100.0 * len(s.captures) / len(s.targets) if s.targets else 0.0
        if s.step == 4:
            return 100.0 * len(s.activated) / max(1, len(s.previews) + 1)
        if s.step == ROBOT_STEP:
            if s.robot.calibration is not None:
                return 100.0
            total = len(s.robot.plan["plan"]["spheres"]) if s.robot.plan else 0
            return 100.0 * len(s.robot.scans) / total if total else 0.0
        return 100.0 if s.step in (2, 5) or self.api is not None else 0.0

    def _render(self) -> None:
        """Show the current step: its title, instructions, progress, controls."""
        s = self.state
        self.title.content = (
            f"### Step {s.step} of 5: {STEPS[s.step]}"
            if s.step != ROBOT_STEP
            else f"### {STEPS[s.step]} (beyond the paper)"
        )
        self.instructions.content = INSTRUCTIONS[s.step]
        self.progress.value = round(self._progress(), 1)  # type: ignore[misc]
        for step, folder in self.folders.items():
            folder.visible = step == s.step
        connected = self.api is not None
        self.back_btn.disabled = s.step == 0 or s.step == 5
        self.next_btn.disabled = not self.can_advance()
        self.next_btn.visible = s.step < 4
        self.upload_btn.disabled = self.sim_btn.disabled = not connected
        self.connect_btn.disabled = self.again_btn.disabled = False
        self.plan_btn.disabled = not connected
        taken = [scan.capture is not None for scan in s.scans]
        self.scan_btn.disabled = self.scan_all_btn.disabled = not s.scans or all(taken)
        self.retake_btn.disabled = not any(taken)
        self.solve_he_btn.disabled = not s.scans or not all(
            scan.capture is not None and not scan.capture["bad"] for scan in s.scans
        )
        mounted = bool(self.mounted_in.value)
        remaining = [t for t in s.targets if t not in s.captures]
        self.capture_btn.disabled = self.capture_all_btn.disabled = not mounted or not remaining
        self.recapture_btn.disabled = not mounted or not s.captures
        self.solve_st_btn.disabled = not s.captures
        self.activate_btn.disabled = s.hand_eye is None or not s.previews or bool(s.activated)
        self.robot_btn_1.disabled = self.robot_btn_2.disabled = not connected
        r = s.robot
        self.robot_plan_btn.disabled = not connected
        self.robot_run_btn.disabled = r.plan is None or r.calibration is not None
        good = [scan for scan in r.scans if not scan["bad"]]
        self.robot_solve_btn.disabled = not r.finished or not good
        self.robot_activate_btn.disabled = r.calibration is None or bool(s.activated)
        self.robot_target_btn.disabled = r.calibration is None or bool(s.activated)
        self.robot_scans_md.content = self._robot_scans_text()
        self.scans_md.content = self._scans_table()
        self.targets_md.content = self._targets_table()
        if self._busy.locked():
            # One action at a time per browser: everything waits for the running one.
            for button in self._buttons():
                button.disabled = True

    def _buttons(self) -> list[Any]:
        return [
            self.connect_btn,
            self.upload_btn,
            self.sim_btn,
            self.plan_btn,
            self.scan_btn,
            self.scan_all_btn,
            self.retake_btn,
            self.solve_he_btn,
            self.capture_btn,
            self.capture_all_btn,
            self.recapture_btn,
            self.solve_st_btn,
            self.activate_btn,
            self.again_btn,
            self.robot_btn_1,
            self.robot_btn_2,
            self.robot_plan_btn,
            self.robot_run_btn,
            self.robot_solve_btn,
            self.robot_activate_btn,
            self.robot_target_btn,
            self.back_btn,
            self.next_btn,
        ]

    def go(self, step: int) -> None:
        """Move to ``step`` (Back, Next): forward only when the current one is complete;
        the robot calibration step from steps 1 and 2 (connected)."""
        s = self.state
        if step == ROBOT_STEP:
            if s.step not in (1, 2) or self.api is None:
                return
            s.robot.back_to = s.step
            s.step = step
            self._render()
            return
        if step < 0 or step > 5 or (step > s.step and not self.can_advance()):
            return
        s.step = step
        if step == 3 and not s.targets:
            self._action("Planning", self._plan_targets)
        if step == 4:
            self.review_md.content = self._review_table()
            self.cell.draw_new_frames(self.new_poses(), s.flexible)
        self._render()

    def back(self) -> None:
        """Back one step (from the robot calibration: to the step it was entered from)."""
        s = self.state
        if s.step == ROBOT_STEP:
            s.step = s.robot.back_to
            self._render()
            return
        self.go(s.step - 1)

    # --- step 0: start ---------------------------------------------------------------
    def connect(self) -> None:
        """Check the key (the technician's ``/cell/connect``) and read the calibrations in
        force; the station is imported into the store if it is not there yet."""
        api = StationApi(str(self.url_in.value), str(self.key_in.value))
        try:
            answer = api.connect()
        except ApiError:
            api.close()
            raise
        if self.api is not None:
            self.api.close()
        self.api = api
        self.viewer = StationApi(api.base_url)
        self.state.station = answer["station"]
        cell = api.cell_state()
        self.cell_static = cell
        self.state.flexible = next(s["name"] for s in cell["sensors"] if s["kind"] == "flexible")
        self._read_active([s["name"] for s in cell["sensors"]])
        self.refresh_scene()
        self.notify("Connected", f"station {answer['station']} ({answer['mode']} cell)", "green")
        self.state.step = 1

    def _read_active(self, sensors: list[str]) -> None:
        api, s = self._api(), self.state
        s.active = {}
        for sensor in sensors:
            history = api.history(s.station, sensor)
            active_id = history["active_id"]
            for calibration in history["calibrations"]:
                if calibration["id"] == active_id:
                    s.active[sensor] = calibration

    def use_recording(self, name: str, content: bytes) -> None:
        """Offline mode: replay an uploaded recording (zip) instead of the simulated cell."""
        answer = self._api().use_recording(content)
        self.restart()
        self.notify("Offline mode", f"replaying {name}: {answer['steps']} recorded steps", "blue")

    def use_simulated(self) -> None:
        self._api().use_simulated()
        self.restart()
        self.notify("Simulated cell", "the wizard drives the simulated cell", "blue")

    def restart(self) -> None:
        """Forget this browser's captures and start again from the scans."""
        station, flexible, active = self.state.station, self.state.flexible, self.state.active
        self.state = WizardState(step=1, station=station, flexible=flexible, active=active)
        self.cell.clear_stripes()
        self.cell.clear_new_frames()
        self.cell.clear_plan()
        self.robot_plan_md.content = self.robot_result_md.content = ""
        self.mounted_in.value = False  # type: ignore[misc]
        self.mount_target(False)
        if self.api is not None:
            self.cell_static = self.api.cell_state()
        self.refresh_scene()

    # --- step 1: sphere scans ----------------------------------------------------------
    def propose_plan(self) -> None:
        """Ask the station for the scan plan (taught scans plus ``Extra scans``)."""
        plan = self._api().scan_plan(int(self.extra_in.value))
        s = self.state
        s.radius_mm = float(plan["radius_mm"])
        s.scans = [Scan(p["motion"], p["T_base_flange"]) for p in plan["scans"]]
        s.hand_eye = None
        s.previews.clear()
        s.started_at = time.monotonic()
        self.cell.clear_stripes()
        self.retake_in.options = tuple(f"scan {i + 1}" for i in range(len(s.scans)))

    def take_scan(self, index: int) -> None:
        """Move to scan ``index``'s pose and take its stripe (again, for a retake)."""
        api, scan = self._api(), self.state.scans[index]
        api.move(scan.T_base_flange)
        self.refresh_scene(quiet=True)
        capture = api.capture_profile(self.state.flexible)
        scan.capture = capture
        scan.takes += 1
        # A new stripe makes the hand-eye, and the previews made with it, stale.
        self.state.hand_eye = None
        self.state.previews.clear()
        self.stripe_img.image = stripe_plot(capture)
        sensor_pose = self._sensor_pose(self.state.flexible, self._design_pose(self.state.flexible))
        T_base_sensor = np.asarray(capture["T_base_flange"]) @ sensor_pose
        self.cell.draw_stripe(
            index, T_base_sensor, capture["profile_mm"], capture["fit"], capture["bad"]
        )
        if capture["bad"]:
            self.notify(f"Scan {index + 1} is bad", f"{capture['problem']}: retake it", "orange")
        self._render()

    def scan_next(self) -> None:
        pending = [i for i, scan in enumerate(self.state.scans) if scan.capture is None]
        if pending:
            self.take_scan(pending[0])

    def scan_all(self) -> None:
        for i, scan in enumerate(self.state.scans):
            if scan.capture is None:
                self.take_scan(i)

    def retake_selected(self) -> None:
        choice = str(self.retake_in.value)
        if choice.startswith("scan "):
            self.take_scan(int(choice.split()[1]) - 1)

    def _scans_table(self) -> str:
        s = self.state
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
            verdict = f"bad: {c['problem']}" if c["bad"] else "ok"
            rows.append(f"| {i + 1} | {scan.motion} | {c['n_points']} | {rms} | {verdict} |")
        return "\n".join(rows)

    def solve_hand_eye(self) -> None:
        """Store the scans in a new ``flexible`` session and solve the hand-eye."""
        api, s = self._api(), self.state
        if not s.scans or any(scan.capture is None or scan.capture["bad"] for scan in s.scans):
            raise ApiError("take every scan (none bad) before solving")
        run = api.create_session(s.station, "flexible")
        for scan in s.scans:
            assert scan.capture is not None
            api.add_scan(
                run["id"],
                {
                    "T_base_flange": scan.capture["T_base_flange"],
                    "motion": scan.motion,
                    "profile_mm": scan.capture["profile_mm"],
                },
            )
        made = api.solve_session(run["id"])
        s.hand_eye = made[0]
        s.previews.clear()
        active = s.active.get(s.flexible)
        s.hand_eye_diff = api.difference(active["id"], made[0]["id"]) if active else None
        self.hand_eye_md.content = self._hand_eye_text()
        s.step = 2

    def _hand_eye_text(self) -> str:
        s = self.state
        he = s.hand_eye
        assert he is not None
        result = he["result"]
        rows = [
            f"**Calibration {he['id']}** (session {he['session_id']}, not active yet)",
            "",
            f"T_flange_sensor x y z / a b c: `{fmt_pose(he['T'])}`",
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
        for i, (scan, r) in enumerate(zip(s.scans, result["residuals_mm"], strict=False)):
            rows.append(f"| {i + 1} | {scan.motion} | {r:.4f} |")
        return "\n".join(rows)

    # --- step 3: target --------------------------------------------------------------
    def mount_target(self, mounted: bool) -> None:
        """The technician has mounted (or removed) the target: show it on the rod in 3D."""
        self.cell.target_mounted = mounted
        self.cell.set_visible("/base/flange/sensor/target", mounted)
        self._render()

    def _plan_targets(self) -> None:
        plan = self._api().target_plan()
        self.state.targets = [t["sensor"] for t in plan["sensors"]]
        self.state.target_poses = {t["sensor"]: t["T_base_flange"] for t in plan["sensors"]}
        self.recapture_in.options = tuple(self.state.targets)

    def capture_target(self, sensor: str) -> None:
        """One robot move, two images: the target over ``sensor``."""
        api, s = self._api(), self.state
        if not self.mounted_in.value:
            raise ApiError("mount the target on the rod first (tick Target mounted)")
        api.move(s.target_poses[sensor])
        self.refresh_scene(quiet=True)
        flex = api.capture_image(s.flexible)
        stationary = api.capture_image(sensor)
        s.captures[sensor] = Capture(
            sensor, stationary["T_base_flange"], flex, stationary, stationary.get("joints_deg")
        )
        s.previews.pop(sensor, None)
        self.flex_img.image = holes_overlay(flex)
        self.stat_img.image = holes_overlay(stationary)
        for capture in (flex, stationary):
            if capture["problem"]:
                self.notify(
                    f"{capture['sensor']}: holes not found", str(capture["problem"]), "orange"
                )
        self._render()

    def capture_next(self) -> None:
        remaining = [t for t in self.state.targets if t not in self.state.captures]
        if remaining:
            self.capture_target(remaining[0])

    def capture_all(self) -> None:
        for sensor in self.state.targets:
            if sensor not in self.state.captures:
                self.capture_target(sensor)

    def recapture_selected(self) -> None:
        if str(self.recapture_in.value) in self.state.target_poses:
            self.capture_target(str(self.recapture_in.value))

    def _target_body(self, capture: Capture) -> dict[str, Any]:
        """The contract's stationary body for ``capture`` with the new hand-eye."""
        s, cell = self.state, self.cell_static
        assert s.hand_eye is not None and cell is not None
        sensors = {c["name"]: c for c in cell["sensors"]}

        def camera(name: str, view: Mapping[str, Any]) -> dict[str, Any]:
            if not view["hole_centres_px"]:
                raise ApiError(f"no holes found in {name}'s image: capture it again")
            config = sensors[name]
            return {
                "K": config["K"],
                "dist": config["dist"],
                "hole_centres_px": view["hole_centres_px"],
            }

        target = cell["target"]
        return {
            "T_base_flange": self._flange_pose_at(capture),
            "T_flange_flex": s.hand_eye["T"],
            "target": {
                "holes_front_mm": target["holes_front_mm"],
                "holes_back_mm": target["holes_back_mm"],
                "T_front_back": target["T_front_back"],
            },
            "flex": camera(s.flexible, capture.flex),
            "stationary": camera(capture.sensor, capture.stationary),
        }

    def _flange_pose_at(self, capture: Capture) -> list[list[float]]:
        """The flange pose of a capture for the preview: as reported, or with a robot
        calibration as the new hand-eye, its corrected pose (as the station's stationary
        solve takes it: the calibrated model of the recorded joints, else of the nominal
        inverse kinematics of the reported pose)."""
        he = self.state.hand_eye
        if he is None or he.get("kind") != "robot":
            return capture.T_base_flange
        robot = RobotCalibration.from_json(he["result"]["robot"])
        if capture.joints_deg is not None:
            T = robot.flange_poses_from_joints(np.asarray(capture.joints_deg, dtype=float)[None])[0]
        else:
            T = robot.corrected_flange_pose(np.asarray(capture.T_base_flange, dtype=float))
        return as_nested_list(T)

    def solve_targets(self) -> None:
        """Preview each stationary sensor's pose with the new hand-eye (stores nothing)."""
        s = self.state
        for sensor, capture in s.captures.items():
            if sensor not in s.previews:
                s.previews[sensor] = self._api().solve_stationary(self._target_body(capture))

    def _targets_table(self) -> str:
        s = self.state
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

    # --- step 4: review and activate ---------------------------------------------------
    def _design_pose(self, sensor: str) -> FloatArray:
        """The station YAML's design pose of ``sensor`` (where the 3D view puts it uncalibrated)."""
        assert self.cell_static is not None
        config = next(c for c in self.cell_static["sensors"] if c["name"] == sensor)
        return np.asarray(config["design_pose"], dtype=float)

    def _sensor_pose(self, sensor: str, default: FloatArray) -> FloatArray:
        active = self.state.active.get(sensor)
        return np.asarray(active["T"], dtype=float) if active else default

    def new_poses(self) -> dict[str, FloatArray]:
        """Each sensor's new pose: the hand-eye's ``T_flange_sensor``, else ``T_base_sensor``."""
        s = self.state
        poses: dict[str, FloatArray] = {}
        if s.hand_eye is not None:
            poses[s.flexible] = np.asarray(s.hand_eye["T"], dtype=float)
        for sensor, preview in s.previews.items():
            poses[sensor] = np.asarray(preview["T_base_sensor"], dtype=float)
        return poses

    def _review_table(self) -> str:
        s = self.state
        rows = [
            "| sensor | in force x y z mm | new x y z mm | change mm | change deg |",
            "|---|---|---|---|---|",
        ]
        for sensor, T_new in self.new_poses().items():
            active = s.active.get(sensor)
            new = " ".join(f"{v:.1f}" for v in T_new[:3, 3])
            if active is None:
                rows.append(f"| {sensor} | none | {new} | | |")
                continue
            old = " ".join(f"{v:.1f}" for v in np.asarray(active["T"])[:3, 3])
            dt, dr = pose_change(active["T"], T_new)
            rows.append(f"| {sensor} | {old} | {new} | {dt:.2f} | {dr:.3f} |")
        return "\n".join(rows)

    def ask_activation(self) -> None:
        """The confirmation dialog: what will be activated, and why."""
        why = str(self.reason_in.value).strip()
        if not why:
            self.notify("A reason is needed", "say why these calibrations go in force", "red")
            return
        count = len(self.new_poses())
        with self.gui.add_modal("Activate the new calibrations?") as modal:
            self.gui.add_markdown(
                f"{count} sensors get a new calibration in force, audited with the reason *{why}*."
            )
            confirm = self.gui.add_button("Confirm activation", color="green")
            cancel = self.gui.add_button("Cancel")

        def on_confirm(_: Any) -> None:
            modal.close()
            self._action("Activating", lambda: self.activate(why))

        confirm.on_click(on_confirm)
        cancel.on_click(lambda _: modal.close())

    def activate(self, why: str) -> None:
        """Activate the hand-eye, store and solve the target captures against it, activate
        each stationary sensor; on any failure roll back what this call activated."""
        api, s = self._api(), self.state
        assert s.hand_eye is not None
        done: list[str] = []
        try:
            api.activate(s.hand_eye["id"], why)
            done.append(s.flexible)
            s.activated[s.flexible] = s.hand_eye["id"]
            run = api.create_session(s.station, "stationary")
            for sensor, capture in s.captures.items():
                body: dict[str, Any] = {
                    "sensor": sensor,
                    "T_base_flange": capture.T_base_flange,
                    "flex": {"image_base64": capture.flex["image_base64"]},
                    "stationary": {"image_base64": capture.stationary["image_base64"]},
                }
                if capture.joints_deg is not None:
                    body["joints_deg"] = capture.joints_deg
                api.add_capture(run["id"], body)
            made = self._by_sensor(api.solve_session(run["id"]))
            for sensor, calibration in made.items():
                api.activate(calibration["id"], why)
                done.append(sensor)
                s.activated[sensor] = calibration["id"]
        except ApiError:
            self._undo(done, why)
            s.activated = {}
            raise
        if s.started_at is not None:
            s.elapsed_s = time.monotonic() - s.started_at
        self._read_active(list({*s.active, *s.activated}))
        self.cell.clear_new_frames()
        self.refresh_scene()
        self.done_md.content = self._done_text()
        self.notify("Activated", f"{len(s.activated)} calibrations in force", "green")
        s.step = 5

    def _by_sensor(self, made: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
        """The session's new calibrations by sensor name (from each sensor's history)."""
        api, s = self._api(), self.state
        ids = {c["id"]: c for c in made}
        found = {}
        for sensor in s.captures:
            for calibration in api.history(s.station, sensor)["calibrations"]:
                if calibration["id"] in ids:
                    found[sensor] = ids[calibration["id"]]
        if len(found) != len(made):
            raise ApiError("the solve answered calibrations of sensors not captured")
        return found

    def _undo(self, sensors: list[str], why: str) -> None:
        api, s = self._api(), self.state
        for sensor in reversed(sensors):
            if sensor not in s.active:
                self.notify(
                    "Not rolled back",
                    f"{sensor} had no calibration in force before; its new one stays",
                    "red",
                )
                continue
            try:
                api.rollback(s.station, sensor, f"wizard: activation failed ({why})")
            except ApiError as exc:
                self._error(exc)

    # --- step 6: robot calibration -----------------------------------------------------
    def plan_robot(self) -> None:
        """A new ``robot`` session and its scan plan (from the new hand-eye of step 2 if
        there is one, else the one in force): its accuracy shown, its poses in 3D."""
        api, s = self._api(), self.state
        back_to = s.robot.back_to
        run = api.create_session(s.station, "robot")
        new = s.hand_eye
        start = new["id"] if new is not None and new["kind"] != "robot" else None
        plan = api.robot_plan(run["id"], int(self.robot_n_in.value), start)
        s.robot = RobotStep(session_id=run["id"], plan=plan, back_to=back_to)
        if s.started_at is None:
            s.started_at = time.monotonic()
        self.robot_plan_md.content = _plan_text(plan)
        self.robot_result_md.content = ""
        self.cell.clear_stripes()
        self.cell.draw_plan(plan["plan"]["T_base_flange"], plan["plan"]["spheres"])

    def run_robot_scans(self) -> None:
        """Run the plan on the cell, showing each scan as it comes (progress bar, table,
        stripes in 3D)."""
        api, r = self._api(), self.state.robot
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
            self.progress.value = round(self._progress(), 1)  # type: ignore[misc]
            self.robot_scans_md.content = self._robot_scans_text()
            if answer["finished"]:
                break
            time.sleep(ROBOT_POLL_S)
        r.finished = True
        self.refresh_scene(quiet=True)
        if answer["error"]:
            r.finished = False
            error = answer["error"]
            raise ApiError(f"the scan plan stopped: {error['error']}", 0, error.get("field", ""))

    def _draw_robot_scan(self, scan: Mapping[str, Any]) -> None:
        hand_eye = self.state.hand_eye
        flexible = self.state.flexible
        T_flange_sensor = (
            np.asarray(hand_eye["T"], dtype=float)
            if hand_eye is not None
            else self._sensor_pose(flexible, self._design_pose(flexible))
        )
        T_base_sensor = np.asarray(scan["T_base_flange"], dtype=float) @ T_flange_sensor
        self.cell.draw_stripe(
            int(scan["index"]), T_base_sensor, scan["profile_mm"], scan["fit"], scan["bad"]
        )

    def _robot_scans_text(self) -> str:
        r = self.state.robot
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

    def solve_robot(self) -> None:
        """Store the good scans in the robot session (stripes, fitted there) and solve with
        the certified distance; show the result and the change from the one in force."""
        api, s = self._api(), self.state
        r = s.robot
        if r.session_id is None or not r.finished:
            raise ApiError("run the robot scans before solving")
        distance = float(self.distance_in.value)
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
        active = s.active.get(s.flexible)
        r.diff = api.difference(active["id"], made[0]["id"]) if active else None
        self.robot_result_md.content = _robot_text(r.calibration, r.diff)

    def ask_robot_activation(self) -> None:
        """Confirm, then put the robot calibration in force alone (audited)."""
        why = str(self.robot_reason_in.value).strip()
        if not why:
            self.notify("A reason is needed", "say why the robot calibration goes in force", "red")
            return
        calibration = self.state.robot.calibration
        if calibration is None:
            return
        with self.gui.add_modal("Activate the robot calibration?") as modal:
            self.gui.add_markdown(
                f"The flexible sensor gets robot calibration {calibration['id']} in force "
                f"(hand-eye and robot model together), audited with the reason *{why}*. The "
                "stationary sensors keep theirs: recalibrate them to take the corrected "
                "robot into Eq. 23."
            )
            confirm = self.gui.add_button("Confirm activation", color="green")
            cancel = self.gui.add_button("Cancel")

        def on_confirm(_: Any) -> None:
            modal.close()
            self._action("Activating", lambda: self.activate_robot(why))

        confirm.on_click(on_confirm)
        cancel.on_click(lambda _: modal.close())

    def activate_robot(self, why: str) -> None:
        """Put the robot calibration in force for the flexible sensor."""
        api, s = self._api(), self.state
        calibration = s.robot.calibration
        if calibration is None:
            raise ApiError("solve the robot calibration first")
        api.activate(calibration["id"], why)
        s.activated = {s.flexible: calibration["id"]}
        if s.started_at is not None:
            s.elapsed_s = time.monotonic() - s.started_at
        self._read_active(list(s.active) or [s.flexible])
        self.cell.clear_plan()
        self.refresh_scene()
        self.done_md.content = self._done_text()
        self.notify("Activated", f"robot calibration {calibration['id']} in force", "green")
        s.step = 5

    def robot_to_targets(self) -> None:
        """Take the robot calibration on as the new hand-eye: the target step solves the
        stationary sensors with it (corrected flange poses), the review activates all."""
        s = self.state
        if s.robot.calibration is None:
            return
        s.hand_eye = s.robot.calibration
        s.hand_eye_diff = s.robot.diff
        s.previews.clear()
        self.cell.clear_plan()
        s.step = 3
        if not s.targets:
            self._action("Planning", self._plan_targets)
        self._render()

    def _done_text(self) -> str:
        s = self.state
        rows = ["| sensor | calibration in force |", "|---|---|"]
        rows += [f"| {sensor} | {cid} |" for sensor, cid in s.activated.items()]
        took = "" if s.elapsed_s is None else f"Recalibration took **{s.elapsed_s:.0f} s**."
        return "\n".join([took, "", *rows])


# --- step 6: robot calibration (a method group of Wizard, kept apart for reading) ----------


def _plan_text(plan: Mapping[str, Any]) -> str:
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


def _robot_text(calibration: Mapping[str, Any], diff: Mapping[str, Any] | None) -> str:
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
        def notify(title: str, body: str, color: str) -> None:
            tint: Any = color
            client.add_notification(title, body, color=tint, with_close_button=True)

        wizards[client.client_id] = Wizard(client.gui, client.scene, notify, api_url)

    @server.on_client_disconnect
    def _(client: viser.ClientHandle) -> None:
        wizard = wizards.pop(client.client_id, None)
        if wizard is not None:
            wizard.close()

    return server
