"""MSA studies over stored products, on both stores: per point and axis from the
compensated values, checked against statistics computed here another way; datums, vectors
that do not vary, the worst first; every refusal names its field."""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest
from sqlalchemy.orm import Session

from backend.services import msa
from backend.services.errors import InvalidError, NotFoundError
from backend.services.stations import import_station, spec_from_yaml
from db.models import FeaturePoint
from tests.services.station_builder import POINTS, station_yaml
from tests.services.store_builder import insert_products, stored_station

#: Per point: the gauge's repeatability (mm) in the products made below.
SIGMA = {"A": 0.004, "B": 0.0, "C": 0.004, "P01": 0.01, "P02": 0.0, "P03": 0.1}
#: The 3-2-1 axes (equal to nominal by construction).
DATUM = {"A": "yz", "B": "xyz", "C": "z"}
OFFSET_MM = 0.05  # the offset set in force adds this to every compensated value
NAMES = [p[0] for p in POINTS]  # the station's points, in their order


def _deviations(rng: np.random.Generator, n: int) -> np.ndarray:
    """n products' deviations from nominal: noise of SIGMA on the free axes, 0 on the
    datums; P02 constant at +0.02 (a vector that does not vary)."""
    dev = np.zeros((n, len(NAMES), 3))
    for k, name in enumerate(NAMES):
        for a, axis in enumerate("xyz"):
            if axis not in DATUM.get(name, ""):
                dev[:, k, a] = SIGMA[name] * rng.standard_normal(n)
        if name == "P02":
            dev[:, k, :] = 0.02
    return dev


def _store(session: Session, dev: np.ndarray, names: list[tuple[str, int]]):
    station, points, cals = stored_station(session)
    assert [p.name for p in points] == NAMES
    offset = np.full((len(points), 3), OFFSET_MM)
    ids = insert_products(session, station, points, cals, dev, comp_offset_mm=offset, names=names)
    return station, points, ids


def _nominal(p: FeaturePoint) -> np.ndarray:
    return np.array([p.nominal_x, p.nominal_y, p.nominal_z])


def test_type1_per_point_and_axis(session: Session) -> None:
    dev = _deviations(np.random.default_rng(7), 30)
    station, points, ids = _store(session, dev, [("MASTER", c) for c in range(1, 31)])
    comp = {p.name: _nominal(p) for p in points}
    reference = {p.name: (_nominal(p) + 0.001).tolist() for p in points if p.name != "B"}
    row = msa.create_study(
        session, station.name, "qe", "type1", serial="MASTER", reference_mm=reference
    )
    assert row.product_ids == ids and row.study == "type1"
    vectors = {(v["point"], v["axis"]): v for v in row.result}
    assert len(vectors) == 6 * 3
    by_point = {p.name: p for p in points}
    for (name, axis), v in vectors.items():
        a = "xyz".index(axis)
        point = by_point[name]
        assert v["tolerance_mm"] == 2 * (point.tol_x, point.tol_y, point.tol_z)[a]
        if axis in DATUM.get(name, ""):
            assert v["datum"] and v["verdict"] is None and "3-2-1" in v["reason"]
            continue
        if name == "P02":  # every value equal: refused by the engine, listed with why
            assert v["verdict"] is None and "do not vary" in v["reason"] and not v["datum"]
            continue
        series = (comp[name][a] + OFFSET_MM + dev[:, NAMES.index(name), a]).tolist()
        s = statistics.stdev(series)
        bias = statistics.fmean(series) - reference[name][a]
        T = v["tolerance_mm"]
        assert v["n"] == 30
        assert v["std_mm"] == pytest.approx(s, rel=1e-9)
        assert v["bias_mm"] == pytest.approx(bias, rel=1e-6, abs=1e-12)
        assert v["cg"] == pytest.approx(0.2 * T / (6 * s), rel=1e-9)
        assert v["cgk"] == pytest.approx((0.1 * T - abs(bias)) / (3 * s), rel=1e-9)
        capable = v["cg"] >= 1.33 and v["cgk"] >= 1.33
        assert v["verdict"] == ("capable" if capable else "not capable")
    # The compensated values are studied: the bias carries the offset in force.
    assert vectors[("P01", "x")]["bias_mm"] == pytest.approx(
        OFFSET_MM - 0.001 + dev[:, 3, 0].mean(), abs=1e-9
    )
    # P03 (s = 0.1 mm against 1.6 mm) is not capable, P01 and A are; the worst first.
    assert {vectors[("P03", a)]["verdict"] for a in "xyz"} == {"not capable"}
    assert vectors[("P01", "x")]["verdict"] == vectors[("A", "x")]["verdict"] == "capable"
    assert row.verdict == "not capable"
    assert row.result[0]["point"] == "P03"
    judged = [v for v in row.result if v["verdict"] is not None]
    worst = [min(v["cg"], v["cgk"]) for v in judged]
    assert worst == sorted(worst)
    assert [v["verdict"] is None for v in row.result] == sorted(
        v["verdict"] is None for v in row.result
    )
    assert msa.counts(row) == {
        "not capable": 3,
        "capable": 6,
        "datum": 6,
        "not analysed": 3,
    }
    assert msa.get_study(session, station.name, row.id) is row


