"""The robot step's drift check, its callbacks called against the live API over the
simulated cell (no browser): with the cell's true robot in force the check is ok, with a
warm cell (a month on) it is out; its update goes in force, audited, with a reason."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import viser

from db.session import transaction
from frontend.wizard.app import ROBOT_STEP
from tests.frontend.wizard.conftest import STATION, Station, connected_wizard, running_station
from tests.utils.drift import commission_robot, truth_robot


@pytest.fixture
def station(tmp_path: Path) -> Iterator[Station]:
    with running_station(tmp_path) as running:
        with transaction(running.app.state.sessionmaker) as session:
            commission_robot(session, STATION.name, truth_robot(running.cell.driver.cell))  # type: ignore[attr-defined]
        yield running


def test_drift_check_shows_its_verdict_and_applies_its_update(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, notes = connected_wizard(server, station)
    wizard.go(ROBOT_STEP)
    gui = wizard.drift.gui
    assert not gui.check_btn.disabled and gui.apply_btn.disabled
    wizard._action("Checking", wizard.drift.run_check)
    check = wizard.drift.check
    assert check is not None, notes
    assert check["verdict"] == "ok" and check["residual_rms_mm"] < 0.05
    assert len(check["result"]["residuals_mm"]) == 10
    assert f"Drift check {check['id']}: **ok**" in gui.result_md.content
    station.cell.driver.cell.set_day(30.0)  # type: ignore[attr-defined]
    wizard._action("Checking", wizard.drift.run_check)
    warm = wizard.drift.check
    assert warm is not None and warm["id"] == check["id"] + 1, notes
    assert warm["verdict"] == "out" and warm["plausible"]
    assert f"Drift check {warm['id']}: **OUT**" in gui.result_md.content
    assert "Proposed update: joint zeros A1..A6" in gui.result_md.content
    assert warm["residual_rms_after_mm"] < warm["limit_mm"]
    wizard._render()
    assert not gui.apply_btn.disabled
    gui.reason_in.value = ""  # type: ignore[misc]
    wizard.drift.ask_apply()
    assert notes[-1][0] == "A reason is needed"
    wizard._action("Applying", lambda: wizard.drift.apply("shop warmed over the month"))
    applied = wizard.drift.check
    assert applied is not None and applied["applied"], notes
    assert f"In force: robot model {applied['applied_robot_model_id']}" in gui.result_md.content
    with httpx.Client(
        base_url=f"{station.url}/api/v1", headers={"X-API-Key": station.keys["quality"]}
    ) as client:
        trend = client.get(f"/stations/{STATION.name}/drift-checks").json()
    assert [c["verdict"] for c in trend["data"]] == ["ok", "out"]
    assert trend["data"][1]["applied_by"] == "technician-wizard-test"
