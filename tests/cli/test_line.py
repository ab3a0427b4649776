"""``hvi sim line``: the simulated PLC bridge posts the simulated cell's products."""

from __future__ import annotations

from fastapi.testclient import TestClient

from backend.cli.line import run_line
from backend.services.keys import ROLES, create_key
from backend.services.stations import get_station
from backend.sim.cell import SimulatedCell
from backend.station.config import PAPER_CELL_PATH, load_station
from db.session import transaction
from tests.api.conftest import auth, factory_of
from tests.utils.seed import put_all_in_force


def test_line_posts_products_and_cmm_samples(client: TestClient) -> None:
    with transaction(factory_of(client)) as session:
        keys = {role: create_key(session, role)[1] for role in ROLES}
    response = client.post(
        "/api/v1/stations",
        content=PAPER_CELL_PATH.read_text(),
        headers={**auth(keys["admin"]), "Content-Type": "application/yaml"},
    )
    assert response.status_code == 201, response.text
    config = load_station()
    truth, flex = SimulatedCell(config, seed=3).truth, config.flexible_sensor.name
    with transaction(factory_of(client)) as session:
        put_all_in_force(
            session,
            get_station(session, "paper_cell").id,
            lambda name: truth.T_flange_flex if name == flex else truth.T_base_sensor[name],
            who="t",
            reason="truth",
        )
    waits: list[float] = []
    answers = run_line(
        client, keys["plc"], seed=3, count=3, every_s=0.5, cmm_key=keys["quality"],
        cmm_every=2, sleep=waits.append,
    )  # fmt: skip
    assert len(answers) == 3
    assert waits == [0.5, 0.5]
    assert all(len(a["points"]) == 58 for a in answers)
    # Robot absolute-accuracy errors leave the paper's few-mm systematic deviations.
    assert max(abs(d) for a in answers for p in a["points"] for d in p["deviation_mm"]) < 10.0
    correlation = client.get(
        "/api/v1/dashboards/paper_cell/correlation", headers=auth(keys["quality"])
    ).json()
    assert correlation["products"] == 2  # products 0 and 2 were CMM-sampled
