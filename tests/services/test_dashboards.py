"""Dashboards against numpy/statsmodels on the same seeded numbers, on both backends."""

from __future__ import annotations

from datetime import timedelta

import numpy as np
import pytest
from sqlalchemy.orm import Session
from statsmodels.stats.diagnostic import lilliefors

from backend.services import cmm, dashboards
from backend.services.errors import InvalidError
from tests.services.station_builder import POINTS
from tests.services.store_builder import START, insert_products, stored_station

N, P = 12, 6
TOLERANCES = [p[3] for p in POINTS]


@pytest.fixture
def data(session: Session) -> dict[str, np.ndarray]:
    """12 products, 6 points; CMM = hybrid - bias + noise for the first 8 products."""
    rng = np.random.default_rng(7)
    station, points, cals = stored_station(session)
    dev = rng.normal(0.0, 0.2, (N, P, 3))
    dev[5, 3] = [1.5, 0.0, 0.0]  # one NOK point (tolerance 1.0)
    insert_products(session, station, points, cals, dev)
    nominal = np.array([[p.nominal_x, p.nominal_y, p.nominal_z] for p in points])
    bias = rng.uniform(-0.6, 0.6, (P, 3))
    cmm_values = nominal + dev[:8] - bias + rng.normal(0.0, 0.05, (8, P, 3))
    rows = [
        (
            f"SN{i:05d}",
            p.name,
            float(cmm_values[i, k, 0]),
            float(cmm_values[i, k, 1]),
            float(cmm_values[i, k, 2]),
        )
        for i in range(8)
        for k, p in enumerate(points)
    ]
    cmm.import_rows(session, "test_cell", cmm.rows_of(rows), "test")
    return {"dev": dev, "hybrid": nominal + dev, "cmm": cmm_values, "nominal": nominal}


def test_point_statistics(session: Session, data: dict[str, np.ndarray]) -> None:
    stats = dashboards.point_statistics(session, "test_cell", None, None)
    dev = data["dev"]
    assert [s["point"] for s in stats] == ["A", "B", "C", "P01", "P02", "P03"]
    for k, s in enumerate(stats):
        assert s["n"] == N
        assert s["nok"] == int(np.sum(np.any(np.abs(dev[:, k]) > TOLERANCES[k], axis=1)))
        for j, axis in enumerate(s["axes"]):
            values = dev[:, k, j]
            assert axis["mean_deviation_mm"] == pytest.approx(values.mean(), abs=1e-12)
            assert axis["std_mm"] == pytest.approx(values.std(ddof=1), rel=1e-9)
            assert axis["min_mm"] == pytest.approx(values.min())
            assert axis["max_mm"] == pytest.approx(values.max())
            t = axis["tolerance_mm"]
            sigma = values.std(ddof=1)
            assert axis["cp"] == pytest.approx(2 * t / (6 * sigma), rel=1e-9)
            assert axis["cpk"] == pytest.approx((t - abs(values.mean())) / (3 * sigma), rel=1e-9)


def test_time_range(session: Session, data: dict[str, np.ndarray]) -> None:
    start, end = START + timedelta(hours=6), START + timedelta(hours=30)  # products 1..4
    stats = dashboards.point_statistics(session, "test_cell", start, end)
    assert stats[0]["n"] == 4
    mean = data["dev"][1:5, 0, 0].mean()
    assert stats[0]["axes"][0]["mean_deviation_mm"] == pytest.approx(mean, abs=1e-12)
    with pytest.raises(InvalidError) as refused:
        dashboards.point_statistics(session, "test_cell", end, start)
    assert refused.value.field == "end"


