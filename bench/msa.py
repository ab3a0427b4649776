"""MSA studies of the paper's simulated cell (issue 18): ``hvi sim line --study type1
--repeats 50`` and ``--study grr --parts 10 --repeats 3`` against a station with the
cell's true calibrations and true robot model in force (the best the calibration can do:
what remains is the cell's repeatability), through the REST API on a fresh SQLite store.

Reported beside the AIAG limits: the Type-1 study of a master part (reference: the
simulated CMM) and the gauge R&R over the 174 vectors (58 points x 3 axes, the 3-2-1
datums aside): medians, ranges and the verdict counts; and the time the station takes to
compute a study from the store (``POST /stations/{s}/msa-studies``, median of 5).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

SEED = 0


def _median(vectors: list[dict[str, Any]], key: str) -> float:
    return float(statistics.median(v[key] for v in vectors))


def _range(vectors: list[dict[str, Any]], key: str) -> str:
    values = [v[key] for v in vectors]
    return f"{min(values):.3g} - {max(values):.3g}"


def main() -> None:
    from fastapi.testclient import TestClient

    from backend.api.main import create_app
    from backend.cli.line import run_study
    from backend.services.keys import ROLES, create_key
    from backend.services.stations import get_station
    from backend.settings import Settings
    from backend.sim.cell import SimulatedCell
    from backend.station.config import PAPER_CELL_PATH, load_station
    from db.migrate import upgrade
    from db.session import transaction
    from tests.utils.drift import commission_robot, truth_robot
    from tests.utils.seed import put_all_in_force

    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'hvi.db'}"
        upgrade(url)
        app = create_app(Settings(DATABASE_URL=url))  # type: ignore[call-arg]
        with TestClient(app) as client:
            with transaction(app.state.sessionmaker) as session:
                keys = {role: create_key(session, role)[1] for role in ROLES}
            response = client.post(
                "/api/v1/stations",
                content=PAPER_CELL_PATH.read_text(),
                headers={"X-API-Key": keys["admin"], "Content-Type": "application/yaml"},
            )
            assert response.status_code == 201, response.text
            cell = SimulatedCell(load_station(), seed=SEED)
            with transaction(app.state.sessionmaker) as session:
                station = get_station(session, "paper_cell")
                poses = {"flex": cell.truth.T_flange_flex, **cell.truth.T_base_sensor}
                put_all_in_force(session, station.id, poses.__getitem__, who="b", reason="truth")
                commission_robot(session, "paper_cell", truth_robot(cell))
            studies = {
                "type1": run_study(
                    client, keys["plc"], keys["quality"], "type1", seed=SEED, repeats=50
                ),
                "grr": run_study(
                    client, keys["plc"], keys["quality"], "grr", seed=SEED, parts=10, repeats=3
                ),
            }
            timings = {}
            for kind, study in studies.items():
                body: dict[str, Any] = {"study": kind}
                if kind == "type1":
                    body |= {
                        "product_ids": study["product_ids"],
                        "reference_mm": study["reference_mm"],
                    }
                else:
                    body["product_ids"] = study["product_ids"]
                times = []
                for _ in range(5):
                    started = time.perf_counter()
                    again = client.post(
                        "/api/v1/stations/paper_cell/msa-studies",
                        json=body,
                        headers={"X-API-Key": keys["quality"]},
                    )
                    times.append(time.perf_counter() - started)
                    assert again.status_code == 201, again.text
                timings[kind] = statistics.median(times)
        app.state.engine.dispose()

    t1 = [v for v in studies["type1"]["vectors"] if v["verdict"] is not None]
    grr = [v for v in studies["grr"]["vectors"] if v["verdict"] is not None]
    print(f"\nseed {SEED}, the paper cell, true calibrations and robot model in force")
    print("| study | figure | median | range | AIAG limit |")
    print("|---|---|---|---|---|")
    print(f"| Type 1 (n = 50) | s (mm) | {_median(t1, 'std_mm'):.3f} | {_range(t1, 'std_mm')} | |")
    print(f"| | bias (mm) | {_median(t1, 'bias_mm'):+.3f} | {_range(t1, 'bias_mm')} | |")
    print(f"| | Cg | {_median(t1, 'cg'):.2f} | {_range(t1, 'cg')} | >= 1.33 |")
    print(f"| | Cgk | {_median(t1, 'cgk'):.2f} | {_range(t1, 'cgk')} | >= 1.33 |")
    print(f"| R&R (10 x 3) | EV (mm) | {_median(grr, 'ev_mm'):.3f} | {_range(grr, 'ev_mm')} | |")
    print(f"| | PV (mm) | {_median(grr, 'pv_mm'):.3f} | {_range(grr, 'pv_mm')} | |")
    print(
        f"| | %GRR of tolerance | {_median(grr, 'grr_percent_tolerance'):.1f} | "
        f"{_range(grr, 'grr_percent_tolerance')} | < 10 ok, 10-30 conditional |"
    )
    tv = _median(grr, "grr_percent_tv")
    print(f"| | %GRR of TV | {tv:.1f} | {_range(grr, 'grr_percent_tv')} | |")
    print(f"| | ndc | {_median(grr, 'ndc'):.0f} | {_range(grr, 'ndc')} | >= 5 |")
    for kind, study in studies.items():
        counts = ", ".join(f"{n} {what}" for what, n in study["counts"].items() if n)
        print(f"{kind}: {study['verdict']} ({counts}); computed from the store in "
              f"{timings[kind] * 1000:.0f} ms (median of 5)")  # fmt: skip


if __name__ == "__main__":
    main()
