"""The cell behind the station: its driver, what it shows, and what a technician asks of it.

The station holds one :class:`~backend.station.driver.StationDriver`: the simulated cell
by default, or a :class:`~backend.station.file_driver.FileDriver` replaying a recording
made on a real cell (offline mode, uploaded as a zip of the recording's folder). The
technician's wizard reaches the robot and the sensors only through this service (over
``/api/v1/cell``):

- :meth:`CellService.state`: the cell as the 3D view draws it — joint angles and the
  reported ``T_base_flange``, each link's frame (nominal forward kinematics of the joints
  the nominal inverse kinematics gives for the reported pose, so the view is the same on
  any driver), the sensors' design poses, the spheres, the target on its rod, the panel
  and its feature points;
- :meth:`CellService.move`, :meth:`CellService.capture_profile` (with the sphere fit of
  the stripe, section 3.1: the circle in the laser plane and the centre it gives) and
  :meth:`CellService.capture_image` (with the target's holes found and the face's
  reprojection error, section 3.2);
- :meth:`CellService.scan_plan` (the sphere's taught scans: the paper's 4 translation-only
  and 6 pose-changing scans, plus shifted repeats when more are asked for) and
  :meth:`CellService.target_plan` (one taught target-holding pose per stationary sensor);
- :meth:`CellService.capture_target`: both images of a target capture, kept in the cell
  as a :class:`TargetDraft` with an id, so the stationary preview and the stationary
  session are made from what the cell holds and the images are not sent back
  (:meth:`CellService.target_drafts`; the newest :data:`MAX_TARGET_DRAFTS` within
  :data:`MAX_TARGET_DRAFT_BYTES` are kept, in memory only: none after a restart);
- :meth:`CellService.start_robot_scans`: a robot calibration's scan plan (joint sets and
  spheres, from a ``robot`` calibration session's plan) run in the background, one move
  and one fitted stripe per scan, its progress read with :meth:`CellService.robot_scans`.
  While it runs the robot takes no other move (409).

The routes reach it as a :class:`Cell`: the :class:`CellService` itself in a one-process
server, or, when ``hvi serve`` runs several worker processes, a proxy of the one
:class:`CellService` its cell process holds (:mod:`backend.services.cell_host`).

Nothing here writes to the store except :meth:`CellService.ensure_station`, which imports
the cell's station through :mod:`backend.services.stations` when the store lacks it.
Units: mm, degrees where a name says ``deg``; frames ``T_a_b`` (``p_a = T_a_b @ p_b``).
"""

from __future__ import annotations

import base64
import contextlib
import functools
import io
import tempfile
import threading
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Protocol, Self

import cv2
import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.errors import InputError
from backend.engine.frames import (
    FloatArray,
    as_nested_list,
    rotation_from_rotvec,
    transform_from_rt,
    transform_from_xyzabc,
    xyzabc_from_transform,
)
from backend.engine.holes import HoleOptions, hole_centres_from_image
from backend.engine.kinematics import chain_from_config
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.engine.stationary import target_pose_from_image_points
from backend.services import stations
from backend.services.errors import ConflictError, NotFoundError
from backend.station.config import FACE_TOWARD_CAMERA, StationConfig, load_station
from backend.station.driver import StationDriver
from backend.station.file_driver import FileDriver
from db.models import Station

#: Makes the driver of a simulated cell drawn from a seed, ``(station, seed) -> driver``:
#: the simulator's (:class:`backend.sim.driver.SimDriver`), which the app factory and the
#: command line choose; the services never import the simulator.
Simulator = Callable[[StationConfig, int], StationDriver]

