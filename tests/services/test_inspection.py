"""Ingest at the service level: flange poses refused with their reading's field."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from sqlalchemy.orm import Session

from backend.engine.errors import InputError
from backend.services import calibrations, inspection
from backend.services.stations import get_sensor, import_station, spec_from_yaml
from db.session import make_engine, make_sessionmaker
from tests.services.station_builder import FLEXIBLE, STATIONARY, readings, station_yaml, truth


@pytest.fixture
def session(migrated_url: str) -> Iterator[Session]:
    engine = make_engine(migrated_url)
    t = truth()
    poses = {FLEXIBLE: t.T_flange_sensor, **t.T_base_sensor}
    with make_sessionmaker(engine)() as s:
        station = import_station(s, spec_from_yaml(station_yaml()))
        for name in (FLEXIBLE, *STATIONARY):
            made = calibrations.record_calibration(
                s, get_sensor(s, station.id, name), poses[name].tolist(), inputs={}, result={},
                residuals=[], residual_rms=None, warnings=[], who="t",
            )  # fmt: skip
            calibrations.activate(s, made.id, "t", "truth")
        yield s
    engine.dispose()


def _readings(change: object) -> list[inspection.Reading]:
    out = []
    for k, r in enumerate(readings(truth())):
        pose = change if k == 4 else r.get("T_base_flange")
        out.append(inspection.Reading(r["point"], tuple(r["p_sensor_mm"]), pose))
    return out


@pytest.mark.parametrize(
    "pose",
    [
        [[1, 0, 0], [0, 1, 0]],  # ragged
        [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]],  # last row
        (np.eye(4) * 2).tolist(),  # not a rotation
        {"xyzabc": [0, 0, 0, 0, 0]},  # five numbers
        "identity",
    ],
)
def test_bad_flange_poses_name_their_reading(session: Session, pose: object) -> None:
    with pytest.raises(InputError) as refused:
        inspection.ingest_product(session, "test_cell", "X", 1, None, _readings(pose), {})
    assert refused.value.field.startswith("readings[4].T_base_flange")


def test_an_xyzabc_flange_pose_gives_the_same_product(session: Session) -> None:
    from backend.engine.frames import xyzabc_from_transform

    good = readings(truth())
    T = np.asarray(good[4]["T_base_flange"])
    as_xyzabc = {"xyzabc": [float(v) for v in xyzabc_from_transform(T)]}
    a = inspection.ingest_product(session, "test_cell", "A", 1, None, _readings(T.tolist()), {})
    b = inspection.ingest_product(session, "test_cell", "B", 1, None, _readings(as_xyzabc), {})
    for p, q in zip(a.body["points"], b.body["points"], strict=True):
        assert p["work_mm"] == pytest.approx(q["work_mm"], abs=1e-9)
