"""The line's SPC alarms on both stores: the run rules on every point and axis of stored
products, against the engine on the same numbers; a datum is left out; the station's YAML
chooses the rules; the individuals chart carries the same flags."""

from __future__ import annotations

from datetime import timedelta

import numpy as np
import pytest
from sqlalchemy.orm import Session

from backend.engine.frames import AXES
from backend.engine.run_rules import NELSON, WESTERN_ELECTRIC, alarms
from backend.services import dashboard_views
from backend.services.spc_alarms import station_alarms
from backend.services.stations import get_station, points_of
from tests.services.store_builder import insert_products, stored_station

N = 60


@pytest.fixture
def dev(session: Session) -> np.ndarray:
    """60 products of 6 points: noise, P01's x a datum (always 0), one of P02's y 1 mm out
    at product 40."""
    rng = np.random.default_rng(5)
    station, points, cals = stored_station(session)
    deviation = rng.normal(0.0, 0.05, (N, len(points), 3))
    deviation[:, 0, 0] = 0.0
    deviation[40, 1, 1] = 1.0
    insert_products(session, station, points, cals, deviation, every=timedelta(hours=1))
    return deviation


def _expected(dev: np.ndarray, names: list[str], rules: tuple[str, ...]) -> set[tuple]:
    found = set()
    for k, name in enumerate(names):
        for a, axis in enumerate(AXES):
            series = dev[:, k, a]
            if np.abs(np.diff(series)).mean() < 1e-6:
                continue
            sigma = np.abs(np.diff(series)).mean() / 1.128
            for alarm in alarms(series, series.mean(), sigma, rules):
                found.add((name, axis, alarm.rule, f"SN{alarm.first:05d}", f"SN{alarm.last:05d}"))
    return found


def _names(session: Session) -> list[str]:
    return [p.name for p in points_of(session, get_station(session, "test_cell").id)]


def test_the_alarms_are_the_rules_on_every_chart(session: Session, dev: np.ndarray) -> None:
    found = station_alarms(session, "test_cell", None, None)
    assert found["rules"] == list(WESTERN_ELECTRIC) and found["products"] == N
    names = _names(session)
    got = {
        (a["point"], a["axis"], a["rule"], a["first_serial"], a["last_serial"])
        for a in found["alarms"]
    }
    assert got == _expected(dev, names, WESTERN_ELECTRIC)
    assert (names[1], "y", "WE1", "SN00040", "SN00040") in got
    assert found["datums"] == [{"point": names[0], "axis": "x"}]
    last = [a["last_measured_at"] for a in found["alarms"]]
    assert last == sorted(last, reverse=True)


def test_the_window_reads_the_latest_products(session: Session, dev: np.ndarray) -> None:
    found = station_alarms(session, "test_cell", None, None, window=20)
    assert found["products"] == 20
    names = _names(session)
    got = {
        (a["point"], a["axis"], a["rule"], a["first_serial"], a["last_serial"])
        for a in found["alarms"]
    }
    late = {
        (p, axis, rule, f"SN{int(first[2:]) + 40:05d}", f"SN{int(last[2:]) + 40:05d}")
        for p, axis, rule, first, last in _expected(dev[40:], names, WESTERN_ELECTRIC)
    }
    assert got == late


def test_the_station_chooses_its_rules(session: Session, dev: np.ndarray) -> None:
    station = get_station(session, "test_cell")
    station.config = {**station.config, "spc": {"rules": list(NELSON)}}
    session.flush()
    found = station_alarms(session, "test_cell", None, None)
    assert found["rules"] == list(NELSON)
    assert {a["rule"] for a in found["alarms"]} <= set(NELSON)
    got = {
        (a["point"], a["axis"], a["rule"], a["first_serial"], a["last_serial"])
        for a in found["alarms"]
    }
    assert got == _expected(dev, _names(session), NELSON)


def test_the_individuals_chart_flags_its_points(session: Session, dev: np.ndarray) -> None:
    names = _names(session)
    chart = dashboard_views.individuals(session, "test_cell", names[1], "y", None, None, N)
    assert chart["rules"] == list(WESTERN_ELECTRIC) and not chart["datum"]
    assert chart["rule_points"]["WE1"] == [40]
    series = dev[:, 1, 1]
    assert chart["mr_ucl_mm"] == pytest.approx(3.267 * np.abs(np.diff(series)).mean())
    datum = dashboard_views.individuals(session, "test_cell", names[0], "x", None, None, N)
    assert datum["datum"] and datum["rule_points"] == {}