#: Shifts (base frame, mm) of the extra scans beyond the taught ones, in order of use.
EXTRA_SCAN_SHIFTS_MM = (
    (4.0, 0.0, 0.0),
    (0.0, 4.0, 0.0),
    (0.0, 0.0, 4.0),
    (-4.0, 0.0, 0.0),
    (0.0, -4.0, 0.0),
    (0.0, 0.0, -4.0),
)
MAX_EXTRA_SCANS = 40
#: A stripe fit worse than this (RMS of the points about the circle, mm) is flagged bad.
BAD_FIT_RMS_MM = 0.05
#: A stripe with fewer points on the circle than this is flagged bad.
MIN_STRIPE_POINTS = 30
#: Poses farther than this from the base along any axis (mm) are refused before any inverse
#: kinematics (which would overflow on absurd ones).
MAX_REACH_MM = 10_000.0
#: Largest uploaded recording, bytes, once unpacked.
MAX_RECORDING_BYTES = 512 * 1024 * 1024
#: Most scans one robot scan run takes.
MAX_ROBOT_SCANS = 200
#: Most target drafts the cell keeps, and most bytes of their PNG images; past either the
#: oldest are dropped (a recalibration of ten stationary sensors needs ten, recaptures
#: replace nothing, so a few spare are kept).
MAX_TARGET_DRAFTS = 32
MAX_TARGET_DRAFT_BYTES = 256 * 1024 * 1024


@dataclass
class RobotScanRun:
    """A robot scan plan running on the cell: progress and the scans taken so far.

    Each scan: ``index``, ``sphere``, ``joints_deg`` (as the controller reports them),
    ``T_base_flange`` (reported), ``profile_mm`` and the sphere fit of
    :meth:`CellService.capture_profile` (``fit``, ``bad``, ``problem``).
    """

    id: int
    joints_deg: FloatArray
    spheres: list[str]
    scans: list[dict[str, Any]] = field(default_factory=list)
    error: dict[str, str] | None = None
    finished: bool = False
    started_s: float = field(default_factory=time.monotonic)
    elapsed_s: float = 0.0

    @property
    def total(self) -> int:
        return len(self.spheres)

    def as_json(self, since: int = 0) -> dict[str, Any]:
        """Progress, and the scans from index ``since`` on (the caller has the others)."""
        scans = self.scans[since:]
        return {
            "run": self.id,
            "total": self.total,
            "done": len(self.scans),
            "bad": sum(1 for s in self.scans if s["bad"]),
            "finished": self.finished,
            "error": self.error,
            "elapsed_s": self.elapsed_s if self.finished else time.monotonic() - self.started_s,
            "since": since,
            "scans": scans,
        }


@dataclass(frozen=True)
class TargetDraft:
    """One target capture held by the cell until a preview or a session takes it (its
    images are not sent back by the wizard): the flange pose and joints the controller
    reported, and :meth:`CellService.capture_image`'s answer of both cameras."""

    id: int
    sensor: str
    T_base_flange: list[list[float]]
    joints_deg: list[float] | None
    flex: dict[str, Any]
    stationary: dict[str, Any]

    @property
    def nbytes(self) -> int:
        return len(self.flex["image_base64"]) + len(self.stationary["image_base64"])

    def as_json(self) -> dict[str, Any]:
        """What ``/cell/target-drafts`` answers: the id and both captures."""
        return {
            "draft": self.id,
            "sensor": self.sensor,
            "T_base_flange": self.T_base_flange,
            "joints_deg": self.joints_deg,
            "flex": self.flex,
            "stationary": self.stationary,
        }

    def capture(self, images: bool) -> dict[str, Any]:
        """The target capture's body (``/calibration-sessions/{id}/target-captures``, with
        its ``sensor``): the images, or the hole centres the cell found in them (the
        preview's, fitted once)."""
        key = "image_base64" if images else "hole_centres_px"
        body: dict[str, Any] = {"sensor": self.sensor, "T_base_flange": self.T_base_flange}
        if self.joints_deg is not None:
            body["joints_deg"] = self.joints_deg
        for view in ("flex", "stationary"):
            found = getattr(self, view)
            if found[key] is None:
                raise InputError(
                    f"no holes found in {found['sensor']}'s image: capture it again", view
                )
            body[view] = {key: found[key], "face_toward_camera": FACE_TOWARD_CAMERA}
        return body