def test_correlation_lilliefors_and_table_1(session: Session, data: dict[str, np.ndarray]) -> None:
    result = dashboards.correlation(session, "test_cell", None, None)
    assert result.products == 8
    assert len(result.per_vector) == P * 3
    hybrid, measured = data["hybrid"][:8], data["cmm"]
    deviations, correlations = [], []
    for v in result.per_vector:
        k = ["A", "B", "C", "P01", "P02", "P03"].index(v["point"])
        j = "xyz".index(v["axis"])
        d = hybrid[:, k, j] - measured[:, k, j]
        assert v["n"] == 8
        assert v["mean_deviation_mm"] == pytest.approx(d.mean(), abs=1e-12)
        r = np.corrcoef(hybrid[:, k, j], measured[:, k, j])[0, 1]
        assert v["correlation"] == pytest.approx(r, abs=1e-9)
        stat, p = lilliefors(d, dist="norm", pvalmethod="table")
        assert v["lilliefors_d"] == pytest.approx(stat, abs=1e-6)
        assert v["lilliefors_p"] == pytest.approx(p, abs=1e-4)
        deviations.append(abs(d.mean()))
        correlations.append(r)
    counts = [b["count"] for b in result.deviation_bins]
    edges = [0.1, 0.2, 0.3, 0.5]
    expected = [0] * 5
    for d_ in deviations:
        expected[next((i for i, e in enumerate(edges) if d_ <= e), 4)] += 1
    assert counts == expected
    assert sum(b["count"] for b in result.correlation_bins) == P * 3
    assert sum(b["rate"] for b in result.deviation_bins) == pytest.approx(1.0)


def test_trend_per_day(session: Session, data: dict[str, np.ndarray]) -> None:
    days = dashboards.trend(session, "test_cell", "P01", None, None, "day")
    assert [d["start"] for d in days] == [
        "2026-03-01T00:00:00Z",
        "2026-03-02T00:00:00Z",
        "2026-03-03T00:00:00Z",
    ]
    assert [d["n"] for d in days] == [4, 4, 4]
    assert days[1]["nok"] == 1  # product 5's P01 deviates 1.5 mm
    assert days[1]["mean_deviation_mm"] == pytest.approx(data["dev"][4:8, 3].mean(axis=0))
    hours = dashboards.trend(session, "test_cell", "P01", None, None, "hour")
    assert len(hours) == N
    assert hours[1]["start"] == "2026-03-01T06:00:00Z"
    with pytest.raises(InvalidError):
        dashboards.trend(session, "test_cell", "nope", None, None, "day")
    with pytest.raises(InvalidError):
        dashboards.trend(session, "test_cell", "P01", None, None, "week")


def test_ranges_mixing_whole_and_partial_days(
    session: Session, data: dict[str, np.ndarray]
) -> None:
    """Products 1..8 (6 h apart): day 1 partly, day 2 whole (rollups), day 3 partly."""
    start, end = START + timedelta(hours=6), START + timedelta(hours=54)
    stats = dashboards.point_statistics(session, "test_cell", start, end)
    values = data["dev"][1:9]
    for k, s in enumerate(stats):
        assert s["n"] == 8
        for j, axis in enumerate(s["axes"]):
            assert axis["mean_deviation_mm"] == pytest.approx(values[:, k, j].mean(), abs=1e-12)
            assert axis["std_mm"] == pytest.approx(values[:, k, j].std(ddof=1), rel=1e-9)
            assert axis["max_mm"] == pytest.approx(values[:, k, j].max())
    days = dashboards.trend(session, "test_cell", "P02", start, end, "day")
    assert [d["n"] for d in days] == [3, 4, 1]
    result = dashboards.correlation(session, "test_cell", start, end)
    assert result.products == 7  # CMM'd products are 0..7
    hybrid, measured = data["hybrid"][1:8], data["cmm"][1:8]
    for v in result.per_vector:
        k = ["A", "B", "C", "P01", "P02", "P03"].index(v["point"])
        j = "xyz".index(v["axis"])
        assert v["n"] == 7
        d = hybrid[:, k, j] - measured[:, k, j]
        assert v["mean_deviation_mm"] == pytest.approx(d.mean(), abs=1e-12)
        r = np.corrcoef(hybrid[:, k, j], measured[:, k, j])[0, 1]
        assert v["correlation"] == pytest.approx(r, abs=1e-9)
        stat, _ = lilliefors(d, dist="norm", pvalmethod="table")
        assert v["lilliefors_d"] == pytest.approx(stat, abs=1e-6)


