"""One cell per station server, however many API worker processes serve it.

``hvi serve --workers N`` runs N uvicorn worker processes; the cell (the robot, its pose
and move count, the background robot scan runs: :class:`~backend.services.cell.CellService`)
must be one, or the wizard would see a different robot on each connection. With N > 1,
:func:`hosted_cell` starts one more process holding the only :class:`CellService`, behind
a :class:`multiprocessing.managers.BaseManager` server on a Unix socket in a private
folder (mode 0700) with a random authkey, and hands both to the workers through the
environment (``HVI_CELL_ADDRESS``, ``HVI_CELL_AUTHKEY``: :class:`backend.settings.Settings`).
A worker's cell routes then call the cell through a :class:`CellProxy`
(:func:`connect_cell`): each call is one request over the socket, its arguments and answer
pickled (numpy arrays and images come back equal), and an error the cell raises comes
back as the same exception, message and field, so the API answers the same 404/409/422.
A cell process that dies is started again by ``serve`` (:func:`hosted_cell`). The cell is
simulated, by the simulator ``serve`` passes (the services never import it).

Two things stay in the worker: :meth:`CellProxy.ensure_station` imports the cell's
station (fetched over the socket) with the request's own database session, and a cell
process that no longer answers is a :class:`CellUnavailableError` (503 with
``Retry-After``). The cell process leaves when ``serve`` stops it, or by itself once its
parent is gone (checked every second).
"""

from __future__ import annotations

import multiprocessing
import os
import secrets
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.managers import (  # type: ignore[attr-defined]
    BaseManager,
    BaseProxy,
    convert_to_error,
)
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy.orm import Session

from backend.engine.frames import FloatArray
from backend.services.cell import (
    Cell,
    CellService,
    RobotScanRun,
    Simulator,
    TargetDraft,
    ensure_station,
)
from backend.services.errors import ServiceError
from backend.station.config import StationConfig

ADDRESS_ENV = "HVI_CELL_ADDRESS"
AUTHKEY_ENV = "HVI_CELL_AUTHKEY"
#: How often the cell process checks that its parent (``hvi serve``) is still there, s.
PARENT_CHECK_S = 1.0
#: How long a worker waits for the cell's answer to one call, s (the slowest, an image
#: capture, takes about 1 s; calls queue on the cell's lock behind each other). Past it
#: the call is a :class:`CellUnavailableError` (503): the cell may still carry it out.
CELL_CALL_TIMEOUT_S = 60.0


class CellUnavailableError(ServiceError):
    """The cell's process does not answer (it died or is not up yet): 503, retry later."""

    status_code = 503


class HostedCell(CellService):
    """The cell process's :class:`CellService`, its properties also as methods (a
    manager calls methods only)."""

    def get_station(self) -> StationConfig:
        return self.station

    def get_mode(self) -> str:
        return self.mode

    def get_moves(self) -> int:
        return self.moves


_hosted: HostedCell | None = None


def _the_cell() -> HostedCell:
    """The manager's ``cell`` type: every worker's proxy refers to this one object."""
    assert _hosted is not None  # made by _start_host before the server accepts anyone
    return _hosted


def _start_host(parent_pid: int, simulator: Simulator) -> None:
    """In the cell process, before it serves: the cell, and the watch on its parent."""
    global _hosted
    _hosted = HostedCell.simulated(simulator)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_CHECK_S)
        os._exit(0)  # orphaned: serve was killed without stopping us

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


