"""``hvi sim line``: the simulated PLC bridge posts the simulated cell's products."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from backend.cli import app
from backend.cli.line import run_line, run_study
from backend.services.keys import ROLES, create_key
from backend.services.stations import get_station
from backend.sim.cell import SimulatedCell
from backend.station.config import PAPER_CELL_PATH, load_station
from db.session import transaction
from tests.api.conftest import auth, factory_of
from tests.utils.drift import commission_robot, truth_robot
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


def _paper_cell_of_seed_3(
    client: TestClient, config: dict[str, Any] | None = None
) -> tuple[dict[str, str], SimulatedCell]:
    """A key per role, the paper cell imported (its YAML's sections ``config`` replaced) and
    the simulated cell of seed 3's true calibrations and robot model in force."""
    with transaction(factory_of(client)) as session:
        keys = {role: create_key(session, role)[1] for role in ROLES}
    response = client.post(
        "/api/v1/stations",
        content=PAPER_CELL_PATH.read_text(),
        headers={**auth(keys["admin"]), "Content-Type": "application/yaml"},
    )
    assert response.status_code == 201, response.text
    cell = SimulatedCell(load_station(), seed=3)
    with transaction(factory_of(client)) as session:
        station = get_station(session, "paper_cell")
        station.config = {**station.config, **(config or {})}
        poses = {"flex": cell.truth.T_flange_flex, **cell.truth.T_base_sensor}
        put_all_in_force(session, station.id, poses.__getitem__, who="t", reason="truth")
        commission_robot(session, "paper_cell", truth_robot(cell))
    return keys, cell


def test_line_checks_the_drift_between_products(client: TestClient) -> None:
    keys, cell = _paper_cell_of_seed_3(client, {"drift_check": {"auto_apply": True}})
    # Twenty days between products: the check after the second sees a shop 5 K warmer.
    answers = run_line(
        client, keys["plc"], seed=3, count=2, every_s=20 * 86400.0, sleep=lambda _: None,
        drift_every=1,
    )  # fmt: skip
    assert len(answers) == 2
    trend = client.get(
        "/api/v1/stations/paper_cell/drift-checks", headers=auth(keys["quality"])
    ).json()
    cold, warm = trend["data"]
    assert cold["verdict"] == "ok" and not cold["applied"]
    assert warm["verdict"] == "out" and warm["applied"] and warm["created_by"].startswith("plc")
    assert warm["residual_rms_after_mm"] < warm["limit_mm"] < warm["residual_rms_mm"]
    growth = cell.shop_delta_k_of_day(20.0) * cell.params.robot_expansion_per_k * 1e6
    assert warm["estimate"]["growth"] == pytest.approx(growth, abs=15.0)


def test_line_runs_msa_studies_on_the_same_parts_measured_again(client: TestClient) -> None:
    """``--study type1``: the master part measured again and again, its reference from the
    simulated CMM; ``--study grr``: parts x repeats. Each measurement is a cycle of its
    part's serial, each analysed vector varies (the repeats are not copies) and the
    datums are listed as such."""
    keys, cell = _paper_cell_of_seed_3(client)
    type1 = run_study(client, keys["plc"], keys["quality"], "type1", seed=3, repeats=25)
    assert type1["study"] == "type1" and len(set(type1["product_ids"])) == 25
    assert type1["reference_mm"] == {
        name: [float(v) for v in xyz] for name, xyz in cell.cmm_measure("SIM003-MASTER", 0).items()
    }
    assert len(type1["vectors"]) == 58 * 3 and type1["counts"]["datum"] == 6
    assert type1["counts"]["not analysed"] == 0
    analysed = [v for v in type1["vectors"] if v["verdict"] is not None]
    assert all(v["n"] == 25 and v["std_mm"] > 0 for v in analysed)
    # The truth in force: the master's bias against its CMM reference is well below its
    # tolerance (the cell's systematic error is calibrated out).
    assert max(abs(v["bias_mm"]) for v in analysed) < 0.2
    grr = run_study(client, keys["plc"], keys["quality"], "grr", seed=3, parts=3, repeats=2)
    assert [len(row) for row in grr["product_ids"]] == [2, 2, 2]
    assert grr["counts"]["not analysed"] == 0
    assert all(v["parts"] == 3 and v["repeats"] == 2 for v in grr["vectors"] if v["verdict"])
    product = client.get(
        "/api/v1/products/SIM003-GRR02?station=paper_cell", headers=auth(keys["quality"])
    )
    assert product.status_code == 200
    assert [p["cycle"] for p in product.json()] == [1, 2]


@pytest.mark.parametrize(
    ("args", "field"),
    [(["--study", "type2", "--cmm-key", "q"], "study"), (["--study", "grr"], "cmm_key")],
)
def test_line_refuses_a_bad_study(args: list[str], field: str) -> None:
    result = CliRunner().invoke(
        app, ["sim", "line", "--url", "http://127.0.0.1:9", "--key", "k", *args]
    )
    assert result.exit_code == 2
    assert f'"field": "{field}"' in result.output