def test_lilliefors_uses_the_latest_products(
    session: Session, data: dict[str, np.ndarray], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(dashboards, "LILLIEFORS_N", 5)
    result = dashboards.correlation(session, "test_cell", None, None)
    d = data["hybrid"][3:8, 3, 0] - data["cmm"][3:8, 3, 0]
    p01x = next(v for v in result.per_vector if (v["point"], v["axis"]) == ("P01", "x"))
    assert p01x["n"] == 8
    assert p01x["lilliefors_n"] == 5
    assert p01x["lilliefors_d"] == pytest.approx(lilliefors(d, pvalmethod="table")[0], abs=1e-6)


@pytest.mark.parametrize("start_h", [None, 6])
def test_lilliefors_sample_ends_with_the_range(
    session: Session,
    data: dict[str, np.ndarray],
    monkeypatch: pytest.MonkeyPatch,
    start_h: int | None,
) -> None:
    """The latest products before ``end``: CMM'd products 0..7, 6 h apart, end before 7."""
    monkeypatch.setattr(dashboards, "LILLIEFORS_N", 5)
    start = None if start_h is None else START + timedelta(hours=start_h)
    result = dashboards.correlation(session, "test_cell", start, START + timedelta(hours=42))
    d = data["hybrid"][2:7] - data["cmm"][2:7]
    for v in result.per_vector:
        k = ["A", "B", "C", "P01", "P02", "P03"].index(v["point"])
        j = "xyz".index(v["axis"])
        assert v["n"] == (7 if start is None else 6)
        assert v["lilliefors_n"] == 5
        stat = lilliefors(d[:, k, j], pvalmethod="table")[0]
        assert v["lilliefors_d"] == pytest.approx(stat, abs=1e-6)


def test_lilliefors_takes_all_of_a_short_range(
    session: Session, data: dict[str, np.ndarray]
) -> None:
    """Fewer CMM'd products in range than the sample size: all of them, from ``start``."""
    start, end = START + timedelta(hours=30), START + timedelta(hours=60)  # products 5..7
    result = dashboards.correlation(session, "test_cell", start, end)
    for v in result.per_vector:
        assert (v["n"], v["lilliefors_n"], v["lilliefors_p"]) == (3, 3, None)  # n < 4: no p
    result = dashboards.correlation(session, "test_cell", START + timedelta(hours=18), end)
    d = data["hybrid"][3:8] - data["cmm"][3:8]
    p01y = next(v for v in result.per_vector if (v["point"], v["axis"]) == ("P01", "y"))
    assert p01y["lilliefors_n"] == 5
    assert p01y["lilliefors_d"] == pytest.approx(
        lilliefors(d[:, 3, 1], pvalmethod="table")[0], abs=1e-6
    )


def test_a_vector_the_frame_fixes_is_a_datum_without_capability(session: Session) -> None:
    """Locating point A's axes and B's z do not vary (the 3-2-1 frame fixes them): datums,
    no Cp/Cpk; every other vector keeps its capability."""
    station, points, cals = stored_station(session)
    dev = np.random.default_rng(8).normal(0.0, 0.05, (N, len(points), 3))
    dev[:, 0, :] = 1e-13
    dev[:, 1, 2] = 0.0
    insert_products(session, station, points, cals, dev)
    stats = dashboards.point_statistics(session, "test_cell", None, None)
    datums = [(s["point"], a["axis"]) for s in stats for a in s["axes"] if a["datum"]]
    assert datums == [("A", "x"), ("A", "y"), ("A", "z"), ("B", "z")]
    for s in stats:
        for a in s["axes"]:
            assert (a["cp"] is None) == a["datum"] and (a["cpk"] is None) == a["datum"]
