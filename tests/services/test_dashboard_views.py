"""The dashboard views' queries on both backends, against numpy on seeded numbers."""

from __future__ import annotations

from datetime import timedelta

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.services import cmm, dashboard_views
from backend.services.errors import InvalidError
from db.models import Product
from tests.services.store_builder import START, insert_products, stored_station

N = 8
EVERY = timedelta(hours=6)


@pytest.fixture
def dev(session: Session) -> np.ndarray:
    """8 products of 6 points; CMM results of P01 for the first 6 products, 0.1 mm below."""
    rng = np.random.default_rng(11)
    station, points, cals = stored_station(session)
    deviation = rng.normal(0.0, 0.2, (N, len(points), 3))
    insert_products(session, station, points, cals, deviation, every=EVERY)
    nominal = np.array([[p.nominal_x, p.nominal_y, p.nominal_z] for p in points])
    rows = [
        (f"SN{i:05d}", p.name, *(float(v) for v in nominal[k] + deviation[i, k] - 0.1))
        for i in range(6)
        for k, p in enumerate(points)
    ]
    cmm.import_rows(session, "test_cell", cmm.rows_of(rows), "test")
    return deviation


def test_window_of_a_product_range(session: Session, dev: np.ndarray) -> None:
    found = dashboard_views.resolve_window(
        session, "test_cell", None, None, "SN00002", "SN00005", None, None
    )
    assert found["start"] == START + 2 * EVERY
    assert found["end"] == START + 5 * EVERY + timedelta(microseconds=1)
    assert (found["products"], found["other"], found["empty"]) == (4, 0, False)
    with pytest.raises(InvalidError) as refused:
        dashboard_views.resolve_window(
            session, "test_cell", None, None, "SN00005", "SN00002", None, None
        )
    assert refused.value.field == "last_serial"


def test_individuals_and_vector(session: Session, dev: np.ndarray) -> None:
    k = 3  # P01
    chart = dashboard_views.individuals(session, "test_cell", "P01", "x", None, None, 5)
    latest = dev[-5:, k, 0]
    assert chart["n"] == N and chart["truncated"]
    assert chart["deviation_mm"] == pytest.approx(latest, abs=1e-12)
    assert chart["centre_mm"] == pytest.approx(latest.mean(), abs=1e-12)
    moving_range = np.abs(np.diff(latest)).mean()
    assert chart["ucl_mm"] == pytest.approx(latest.mean() + 3 / 1.128 * moving_range)
    pairs = dashboard_views.vector(session, "test_cell", "P01", "y", None, None)
    assert pairs["n"] == 6
    assert pairs["hybrid_mm"] == pytest.approx(dev[:6, k, 1], abs=1e-9)
    assert pairs["mean_deviation_mm"] == pytest.approx(0.1, abs=1e-9)
    assert pairs["slope"] == pytest.approx(1.0, abs=1e-9)
    with pytest.raises(InvalidError) as refused:
        dashboard_views.vector(session, "test_cell", "P99", "y", None, None)
    assert refused.value.field == "point"


def test_an_open_window_is_pinned_to_the_latest_product(session: Session, dev: np.ndarray) -> None:
    """Every view of one Apply reads the same products while the line goes on posting."""
    found = dashboard_views.resolve_window(session, "test_cell", None, None, None, None, None, None)
    assert found["end"] == START + (N - 1) * EVERY + timedelta(microseconds=1)
    assert found["products"] == N
    last = session.scalars(select(Product).order_by(Product.measured_at.desc())).first()
    assert last is not None
    session.add(
        Product(
            station_id=last.station_id, serial="SN-LATER", cycle=1,
            measured_at=START + N * EVERY, ok=True, T_work_base=last.T_work_base,
            rps_residuals=last.rps_residuals, calibration_ids=last.calibration_ids, raw={},
            request_hash="later",
        )
    )  # fmt: skip
    session.flush()
    overview = dashboard_views.overview(
        session, "test_cell", found["start"], found["end"], 90, 2, 5
    )
    assert overview["products"] == N  # the product posted after the Apply is not in it
