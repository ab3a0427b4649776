"""``hvi serve --workers 2`` for real: both workers drive one cell (``backend.services.cell_host``).

Every fresh connection (uvicorn hands them to either worker) sees the same moved robot and
the same robot scan run; the cell's refusals answer as a one-worker app's do; a dead cell
process is 503 with ``Retry-After``, and the cell process leaves with ``serve``.
"""

from __future__ import annotations

import os
import pickle
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.api.main import create_app
from backend.engine.errors import InputError
from backend.services.cell import CellService
from backend.services.cell_host import CellUnavailableError
from backend.services.errors import ConflictError, InvalidError, NotFoundError
from backend.services.keys import create_key
from backend.settings import Settings
from backend.station.config import load_station
from db.migrate import upgrade
from db.session import make_engine, make_sessionmaker, transaction
from tests.services.test_sessions_robot import plan
from tests.utils.processes import children, cmdline, start_serve, uvicorn_workers
from tests.utils.servers import free_port, wait_healthy

pytestmark = pytest.mark.timeout(300)

STATION = load_station()
SCAN_POSE = {"T_base_flange": {"xyzabc": list(STATION.spheres[0].scan_poses[0].pose_xyzabc)}}
FAR_POSE = {"T_base_flange": {"xyzabc": [20_000.0, 0.0, 0.0, 0.0, 0.0, 0.0]}}


@dataclass
class Served:
    """A running ``hvi serve --workers 2``: its URL, a technician key, its processes."""

    api: str
    tech: dict[str, str]
    process: subprocess.Popen[bytes]
    workers: list[int]
    cell_pid: int


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _unix_sockets(pid: int) -> int:
    """How many Unix sockets ``pid`` holds (a worker's connections to the cell among them)."""
    unix = {line.split()[6] for line in Path("/proc/net/unix").read_text().splitlines()[1:]}
    count = 0
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except FileNotFoundError:
            continue
        count += target.startswith("socket:[") and target[8:-1] in unix
    return count


def _migrated_with_key(path: Path) -> tuple[str, str]:
    url = f"sqlite:///{path}"
    upgrade(url)
    engine = make_engine(url)
    with transaction(make_sessionmaker(engine)) as session:
        key = create_key(session, "technician")[1]
    engine.dispose()
    return url, key


@pytest.fixture
def served(tmp_path: Path) -> Iterator[Served]:
    url, key = _migrated_with_key(tmp_path / "served.db")
    port = free_port()
    process = start_serve(url, port, workers=2)
    api = f"http://127.0.0.1:{port}/api/v1"
    try:

        def both_workers() -> bool:
            assert process.poll() is None, "serve exited"
            return len(uvicorn_workers(process.pid)) == 2

        wait_healthy(api, timeout_s=180, ready=both_workers)
        workers = uvicorn_workers(process.pid)
        # The cell process is forked from serve: its command line is serve's own.
        (cell_pid,) = [c for c in children(process.pid) if cmdline(c) == cmdline(process.pid)]
        yield Served(api, {"X-API-Key": key}, process, workers, cell_pid)
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=30) == 0
        assert not _alive(cell_pid), "the cell process outlived serve"
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)


@pytest.fixture
def one_worker(tmp_path: Path) -> Iterator[tuple[TestClient, dict[str, str]]]:
    """The same API in one process, its own cell: what ``--workers 1`` serves."""
    url, key = _migrated_with_key(tmp_path / "one.db")
    app = create_app(Settings(DATABASE_URL=url))  # type: ignore[call-arg]
    with TestClient(app) as client:
        yield client, {"X-API-Key": key}
    app.state.engine.dispose()


def _fresh(method: str, url: str, **kwargs: Any) -> httpx.Response:
    """One request on a connection of its own (so either worker may take it)."""
    with httpx.Client(timeout=30) as client:
        return client.request(method, url, **kwargs)


def test_the_cell_s_errors_cross_processes_as_they_are() -> None:
    for error in (
        ConflictError("the robot is running", "cell"),
        InvalidError("no such point", "point"),
        NotFoundError("no robot scan run 7", "run"),
        InputError("out of reach", "T_base_flange"),
        CellUnavailableError("gone", "cell"),
    ):
        back = pickle.loads(pickle.dumps(error))
        assert type(back) is type(error)
        assert (back.message, back.field, str(back)) == (error.message, error.field, str(error))
        assert back.as_json() == error.as_json()