class TargetDrafts:
    """The cell's target drafts, the newest :data:`MAX_TARGET_DRAFTS` within
    :data:`MAX_TARGET_DRAFT_BYTES` (memory only: a restarted cell has none)."""

    def __init__(self) -> None:
        self._drafts: dict[int, TargetDraft] = {}
        self._next = 1

    def add(self, sensor: str, flex: dict[str, Any], stationary: dict[str, Any]) -> TargetDraft:
        draft = TargetDraft(
            self._next,
            sensor,
            stationary["T_base_flange"],
            stationary["joints_deg"],
            flex,
            stationary,
        )
        self._next += 1
        self._drafts[draft.id] = draft
        while len(self._drafts) > MAX_TARGET_DRAFTS or (
            len(self._drafts) > 1
            and sum(d.nbytes for d in self._drafts.values()) > MAX_TARGET_DRAFT_BYTES
        ):
            del self._drafts[next(iter(self._drafts))]
        return draft

    def get(self, ids: list[int], field: str = "drafts") -> list[TargetDraft]:
        """The drafts ``ids``, in order; :class:`NotFoundError` naming ``{field}[i]``."""
        found = []
        for i, draft_id in enumerate(ids):
            draft = self._drafts.get(draft_id)
            if draft is None:
                raise NotFoundError(
                    f"no target draft {draft_id}: the cell keeps the last {MAX_TARGET_DRAFTS} "
                    "(none after a restart), capture it again",
                    f"{field}[{i}]",
                )
            found.append(draft)
        return found


def _vector(values: Any) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=float).ravel()]


def profile_json(profile: FloatArray) -> list[list[float] | None]:
    """An ``(N, 3)`` profile with NaN rows as the contract's list with ``null`` points."""
    return [
        [float(v) for v in row] if np.all(np.isfinite(row)) else None
        for row in np.asarray(profile, dtype=float)
    ]


