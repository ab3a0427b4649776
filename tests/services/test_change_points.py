"""The change-point test on a store of simulated products: a knocked sensor is named with
the product from which it moved, no other sensor is, and a recalibration is a known change.

The line: the paper's cell (seed 4) with its ten stationary sensors and two of its flexible
points (the other 46 would only slow the simulation: each is a robot move), 100 products a
day (one every 14.4 min, so a day is 100 products), judged through the real ingest with
the cell's true poses in force. Stationary sensor S05 is knocked by 0.5 mm along its x and
0.1 deg about its y (``SimulatedCell.knock_sensor``) before product ``P = 250``.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from functools import cache

import numpy as np
import pytest
from sqlalchemy.orm import Session

from backend.engine.change_point import DEFAULT_PARAMS, CusumParams
from backend.services import calibrations, inspection
from backend.services.change_points import change_points, station_change_points
from backend.services.errors import InvalidError, NotFoundError
from backend.services.stations import get_sensor, get_station, import_station, spec_from_config
from backend.sim.cell import ProductReading, SimulatedCell
from backend.station.config import StationConfig, load_station
from tests.utils.seed import put_all_in_force, put_in_force

SEED = 4
PER_DAY = 100
P = 250
PRODUCTS = P + PER_DAY
KNOCKED = "S05"
START = datetime(2026, 6, 1, tzinfo=UTC)


def line_station() -> StationConfig:
    config = load_station()
    flexible = [p for p in config.points if p.sensor == config.flexible_sensor.name][:2]
    points = [p for p in config.points if p.sensor != config.flexible_sensor.name or p in flexible]
    return config.model_copy(update={"points": tuple(points)})


@cache
def simulated_line() -> tuple[list[ProductReading], dict[str, np.ndarray], np.ndarray]:
    """The line's readings, the true poses before the knock, and the knocked sensor's after."""
    cell = SimulatedCell(line_station(), SEED)
    truth = {cell.station.flexible_sensor.name: cell.truth.T_flange_flex}
    truth.update({k: v.copy() for k, v in cell.truth.T_base_sensor.items()})
    products, knocked = [], truth[KNOCKED]
    for i in range(PRODUCTS):
        if i == P:
            knocked = cell.knock_sensor(KNOCKED, np.array([0.5, 0.0, 0.0]), np.array([0, 0.1, 0]))
        products.append(cell.measure_product(f"L{i:04d}", SEED, day=i / PER_DAY))
    return products, truth, knocked


def run_line(
    session: Session, recalibrate_at_knock: bool, correction: tuple[int, bool] | None = None
) -> int:
    """Import the line's station, put its truth in force, ingest the products; the
    station's id. With ``recalibrate_at_knock`` the knocked mount is put in force for S05
    at product ``P``, as a technician's recalibration would. ``correction`` ``(i, master)``:
    before product ``i`` S05's pose moved by 0.02 mm along base x and put in force, as a
    master check's update (``master``: its ``inputs`` name the check and the parent) or as
    a plain recalibration."""
    config = line_station()
    products, truth, knocked = simulated_line()
    station = import_station(session, spec_from_config(config))
    put_all_in_force(session, station.id, lambda name: truth[name], who="t", reason="truth")
    for i, product in enumerate(products):
        if i == P and recalibrate_at_knock:
            put_in_force(session, config.name, KNOCKED, knocked, who="t", reason="knocked")
        if correction is not None and i == correction[0]:
            sensor = get_sensor(session, station.id, KNOCKED)
            parent = calibrations.active_calibration_id(session, sensor.id)
            T = truth[KNOCKED].copy()
            T[0, 3] += 0.02
            inputs = (
                {"master_check_id": 1, "parent_calibration_id": parent} if correction[1] else {}
            )
            made = calibrations.record_calibration(
                session, sensor, T.tolist(), inputs=inputs, result={}, residuals=[],
                residual_rms=None, warnings=[], who="t",
            )  # fmt: skip
            calibrations.activate(session, made.id, "t", "master check")
        inspection.ingest_product(
            session,
            config.name,
            product.serial,
            1,
            START + i * timedelta(days=1) / PER_DAY,
            [
                inspection.Reading(
                    r.point,
                    (float(r.p_sensor_mm[0]), float(r.p_sensor_mm[1]), float(r.p_sensor_mm[2])),
                    None if r.T_base_flange is None else r.T_base_flange.tolist(),
                    r.sensor,
                )
                for r in product.readings
            ],
            {},
        )
    session.commit()
    return int(station.id)


def test_the_knocked_sensor_is_named_from_the_product_it_moved(session: Session) -> None:
    station_id = run_line(session, recalibrate_at_knock=False)
    found = {s.sensor: s for s in change_points(session, station_id)}
    assert set(found) == {"flex", *(f"S{i:02d}" for i in range(1, 11))}
    knocked = found[KNOCKED]
    assert knocked.status == "changed"
    assert knocked.changed_from is not None and knocked.alarm_at is not None
    # within a day's products of the knock, and its start to a few products
    change = int(knocked.changed_from.serial[1:])
    alarm = int(knocked.alarm_at.serial[1:])
    assert abs(change - P) <= 5
    assert P <= alarm < P + PER_DAY
    assert knocked.changed_from.measured_at == START + change * timedelta(days=1) / PER_DAY
    assert knocked.products == PRODUCTS and knocked.first is not None
    assert knocked.first.serial == "L0000"
    # the shift: what the knock does to the point in the base frame (the simulator's truth)
    products, truth, moved = simulated_line()
    p_sensor = np.mean(
        [r.p_sensor_mm for p in products[P:] for r in p.readings if r.sensor == KNOCKED], axis=0
    )
    assert knocked.shift_mm is not None
    expected = truth[KNOCKED][:3, :3] @ p_sensor - moved[:3, :3] @ p_sensor
    expected += truth[KNOCKED][:3, 3] - moved[:3, 3]
    assert np.linalg.norm(expected) > 0.3
    np.testing.assert_allclose(knocked.shift_mm, expected, atol=0.1)
    assert knocked.axis == "xyz"[int(np.argmax(np.abs(expected)))]
    assert max(knocked.upper[-1] + knocked.lower[-1]) > DEFAULT_PARAMS.h
    others = {name: s.status for name, s in found.items() if name != KNOCKED}
    assert others == dict.fromkeys(others, "in control")
    for s in found.values():
        assert len(s.upper) == len(s.lower) == PRODUCTS - DEFAULT_PARAMS.reference_products
        assert s.series_start == DEFAULT_PARAMS.reference_products
    # a window of the latest 300 products: the reference is products 50-249, the same knock
    windowed = {s.sensor: s for s in change_points(session, station_id, series=7, window=300)}
    assert windowed[KNOCKED].products == 300 and windowed[KNOCKED].first is not None
    assert windowed[KNOCKED].first.serial == "L0050"
    assert windowed[KNOCKED].changed_from is not None
    assert abs(int(windowed[KNOCKED].changed_from.serial[1:]) - P) <= 5
    assert len(windowed[KNOCKED].upper) == 7 and windowed[KNOCKED].series_start == 293
    assert [s.sensor for s in windowed.values() if s.status == "changed"] == [KNOCKED]


def test_a_recalibration_restarts_the_baseline(session: Session) -> None:
    station_id = run_line(session, recalibrate_at_knock=True)
    found = {s.sensor: s for s in change_points(session, station_id)}
    knocked = found[KNOCKED]
    # the recalibrated sensor is tested only on its new calibration's products
    assert knocked.status == "not enough products"
    assert knocked.products == PER_DAY and knocked.first is not None
    assert knocked.first.serial == f"L{P:04d}"
    assert knocked.upper == [] and knocked.changed_from is None
    # with a reference short enough to test them, they are in control, where the same
    # products under the old calibration are a change
    short = CusumParams(0.5, DEFAULT_PARAMS.h, 50, 25, DEFAULT_PARAMS.arl0)
    again = {s.sensor: s for s in change_points(session, station_id, short)}
    assert again[KNOCKED].status == "in control"
    assert again[KNOCKED].calibration_id != found["S04"].calibration_id
    assert all(s.status == "in control" for s in again.values())


@pytest.mark.parametrize("master", [True, False])
def test_a_master_checks_correction_continues_the_test(session: Session, master: bool) -> None:
    """A master check's small correction (its calibration names the check and its parent)
    continues the sensor's test, so the knock 100 products later is still named; a plain
    recalibration at the same product restarts it, too late to have its reference."""
    station_id = run_line(session, recalibrate_at_knock=False, correction=(P - 100, master))
    knocked = {s.sensor: s for s in change_points(session, station_id)}[KNOCKED]
    if not master:
        assert knocked.status == "not enough products" and knocked.products == 200
        return
    assert knocked.status == "changed" and knocked.products == PRODUCTS
    assert knocked.changed_from is not None and abs(int(knocked.changed_from.serial[1:]) - P) <= 5
    assert knocked.alarm_at is not None and int(knocked.alarm_at.serial[1:]) < P + PER_DAY


def test_the_station_answer_and_its_refusals(session: Session) -> None:
    config = line_station()
    station = import_station(session, spec_from_config(config))
    put_all_in_force(
        session, station.id, lambda name: config.sensor(name).design_pose(), who="t", reason="d"
    )
    session.commit()
    answer = station_change_points(session, config.name, series=5)
    assert answer["station"] == config.name and answer["changed"] == []
    assert answer["limits"] == {
        "k": 0.5,
        "h": DEFAULT_PARAMS.h,
        "reference_products": 200,
        "lag_products": 25,
        "arl0_products": 500_000.0,
    }
    assert [s["status"] for s in answer["sensors"]] == ["not enough products"] * 11
    assert all(s["products"] == 0 and s["first"] is None for s in answer["sensors"])
    with pytest.raises(NotFoundError) as missing:
        station_change_points(session, "nowhere")
    assert missing.value.field == "station"
    bad = CusumParams(0.5, 18.0, 5, 25, 5e5)
    with pytest.raises(InvalidError) as refused:
        change_points(session, get_station(session, config.name).id, bad)
    assert refused.value.field == "reference_products"