def test_grr_per_point_and_axis(session: Session) -> None:
    parts, repeats = 5, 3
    rng = np.random.default_rng(11)
    part_spread = 0.2 * rng.standard_normal((parts, 1, 3))
    dev = _deviations(rng, parts * repeats).reshape(parts, repeats, len(NAMES), 3)
    for k, name in enumerate(NAMES):
        for a, axis in enumerate("xyz"):
            if axis not in DATUM.get(name, ""):
                dev[:, :, k, a] += part_spread[:, :, a]
    dev = dev.reshape(parts * repeats, len(NAMES), 3)
    names = [(f"PART{i}", c) for i in range(parts) for c in range(1, repeats + 1)]
    station, points, ids = _store(session, dev, names)
    row = msa.create_study(
        session, station.name, "qe", "grr", serials=[f"PART{i}" for i in range(parts)]
    )
    assert row.product_ids == [ids[i * repeats : (i + 1) * repeats] for i in range(parts)]
    vectors = {(v["point"], v["axis"]): v for v in row.result}
    for k, p in enumerate(points):
        for a, axis in enumerate("xyz"):
            v = vectors[(p.name, axis)]
            if axis in DATUM.get(p.name, ""):
                assert v["datum"] and v["verdict"] is None
                continue
            if p.name == "P02":  # constant within each part: below
                continue
            table = dev[:, k, a].reshape(parts, repeats)
            # Pooled within-part variance and the variance of the part means.
            ev2 = np.mean([statistics.variance(row_) for row_ in table.tolist()])
            ms_parts = repeats * statistics.variance(table.mean(axis=1).tolist())
            pv = math.sqrt(max(0.0, (ms_parts - ev2) / repeats))
            ev = math.sqrt(ev2)
            T = v["tolerance_mm"]
            assert v["parts"] == parts and v["repeats"] == repeats
            assert v["ev_mm"] == pytest.approx(ev, rel=1e-7)
            assert v["pv_mm"] == pytest.approx(pv, rel=1e-7)
            assert v["grr_percent_tolerance"] == pytest.approx(600 * ev / T, rel=1e-7)
            assert v["ndc"] == math.floor(1.41 * pv / ev)
    # B.x etc. are datums; P02 varies by part only (its noise is constant): EV = 0, refused.
    assert vectors[("P02", "x")]["verdict"] is None
    assert "EV = GRR = 0" in vectors[("P02", "x")]["reason"]
    # P03's repeatability 0.1 mm against T = 1.6 mm: 6 * 0.1 / 1.6 = 37.5 %, unacceptable.
    assert row.verdict == "unacceptable" and row.result[0]["point"] == "P03"
    percents = [v["grr_percent_tolerance"] for v in row.result if v["verdict"] is not None]
    assert percents == sorted(percents, reverse=True)
    assert {v["verdict"] for v in row.result} >= {"acceptable", "unacceptable"}
    # The same by product ids, one list per part, and with one tolerance for every axis.
    again = msa.create_study(
        session, station.name, "qe", "grr", product_ids=row.product_ids, tolerance_mm=10.0
    )
    assert all(v["tolerance_mm"] == 10.0 for v in again.result)
    assert again.verdict == "acceptable"
    assert [s.id for s in msa.studies_of(session, station.name)] == [again.id, row.id]


def _refused(call, field: str, message: str) -> None:
    with pytest.raises(InvalidError, match=message) as info:
        call()
    assert info.value.field == field


