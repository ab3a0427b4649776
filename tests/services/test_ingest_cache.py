"""Ingest's per-engine cache stays true: what another process activates is used at once,
a row id reused after a rollback never answers with the old row; and what ingest stores
from it: the 3-2-1 solve ingest uses equals the paper's Eq. 5, the day rollups equal the
sums of the point rows, the point rows keep every double."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from sqlalchemy import case, func, select

from backend.engine.frames import transform_from_xyzabc
from backend.engine.workpiece import solve_321
from backend.services import calibrations, inspection
from backend.services.stations import get_sensor, get_station
from db.models import (
    ActiveOffsetSet,
    FeaturePoint,
    OffsetSet,
    OffsetValue,
    PointDaily,
    PointMeasurement,
    Product,
)
from db.session import make_engine, make_sessionmaker, transaction
from tests.services.station_builder import (
    FLEXIBLE,
    POINTS,
    readings,
    truth,
)
from tests.utils.seed import put_in_force

DEVIATION = {"P01": (0.3, -0.2, 0.1), "P03": (-0.5, 0.25, 0.7)}


@pytest.fixture
def factories(truth_url: str) -> Iterator[tuple[Any, Any]]:
    """Two engines on one store: the API process and another process."""
    first, second = make_engine(truth_url), make_engine(truth_url)
    yield make_sessionmaker(first), make_sessionmaker(second)
    first.dispose()
    second.dispose()


def _product(serial: str, deviation: Any = None) -> list[inspection.Reading]:
    return [
        inspection.Reading(
            r["point"], tuple(r["p_sensor_mm"]), r.get("T_base_flange"), r.get("sensor")
        )
        for r in readings(truth(), DEVIATION if deviation is None else deviation)
    ]


def _ingest(factory: Any, serial: str, deviation: Any = None) -> dict[str, Any]:
    with transaction(factory) as session:
        answer = inspection.ingest_product(
            session, "test_cell", serial, 1, None, _product(serial, deviation), {"s": serial}
        )
    return answer.body


def _points(body: dict[str, Any]) -> dict[str, np.ndarray]:
    return {p["point"]: np.array(p["work_mm"]) for p in body["points"]}


def test_a_calibration_activated_by_another_process_is_used_by_the_next_product(
    factories: tuple[Any, Any],
) -> None:
    api, other = factories
    before = _ingest(api, "A")
    assert _points(before)["P01"] == pytest.approx(truth().nominal["P01"] + [0.3, -0.2, 0.1])
    shift = transform_from_xyzabc([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])  # 2 mm along the tool z
    with transaction(other) as session:
        moved = put_in_force(
            session, "test_cell", FLEXIBLE, truth().T_flange_sensor @ shift, who="t", reason="moved"
        )
    after = _ingest(api, "B")
    assert after["calibration_ids"][FLEXIBLE] == moved != before["calibration_ids"][FLEXIBLE]
    change = np.linalg.norm(_points(after)["P01"] - _points(before)["P01"])
    assert change == pytest.approx(2.0, abs=1e-6)  # a rigid 2 mm move of the sensor frame
    assert _points(after)["P03"] == pytest.approx(_points(before)["P03"], abs=1e-9)
    # Rolled back by the other process: the first calibration is in force again.
    with transaction(other) as session:
        station = get_station(session, "test_cell")
        calibrations.rollback(session, get_sensor(session, station.id, FLEXIBLE), "t", "undo")
    again = _ingest(api, "C")
    assert again["calibration_ids"] == before["calibration_ids"]
    assert _points(again)["P01"] == pytest.approx(_points(before)["P01"], abs=1e-9)


def test_an_offset_set_activated_by_another_process_is_used_by_the_next_product(
    factories: tuple[Any, Any],
) -> None:
    api, other = factories
    assert _ingest(api, "A")["offset_set_id"] is None
    with transaction(other) as session:
        station = get_station(session, "test_cell")
        offsets = OffsetSet(station_id=station.id, product_ids=[], created_by="t")
        session.add(offsets)
        session.flush()
        from backend.services.stations import points_of

        for p in points_of(session, station.id):
            session.add(OffsetValue(offset_set_id=offsets.id, point_id=p.id, dx=0.1, dy=0, dz=0))
        session.add(ActiveOffsetSet(station_id=station.id, offset_set_id=offsets.id))
        offset_set_id = offsets.id
    body = _ingest(api, "B")
    assert body["offset_set_id"] == offset_set_id
    p01 = next(p for p in body["points"] if p["point"] == "P01")
    assert p01["compensated_mm"][0] == pytest.approx(p01["work_mm"][0] + 0.1, abs=1e-9)


def test_a_row_id_reused_after_a_rollback_is_not_answered_from_the_cache(truth_url: str) -> None:
    engine = make_engine(truth_url)
    factory = make_sessionmaker(engine)
    shifts = []
    for dz in (5.0, 9.0):
        with factory() as session:  # made, used, then rolled back (never committed)
            T = truth().T_flange_sensor @ transform_from_xyzabc([0, 0, dz, 0, 0, 0])
            made = put_in_force(session, "test_cell", FLEXIBLE, T, who="t", reason="try")
            body = inspection.ingest_product(
                session, "test_cell", f"R{dz}", 1, None, _product("R"), {}
            ).body
            shifts.append((made, _points(body)["P01"]))
            session.rollback()
    engine.dispose()
    # On SQLite the second calibration takes the first one's id; its pose must be its own.
    (first_id, first), (second_id, second) = shifts
    if truth_url.startswith("sqlite"):
        assert first_id == second_id  # the case this test is about
    assert np.linalg.norm(second - first) == pytest.approx(4.0, abs=1e-6)


def test_the_ingest_frame_is_the_papers_eq5_penalty_solution(truth_url: str) -> None:
    engine = make_engine(truth_url)
    rng = np.random.default_rng(3)
    deviation = {name: tuple(rng.normal(0, 0.3, 3)) for name, *_ in POINTS}
    factory = make_sessionmaker(engine)
    body = _ingest(factory, "N", deviation)  # the locating points are off too
    with factory() as session:
        rows = session.execute(
            select(PointMeasurement.base_x, PointMeasurement.base_y, PointMeasurement.base_z)
            .join(Product, Product.id == PointMeasurement.product_id)
            .where(Product.serial == "N")
            .order_by(PointMeasurement.point_id)
        ).all()
    engine.dispose()
    base = {name: np.array(rows[k]) for k, (name, *_) in enumerate(POINTS)}
    roles = {p[6]: p[0] for p in POINTS if p[6] is not None}
    penalty = solve_321(
        {role: truth().nominal[name] for role, name in roles.items()},
        {role: base[name] for role, name in roles.items()},
        method="penalty",
    )
    assert np.array(body["T_work_base"]) == pytest.approx(penalty.T_work_base, abs=1e-9)


def test_the_day_rollups_are_the_sums_of_the_point_rows(truth_url: str) -> None:
    engine = make_engine(truth_url)
    factory = make_sessionmaker(engine)
    rng = np.random.default_rng(5)
    for k in range(4):
        extra = {"P01": tuple(rng.normal(0, 0.6, 3)), "P03": tuple(rng.normal(0, 0.6, 3))}
        _ingest(factory, f"D{k}", extra)
    pm = PointMeasurement
    with factory() as session:
        sums = {
            row[0]: row[1:]
            for row in session.execute(
                select(
                    pm.point_id, func.count(), func.sum(pm.dev_x), func.sum(pm.dev_y * pm.dev_y),
                    func.min(pm.dev_z), func.max(pm.dev_x), func.sum(case((pm.ok, 0), else_=1)),
                ).group_by(pm.point_id)
            )
        }  # fmt: skip
        pd = PointDaily
        daily = session.execute(
            select(
                pd.point_id, func.sum(pd.n), func.sum(pd.s_x), func.sum(pd.ss_y),
                func.min(pd.min_z), func.max(pd.max_x), func.sum(pd.nok),
            ).group_by(pd.point_id)
        ).all()  # fmt: skip
        shards = session.scalars(select(pd.shard).distinct()).all()
        dialect = session.get_bind().dialect.name
    engine.dispose()
    # A day's row per point and shard (PostgreSQL: the product's id mod 8), summed by
    # readers; the four products' ids are consecutive.
    assert len(shards) == (4 if dialect == "postgresql" else 1)
    assert len(daily) == len(POINTS)
    for point_id, n, s_x, ss_y, min_z, max_x, nok in daily:
        expected = sums[point_id]
        assert n == expected[0] == 4
        assert [s_x, ss_y, min_z, max_x] == pytest.approx(list(expected[1:5]), abs=1e-9)
        assert nok == expected[5]


def test_the_point_rows_keep_every_double_exactly(truth_url: str) -> None:
    """The values stored are the doubles computed, bit for bit (PostgreSQL gets them as
    array literals of shortest round-trip text: ``tests/db/test_ingest.py``)."""
    engine = make_engine(truth_url)
    body = _ingest(make_sessionmaker(engine), "EXACT")
    pm = PointMeasurement
    with make_sessionmaker(engine)() as session:
        stored = {
            point: (x, y, z)
            for point, x, y, z in session.execute(
                select(FeaturePoint.name, pm.work_x, pm.work_y, pm.work_z)
                .join(pm, pm.point_id == FeaturePoint.id)
                .join(Product, Product.id == pm.product_id)
                .where(Product.serial == "EXACT")
            )
        }
    engine.dispose()
    for point in body["points"]:
        assert [v.hex() for v in stored[point["point"]]] == [v.hex() for v in point["work_mm"]]
