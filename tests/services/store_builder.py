"""Stored products with chosen values, written straight to the store (no ingest).

Used to test the read side (dashboards, CMM import, offsets, exports) on exact numbers.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np
from sqlalchemy import insert
from sqlalchemy.orm import Session

from backend.services.rollups import add_to_daily
from backend.services.stations import import_station, points_of, sensors_of, spec_from_yaml
from db.models import FeaturePoint, PointMeasurement, Product, Station
from tests.services.station_builder import station_yaml
from tests.utils.seed import record_pose

START = datetime(2026, 3, 1, tzinfo=UTC)


def stored_station(session: Session) -> tuple[Station, list[FeaturePoint], dict[int, int]]:
    """The synthetic station with one identity calibration per sensor (not active)."""
    station = import_station(session, spec_from_yaml(station_yaml()))
    cal_of_sensor = {
        sensor.id: record_pose(session, sensor, np.eye(4), who="t").id
        for sensor in sensors_of(session, station.id)
    }
    return station, points_of(session, station.id), cal_of_sensor


def insert_products(
    session: Session,
    station: Station,
    points: list[FeaturePoint],
    cal_of_sensor: dict[int, int],
    work_dev_mm: np.ndarray,
    every: timedelta = timedelta(hours=6),
    comp_offset_mm: np.ndarray | None = None,
    names: list[tuple[str, int]] | None = None,
) -> list[int]:
    """Products ``i`` at ``START + i * every`` whose work values are nominal + deviation.

    ``comp_offset_mm`` (P, 3) is added to give the compensated values (Eq. 25).
    ``names``: product ``i``'s (serial, cycle), else ``(f"SN{i:05d}", 1)``.
    """
    nominal = np.array([[p.nominal_x, p.nominal_y, p.nominal_z] for p in points])
    tol = np.array([[p.tol_x, p.tol_y, p.tol_z] for p in points])
    offset = np.zeros_like(nominal) if comp_offset_mm is None else comp_offset_mm
    ids = []
    for i, dev in enumerate(work_dev_mm):
        moment = START + i * every
        work = nominal + dev
        comp = work + offset
        ok = np.all(np.abs(comp - nominal) <= tol, axis=1)
        product = Product(
            station_id=station.id,
            serial=f"SN{i:05d}" if names is None else names[i][0],
            cycle=1 if names is None else names[i][1],
            measured_at=moment,
            ok=bool(ok.all()),
            T_work_base=np.eye(4).tolist(),
            rps_residuals={},
            calibration_ids={},
            raw={},
            request_hash="0" * 64,
        )
        session.add(product)
        session.flush()
        ids.append(product.id)
        session.execute(
            insert(PointMeasurement),
            [
                {
                    "product_id": product.id,
                    "point_id": p.id,
                    "measured_at": moment,
                    "calibration_id": cal_of_sensor[p.sensor_id],
                    **{
                        f"{kind}_{a}": float(v[k, j])
                        for kind, v in (
                            ("raw", work),
                            ("base", work),
                            ("work", work),
                            ("comp", comp),
                            ("dev", comp - nominal),
                        )
                        for j, a in enumerate("xyz")
                    },
                    "ok": bool(ok[k]),
                }
                for k, p in enumerate(points)
            ],
        )
        add_to_daily(
            session,
            moment,
            [(p.id, (comp - nominal)[k], bool(ok[k])) for k, p in enumerate(points)],
        )
    session.flush()
    return ids