def test_refusals_name_the_field(session: Session) -> None:
    names = [("MASTER", c) for c in range(1, 25)] + [("P1", 1), ("P1", 2), ("P2", 1)]
    names += [("P3", 1), ("P3", 2), ("P3", 3)]
    rng = np.random.default_rng(3)
    station, points, ids = _store(session, _deviations(rng, len(names)), names)
    ref = {p.name: [0.0, 0.0, 0.0] for p in points}
    s = station.name

    def create(study: str, **kwargs):
        return lambda: msa.create_study(session, s, "qe", study, **kwargs)

    _refused(create("type2"), "study", "unknown study")
    _refused(create("type1", serial="MASTER", reference_mm=ref), "serial", "at least 25")
    _refused(create("type1", serial="NONE", reference_mm=ref), "serial", "no product")
    _refused(create("type1", reference_mm=ref), "serial", "one")
    _refused(create("type1", serial="MASTER", product_ids=ids, reference_mm=ref), "serial", "one")
    _refused(create("type1", product_ids=ids[:25]), "reference_mm", "reference")
    _refused(
        create("type1", product_ids=ids[:25], reference_mm={"P01": [0, 0, 0]}),
        "reference_mm.A",
        "no reference",
    )
    _refused(
        create("type1", product_ids=ids[:25], reference_mm={**ref, "Z9": [0, 0, 0]}),
        "reference_mm.Z9",
        "no point",
    )
    _refused(
        create("type1", product_ids=ids[:25], reference_mm={**ref, "A": [0, 0]}),
        "reference_mm.A",
        r"\[x, y, z\]",
    )
    _refused(
        create("type1", product_ids=[*ids[:24], ids[0]], reference_mm=ref),
        "product_ids[24]",
        "twice",
    )
    _refused(
        create("type1", product_ids=[*ids[:24], 10**6], reference_mm=ref),
        "product_ids[24]",
        "no product",
    )
    _refused(
        create("type1", product_ids=ids[:25], reference_mm=ref, points=["A", "Q"]),
        "points[1]",
        "no point",
    )
    _refused(
        create("type1", product_ids=ids[:25], reference_mm=ref, tolerance_mm=0.0),
        "tolerance_mm",
        "positive",
    )
    # Gauge R&R: too few parts, unbalanced, one repeat, a flat list, nothing analysable.
    _refused(create("grr", serials=["P1"]), "serials", "at least 2")
    _refused(create("grr", serials=["P1", "P3"]), "serials[1]", "balanced")
    _refused(create("grr", serials=["P1", "P1"]), "serials", "twice")
    _refused(create("grr", serials=["P1", "NONE"]), "serials[1]", "no product")
    _refused(create("grr", product_ids=[[ids[0]], [ids[1]]]), "product_ids[0]", "at least 2")
    _refused(create("grr", product_ids=ids[:4]), "product_ids[0]", "one list per part")
    _refused(
        create("grr", product_ids=[[ids[0], ids[1]], [ids[2], ids[0]]]),
        "product_ids[1][1]",
        "twice",
    )
    _refused(create("grr", serials=["P1", "P3"], points=["B"]), "serials[1]", "balanced")
    # Only B (a datum in every axis): nothing to analyse.
    _refused(
        create("grr", product_ids=[ids[24:26], ids[27:29]], points=["B"]),
        "product_ids",
        "no point and axis",
    )
    with pytest.raises(NotFoundError) as info:
        msa.get_study(session, s, 10**6)
    assert info.value.field == "msa_study"


def test_a_study_of_another_station_is_not_found(session: Session) -> None:
    rng = np.random.default_rng(5)
    names = [(f"P{i}", c) for i in range(2) for c in (1, 2)]
    station, _, ids = _store(session, _deviations(rng, 4), names)
    row = msa.create_study(session, station.name, "qe", "grr", serials=["P0", "P1"])
    other = import_station(session, spec_from_yaml(station_yaml("other_cell")))
    with pytest.raises(NotFoundError):
        msa.get_study(session, other.name, row.id)
    # Nor may a study name another station's products.
    _refused(
        lambda: msa.create_study(session, other.name, "qe", "grr", product_ids=[ids[:2], ids[2:]]),
        "product_ids[0][0]",
        "no product",
    )
