"""``/api/v1/cell``: the cell's state, moves, captures and plans, on the simulated cell and
on a replayed recording of it, with every role and the bad inputs named by their field."""

from __future__ import annotations

import io
import time
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.engine.frames import as_nested_list, invert, transform_points
from backend.engine.kinematics import chain_from_config
from backend.services.cell import MAX_TARGET_DRAFTS, CellService, RobotScanRun, TargetDrafts
from backend.services.errors import ConflictError, NotFoundError
from backend.sim.cell import SimParams
from backend.sim.driver import SimDriver
from backend.station.captures import capture_robot_scans, capture_sphere_scans
from backend.station.config import StationConfig, load_station
from backend.station.file_driver import FileRecorder
from db.session import transaction
from tests.api.conftest import auth, factory_of
from tests.services.test_sessions_robot import plan
from tests.utils.seed import put_in_force

#: A quarter of the cameras' resolution: the same optics, fast renders.
STATION = load_station().with_image_scale(0.25)
PARAMS = SimParams(image_supersample=2)


@pytest.fixture
def cell(client: TestClient) -> CellService:
    service = CellService(SimDriver(STATION, 3, PARAMS), "simulated", SimDriver)
    app = client.app
    app.state.cell = service  # type: ignore[attr-defined]
    return service


def _sim(cell: CellService) -> SimDriver:
    assert isinstance(cell.driver, SimDriver)
    return cell.driver


def _to_first_target(client: TestClient, tech: dict[str, str]) -> None:
    """The robot moved to hold the target over the first stationary sensor (S01)."""
    target = client.get("/api/v1/cell/target-plan", headers=tech).json()["sensors"][0]
    client.post("/api/v1/cell/move", json={"T_base_flange": target["T_base_flange"]}, headers=tech)


