"""CMM import: CSV and Q-DAS DFQ (K-field and compact value lines), matched to products."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.services import cmm
from backend.services.errors import ConflictError, InvalidError
from db.models import CmmResult
from db.session import make_engine, make_sessionmaker
from tests.services.store_builder import insert_products, stored_station

DFQ = """K0100 6
K1001 panel
K2001/1 1
K2002/1 P01.x
K2001/2 2
K2002/2 P01.y
K2001/3 3
K2002/3 P01.z
K2002/4 P02_X
K2002/5 P02_Y
K2002/6 P02 z
K0001/1 300.125
K0001/2 299.5
K0001/3 20.25
K0001/4 650.0
K0001/5 420,5
K0001/6 35.0
K0014 SN00001
K0001/1 301.0
K0001/2 298.0
K0001/3 21.0
K0001/4 651.0
K0001/5 421.0
K0001/6 36.0
K0014/1 SN00002
"""


def test_parse_dfq_k_fields() -> None:
    rows = cmm.parse_dfq(DFQ)
    assert [(r.serial, r.point, r.xyz_mm) for r in rows] == [
        ("SN00001", "P01", (300.125, 299.5, 20.25)),
        ("SN00001", "P02", (650.0, 420.5, 35.0)),
        ("SN00002", "P01", (301.0, 298.0, 21.0)),
        ("SN00002", "P02", (651.0, 421.0, 36.0)),
    ]


def test_parse_dfq_compact_value_lines() -> None:
    header = "\n".join(DFQ.splitlines()[:11])
    line = "\x14".join(f"{v}\x0f0\x0f01.03.2026/10:00:00" for v in (1, 2, 3, 4, 5, 6))
    rows = cmm.parse_dfq(f"{header}\n{line}\nK0014 SN9\n{line}\nK0014 SN10\n")
    assert [(r.serial, r.point, r.xyz_mm) for r in rows] == [
        ("SN9", "P01", (1.0, 2.0, 3.0)),
        ("SN9", "P02", (4.0, 5.0, 6.0)),
        ("SN10", "P01", (1.0, 2.0, 3.0)),
        ("SN10", "P02", (4.0, 5.0, 6.0)),
    ]
    with pytest.raises(InvalidError):
        cmm.parse_dfq(f"{header}\n{line}\n")


@pytest.mark.parametrize(
    ("text", "field", "says"),
    [
        ("K2002/1 P01.x\nK0001/1 abc\nK0014 S\n", "line 2", "not a number"),
        ("K2002/1 P01.q\n", "line 1", "is not <point>.<axis>"),
        ("K2002/1 P01.x\nK0001/1 nan\nK0014 S\n", "line 2", "NaN"),
        ("K2002/1 P01.x\nK0001/1 1.0\nK0014 S\n", "line 2", "lacks an axis"),
        ("hello\n", "line 1", "not a K-field line"),
    ],
)
def test_parse_dfq_refusals_name_the_line(text: str, field: str, says: str) -> None:
    with pytest.raises(InvalidError) as refused:
        cmm.parse_dfq(text)
    assert refused.value.field == field
    assert says in refused.value.message


def test_parse_csv() -> None:
    rows = cmm.parse_csv("serial,point,x,y,z,cycle\nSN1,P01,1,2,3,\nSN1,P02,4,5,6,7\n")
    assert [(r.serial, r.point, r.xyz_mm, r.cycle) for r in rows] == [
        ("SN1", "P01", (1.0, 2.0, 3.0), None),
        ("SN1", "P02", (4.0, 5.0, 6.0), 7),
    ]
    with pytest.raises(InvalidError) as refused:
        cmm.parse_csv("serial,point,x,y\n")
    assert "z" in refused.value.message
    with pytest.raises(InvalidError) as refused:
        cmm.parse_csv("serial,point,x,y,z\nSN1,P01,1,inf,3\n")
    assert refused.value.field == "line 2.y"


@pytest.fixture
def session(migrated_url: str) -> Iterator[Session]:
    engine = make_engine(migrated_url)
    with make_sessionmaker(engine)() as s:
        station, points, cals = stored_station(s)
        insert_products(s, station, points, cals, np.zeros((3, len(points), 3)))
        yield s
    engine.dispose()


def test_import_file_stores_and_is_idempotent(session: Session) -> None:
    summary = cmm.import_file(session, "test_cell", "run.dfq", DFQ.encode())
    assert (summary.products, summary.points, summary.unchanged) == (2, 4, 0)
    stored = session.execute(select(CmmResult.x, CmmResult.y, CmmResult.z)).all()
    assert (300.125, 299.5, 20.25) in stored
    again = cmm.import_file(session, "test_cell", "run.dfq", DFQ.encode())
    assert (again.points, again.unchanged) == (0, 4)
    with pytest.raises(ConflictError):
        cmm.import_file(session, "test_cell", "run.dfq", DFQ.replace("300.125", "300.2").encode())


def test_import_refuses_unknown_products_and_points(session: Session) -> None:
    with pytest.raises(InvalidError) as refused:
        cmm.import_file(session, "test_cell", "a.csv", b"serial,point,x,y,z\nSN77,P01,1,2,3\n")
    assert refused.value.field == "line 2.serial"
    with pytest.raises(InvalidError) as refused:
        cmm.import_file(session, "test_cell", "a.csv", b"serial,point,x,y,z\nSN00001,P99,1,2,3\n")
    assert refused.value.field == "line 2.point"
    with pytest.raises(InvalidError) as refused:
        cmm.import_file(session, "test_cell", "a.txt", b"x")
    assert refused.value.field == "file"
