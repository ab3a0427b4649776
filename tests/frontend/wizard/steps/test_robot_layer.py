"""The wizard and the robot layer (issue 15), its callbacks called directly against the
station's live API over the simulated cell (no browser): the hand-eye step and the review
name the robot model a hand-eye is solved through, and the robot step goes back to the
nominal robot only through a dialog that states the loss the station predicts.

The store's robot model in force is a known one: the chain shifted by ``SHIFT_MM`` along
base x (tests/utils/synthetic.shifted_robot), so the predicted loss is exactly that.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import viser

from backend.services import robot_models
from backend.services.stations import get_station
from db.session import transaction
from frontend.wizard import texts
from frontend.wizard.app import ROBOT_STEP
from frontend.wizard.steps import robot as robot_step
from tests.frontend.wizard.conftest import STATION, Station, connected_wizard, running_station
from tests.utils.synthetic import shifted_robot

SHIFT_MM = 0.25


@pytest.fixture
def station(tmp_path: Path) -> Iterator[Station]:
    with running_station(tmp_path) as running:
        yield running


def _model_in_force(station: Station) -> int:
    with transaction(station.app.state.sessionmaker) as session:
        station_id = get_station(session, STATION.name).id
        model = robot_models.record_robot_model(
            session, station_id, shifted_robot(SHIFT_MM), source="identified", who="t"
        )
        robot_models.activate_robot_model(session, model.id, "commissioning", "robot calibrated")
        return model.id


def test_the_hand_eye_is_solved_through_the_robot_model_in_force(
    server: viser.ViserServer, station: Station
) -> None:
    model = _model_in_force(station)
    wizard, notes = connected_wizard(server, station)
    assert wizard.state.robot_layer is not None
    assert wizard.state.robot_layer["in_force_id"] == model
    wizard._action("Planning", wizard.sphere_scans.propose_plan)
    wizard._action("Scanning", wizard.sphere_scans.scan_all)
    assert all(scan.capture and scan.capture["joints_deg"] for scan in wizard.state.scans)
    wizard._action("Solving", wizard.sphere_scans.solve_hand_eye)
    he = wizard.state.hand_eye
    assert he is not None and wizard.state.step == 2, notes
    assert he["result"]["robot_model_id"] == model
    assert he["inputs"]["flange_correction"] == ["recorded joints"] * len(wizard.state.scans)
    label = texts.robot_model_label(wizard.state.robot_layer, model)
    assert label.startswith(f"robot model #{model} (identified 20") and "flange ±0.000 mm" in label
    text = wizard.hand_eye.gui.hand_eye_md.content
    assert f"Robot model in force: **{label}**" in text
    assert f"Hand-eye solved through **{label}**" in text and "Warning:" not in text


def test_back_to_nominal_states_the_predicted_loss(
    server: viser.ViserServer, station: Station, monkeypatch: pytest.MonkeyPatch
) -> None:
    model = _model_in_force(station)
    wizard, notes = connected_wizard(server, station)
    wizard.go(ROBOT_STEP)
    gui = wizard.robot.gui
    label = texts.robot_model_label(wizard.state.robot_layer, model)
    assert f"Robot model in force: **{label}**" in gui.layer_md.content
    # The hand-eye in force (the design pose) went through the nominal robot: said so.
    assert "Warning: the flexible sensor's hand-eye" in gui.layer_md.content
    assert not gui.nominal_btn.disabled
    dialogs: list[tuple[str, str, Callable[[], None], str]] = []

    def confirm(_: Any, title: str, body: str, on_confirm: Callable[[], None], label: str) -> None:
        dialogs.append((title, body, on_confirm, label))

    monkeypatch.setattr(robot_step, "confirm", confirm)
    gui.reason_in.value = ""  # type: ignore[misc]
    wizard.robot.ask_back_to_nominal()
    assert notes[-1][0] == "A reason is needed" and not dialogs
    # A loss that is not the predicted one is refused by the station, naming the field.
    wizard._action("Going back", lambda: wizard.robot.back_to_nominal("robot replaced", 0.1))
    assert notes[-1][0] == "The station refused" and "confirm_loss_mm" in notes[-1][1]
    gui.reason_in.value = "robot replaced"  # type: ignore[misc]
    wizard._action("Predicting", wizard.robot.ask_back_to_nominal)
    ((title, body, accept, button),) = dialogs
    assert title == "Back to the nominal robot?"
    assert f"the flange moves by **{SHIFT_MM:.3f} mm** (median" in body
    assert f"Robot model #{model} goes out of force" in body and "*robot replaced*" in body
    assert button == f"Accept the loss of {SHIFT_MM:.3f} mm"
    assert wizard.state.robot_layer is not None
    assert wizard.state.robot_layer["in_force_id"] == model  # nothing done before accepting
    accept()  # the dialog's button
    assert notes[-1][0] == "Nominal robot in force", notes
    assert wizard.state.robot_layer is not None
    layer = wizard.state.robot_layer
    assert layer["in_force_id"] is None and layer["events"][-1]["action"] == "nominal"
    assert layer["events"][-1]["why"] == "robot replaced"
    assert f"Robot model in force: **{texts.NOMINAL_ROBOT}**" in gui.layer_md.content
    assert gui.nominal_btn.disabled