def test_state_is_readable_without_a_key_but_not_with_a_wrong_one(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    state = client.get("/api/v1/cell/state")
    assert state.status_code == 200
    body = state.json()
    assert body["station"] == "paper_cell" and body["mode"] == "simulated"
    assert [s["name"] for s in body["sensors"]][:2] == ["flex", "S01"]
    assert len(body["sensors"]) == 11 and len(body["panel"]["points"]) == 58
    links = np.asarray(body["robot"]["T_base_links"])
    assert links.shape == (7, 4, 4)
    # The flange drawn at the end of the chain is the pose the controller reports.
    assert np.allclose(links[-1], body["robot"]["T_base_flange"], atol=1e-6)
    assert np.allclose(body["robot"]["joints_deg"], STATION.robot.home_deg)
    for role in ("quality", "plc", "technician"):
        assert client.get("/api/v1/cell/state", headers=auth(keys[role])).status_code == 200
    assert client.get("/api/v1/cell/state", headers=auth("nonsense")).status_code == 401


def test_the_cell_is_drawn_by_the_simulator_the_app_factory_chose(
    client: TestClient, keys: dict[str, str]
) -> None:
    app = client.app
    assert app.state.simulator is SimDriver  # type: ignore[attr-defined]
    made: list[int] = []

    def simulator(station: StationConfig, seed: int) -> SimDriver:
        made.append(seed)
        return SimDriver(STATION, seed, PARAMS)

    app.state.simulator = simulator  # type: ignore[attr-defined]
    app.state.cell = None  # type: ignore[attr-defined]
    assert client.get("/api/v1/cell/state").json()["mode"] == "simulated"
    tech = auth(keys["technician"])
    assert client.post("/api/v1/cell/simulated", json={"seed": 4}, headers=tech).status_code == 200
    assert made == [0, 4]


def test_a_cell_without_a_simulator_cannot_switch_to_one() -> None:
    cell = CellService(SimDriver(STATION, 3, PARAMS))
    with pytest.raises(ConflictError, match="no simulator"):
        cell.use_simulated(1)
    assert cell.mode == "simulated" and cell.station is STATION


def test_writes_need_a_technician(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    pose = {"T_base_flange": {"xyzabc": list(STATION.spheres[0].scan_poses[0].pose_xyzabc)}}
    assert client.post("/api/v1/cell/move", json=pose).status_code == 401
    for role in ("quality", "plc"):
        answer = client.post("/api/v1/cell/move", json=pose, headers=auth(keys[role]))
        assert answer.status_code == 403
    for path in ("/api/v1/cell/scan-plan", "/api/v1/cell/target-plan"):
        assert client.get(path, headers=auth(keys["quality"])).status_code == 403
    answer = client.post("/api/v1/cell/capture/profile", json={"sensor": "flex"})
    assert answer.status_code == 401
    assert cell.moves == 0


def test_move_reports_the_commanded_pose_and_refuses_bad_ones(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    tech = auth(keys["technician"])
    plan = client.get("/api/v1/cell/scan-plan", headers=tech).json()
    T = np.asarray(plan["scans"][4]["T_base_flange"])
    moved = client.post("/api/v1/cell/move", json={"T_base_flange": T.tolist()}, headers=tech)
    assert moved.status_code == 200, moved.text
    # The controller reports the nominal model's pose of the joints it chose: the command.
    assert np.allclose(moved.json()["T_base_flange"], T, atol=1e-6)
    assert moved.json()["moves"] == 1
    state = client.get("/api/v1/cell/state").json()
    assert np.allclose(state["robot"]["T_base_links"][-1], T, atol=1e-6)

    for x, field in ((5000.0, "T_base_flange"), (1.3e154, "T_base_flange.xyzabc[0]")):
        far = {"T_base_flange": {"xyzabc": [x, 0.0, 0.0, 0.0, 0.0, 0.0]}}
        answer = client.post("/api/v1/cell/move", json=far, headers=tech)
        assert answer.status_code == 422 and answer.json()["field"] == field
    skew = T.copy()
    skew[0, 0] = 2.0
    answer = client.post("/api/v1/cell/move", json={"T_base_flange": skew.tolist()}, headers=tech)
    assert answer.status_code == 422 and answer.json()["field"] == "T_base_flange"
    nan = '{"T_base_flange": {"xyzabc": [NaN, 0, 0, 0, 0, 0]}}'
    answer = client.post(
        "/api/v1/cell/move",
        content=nan,
        headers={**tech, "Content-Type": "application/json"},
    )
    assert answer.status_code == 422
    assert cell.moves == 1


def test_scan_plan_is_the_papers_ten_and_more_on_request(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    tech = auth(keys["technician"])
    plan = client.get("/api/v1/cell/scan-plan", headers=tech).json()
    motions = [s["motion"] for s in plan["scans"]]
    assert motions == ["translation"] * 4 + ["rotation"] * 6
    assert plan["sphere"] == "sphere1" and plan["radius_mm"] == 25.0 and plan["sensor"] == "flex"
    more = client.get("/api/v1/cell/scan-plan?extra=12", headers=tech).json()["scans"]
    assert len(more) == 22 and [s["motion"] for s in more[10:]] == motions + motions[:2]
    first, repeat = np.asarray(more[0]["T_base_flange"]), np.asarray(more[10]["T_base_flange"])
    # A repeat keeps the orientation (its kind of motion) and shifts the position.
    assert np.allclose(first[:3, :3], repeat[:3, :3])
    assert np.linalg.norm(first[:3, 3] - repeat[:3, 3]) == pytest.approx(4.0)
    assert not more[10]["taught"] and more[9]["taught"]
    answer = client.get("/api/v1/cell/scan-plan?extra=41", headers=tech)
    assert answer.status_code == 422 and answer.json()["field"] == "extra"
    answer = client.get("/api/v1/cell/scan-plan?sphere=nope", headers=tech)
    assert answer.status_code == 422 and answer.json()["field"] == "sphere"
    target = client.get("/api/v1/cell/target-plan", headers=tech).json()
    assert [s["sensor"] for s in target["sensors"]] == [f"S{i:02d}" for i in range(1, 11)]


def test_profile_capture_fits_the_true_sphere(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    tech = auth(keys["technician"])
    plan = client.get("/api/v1/cell/scan-plan", headers=tech).json()
    client.post(
        "/api/v1/cell/move",
        json={"T_base_flange": plan["scans"][0]["T_base_flange"]},
        headers=tech,
    )
    answer = client.post("/api/v1/cell/capture/profile", json={"sensor": "flex"}, headers=tech)
    assert answer.status_code == 200, answer.text
    body = answer.json()
    sim = _sim(cell).cell
    T_base_sensor = sim.robot.true_flange_pose() @ sim.truth.T_flange_flex
    truth = transform_points(invert(T_base_sensor), sim.truth.sphere_centres_base_mm["sphere1"])
    assert body["bad"] is False and body["problem"] is None
    assert np.linalg.norm(np.asarray(body["fit"]["centre_mm"]) - truth) < 0.05
    assert body["fit"]["fit_rms_mm"] < 0.03
    assert len(body["profile_mm"]) == PARAMS.profile_points
    assert body["n_points"] == sum(p is not None for p in body["profile_mm"])

    # Looking at the target's pose instead: no sphere in view, the scan is flagged bad.
    _to_first_target(client, tech)
    body = client.post("/api/v1/cell/capture/profile", json={"sensor": "flex"}, headers=tech).json()
    assert body["bad"] is True and body["fit"] is None and body["problem"]
    answer = client.post("/api/v1/cell/capture/profile", json={"sensor": "S99"}, headers=tech)
    assert answer.status_code == 422 and answer.json()["field"] == "sensor"
    answer = client.post(
        "/api/v1/cell/capture/profile", json={"sensor": "flex", "sphere": "x"}, headers=tech
    )
    assert answer.status_code == 422 and answer.json()["field"] == "sphere"


def test_image_capture_finds_the_holes_of_each_face(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    tech = auth(keys["technician"])
    _to_first_target(client, tech)
    for sensor, face in (("flex", "front"), ("S01", "back")):
        body = client.post(
            "/api/v1/cell/capture/image", json={"sensor": sensor}, headers=tech
        ).json()
        assert body["face"] == face and body["problem"] is None
        config = STATION.sensor(sensor)
        assert (body["width"], body["height"]) == config.image_size_wh
        assert len(body["hole_centres_px"]) == STATION.target.rows * STATION.target.cols
        assert body["reprojection_rms_px"] < 0.3
        assert body["image_base64"]


def test_connect_imports_the_station_once(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    tech = auth(keys["technician"])
    assert client.post("/api/v1/cell/connect", headers=auth(keys["quality"])).status_code == 403
    first = client.post("/api/v1/cell/connect", headers=tech)
    assert first.status_code == 200 and first.json() == {
        "station": "paper_cell",
        "mode": "simulated",
        "imported": True,
    }
    assert client.post("/api/v1/cell/connect", headers=tech).json()["imported"] is False
    stored = client.get("/api/v1/stations/paper_cell", headers=tech).json()
    assert len(stored["sensors"]) == 11


def _zip(folder: Path) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for path in sorted(folder.rglob("*")):
            archive.write(path, Path("usb") / path.relative_to(folder))
    return buffer.getvalue()


def test_offline_mode_replays_a_recording(
    client: TestClient, cell: CellService, keys: dict[str, str], tmp_path: Path
) -> None:
    tech = auth(keys["technician"])
    recorder = FileRecorder(SimDriver(STATION, seed=3, params=PARAMS), tmp_path)
    recorded = capture_sphere_scans(recorder)
    zipped = {**tech, "Content-Type": "application/zip"}
    answer = client.post("/api/v1/cell/offline", content=_zip(tmp_path), headers=zipped)
    assert answer.status_code == 200, answer.text
    assert answer.json() == {"station": "paper_cell", "mode": "offline", "steps": 10}
    assert client.get("/api/v1/cell/state").json()["mode"] == "offline"
    plan = client.get("/api/v1/cell/scan-plan", headers=tech).json()["scans"]
    for scan, original in zip(plan, recorded, strict=True):
        moved = client.post(
            "/api/v1/cell/move", json={"T_base_flange": scan["T_base_flange"]}, headers=tech
        )
        assert moved.status_code == 200, moved.text
        body = client.post(
            "/api/v1/cell/capture/profile", json={"sensor": "flex"}, headers=tech
        ).json()
        replayed = np.array([np.nan * np.ones(3) if p is None else p for p in body["profile_mm"]])
        assert np.allclose(replayed, original.profile_mm, atol=1e-6, equal_nan=True)
    pose = {"T_base_flange": as_nested_list(np.eye(4))}
    answer = client.post("/api/v1/cell/move", json=pose, headers=tech)
    assert answer.status_code == 422 and answer.json()["field"] == "T_base_flange"
    answer = client.post("/api/v1/cell/offline", content=b"not a zip", headers=zipped)
    assert answer.status_code == 422 and answer.json()["field"] == "body"
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("../steps/001/pose.txt", "0 0 0 0 0 0")
    answer = client.post("/api/v1/cell/offline", content=buffer.getvalue(), headers=zipped)
    assert answer.status_code == 422 and "unsafe" in answer.json()["error"]
    assert client.get("/api/v1/cell/state").json()["mode"] == "offline"
    back = client.post("/api/v1/cell/simulated", json={"seed": 1}, headers=tech)
    assert back.status_code == 200 and back.json()["mode"] == "simulated"
    answer = client.post("/api/v1/cell/simulated", json={"seed": -1}, headers=tech)
    assert answer.status_code == 422 and answer.json()["field"] == "seed"


def _wait(client: TestClient, run: int, tech: dict[str, str]) -> dict[str, Any]:
    for _ in range(600):
        answer: dict[str, Any] = client.get(f"/api/v1/cell/robot-scans/{run}", headers=tech).json()
        if answer["finished"]:
            return answer
        time.sleep(0.05)
    raise AssertionError("the robot scan run did not finish")


def test_robot_scan_run_takes_the_plan_with_progress(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    tech = auth(keys["technician"])
    full = plan()
    subset = replace(full, joints_deg=full.joints_deg[:4], spheres=full.spheres[:4])
    body = {"joints_deg": subset.joints_deg.tolist(), "spheres": subset.spheres}
    started = client.post("/api/v1/cell/robot-scans", json=body, headers=tech)
    assert started.status_code == 202, started.text
    assert started.json()["total"] == 4
    answer = _wait(client, started.json()["run"], tech)
    assert (answer["done"], answer["bad"], answer["error"]) == (4, 0, None)
    assert [s["index"] for s in answer["scans"]] == [0, 1, 2, 3]
    assert cell.moves == 4
    # The joints the controller reports are those commanded; the stripe is fitted to the
    # sphere named, and the reported flange pose is the nominal model of the joints.
    nominal = chain_from_config(STATION.robot)
    for scan, q, sphere in zip(answer["scans"], subset.joints_deg, subset.spheres, strict=True):
        assert scan["sphere"] == sphere and not scan["bad"]
        assert np.allclose(scan["joints_deg"], q)
        assert np.allclose(scan["T_base_flange"], nominal.flange_pose(q), atol=1e-6)
        assert scan["fit"]["fit_rms_mm"] < 0.05
    # The same centres as the engine's capture procedure on an identical cell.
    same = capture_robot_scans(SimDriver(STATION, 3, PARAMS), subset)
    for scan, reference in zip(answer["scans"], same, strict=True):
        assert np.allclose(scan["fit"]["centre_mm"], reference.centre_sensor_mm, atol=1e-9)
    later = client.get(f"/api/v1/cell/robot-scans/{answer['run']}?since=3", headers=tech).json()
    assert [s["index"] for s in later["scans"]] == [3] and later["since"] == 3
    image = client.post("/api/v1/cell/capture/image", json={"sensor": "flex"}, headers=tech)
    assert np.allclose(image.json()["joints_deg"], subset.joints_deg[-1])


def test_robot_scan_run_refusals(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    tech = auth(keys["technician"])
    q = plan().joints_deg[:2].tolist()
    url = "/api/v1/cell/robot-scans"
    cases: list[tuple[dict[str, Any], str]] = [
        ({"joints_deg": q, "spheres": ["sphere1"]}, "spheres"),
        ({"joints_deg": q, "spheres": ["sphere1", "sphere9"]}, "spheres[1]"),
        ({"joints_deg": [[0, 0, 500, 0, 0, 0]], "spheres": ["sphere1"]}, "joints_deg[0]"),
        ({"joints_deg": [[0, 0, 0, 0, 0]], "spheres": ["sphere1"]}, "joints_deg[0][5]"),
        ({"joints_deg": [], "spheres": []}, "joints_deg"),
        ({"spheres": ["sphere1"]}, "joints_deg"),
    ]
    for body, field in cases:
        response = client.post(url, json=body, headers=tech)
        assert (response.status_code, response.json()["field"]) == (422, field), body
    response = client.post(
        url,
        content=b'{"joints_deg": [[0, 0, NaN, 0, 0, 0]], "spheres": ["sphere1"]}',
        headers={**tech, "Content-Type": "application/json"},
    )
    assert (response.status_code, response.json()["field"]) == (422, "joints_deg[0][2]")
    body = {"joints_deg": q, "spheres": ["sphere1", "sphere2"]}
    for role in ("quality", "plc"):
        assert client.post(url, json=body, headers=auth(keys[role])).status_code == 403
        assert client.get(f"{url}/1", headers=auth(keys[role])).status_code == 403
    assert client.post(url, json=body).status_code == 401
    assert client.get(f"{url}/1").status_code == 401
    response = client.get(f"{url}/7", headers=tech)
    assert (response.status_code, response.json()["field"]) == (404, "run")
    # While a run goes on the robot takes no other move, and no second run.
    cell._running = RobotScanRun(41, np.asarray(q), ["sphere1", "sphere2"])
    pose = {"T_base_flange": as_nested_list(cell.driver.read_flange_pose())}
    for path, payload in [("/api/v1/cell/move", pose), (url, body)]:
        response = client.post(path, json=payload, headers=tech)
        assert (response.status_code, response.json()["field"]) == (409, "cell"), path
    assert "run 41" in response.json()["error"]
    cell._running = None
    assert client.post("/api/v1/cell/move", json=pose, headers=tech).status_code == 200


def test_robot_scan_run_replays_a_recording(
    client: TestClient, cell: CellService, keys: dict[str, str], tmp_path: Path
) -> None:
    tech = auth(keys["technician"])
    full = plan()
    subset = replace(full, joints_deg=full.joints_deg[:3], spheres=full.spheres[:3])
    recorded = capture_robot_scans(FileRecorder(SimDriver(STATION, 3, PARAMS), tmp_path), subset)
    zipped = {**tech, "Content-Type": "application/zip"}
    answer = client.post("/api/v1/cell/offline", content=_zip(tmp_path), headers=zipped)
    assert answer.status_code == 200, answer.text
    body = {"joints_deg": subset.joints_deg.tolist(), "spheres": subset.spheres}
    started = client.post("/api/v1/cell/robot-scans", json=body, headers=tech)
    assert started.status_code == 202, started.text
    replayed = _wait(client, started.json()["run"], tech)
    assert replayed["error"] is None and replayed["done"] == 3
    for scan, original in zip(replayed["scans"], recorded, strict=True):
        assert np.allclose(scan["joints_deg"], original.joints_deg, atol=1e-6)
        assert np.allclose(scan["fit"]["centre_mm"], original.centre_sensor_mm, atol=1e-5)
    # Joints the recording never reached: the run stops, naming the field.
    body = {"joints_deg": (subset.joints_deg[:1] + 1.0).tolist(), "spheres": subset.spheres[:1]}
    started = client.post("/api/v1/cell/robot-scans", json=body, headers=tech)
    stopped = _wait(client, started.json()["run"], tech)
    assert stopped["done"] == 0 and stopped["error"]["field"] == "joints_deg"
    assert "no recorded step" in stopped["error"]["error"]


def _hand_eye(client: TestClient, tech: dict[str, str]) -> int:
    """The station imported and a hand-eye of the flexible sensor in force (its design
    pose); its id."""
    assert client.post("/api/v1/cell/connect", headers=tech).status_code == 200
    with transaction(factory_of(client)) as session:
        design = STATION.flexible_sensor.design_pose()
        return put_in_force(session, STATION.name, "flex", design, who="t", reason="test")


def test_target_drafts_preview_and_record_from_what_the_cell_holds(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    tech = auth(keys["technician"])
    hand_eye = _hand_eye(client, tech)
    _to_first_target(client, tech)
    made = client.post("/api/v1/cell/target-drafts", json={"sensor": "S01"}, headers=tech)
    assert made.status_code == 201, made.text
    draft = made.json()
    assert draft["sensor"] == "S01" and draft["flex"]["face"] == "front"
    assert draft["stationary"]["face"] == "back" and draft["flex"]["image_base64"]
    assert draft["T_base_flange"] == draft["stationary"]["T_base_flange"]

    answer = client.post(
        "/api/v1/cell/target-drafts/preview",
        json={"calibration_id": hand_eye, "drafts": [draft["draft"]]},
        headers=tech,
    )
    assert answer.status_code == 200, answer.text
    (preview,) = answer.json()
    assert preview["draft"] == draft["draft"] and preview["sensor"] == "S01"
    # The contract's stateless solve of the same hole centres, poses and cameras.
    config = {s.name: s for s in STATION.sensors}
    body = {
        "T_base_flange": draft["T_base_flange"],
        "T_flange_flex": STATION.flexible_sensor.design_pose().tolist(),
        "target": {
            "holes_front_mm": [list(h) for h in STATION.target.holes_front_mm],
            "holes_back_mm": [list(h) for h in STATION.target.holes_back_mm],
            "T_front_back": [list(r) for r in STATION.target.T_front_back],
        },
        **{
            view: {
                "K": [list(r) for r in config[name].K],
                "dist": list(config[name].dist),
                "hole_centres_px": draft[view]["hole_centres_px"],
            }
            for view, name in (("flex", "flex"), ("stationary", "S01"))
        },
    }
    stateless = client.post("/api/v1/solve/stationary", json=body, headers=tech).json()
    # (The store's station is the cell's through JSON: equal to the last digits.)
    assert np.allclose(preview["T_base_sensor"], stateless["T_base_sensor"], rtol=0, atol=1e-9)
    for view, rms in stateless["reprojection_rms_px"].items():
        assert preview["reprojection_rms_px"][view] == pytest.approx(rms, abs=1e-9)
    assert preview["T_base_flange"] == draft["T_base_flange"]

    # The session takes the draft with its images: solved as the preview, within the
    # hole finder's second pass on the same images.
    run = client.post(
        "/api/v1/stations/paper_cell/calibration-sessions",
        json={"kind": "stationary"},
        headers=tech,
    ).json()
    recorded = client.post(
        "/api/v1/cell/target-drafts/record",
        json={"session_id": run["id"], "drafts": [draft["draft"]]},
        headers=tech,
    )
    assert recorded.status_code == 201, recorded.text
    assert len(recorded.json()["input_ids"]) == 1
    solved = client.post(f"/api/v1/calibration-sessions/{run['id']}/solve", headers=tech).json()
    stored = np.asarray(solved[0]["T"])
    assert np.allclose(stored, preview["T_base_sensor"], atol=1e-6)
    inputs = client.get(f"/api/v1/calibration-sessions/{run['id']}", headers=tech).json()
    assert (
        inputs["inputs"][0]["body"]["stationary"]["image_base64"]
        == (draft["stationary"]["image_base64"])
    )
    # The cell knows the geometry: each camera sees its face from the face's +z side.
    for view in ("flex", "stationary"):
        assert inputs["inputs"][0]["body"][view]["face_toward_camera"] is True
        assert solved[0]["inputs"][view]["face_toward_camera"] is True


@pytest.mark.parametrize(
    ("path", "body", "status", "field"),
    [
        ("preview", {"drafts": [99]}, 404, "drafts[0]"),
        ("preview", {"drafts": [1, 99]}, 404, "drafts[1]"),
        ("preview", {"drafts": []}, 422, "drafts"),
        ("preview", {"drafts": ["one"]}, 422, "drafts[0]"),
        ("preview", {"drafts": [1], "calibration_id": 999}, 404, "calibration_id"),
        ("record", {"drafts": [99], "session_id": 1}, 404, "drafts[0]"),
    ],
)
def test_a_bad_or_expired_draft_is_refused_naming_its_field(
    client: TestClient,
    cell: CellService,
    keys: dict[str, str],
    path: str,
    body: dict[str, Any],
    status: int,
    field: str,
) -> None:
    tech = auth(keys["technician"])
    hand_eye = _hand_eye(client, tech)
    _to_first_target(client, tech)
    assert (
        client.post("/api/v1/cell/target-drafts", json={"sensor": "S01"}, headers=tech).json()[
            "draft"
        ]
        == 1
    )
    full = {"calibration_id": hand_eye, "session_id": 1, **body}
    if path == "preview":
        full.pop("session_id")
    else:
        full.pop("calibration_id")
    answer = client.post(f"/api/v1/cell/target-drafts/{path}", json=full, headers=tech)
    assert answer.status_code == status, answer.text
    assert answer.json()["field"] == field
    assert (
        client.post("/api/v1/cell/target-drafts", json={"sensor": "flex"}, headers=tech).json()[
            "field"
        ]
        == "sensor"
    )


def test_the_cell_keeps_the_newest_drafts_only() -> None:
    drafts = TargetDrafts()
    view = {"sensor": "S01", "T_base_flange": np.eye(4).tolist(), "joints_deg": None}
    made = [
        drafts.add("S01", {**view, "image_base64": "x"}, {**view, "image_base64": "y"})
        for _ in range(MAX_TARGET_DRAFTS + 2)
    ]
    assert [d.id for d in drafts.get([made[2].id, made[-1].id])] == [3, MAX_TARGET_DRAFTS + 2]
    with pytest.raises(NotFoundError) as dropped:
        drafts.get([made[2].id, made[1].id])
    assert dropped.value.field == "drafts[1]" and "capture it again" in dropped.value.message


def test_the_preview_takes_a_hand_eye_of_the_flexible_sensor_only(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    tech = auth(keys["technician"])
    _hand_eye(client, tech)
    with transaction(factory_of(client)) as session:
        design = STATION.sensor("S01").design_pose()
        stationary = put_in_force(session, STATION.name, "S01", design, who="t", reason="test")
    _to_first_target(client, tech)
    draft = client.post("/api/v1/cell/target-drafts", json={"sensor": "S01"}, headers=tech).json()
    answer = client.post(
        "/api/v1/cell/target-drafts/preview",
        json={"calibration_id": stationary, "drafts": [draft["draft"]]},
        headers=tech,
    )
    assert answer.status_code == 422 and answer.json()["field"] == "calibration_id"
    assert "not one of the flexible sensor's" in answer.json()["error"]


def test_a_draft_without_holes_found_is_refused_naming_its_view(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    tech = auth(keys["technician"])
    hand_eye = _hand_eye(client, tech)
    scan = client.get("/api/v1/cell/scan-plan", headers=tech).json()["scans"][0]
    # Over the sphere: the target on its rod is in the flexible camera's view, not S01's.
    client.post("/api/v1/cell/move", json={"T_base_flange": scan["T_base_flange"]}, headers=tech)
    draft = client.post("/api/v1/cell/target-drafts", json={"sensor": "S01"}, headers=tech).json()
    assert draft["stationary"]["hole_centres_px"] is None and draft["stationary"]["problem"]
    body = {"calibration_id": hand_eye, "drafts": [draft["draft"]]}
    answer = client.post("/api/v1/cell/target-drafts/preview", json=body, headers=tech)
    assert answer.status_code == 422 and answer.json()["field"] == "drafts[0].stationary"
    assert "no holes found in S01's image: capture it again" in answer.json()["error"]


POSE_FORMS = ("xyzabc", "xyzwpr", "xyzq", "4x4")


def test_move_takes_every_makers_pose_form_to_the_same_pose(
    client: TestClient, cell: CellService, keys: dict[str, str]
) -> None:
    from tests.api.test_pose_forms import _as_form

    tech = auth(keys["technician"])
    plan = client.get("/api/v1/cell/scan-plan", headers=tech).json()
    sim = _sim(cell).cell
    for k, scan in enumerate(plan["scans"][3:6]):
        T = np.asarray(scan["T_base_flange"])
        reached = {}
        for form in POSE_FORMS:
            pose = _as_form(T, form)
            moved = client.post("/api/v1/cell/move", json={"T_base_flange": pose}, headers=tech)
            assert moved.status_code == 200, (form, moved.text)
            reached[form] = (
                np.asarray(moved.json()["T_base_flange"]),
                np.asarray(moved.json()["joints_deg"]),
                sim.robot.true_flange_pose(),
            )
        reported, joints, true = reached["xyzabc"]
        assert np.allclose(reported, T, atol=1e-6), k
        for form in POSE_FORMS[1:]:
            # The same command: the controller reports it, and the same joints were taken
            # (the true flange differs by the robot's repeatability of each move only).
            assert np.allclose(reached[form][0], reported, atol=1e-6), form
            assert np.allclose(reached[form][1], joints, atol=1e-6), form
            assert np.linalg.norm(reached[form][2][:3, 3] - true[:3, 3]) < 0.1, form
    assert cell.moves == 3 * len(POSE_FORMS)


@pytest.mark.parametrize(
    ("pose", "field"),
    [
        ({"xyzwpr": [1000, 0, 800, 180, 0]}, "T_base_flange.xyzwpr[5]"),
        ({"xyzwpr": [1000, 0, 800, 180, 0, 0, 0]}, "T_base_flange.xyzwpr"),
        ({"xyzwpr": [1000, 0, 800, 180, 0, "0"]}, "T_base_flange.xyzwpr[5]"),
        ({"xyzwpr": [5000, 0, 800, 180, 0, 0]}, "T_base_flange"),
        ({"xyzq": [1000, 0, 800, 0, 1, 0]}, "T_base_flange.xyzq[6]"),
        ({"xyzq": [1000, 0, 800, 0, 1, 1, 0]}, "T_base_flange.xyzq"),
        ({"xyzq": [1000, 0, 800, 0, 0, 0, 0]}, "T_base_flange.xyzq"),
        ({"xyzq": [1000, 0, 800, 0, 1, 0, None]}, "T_base_flange.xyzq[6]"),
        ({"xyzq": [1000, 0, 800, 0, 1, 0, 0], "xyzwpr": [0] * 6}, "T_base_flange"),
        ({"xyzwpr": [1000, 0, 800, 180, 0, 0], "q": 1}, "T_base_flange.q"),
    ],
)
def test_move_refuses_bad_pose_forms_naming_the_field(
    client: TestClient, cell: CellService, keys: dict[str, str], pose: Any, field: str
) -> None:
    tech = auth(keys["technician"])
    answer = client.post("/api/v1/cell/move", json={"T_base_flange": pose}, headers=tech)
    assert answer.status_code == 422, answer.text
    assert answer.json()["field"] == field, answer.json()
    assert cell.moves == 0