def _extract_recording(data: bytes, directory: Path) -> Path:
    """Unpack a zipped recording into ``directory``; the folder holding ``steps/``."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile as exc:
        raise InputError("the recording must be a zip of a recorded folder", "body") from exc
    with archive:
        if sum(info.file_size for info in archive.infolist()) > MAX_RECORDING_BYTES:
            raise InputError("the recording unpacks to more than 512 MB", "body")
        for info in archive.infolist():
            name = PurePosixPath(info.filename)
            if name.is_absolute() or ".." in name.parts:
                raise InputError(f"unsafe path in the recording: {info.filename}", "body")
        archive.extractall(directory)
    candidates = sorted(p.parent for p in directory.rglob("steps") if p.is_dir())
    if not candidates:
        raise InputError("the recording has no steps/ folder", "body")
    return candidates[0]


def ensure_station(session: Session, station: StationConfig) -> bool:
    """Import ``station`` into the store if it is not there; whether it was imported."""
    if session.scalar(select(Station.id).where(Station.name == station.name)) is not None:
        return False
    stations.import_station(session, stations.spec_from_config(station))
    return True


class Cell(Protocol):
    """What the API asks of the cell (:class:`CellService`, or a proxy of one held by
    another process: :class:`backend.services.cell_host.CellProxy`)."""

    @property
    def station(self) -> StationConfig: ...
    @property
    def mode(self) -> str: ...
    @property
    def moves(self) -> int: ...
    def ensure_station(self, session: Session) -> bool: ...
    def use_simulated(self, seed: int = 0) -> None: ...
    def use_recording(self, data: bytes) -> int: ...
    def move(self, T_base_flange: FloatArray) -> FloatArray: ...
    def start_robot_scans(self, joints_deg: Any, spheres: list[str]) -> RobotScanRun: ...
    def robot_scan_progress(self, run_id: int, since: int = 0) -> dict[str, Any]: ...
    def capture_profile(
        self, sensor: str, sphere: str | None = None, in_plane: bool = False
    ) -> dict[str, Any]: ...
    def capture_image(self, sensor: str) -> dict[str, Any]: ...
    def capture_target(self, sensor: str) -> dict[str, Any]: ...
    def target_drafts(self, ids: list[int]) -> list[TargetDraft]: ...
    def scan_plan(self, sphere: str | None = None, extra: int = 0) -> dict[str, Any]: ...
    def target_plan(self) -> dict[str, Any]: ...
    def state(self) -> dict[str, Any]: ...


class CellService:
    """The station's cell: one driver, used by one request at a time.

    Parameters
    ----------
    driver : StationDriver
    mode : str
        ``"simulated"`` or ``"offline"`` (a replayed recording), as the wizard shows it.
    simulator : Simulator, optional
        What :meth:`use_simulated` switches to; without one the cell cannot switch back to
        a simulated cell.
    """

    def __init__(
        self, driver: StationDriver, mode: str = "simulated", simulator: Simulator | None = None
    ) -> None:
        self._simulator = simulator
        self._lock = threading.RLock()
        self._recording_dir: tempfile.TemporaryDirectory[str] | None = None
        self._runs: dict[int, RobotScanRun] = {}
        self._running: RobotScanRun | None = None
        self._set_driver(driver, mode)

    @classmethod
    def simulated(
        cls, simulator: Simulator, seed: int = 0, station: StationConfig | None = None
    ) -> Self:
        """The default: the simulated cell of ``station`` (the paper's) drawn from ``seed``."""
        return cls(simulator(station or load_station(), seed), "simulated", simulator)

    def _set_driver(self, driver: StationDriver, mode: str) -> None:
        self.driver = driver
        self.mode = mode
        self.moves = 0
        self._nominal = chain_from_config(driver.station.robot)
        self._joints = np.asarray(driver.station.robot.home_deg, dtype=float)
        self._T_base_flange: FloatArray | None = None
        if mode == "simulated":
            self._T_base_flange = driver.read_flange_pose()

    @property
    def station(self) -> StationConfig:
        return self.driver.station

    # --- modes -----------------------------------------------------------------------
    def use_simulated(self, seed: int = 0, station: StationConfig | None = None) -> None:
        """Switch to a simulated cell (the station's configuration unless ``station``)."""
        if self._simulator is None:
            raise ConflictError("this cell has no simulator to switch to", "cell")
        self._refuse_while_running()
        with self._lock:
            self._set_driver(self._simulator(station or self.station, seed), "simulated")
            self._drop_recording()

    def use_recording(self, data: bytes) -> int:
        """Switch to replaying a zipped recording (offline mode); the number of its steps.

        The recording's own ``station.yaml`` is used if it has one, else the current
        station's configuration.
        """
        folder = tempfile.TemporaryDirectory(prefix="hvi-recording-")
        try:
            root = _extract_recording(data, Path(folder.name))
            station = None if (root / "station.yaml").exists() else self.station
            driver = FileDriver(root, station)
        except BaseException:
            folder.cleanup()
            raise
        try:
            self._refuse_while_running()
        except ConflictError:
            folder.cleanup()
            raise
        with self._lock:
            self._set_driver(driver, "offline")
            self._drop_recording()
            self._recording_dir = folder
        return len(driver.steps)

    def _drop_recording(self) -> None:
        if self._recording_dir is not None:
            self._recording_dir.cleanup()
            self._recording_dir = None

    # --- the store -------------------------------------------------------------------
    def ensure_station(self, session: Session) -> bool:
        """Import the cell's station into the store if it is not there; whether it was."""
        return ensure_station(session, self.station)

    # --- the robot -------------------------------------------------------------------
    def _follow(self, T_base_flange: FloatArray) -> None:
        """Track the reported pose and joints the nominal model puts there (for the view)."""
        self._T_base_flange = T_base_flange
        # A recorded pose the nominal model cannot reach keeps the last joints drawn.
        with contextlib.suppress(InputError):
            self._joints = self._nominal.inverse(T_base_flange, self._joints)

    def move(self, T_base_flange: FloatArray) -> FloatArray:
        """Move the flange to ``T_base_flange`` (4, 4); the pose the controller reports."""
        if not np.max(np.abs(np.asarray(T_base_flange)[:3, 3])) <= MAX_REACH_MM:
            raise InputError(
                f"the flange pose is more than {MAX_REACH_MM:.0f} mm from the robot base "
                "along an axis",
                "T_base_flange",
            )
        self._refuse_while_running()
        with self._lock:
            self.driver.move_to_pose(T_base_flange)
            reported = self.driver.read_flange_pose()
            self.moves += 1
            self._follow(reported)
            return reported

    def link_frames(self) -> list[FloatArray]:
        """``T_base_joint`` of each joint's origin (6) then ``T_base_flange``, nominal model."""
        q = np.radians(self._joints + self._nominal.zero_offsets_deg)
        T = np.eye(4)
        frames = []
        for i in range(6):
            T = T @ self._nominal.T_parent_joint[i]
            frames.append(T.copy())
            T = T @ transform_from_rt(
                rotation_from_rotvec(self._nominal.axes[i] * q[i]), np.zeros(3)
            )
        frames.append(T @ self._nominal.T_link6_flange)
        return frames

    def _reported_joints(self) -> list[float] | None:
        """The joints the controller reports, ``None`` where a recording has none."""
        try:
            return _vector(self.driver.read_joints())
        except InputError:
            return None

    # --- robot scan runs -------------------------------------------------------------
    def _refuse_while_running(self) -> None:
        run = self._running
        if run is not None and not run.finished:
            raise ConflictError(
                f"the robot is running scan plan run {run.id} "
                f"({len(run.scans)} of {run.total} scans): wait for it to finish",
                "cell",
            )

    def start_robot_scans(self, joints_deg: Any, spheres: list[str]) -> RobotScanRun:
        """Start running a robot scan plan in the background: for each scan, move to its
        joints (``(N, 6)`` deg), take a stripe with the flexible sensor and fit it to
        sphere ``spheres[i]`` (as :meth:`capture_profile`). Read it with
        :meth:`robot_scans`."""
        q = np.asarray(joints_deg, dtype=float)
        if q.ndim != 2 or q.shape[1:] != (6,) or not 1 <= len(q) <= MAX_ROBOT_SCANS:
            raise InputError(f"1 to {MAX_ROBOT_SCANS} joint sets of 6 angles", "joints_deg")
        if not np.all(np.isfinite(q)):
            raise InputError("joint angles are finite numbers of degrees", "joints_deg")
        if len(spheres) != len(q):
            raise InputError(f"one sphere per joint set ({len(q)})", "spheres")
        for i, name in enumerate(spheres):
            try:
                self._sphere(name)
            except InputError as exc:
                raise InputError(exc.message, f"spheres[{i}]") from exc
        for i, joints in enumerate(q):
            if not self._nominal.within_limits(joints):
                raise InputError("joint angles outside the robot's limits", f"joints_deg[{i}]")
        with self._lock:
            self._refuse_while_running()
            run = RobotScanRun(max(self._runs, default=0) + 1, q, list(spheres))
            self._runs = {run.id: run}  # the last run only: its scans are what matters
            self._running = run
        threading.Thread(target=self._run_robot_scans, args=(run,), daemon=True).start()
        return run

    def _run_robot_scans(self, run: RobotScanRun) -> None:
        flexible = self.station.flexible_sensor.name
        try:
            for i, (joints, sphere) in enumerate(zip(run.joints_deg, run.spheres, strict=True)):
                with self._lock:
                    self.driver.move_to_joints(joints)
                    reported = self.driver.read_flange_pose()
                    self.moves += 1
                    self._T_base_flange, self._joints = reported, joints.copy()
                    answer = self.capture_profile(flexible, sphere)
                    answer["joints_deg"] = self._reported_joints() or _vector(joints)
                run.scans.append({"index": i, "sphere": sphere, **answer})
        except InputError as exc:
            run.error = exc.as_json()
        except Exception as exc:  # the run's reader must hear of any failure
            run.error = {"error": f"{type(exc).__name__}: {exc}", "field": ""}
        finally:
            run.elapsed_s = time.monotonic() - run.started_s
            run.finished = True

    def robot_scans(self, run_id: int) -> RobotScanRun:
        """A robot scan run by its id (only the last one is kept)."""
        run = self._runs.get(run_id)
        if run is None:
            raise NotFoundError(f"no robot scan run {run_id}", "run")
        return run

    def robot_scan_progress(self, run_id: int, since: int = 0) -> dict[str, Any]:
        """:meth:`RobotScanRun.as_json` of run ``run_id`` (404 for another run)."""
        return self.robot_scans(run_id).as_json(since)

    # --- captures --------------------------------------------------------------------
    def capture_profile(
        self, sensor: str, sphere: str | None = None, in_plane: bool = False
    ) -> dict[str, Any]:
        """A stripe from ``sensor`` where the robot is, with its sphere fit.

        The fit (:func:`backend.engine.sphere_fit.sphere_centre_from_profile`) gives the
        circle of the laser plane on the sphere and the centre it implies (sensor frame);
        ``bad`` says the scan should be retaken (no fit, few points or a poor fit). With
        ``in_plane`` (the hand-eye's live scans, whose default solve uses each scan for
        what it fixes) a stripe near the sphere's equator is not bad: ``use`` is
        ``"in-plane centre"`` (``fit.centre_mm`` the circle's centre, the sphere's being
        on the line through it along ``fit.plane_normal``) and ``advice`` says to retake
        it towards the cap if one can. ``use`` is ``"centre"`` for a whole centre,
        ``null`` for a bad scan (``advice``: retake it).
        """
        with self._lock:
            config = self.station.sensor(sensor)
            radius = self._sphere(sphere).radius_mm
            profile = self.driver.capture_profile(sensor)
            T_base_flange = self.driver.read_flange_pose()
            joints = self._reported_joints()
        answer: dict[str, Any] = {
            "sensor": sensor,
            "T_base_flange": as_nested_list(T_base_flange),
            "joints_deg": joints,
            "profile_mm": profile_json(profile),
            "n_points": int(np.sum(np.all(np.isfinite(profile), axis=1))),
            "fit": None,
            "problem": None,
            "bad": True,
            "use": None,
            "advice": None,
        }
        try:
            fit = sphere_centre_from_profile(
                profile,
                radius,
                laser_plane=config.laser_plane.as_tuple(),
                in_plane_near_equator=in_plane,
            )
        except InputError as exc:
            answer["problem"] = exc.message
            answer["advice"] = f"{exc.message}: retake it"
            return answer
        answer["fit"] = {
            "centre_mm": _vector(fit.centre_mm),
            "circle_centre_mm": _vector(fit.circle_centre_mm),
            "circle_radius_mm": float(fit.circle_radius_mm),
            "plane_normal": _vector(fit.plane_normal),
            "fit_rms_mm": float(fit.fit_rms_mm),
            "n_points_used": int(fit.n_points_used),
            "offset_determined": bool(fit.offset_determined),
        }
        if fit.n_points_used < MIN_STRIPE_POINTS:
            answer["problem"] = f"only {fit.n_points_used} points on the circle"
        elif fit.fit_rms_mm > BAD_FIT_RMS_MM:
            answer["problem"] = f"the stripe fits its circle to {fit.fit_rms_mm:.3f} mm RMS"
        answer["bad"] = answer["problem"] is not None
        if answer["bad"]:
            answer["advice"] = f"{answer['problem']}: retake it"
        elif not fit.offset_determined:
            answer["use"] = "in-plane centre"
            answer["advice"] = (
                "retake it towards the sphere's cap if you can: the stripe is near the "
                f"sphere's equator (plane {fit.offset_mm:.3f} mm from the centre), so it fixes "
                "the centre only within its laser plane, and is used so"
            )
        else:
            answer["use"] = "centre"
        return answer

    def capture_image(self, sensor: str) -> dict[str, Any]:
        """An image from ``sensor``'s camera with the target's holes found in it.

        The flexible sensor sees the target's front face, a stationary one its back face;
        the holes' centres (raw image, px) and the reprojection RMS of the face's pose
        from them are answered, or ``problem`` when they cannot be found.
        """
        with self._lock:
            config = self.station.sensor(sensor)
            image = self.driver.capture_image(sensor)
            T_base_flange = self.driver.read_flange_pose()
            joints = self._reported_joints()
        target = self.station.target
        holes = np.asarray(
            target.holes_front_mm if config.kind == "flexible" else target.holes_back_mm
        )
        ok, png = cv2.imencode(".png", image)
        assert ok  # an 8-bit grey array always encodes
        answer: dict[str, Any] = {
            "sensor": sensor,
            "face": "front" if config.kind == "flexible" else "back",
            "T_base_flange": as_nested_list(T_base_flange),
            "joints_deg": joints,
            "width": int(image.shape[1]),
            "height": int(image.shape[0]),
            "image_base64": base64.b64encode(png.tobytes()).decode("ascii"),
            "hole_centres_px": None,
            "reprojection_rms_px": None,
            "problem": None,
        }
        try:
            found = hole_centres_from_image(
                image,
                config.K_array(),
                config.dist_array(),
                holes,
                options=HoleOptions(face_toward_camera=FACE_TOWARD_CAMERA),
            )
            _, rms = target_pose_from_image_points(
                holes, found.centres_px, config.K_array(), config.dist_array()
            )
        except InputError as exc:
            answer["problem"] = exc.message
            return answer
        answer["hole_centres_px"] = [_vector(c) for c in found.centres_px]
        answer["reprojection_rms_px"] = float(rms)
        return answer

    # --- target drafts ---------------------------------------------------------------
    @functools.cached_property
    def _target_drafts(self) -> TargetDrafts:
        return TargetDrafts()

    def capture_target(self, sensor: str) -> dict[str, Any]:
        """Both images of a target capture for stationary ``sensor`` where the robot is
        (the flexible camera's, then ``sensor``'s: :meth:`capture_image`), kept as a
        draft; :meth:`TargetDraft.as_json`."""
        if self.station.sensor(sensor).kind != "stationary":
            raise InputError(f"{sensor} is not a stationary sensor", "sensor")
        with self._lock:
            flex = self.capture_image(self.station.flexible_sensor.name)
            stationary = self.capture_image(sensor)
            return self._target_drafts.add(sensor, flex, stationary).as_json()

    def target_drafts(self, ids: list[int]) -> list[TargetDraft]:
        """The target drafts ``ids`` (404 naming ``drafts[i]`` for one not kept)."""
        with self._lock:
            return self._target_drafts.get(ids)

    # --- plans -----------------------------------------------------------------------
    def _sphere(self, name: str | None) -> Any:
        spheres = self.station.spheres
        if name is None:
            return spheres[0]
        for sphere in spheres:
            if sphere.name == name:
                return sphere
        raise InputError(f"no sphere {name!r} in station {self.station.name!r}", "sphere")

    def scan_plan(self, sphere: str | None = None, extra: int = 0) -> dict[str, Any]:
        """The sphere scans to take: the taught ones, then ``extra`` shifted repeats.

        The taught scans are the paper's (4 translation-only, 6 pose-changing). An extra
        scan repeats taught scan ``k mod n`` shifted by a few mm in the base frame: the
        orientation, hence the kind of motion, stays that of the scan it repeats.
        """
        if not 0 <= extra <= MAX_EXTRA_SCANS:
            raise InputError(f"extra scans must be 0 to {MAX_EXTRA_SCANS}", "extra")
        config = self._sphere(sphere)
        if not config.scan_poses:
            raise InputError(f"sphere {config.name} has no taught scan poses", "sphere")
        scans = []
        for pose in config.scan_poses:
            scans.append((pose.motion, transform_from_xyzabc(pose.pose_xyzabc)))
        taught = len(scans)
        for k in range(extra):
            motion, T = scans[k % taught]
            shifted = T.copy()
            shift = EXTRA_SCAN_SHIFTS_MM[(k // taught) % len(EXTRA_SCAN_SHIFTS_MM)]
            shifted[:3, 3] += np.asarray(shift) * (1 + k // (taught * len(EXTRA_SCAN_SHIFTS_MM)))
            scans.append((motion, shifted))
        return {
            "sphere": config.name,
            "radius_mm": float(config.radius_mm),
            "sensor": self.station.flexible_sensor.name,
            "scans": [
                {
                    "motion": motion,
                    "T_base_flange": as_nested_list(T),
                    "xyzabc": _vector(xyzabc_from_transform(T)),
                    "taught": i < taught,
                }
                for i, (motion, T) in enumerate(scans)
            ],
        }

    def target_plan(self) -> dict[str, Any]:
        """Per stationary sensor, the taught flange pose holding the target in its view."""
        return {
            "flexible": self.station.flexible_sensor.name,
            "sensors": [
                {"sensor": s.name, "T_base_flange": as_nested_list(s.calibration_pose())}
                for s in self.station.stationary_sensors
                if s.calibration_pose_xyzabc is not None
            ],
        }

    # --- the view --------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """Everything the 3D view draws, JSON-safe (see the module docstring)."""
        with self._lock:
            station = self.station
            T_flange = self._T_base_flange
            links = self.link_frames()
            joints = self._joints.copy()
            mode, moves = self.mode, self.moves
        target = station.target
        T_base_work = transform_from_xyzabc(station.panel.design_T_base_work_xyzabc)
        return {
            "station": station.name,
            "mode": mode,
            "moves": moves,
            "robot": {
                "model": station.robot.model,
                "joint_names": [j.name for j in station.robot.joints],
                "joints_deg": _vector(joints),
                "T_base_flange": None if T_flange is None else as_nested_list(T_flange),
                "T_base_links": [as_nested_list(T) for T in links],
            },
            "sensors": [
                {
                    "name": s.name,
                    "kind": s.kind,
                    "K": [list(row) for row in s.K],
                    "dist": list(s.dist),
                    "image_size_wh": list(s.image_size_wh),
                    "laser_plane": {
                        "normal": list(s.laser_plane.normal),
                        "d_mm": s.laser_plane.d_mm,
                    },
                    "standoff_mm": s.standoff_mm,
                    "design_pose": as_nested_list(s.design_pose()),
                }
                for s in station.sensors
            ],
            "spheres": [
                {"name": s.name, "radius_mm": s.radius_mm, "centre_base_mm": list(s.centre_base_mm)}
                for s in station.spheres
            ],
            "target": {
                "holes_front_mm": [list(h) for h in target.holes_front_mm],
                "holes_back_mm": [list(h) for h in target.holes_back_mm],
                "T_front_back": [list(row) for row in target.T_front_back],
                "plate_outline_mm": [list(p) for p in target.plate_outline_mm],
                "thickness_mm": target.thickness_mm,
                "T_flex_front": as_nested_list(
                    transform_from_xyzabc(target.design_T_flex_front_xyzabc)
                ),
            },
            "panel": {
                "name": station.panel.name,
                "size_mm": list(station.panel.size_mm),
                "T_base_work": as_nested_list(T_base_work),
                "points": [
                    {
                        "name": p.name,
                        "sensor": p.sensor,
                        "kind": p.kind,
                        "rps": p.rps,
                        "nominal_work_mm": list(p.nominal_work_mm),
                    }
                    for p in station.points
                ],
            },
        }