class CellProxy(BaseProxy):
    """The cell of another process, as the routes use a :class:`CellService`.

    Every method and property is one call over the manager's connection (one per thread);
    a broken or refused connection, or no answer within :data:`CELL_CALL_TIMEOUT_S`,
    raises :class:`CellUnavailableError`, any error the cell raised is re-raised as is.
    """

    _exposed_ = (
        "get_station",
        "get_mode",
        "get_moves",
        "use_simulated",
        "use_recording",
        "move",
        "start_robot_scans",
        "robot_scan_progress",
        "capture_profile",
        "capture_image",
        "capture_target",
        "target_drafts",
        "scan_plan",
        "target_plan",
        "state",
    )
    # BaseProxy's own, which typeshed does not name.
    _tls: threading.local
    _id: str
    _connect: Callable[[], None]

    def _call(self, method: str, *args: Any) -> Any:
        # BaseProxy._callmethod, with the transport's failures told apart from the cell's.
        try:
            try:
                connection = self._tls.connection
            except AttributeError:
                self._connect()
                connection = self._tls.connection
            connection.send((self._id, method, args, {}))
            if not connection.poll(CELL_CALL_TIMEOUT_S):
                # A late answer would be read as the next call's: this connection is done.
                self._tls.__dict__.pop("connection", None)
                connection.close()
                raise CellUnavailableError(
                    f"the cell's process did not answer {method} within "
                    f"{CELL_CALL_TIMEOUT_S:g} s, retry later",
                    "cell",
                )
            kind, result = connection.recv()
        except (OSError, EOFError) as exc:
            self._tls.__dict__.pop("connection", None)
            raise CellUnavailableError(
                f"the cell's process does not answer ({type(exc).__name__}), retry later",
                "cell",
            ) from exc
        if kind == "#RETURN":
            return result
        raise convert_to_error(kind, result)

    @property
    def station(self) -> StationConfig:
        station: StationConfig = self._call("get_station")
        return station

    @property
    def mode(self) -> str:
        return str(self._call("get_mode"))

    @property
    def moves(self) -> int:
        return int(self._call("get_moves"))

    def ensure_station(self, session: Session) -> bool:
        """Import the cell's station with this process's ``session`` if the store lacks it."""
        return ensure_station(session, self.station)

    def use_simulated(self, seed: int = 0) -> None:
        self._call("use_simulated", seed)

    def use_recording(self, data: bytes) -> int:
        return int(self._call("use_recording", data))

    def move(self, T_base_flange: FloatArray) -> FloatArray:
        reported: FloatArray = self._call("move", T_base_flange)
        return reported

    def start_robot_scans(self, joints_deg: Any, spheres: list[str]) -> RobotScanRun:
        """The run as it was when started (read its progress with :meth:`robot_scan_progress`)."""
        run: RobotScanRun = self._call("start_robot_scans", joints_deg, spheres)
        return run

    def robot_scan_progress(self, run_id: int, since: int = 0) -> dict[str, Any]:
        progress: dict[str, Any] = self._call("robot_scan_progress", run_id, since)
        return progress

    def capture_profile(
        self, sensor: str, sphere: str | None = None, in_plane: bool = False
    ) -> dict[str, Any]:
        answer: dict[str, Any] = self._call("capture_profile", sensor, sphere, in_plane)
        return answer

    def capture_image(self, sensor: str) -> dict[str, Any]:
        answer: dict[str, Any] = self._call("capture_image", sensor)
        return answer

    def capture_target(self, sensor: str) -> dict[str, Any]:
        answer: dict[str, Any] = self._call("capture_target", sensor)
        return answer

    def target_drafts(self, ids: list[int]) -> list[TargetDraft]:
        drafts: list[TargetDraft] = self._call("target_drafts", ids)
        return drafts

    def scan_plan(self, sphere: str | None = None, extra: int = 0) -> dict[str, Any]:
        plan: dict[str, Any] = self._call("scan_plan", sphere, extra)
        return plan

    def target_plan(self) -> dict[str, Any]:
        plan: dict[str, Any] = self._call("target_plan")
        return plan

    def state(self) -> dict[str, Any]:
        state: dict[str, Any] = self._call("state")
        return state


class CellManager(BaseManager):
    """The manager serving the one cell (``cell()``: a :class:`CellProxy` of it)."""


CellManager.register("cell", _the_cell, proxytype=CellProxy)


@dataclass(frozen=True)
class Host:
    """A running cell process: its pid, socket and authkey."""

    pid: int
    address: str
    authkey: str


@contextmanager
def hosted_cell(simulator: Simulator) -> Iterator[Host]:
    """Run the cell process (a simulated cell by ``simulator``) while the block runs, its
    address and authkey in the environment (for the worker processes started inside the
    block); stop it and remove its socket after.

    The process is forked (the server has started no thread yet), so it is not one of the
    ``spawn``-started uvicorn workers and needs no import of the API. A cell process that
    dies is started again (a fresh simulated cell) at the same address within
    :data:`PARENT_CHECK_S`: each worker's next cell call is 503 (its connection went with the
    old process), the one after reconnects (``routes/cell.py`` drops its proxy on a 503).
    """
    folder = Path(tempfile.mkdtemp(prefix="hvi-cell-"))  # 0700: the socket is ours alone
    address = str(folder / "cell.sock")
    authkey = secrets.token_hex(32)
    before = {name: os.environ.get(name) for name in (ADDRESS_ENV, AUTHKEY_ENV)}
    stopping = threading.Event()
    current: list[CellManager] = []

    def start() -> CellManager:
        Path(address).unlink(missing_ok=True)
        manager = CellManager(address, authkey.encode(), ctx=multiprocessing.get_context("fork"))
        manager.start(_start_host, (os.getpid(), simulator))
        return manager

    def supervise() -> None:
        while not stopping.wait(PARENT_CHECK_S):
            process = getattr(current[-1], "_process", None)
            if process is not None and not process.is_alive() and not stopping.is_set():
                current.append(start())

    supervisor = threading.Thread(target=supervise, name="cell-supervisor", daemon=True)
    try:
        current.append(start())
        process = current[-1]._process  # type: ignore[attr-defined]
        os.environ[ADDRESS_ENV], os.environ[AUTHKEY_ENV] = address, authkey
        supervisor.start()
        yield Host(int(process.pid), address, authkey)
    finally:
        stopping.set()
        if supervisor.is_alive():
            supervisor.join()
        for name, value in before.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        for manager in current:
            if getattr(manager, "_process", None) is not None:
                manager.shutdown()
        shutil.rmtree(folder, ignore_errors=True)


def connect_cell(address: str, authkey: str) -> CellProxy:
    """A proxy of the cell served at ``address`` (:class:`CellUnavailableError` if none)."""
    manager = CellManager(address, authkey.encode())
    try:
        manager.connect()
        proxy: CellProxy = manager.cell()  # type: ignore[attr-defined]
    except (OSError, EOFError) as exc:
        raise CellUnavailableError(
            f"the cell's process does not answer ({type(exc).__name__}), retry later", "cell"
        ) from exc
    return proxy


if TYPE_CHECKING:

    def _a_proxy_is_a_cell(proxy: CellProxy) -> Cell:
        """mypy holds the proxy to the :class:`~backend.services.cell.Cell` protocol the
        routes use, so a method whose signature changes in the cell and not here is a
        type error, not a 500 of a worker."""
        return proxy