def test_every_worker_drives_the_same_cell(served: Served) -> None:
    api, tech = served.api, served.tech
    before = {pid: _unix_sockets(pid) for pid in served.workers}
    connected = _fresh("POST", f"{api}/cell/connect", headers=tech)
    assert connected.status_code == 200, connected.text
    assert connected.json() == {"station": "paper_cell", "mode": "simulated", "imported": True}
    moved = _fresh("POST", f"{api}/cell/move", json=SCAN_POSE, headers=tech)
    assert moved.status_code == 200, moved.text
    assert moved.json()["moves"] == 1
    pose = moved.json()["T_base_flange"]

    answers: list[dict[str, Any]] = []
    lock = threading.Lock()

    def read() -> None:
        body = _fresh("GET", f"{api}/cell/state").json()
        with lock:
            answers.append(body)

    # Concurrent reads on fresh connections until both workers have reached the cell.
    deadline = time.monotonic() + 60
    while True:
        threads = [threading.Thread(target=read) for _ in range(8)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        reached = [pid for pid in served.workers if _unix_sockets(pid) > before[pid]]
        if len(reached) == 2 and len(answers) >= 32:
            break
        assert time.monotonic() < deadline, f"only workers {reached} read the cell"
    assert {body["moves"] for body in answers} == {1}
    for body in answers:
        assert body["robot"]["T_base_flange"] == pose
    assert len({str(body["robot"]["joints_deg"]) for body in answers}) == 1

    # A robot scan run started on one connection is read on any other, to its end.
    scans = plan()
    body = {"joints_deg": scans.joints_deg[:12].tolist(), "spheres": scans.spheres[:12]}
    started = _fresh("POST", f"{api}/cell/robot-scans", json=body, headers=tech)
    assert started.status_code == 202, started.text
    run = started.json()["run"]
    done = 0
    deadline = time.monotonic() + 60
    while True:
        progress = _fresh("GET", f"{api}/cell/robot-scans/{run}", headers=tech)
        assert progress.status_code == 200, progress.text
        assert progress.json()["done"] >= done
        done = progress.json()["done"]
        if progress.json()["finished"]:
            break
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert progress.json()["error"] is None and len(progress.json()["scans"]) == 12
    for _ in range(8):
        assert _fresh("GET", f"{api}/cell/state").json()["moves"] == 13


def _normalised(answer: httpx.Response) -> tuple[int, dict[str, Any]]:
    """Status and body, a run's scan count (how far it got) left out."""
    body = answer.json()
    if isinstance(body.get("error"), str):
        body["error"] = re.sub(r"\(\d+ of", "(k of", body["error"])
    return answer.status_code, body


def test_the_cell_answers_as_a_one_worker_app_does(
    served: Served, one_worker: tuple[TestClient, dict[str, str]]
) -> None:
    client, one_tech = one_worker
    scans = plan()
    run_body = {
        "joints_deg": np.tile(scans.joints_deg, (5, 1))[:200].tolist(),
        "spheres": (scans.spheres * 5)[:200],
    }
    bad_run = {"joints_deg": scans.joints_deg[:2].tolist(), "spheres": ["sphere1", "sphere9"]}
    target = STATION.stationary_sensors[0]
    assert target.calibration_pose_xyzabc is not None
    at_target = {"T_base_flange": {"xyzabc": list(target.calibration_pose_xyzabc)}}
    calls: list[tuple[str, str, dict[str, Any]]] = [
        ("POST", "/cell/connect", {}),
        ("POST", "/cell/move", {"json": FAR_POSE}),
        ("GET", "/cell/scan-plan?sphere=nope", {}),
        ("POST", "/cell/capture/profile", {"json": {"sensor": "nope"}}),
        ("GET", "/cell/robot-scans/7", {}),
        ("POST", "/cell/robot-scans", {"json": bad_run}),
        ("POST", "/cell/move", {"json": SCAN_POSE}),
        ("POST", "/cell/capture/profile", {"json": {"sensor": "flex"}}),
        ("POST", "/cell/move", {"json": at_target}),
        ("POST", "/cell/capture/image", {"json": {"sensor": target.name}}),
        ("POST", "/cell/target-drafts", {"json": {"sensor": target.name}}),
        ("POST", "/cell/target-drafts/preview", {"json": {"calibration_id": 999, "drafts": [1]}}),
        ("POST", "/cell/target-drafts/preview", {"json": {"calibration_id": 999, "drafts": [2]}}),
        ("GET", "/cell/scan-plan?extra=3", {}),
        ("POST", "/cell/robot-scans", {"json": run_body}),
        ("POST", "/cell/move", {"json": SCAN_POSE}),
        ("POST", "/cell/robot-scans", {"json": run_body}),
        ("POST", "/cell/simulated", {"json": {"seed": 1}}),
    ]
    statuses = []
    for method, path, kwargs in calls:
        many = _fresh(method, served.api + path, headers=served.tech, **kwargs)
        one = client.request(method, "/api/v1" + path, headers=one_tech, **kwargs)
        assert _normalised(many) == _normalised(one), (path, many.text[:300], one.text[:300])
        statuses.append(many.status_code)
    assert statuses == [
        *(200, 422, 422, 422, 404, 422, 200, 200, 200, 200, 201, 404, 404),
        *(200, 202, 409, 409, 409),
    ]
    # The run's scans (stripes and sphere fits) come back as the one-worker cell took them.
    runs = []
    for get in (
        lambda: _fresh("GET", f"{served.api}/cell/robot-scans/1", headers=served.tech),
        lambda: client.get("/api/v1/cell/robot-scans/1", headers=one_tech),
    ):
        deadline = time.monotonic() + 120
        while not (progress := get().json())["finished"]:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        runs.append({**progress, "elapsed_s": None})
    assert runs[0] == runs[1] and runs[0]["done"] == 200 and runs[0]["error"] is None


def test_a_dead_cell_process_answers_503_then_serve_starts_a_new_one(served: Served) -> None:
    api, tech = served.api, served.tech
    assert _fresh("POST", f"{api}/cell/move", headers=tech, json=SCAN_POSE).status_code == 200
    for _ in range(6):
        assert _fresh("GET", f"{api}/cell/state").json()["moves"] == 1
    os.kill(served.cell_pid, signal.SIGKILL)
    deadline = time.monotonic() + 10
    while _alive(served.cell_pid):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    # Each worker's next cell call finds its connection gone: 503, retry later (and the
    # rest of the API goes on); then the cell process serve started again answers, a
    # fresh cell, on every worker.
    unavailable, answered_in_a_row = 0, 0
    deadline = time.monotonic() + 120
    while answered_in_a_row < 8:
        assert time.monotonic() < deadline, "no new cell process answered"
        answer = _fresh("GET", f"{api}/cell/state")
        if answer.status_code == 503:
            unavailable += 1
            answered_in_a_row = 0
            assert answer.headers["Retry-After"].isdigit()
            assert answer.json()["field"] == "cell"
            assert "retry later" in answer.json()["error"]
            assert _fresh("GET", f"{api}/health").status_code == 200
            time.sleep(0.1)
        else:
            assert answer.status_code == 200, answer.text
            assert answer.json()["moves"] == 0  # the new cell's
            answered_in_a_row += 1
    assert unavailable >= 1
    new_cells = [c for c in children(served.process.pid) if c != served.cell_pid]
    assert any(cmdline(c) == cmdline(served.process.pid) for c in new_cells)
    assert _fresh("POST", f"{api}/cell/move", headers=tech, json=SCAN_POSE).status_code == 200


def test_a_local_cell_is_the_app_s_own_without_a_cell_process(
    one_worker: tuple[TestClient, dict[str, str]],
) -> None:
    client, tech = one_worker
    assert client.post("/api/v1/cell/move", json=SCAN_POSE, headers=tech).status_code == 200
    cell = client.app.state.cell  # type: ignore[attr-defined]
    assert type(cell) is CellService and cell.moves == 1


def test_a_cell_call_past_its_timeout_is_unavailable_and_the_next_call_is_answered(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from backend.services import cell_host

    script = (
        "import sys, time\n"
        f"sys.path.insert(0, {str(Path.cwd())!r})\n"
        "from backend.services.cell_host import hosted_cell\n"
        "from backend.sim.driver import SimDriver\n"
        "with hosted_cell(SimDriver) as host:\n"
        "    print(host.address, host.authkey, flush=True)\n"
        "    time.sleep(120)\n"
    )
    host = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert host.stdout is not None
        address, authkey = host.stdout.readline().split()
        cell = cell_host.connect_cell(address, authkey)
        assert cell.mode == "simulated"
        monkeypatch.setattr(cell_host, "CELL_CALL_TIMEOUT_S", 0.001)  # an image takes ~1 s
        with pytest.raises(CellUnavailableError, match="did not answer capture_image within"):
            cell.capture_image("S01")
        monkeypatch.setattr(cell_host, "CELL_CALL_TIMEOUT_S", 60.0)
        # A new connection: the late image is not taken for this call's answer.
        assert cell.state()["mode"] == "simulated"
        assert cell.moves == 0
    finally:
        host.send_signal(signal.SIGINT)  # hosted_cell's exit stops the cell, removes the socket
        try:
            host.wait(timeout=10)
        except subprocess.TimeoutExpired:
            host.kill()
            host.wait()
