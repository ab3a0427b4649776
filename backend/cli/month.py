"""``hvi sim month``: a simulated month through the whole station (issue 15, part 3).

One simulated cell (:class:`backend.sim.driver.SimDriver`, drawn from the seed) feeds two
stations in one real store (a temporary SQLite migrated with Alembic, or ``DATABASE_URL``):
the *watched* station and the *baseline*, the same month without the watch. Both get
exactly the same data (the robot and cameras are driven once; what the baseline's flows
ask of the cell is replayed to it from a :class:`Tape`), through the services a real
station runs, never the simulator's truth:

1. day 0: each station commissioned as ``hvi run`` commissions the demo
   (:func:`backend.services.demo.commission`: the hand-eye from the sphere's ten scans,
   the robot calibration from 60 scans of both spheres, each stationary sensor from the
   hole target), all activated (audited);
2. every day, ``per_day`` products measured by the cell (the PLC bridge's
   ``SimulatedCell.measure_product``, the shop warming as the simulator has it) and
   posted to both stations (:func:`backend.services.inspection.record_product`); the
   simulated CMM's reading of each part (:meth:`SimulatedCell.cmm_measure`) grades it;
3. on ``swap_day``, before its first product, the flexible sensor replaced (its mount moved
   by a few mm and degrees, :meth:`SimulatedCell.replace_flexible_sensor`) and both
   stations recalibrated by the wizard's own main path (:func:`wizard_recalibration`:
   Propose scan plan, Scan all, Solve hand-eye, Target mounted, Capture, Solve stationary
   sensors, a reason, Activate; the same cell and session calls the wizard's REST calls
   make);
4. on ``knock_day``, half-way through its products, one stationary sensor knocked (about
   0.5 mm and 0.1 deg, :meth:`SimulatedCell.knock_sensor`).

Only the watched station runs the watch: a drift check at the start of every day from
day 1 (:func:`drift_check`, put in force by itself when it is out and plausible: the
station's ``drift_check.auto_apply``), the change-point test every
:data:`CHANGE_POINT_EVERY` products (:func:`changed_sensors`), and a technician's answer
to a stationary sensor's change point (:func:`stationary_recalibration`), and a master-part
check every ``master_every_days`` at the day's start after the drift check
(:func:`master_check` against the reference of :func:`master_reference`, recorded right
after commissioning; a plausible update of a stationary sensor out of its limit put in
force by itself: ``master_check.auto_apply``). :class:`Watch`
keeps its alarms and what each is put down to (the knock, the swap, or nothing: a false
alarm).

Each week's grade: for each of the 3 P vectors (point and axis; the paper's 174 for its
58 points) the mean over the week's products of |hybrid - CMM|, with the hybrid the
product's work-frame point as the station judged it (no CMM offsets in force), and the
fractions of vectors within 0.3 mm and 0.5 mm.
"""

from __future__ import annotations

import functools
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from backend.engine.change_point import CHANGED, DEFAULT_PARAMS, CusumParams
from backend.engine.errors import InputError
from backend.engine.frames import FloatArray
from backend.services import (
    calibrations,
    change_points,
    demo,
    drift_checks,
    inspection,
    master_checks,
    sessions,
    stations,
)
from backend.services.cell import CellService, profile_json
from backend.services.times import utc
from backend.settings import Settings
from backend.sim.cell import ProductReading, SimulatedCell
from backend.sim.driver import SimDriver
from backend.station.config import MasterCheckConfig, StationConfig
from backend.station.driver import DriverProxy, StationDriver
from db.migrate import upgrade
from db.models import Station
from db.session import make_engine, make_sessionmaker, transaction

#: Who the month's calibrations and audit events name.
WHO = "hvi sim month"
#: The month's first product (day 0, 00:00 UTC); products carry their simulated time.
START = datetime(2026, 1, 5, tzinfo=UTC)
#: The grading bounds of the issue's targets, mm.
BOUNDS_MM = (0.3, 0.5)
#: Where :func:`run_month` says how the month goes, one line a step.
Progress = Callable[[str], None]


@dataclass(frozen=True)
class MonthPlan:
    """What happens in the month (days from the commissioning, mm, deg).

    Attributes
    ----------
    seed : int
        The simulated cell's seed (robot errors, mounts, parts, noise).
    days : int
        Production days (a week is 7; the default four weeks).
    per_day : int
        Products a day, spread evenly over the day.
    swap_day : int or None
        The day the flexible sensor is replaced, before the day's first product; ``None``:
        never.
    knock_day : int or None
        The day ``knock_sensor`` is knocked, after half the day's products; ``None``:
        never.
    """

    seed: int
    days: int = 28
    per_day: int = 24
    swap_day: int | None = 10
    swap_translation_mm: tuple[float, float, float] = (2.0, -1.5, 1.0)
    swap_rotation_deg: tuple[float, float, float] = (1.0, -0.5, 0.8)
    knock_day: int | None = 20
    knock_sensor: str = "S07"
    knock_translation_mm: tuple[float, float, float] = (0.3, 0.4, 0.0)
    knock_rotation_deg: tuple[float, float, float] = (0.0, 0.1, 0.0)
    reference_products: int = DEFAULT_PARAMS.reference_products
    #: The watched station checks its master part every this many days (0: never).
    master_every_days: int = 1

    @property
    def cusum(self) -> CusumParams:
        """The change-point test's settings: the station's, with this reference window
        (the moving reference's lag at most half of it)."""
        lag = min(DEFAULT_PARAMS.lag_products, self.reference_products // 2)
        return replace(DEFAULT_PARAMS, reference_products=self.reference_products, lag_products=lag)

    def check(self, station: StationConfig) -> None:
        """:class:`InputError` naming the option that cannot make a month of ``station``."""
        if self.seed < 0:
            raise InputError("the seed is a whole number >= 0", "seed")
        if self.days < 1:
            raise InputError("a month has at least one day", "days")
        if self.per_day < 1:
            raise InputError("a day has at least one product", "per_day")
        if self.master_every_days < 0:
            raise InputError("master_every_days is a whole number >= 0", "master_every_days")
        if self.reference_products < 10:
            raise InputError("the reference window needs at least 10 products",
                             "reference_products")  # fmt: skip
        for name, day in (("swap_day", self.swap_day), ("knock_day", self.knock_day)):
            if day is not None and not 1 <= day < self.days:
                raise InputError(f"{name} must be a day of the month after day 0 (1 to "
                                 f"{self.days - 1})", name)  # fmt: skip
        if self.knock_day is not None:
            try:
                kind = station.sensor(self.knock_sensor).kind
            except InputError as exc:
                raise InputError(exc.message, "knock_sensor") from exc
            if kind != "stationary":
                raise InputError(f"{self.knock_sensor} is not a stationary sensor", "knock_sensor")


class Tape(DriverProxy):
    """A driver that records what its cell answers, or replays it without the cell.

    The baseline station must see the very data the watched one saw: the first flow
    through the tape records every answer (:meth:`recording`); the same flow run again
    for the other station (:meth:`replaying`) gets those answers in the same order, and a
    call out of order is an error. Outside both it passes every call through.
    ``station`` is the configuration the store's station has (its own name).
    """

    def __init__(self, driver: StationDriver, station: StationConfig) -> None:
        super().__init__(driver)
        self._station = station
        self._tape: list[tuple[str, Any]] = []
        self._mode = "through"

    @property
    def station(self) -> StationConfig:
        return self._station

    @contextmanager
    def recording(self) -> Iterator[list[tuple[str, Any]]]:
        """Record the cell's answers (the list yielded) while the block runs."""
        self._tape, self._mode = [], "record"
        try:
            yield self._tape
        finally:
            self._mode = "through"

    @contextmanager
    def replaying(self, answers: Sequence[tuple[str, Any]]) -> Iterator[None]:
        """Answer from ``answers`` (a recording) while the block runs, each once."""
        self._tape, self._mode = list(answers), "replay"
        try:
            yield
            if self._tape:
                raise AssertionError(f"{len(self._tape)} recorded answers were not asked for")
        finally:
            self._mode, self._tape = "through", []

    def _call(self, name: str, *args: Any) -> Any:
        if self._mode == "replay":
            if not self._tape or self._tape[0][0] != name:
                expected = self._tape[0][0] if self._tape else "nothing"
                raise AssertionError(f"replay asked for {name}, the tape has {expected}")
            return self._tape.pop(0)[1]
        answer = getattr(self.driver, name)(*args)
        if self._mode == "record":
            self._tape.append((name, answer))
        return answer

    def move_to_pose(self, T_base_flange: FloatArray) -> None:
        self._call("move_to_pose", T_base_flange)

    def move_to_joints(self, joints_deg: FloatArray) -> None:
        self._call("move_to_joints", joints_deg)

    def read_flange_pose(self) -> FloatArray:
        answer: FloatArray = self._call("read_flange_pose")
        return answer

    def read_joints(self) -> FloatArray:
        answer: FloatArray = self._call("read_joints")
        return answer

    def capture_profile(self, sensor: str) -> FloatArray:
        answer: FloatArray = self._call("capture_profile", sensor)
        return answer

    def capture_image(self, sensor: str) -> NDArray[np.uint8]:
        answer: NDArray[np.uint8] = self._call("capture_image", sensor)
        return answer

    def measure_point(self, point: str) -> FloatArray:
        answer: FloatArray = self._call("measure_point", point)
        return answer

    def certified_sphere_distance_mm(self, first: str, second: str) -> float:
        answer: float = self._call("certified_sphere_distance_mm", first, second)
        return answer


@dataclass
class Grades:
    """Per week, the sum of |hybrid - CMM| (P, 3) and the products it sums."""

    points: int
    sums: dict[int, FloatArray] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)

    def add(self, week: int, deviation_mm: FloatArray) -> None:
        self.sums[week] = self.sums.get(week, np.zeros((self.points, 3))) + np.abs(deviation_mm)
        self.counts[week] = self.counts.get(week, 0) + 1

    def weeks(self, names: Sequence[str]) -> list[dict[str, Any]]:
        """Each week's ``products``, ``within_0_3_mm`` and ``within_0_5_mm`` (fractions of
        the vectors whose mean |hybrid - CMM| is within the bound), the worst vector."""
        out = []
        for week in sorted(self.sums):
            mean = self.sums[week] / self.counts[week]
            worst = np.unravel_index(int(np.argmax(mean)), mean.shape)
            entry: dict[str, Any] = {"week": week, "products": self.counts[week]}
            for bound in BOUNDS_MM:
                entry[f"within_{str(bound).replace('.', '_')}_mm"] = float(np.mean(mean <= bound))
            entry["vectors_over_0_3_mm"] = [
                f"{names[i]}.{'xyz'[j]}"
                for i, j in zip(*np.nonzero(mean > BOUNDS_MM[0]), strict=True)
            ]
            entry["worst_vector"] = f"{names[int(worst[0])]}.{'xyz'[int(worst[1])]}"
            entry["worst_mean_abs_mm"] = float(mean.max())
            out.append(entry)
        return out


class MonthStation:
    """One station of the month in the store: its name, its cell's tape, its grades.

    ``watch`` says whether this station runs the watch (drift checks, the change-point
    test and the technician's answer to their alarms) or is the baseline.
    """

    def __init__(
        self,
        factory: sessionmaker[Session],
        config: StationConfig,
        driver: StationDriver,
        watch: bool,
    ) -> None:
        self.factory = factory
        self.config = config
        self.name = config.name
        self.watch = watch
        self.tape = Tape(driver, config)
        self.cell = CellService(self.tape, "simulated")
        self.grades = Grades(len(config.points))
        self.events: list[dict[str, Any]] = []
        self.station_id = 0  # set when the station is imported

    def record(self, reading: ProductReading, day: float) -> dict[str, Any]:
        """Post one product's raw readings (as the PLC bridge's body); the answer."""
        body = {
            "station": self.name,
            "cycle": 1,
            "measured_at": (START + timedelta(days=day)).isoformat(),
            "readings": reading.as_json()["readings"],
        }
        post = inspection.ProductPost(
            station=self.name,
            serial=reading.serial,
            cycle=1,
            measured_at=START + timedelta(days=day),
            readings=[
                inspection.Reading(
                    point=r["point"],
                    sensor=r["sensor"],
                    p_sensor_mm=tuple(r["p_sensor_mm"]),
                    T_base_flange=r["T_base_flange"],
                    joints_deg=None if r.get("joints_deg") is None else tuple(r["joints_deg"]),
                )
                for r in body["readings"]
            ],
            body=body,
        )
        with self.factory() as session:
            return inspection.record_product(session, post).body


def _calibration_summary(made: Sequence[Any]) -> list[dict[str, Any]]:
    return [
        {"id": c.id, "kind": c.kind, "residual_rms": c.residual_rms, "warnings": list(c.warnings)}
        for c in made
    ]


def wizard_recalibration(station: MonthStation, why: str) -> list[dict[str, Any]]:
    """The wizard's main path after a sensor swap, as its REST calls run it (the routes'
    cell and session services): Propose scan plan and Scan all (move, stripe with its fit,
    per taught scan), Solve hand-eye (a ``flexible`` session), Target mounted and Capture
    (a target draft per stationary sensor), Solve stationary sensors (the preview, Eq. 23
    with the new hand-eye), then Activate with ``why``: the hand-eye activated, the drafts
    recorded in a ``stationary`` session, solved and each activated. The calibrations
    made."""
    cell, flexible = station.cell, station.config.flexible_sensor.name
    scans = []
    for scan in cell.scan_plan(None, 0)["scans"]:
        cell.move(np.asarray(scan["T_base_flange"], dtype=float))
        capture = cell.capture_profile(flexible)
        if capture["bad"]:
            raise InputError(f"a sphere scan is bad after the swap: {capture['problem']}", "scan")
        scans.append((scan["motion"], capture))
    with transaction(station.factory) as session:
        run = sessions.create_session(session, station.name, "flexible", {}, WHO)
        for motion, capture in scans:
            body = {
                "T_base_flange": capture["T_base_flange"],
                "motion": motion,
                "profile_mm": capture["profile_mm"],
            }
            sessions.add_input(session, run.id, "sphere_scan", body, None)
        (hand_eye,) = sessions.solve_session(session, run.id, WHO)
    drafts = []
    for target in cell.target_plan()["sensors"]:
        cell.move(np.asarray(target["T_base_flange"], dtype=float))
        drafts.append(cell.capture_target(target["sensor"])["draft"])
    with station.factory() as session:
        previews = [d.capture(images=False) for d in cell.target_drafts(drafts)]
        sessions.preview_stationary(session, station.name, hand_eye.id, previews, "drafts")
    with transaction(station.factory) as session:
        calibrations.activate(session, hand_eye.id, WHO, why)
        run = sessions.create_session(session, station.name, "stationary", {}, WHO)
        captures = [d.capture(images=True) for d in cell.target_drafts(drafts)]
        sessions.add_target_captures(session, run.id, captures)
        made = sessions.solve_session(session, run.id, WHO)
        for calibration in made:
            calibrations.activate(session, calibration.id, WHO, why)
    return _calibration_summary([hand_eye, *made])


def stationary_recalibration(station: MonthStation, sensor: str, why: str) -> list[dict[str, Any]]:
    """The technician's answer to a moved stationary sensor: the wizard's target step for
    it alone against the hand-eye in force (target mounted, the robot to the sensor's
    calibration pose, a target draft, the preview), then a ``stationary`` session solved
    and activated with ``why``."""
    cell = station.cell
    (target,) = [t for t in cell.target_plan()["sensors"] if t["sensor"] == sensor]
    cell.move(np.asarray(target["T_base_flange"], dtype=float))
    (draft,) = cell.target_drafts([cell.capture_target(sensor)["draft"]])
    with transaction(station.factory) as session:
        flexible = stations.get_sensor(
            session, station.station_id, station.config.flexible_sensor.name
        )
        hand_eye_id = calibrations.active_calibration_id(session, flexible.id)
        assert hand_eye_id is not None  # commissioned on day 0
        preview = [draft.capture(images=False)]
        sessions.preview_stationary(session, station.name, hand_eye_id, preview, "drafts")
        run = sessions.create_session(session, station.name, "stationary", {}, WHO)
        sessions.add_target_captures(session, run.id, [draft.capture(images=True)])
        made = sessions.solve_session(session, run.id, WHO)
        for calibration in made:
            calibrations.activate(session, calibration.id, WHO, why)
    return _calibration_summary(made)


def drift_check(station: MonthStation, cell: SimulatedCell, day: float) -> dict[str, Any]:
    """A drift check between products, as the line's PLC bridge runs one: the station's
    fixed plan for the robot model in force (:func:`backend.services.drift_checks.plan`),
    the robot to each planned joint set and a stripe of the sphere, the scans to
    :func:`~backend.services.drift_checks.run_drift_check` (which fits them, stores the
    check and, the watched station being configured so, puts a plausible update of a
    check that is out in force). Its summary, with the robot's time for the scans."""
    with station.factory() as session:
        planned = drift_checks.plan(session, station.station_id)
    flexible = station.config.flexible_sensor.name
    robot_started = cell.robot_time_s
    scans = []
    for q, sphere in zip(planned["joints_deg"], planned["spheres"], strict=True):
        station.tape.move_to_joints(np.asarray(q, dtype=float))
        joints = station.tape.read_joints()
        profile = station.tape.capture_profile(flexible)
        scans.append(
            {
                "sphere": sphere,
                "joints_deg": [float(v) for v in joints],
                "profile_mm": profile_json(profile),
            }
        )
    robot_s = cell.robot_time_s - robot_started
    solve_started = time.perf_counter()
    with transaction(station.factory) as session:
        row = drift_checks.run_drift_check(session, station.station_id, scans, WHO)
        summary = {
            "day": round(day, 4),
            "id": row.id,
            "scans": len(scans),
            "verdict": row.verdict,
            "residual_rms_mm": round(row.residual_rms_mm, 4),
            "residual_rms_after_mm": round(row.residual_rms_after_mm, 4),
            "limit_mm": row.limit_mm,
            "plausible": row.plausible,
            "alarm": row.alarm,
            "applied": row.applied_robot_model_id is not None,
            "robot_s": round(robot_s, 1),
        }
    summary["solve_s"] = round(time.perf_counter() - solve_started, 2)
    return summary


def _master_loads(
    cell: SimulatedCell, settings: MasterCheckConfig, first: int, count: int
) -> list[dict[str, Any]]:
    """``count`` loads of the master part (the same part measured again, re-seated:
    :meth:`SimulatedCell.remeasure_product`, each stationary sensor averaging the station's
    ``master_check.stationary_reads``), repeats ``first`` on, as a check posts them."""
    return [
        {
            "readings": cell.remeasure_product(
                settings.serial, 0, first + k, stationary_reads=settings.stationary_reads
            ).as_json()["readings"]
        }
        for k in range(count)
    ]


def master_reference(station: MonthStation, cell: SimulatedCell) -> dict[str, Any]:
    """The master part's reference, right after commissioning: the station's
    ``master_check.reference_loads`` loads recorded (:func:`~backend.services.
    master_checks.record_reference`); its summary with the robot's time."""
    settings = station.config.master_check
    started = cell.robot_time_s
    loads = _master_loads(cell, settings, 0, settings.reference_loads)
    robot_s = cell.robot_time_s - started
    with transaction(station.factory) as session:
        row = master_checks.record_reference(
            session, station.station_id, loads, WHO, "the master's reference after commissioning"
        )
        return {"id": row.id, "loads": row.loads, "robot_s": round(robot_s, 1)}


def master_check(
    station: MonthStation, cell: SimulatedCell, day: float, repeat: int
) -> dict[str, Any]:
    """A master-part check at the day's start: the station's ``master_check.loads`` loads
    of the master (repeats from ``repeat``) to :func:`~backend.services.master_checks.
    run_master_check`, which stores it and, the watched station being configured so, puts
    a plausible update of a sensor that is out in force. Its summary with the robot's time."""
    settings = station.config.master_check
    started = cell.robot_time_s
    loads = _master_loads(cell, settings, repeat, settings.loads)
    robot_s = cell.robot_time_s - started
    solve_started = time.perf_counter()
    with transaction(station.factory) as session:
        row = master_checks.run_master_check(session, station.station_id, loads, WHO)
        sensors = row.result["sensors"]
        summary = {
            "day": round(day, 4),
            "id": row.id,
            "loads": row.loads,
            "verdict": row.verdict,
            "shift_max_mm": round(row.shift_max_mm, 4),
            "flexible_residual_rms_mm": round(row.flexible_residual_rms_mm, 4),
            "limit_mm": row.limit_mm,
            "plausible": row.plausible,
            "alarm": row.alarm,
            "out": [s["sensor"] for s in sensors if s["verdict"] == "out"],
            "refused": [s["sensor"] for s in sensors if not s["plausible"]],
            "applied": sorted(row.applied_calibration_ids or {}),
            "shift_mm": {s["sensor"]: [round(v, 4) for v in s["translation_mm"]] for s in sensors},
            "robot_s": round(robot_s, 1),
        }
    summary["solve_s"] = round(time.perf_counter() - solve_started, 2)
    return summary


def changed_sensors(station: MonthStation, params: CusumParams) -> list[change_points.SensorChange]:
    """The sensors the change-point test says have moved
    (:func:`backend.services.change_points.change_points` on the stored products)."""
    with station.factory() as session:
        tested = change_points.change_points(session, station.station_id, params, series=0)
    return [c for c in tested if c.status == CHANGED]


def _day_of(moment: datetime) -> float:
    return round((utc(moment) - START).total_seconds() / 86400.0, 4)


def _both(stations_: Sequence[MonthStation], flow: Callable[[MonthStation], Any]) -> list[Any]:
    """Run ``flow`` for the first station on the cell (recorded) and for the others on the
    same answers (replayed)."""
    first, *others = stations_
    with first.tape.recording() as tape:
        results = [flow(first)]
    for other in others:
        with other.tape.replaying(tape):
            results.append(flow(other))
    return results


def _store_url() -> tuple[str, tempfile.TemporaryDirectory[str] | None]:
    """``DATABASE_URL`` if given, else a temporary SQLite file (removed afterwards)."""
    if os.environ.get("DATABASE_URL"):
        try:
            return Settings().database_url, None
        except ValidationError as exc:
            message = exc.errors()[0]["msg"]
            raise InputError(message, "DATABASE_URL") from exc
    folder = tempfile.TemporaryDirectory(prefix="hvi-month-")
    return f"sqlite:///{folder.name}/month.db", folder


def run_month(
    plan: MonthPlan, station: StationConfig, progress: Progress | None = None
) -> dict[str, Any]:
    """Run the month of ``plan`` on ``station``'s simulated cell; a JSON-safe report.

    Returns
    -------
    dict
        ``seed``, ``days``, ``per_day``, ``vectors``, ``swap``, ``knocked`` (``sensor``,
        ``day``, ``flagged_sensor``, ``flagged_day``), ``weeks`` and ``events`` of the
        watched station, ``false_alarms``, ``baseline_no_watch`` (its ``weeks`` and
        ``events``), ``store`` (the backend it ran on).
    """
    say = progress or (lambda _line: None)
    plan.check(station)
    url, folder = _store_url()
    engine = None
    try:
        upgrade(url)
        engine = make_engine(url)
        factory = make_sessionmaker(engine)
        driver = SimDriver(station, plan.seed)
        # The watched station puts a plausible drift update in force by itself.
        auto = station.drift_check.model_copy(update={"auto_apply": True})
        master = station.master_check.model_copy(update={"auto_apply": True})
        watched = _named(station, f"month-{plan.seed}-watch").model_copy(
            update={"drift_check": auto, "master_check": master}
        )
        month = [
            MonthStation(factory, watched, driver, True),
            MonthStation(factory, _named(station, f"month-{plan.seed}-baseline"), driver, False),
        ]
        _import(factory, month)
        return _run(plan, driver, month, say, url)
    finally:
        if engine is not None:
            engine.dispose()
        if folder is not None:
            folder.cleanup()


def _named(station: StationConfig, name: str) -> StationConfig:
    return station.model_copy(update={"name": name})


def _import(factory: sessionmaker[Session], month: Sequence[MonthStation]) -> None:
    with transaction(factory) as session:
        for station in month:
            if session.scalar(select(Station.id).where(Station.name == station.name)):
                raise InputError(
                    f"the store already has a station {station.name!r}: give a new store "
                    "(no DATABASE_URL: a temporary one) or another seed",
                    "DATABASE_URL",
                )
            row = stations.import_station(session, stations.spec_from_config(station.config))
            station.station_id = row.id


def _commission(station: MonthStation, say: Progress) -> list[str]:
    with transaction(station.factory) as session:
        return list(demo.commission(session, station.tape, say))


#: The watched station runs the change-point test after every this many products.
CHANGE_POINT_EVERY = 5


@dataclass
class Watch:
    """What the watched station's watch raised, and what each alarm is put down to.

    An alarm is *explained* by a disturbance behind it: a change point of the knocked
    sensor from the knock on; a drift-check alarm (an implausible update, or a check out
    of its limit and not put right) measured with the hand-eye of the swap's
    recalibration. Any other is a false alarm.
    """

    plan: MonthPlan
    checks: list[dict[str, Any]] = field(default_factory=list)
    master_checks: list[dict[str, Any]] = field(default_factory=list)
    alarms: list[dict[str, Any]] = field(default_factory=list)
    seen: set[tuple[str, int | None]] = field(default_factory=set)
    knocked_at: float | None = None
    swap_hand_eye_id: int | None = None

    def check_drift(self, check: dict[str, Any], hand_eye_id: int) -> None:
        self.checks.append(check)
        if check["plausible"] and (check["verdict"] == "ok" or check["applied"]):
            return
        explained = "swap" if hand_eye_id == self.swap_hand_eye_id else None
        reason = check["alarm"] or f"out of its {check['limit_mm']} mm limit, not applied"
        self.alarms.append({"kind": "drift check", "day": check["day"], "check": check["id"],
                            "reason": reason, "explained_by": explained})  # fmt: skip

    def check_master(self, check: dict[str, Any]) -> None:
        """A master check's alarm (a sensor's motion beyond the bounds, or a master that
        does not seat) is explained by the knock when it names the knocked sensor alone,
        from the knock on."""
        self.master_checks.append(check)
        if not check["alarm"]:
            return
        knocked = (
            self.knocked_at is not None
            and check["day"] >= self.knocked_at
            and check["refused"] == [self.plan.knock_sensor]
            and check["plausible"] is False
            and "after its seating" not in check["alarm"]
        )
        self.alarms.append({"kind": "master check", "day": check["day"], "check": check["id"],
                            "reason": check["alarm"],
                            "explained_by": "knock" if knocked else None})  # fmt: skip

    def change_point(self, change: change_points.SensorChange) -> dict[str, Any] | None:
        """A new change point as an alarm (``None``: one already raised)."""
        key = (change.sensor, change.calibration_id)
        if key in self.seen:
            return None
        self.seen.add(key)
        assert change.alarm_at is not None and change.changed_from is not None
        day = _day_of(change.alarm_at.measured_at)
        knocked = self.knocked_at is not None and day >= self.knocked_at
        alarm = {
            "kind": "change point",
            "sensor": change.sensor,
            "day": day,
            "from_day": _day_of(change.changed_from.measured_at),
            "axis": change.axis,
            "shift_mm": change.shift_mm,
            "explained_by": "knock"
            if knocked and change.sensor == self.plan.knock_sensor
            else None,
        }
        self.alarms.append(alarm)
        return alarm

    def knocked(self) -> dict[str, Any]:
        flagged = [
            a for a in self.alarms
            if a["kind"] == "change point" and self.knocked_at is not None
            and a["day"] >= self.knocked_at
        ]  # fmt: skip
        return {
            "sensor": self.plan.knock_sensor if self.plan.knock_day is not None else None,
            "day": self.knocked_at,
            "flagged_sensor": flagged[0]["sensor"] if flagged else None,
            "flagged_day": flagged[0]["day"] if flagged else None,
        }


def _watch_sensors(watched: MonthStation, watch: Watch, moment: float, say: Progress) -> None:
    """The change-point test on the watched station; a moved stationary sensor is
    recalibrated at once (its target step), which restarts its test."""
    for change in changed_sensors(watched, watch.plan.cusum):
        alarm = watch.change_point(change)
        if alarm is None:
            continue
        say(f"day {moment:.2f}: change point on {change.sensor} (from day {alarm['from_day']})")
        if change.kind == "stationary":
            why = f"change point on {change.sensor} at day {alarm['day']}"
            made = stationary_recalibration(watched, change.sensor, why)
            event = f"{change.sensor} recalibrated after its change point"
            watched.events.append({"day": round(moment, 4), "event": event, "calibrations": made})


def _hand_eye_in_force(station: MonthStation) -> int:
    with station.factory() as session:
        flexible = stations.get_sensor(
            session, station.station_id, station.config.flexible_sensor.name
        )
        found = calibrations.active_calibration_id(session, flexible.id)
    assert found is not None  # commissioned on day 0
    return found


def _run(
    plan: MonthPlan,
    driver: SimDriver,
    month: Sequence[MonthStation],
    say: Progress,
    url: str,
) -> dict[str, Any]:
    started = time.perf_counter()
    cell = driver.cell
    names = [p.name for p in driver.station.points]
    watched, baseline = month
    watch = Watch(plan)
    say(f"month of seed {plan.seed}: {plan.days} days x {plan.per_day} products")
    _both(month, lambda s: _commission(s, say))
    for station in month:
        station.events.append({"day": 0, "event": "commissioned"})
    say(f"day 0: both stations commissioned ({time.perf_counter() - started:.0f} s)")
    reference = None
    if plan.master_every_days:
        reference = master_reference(watched, cell)
        watched.events.append({"day": 0, "event": "master reference recorded", **reference})
        say(f"day 0: master reference, {reference['loads']} loads ({reference['robot_s']} s "
            "of robot time)")  # fmt: skip
    master_repeat = reference["loads"] if reference else 0
    for day in range(plan.days):
        cell.set_day(day)
        if day == plan.swap_day:
            cell.replace_flexible_sensor(
                np.asarray(plan.swap_translation_mm), np.asarray(plan.swap_rotation_deg)
            )
            why = f"flexible sensor replaced on day {day}"
            made = _both(month, functools.partial(wizard_recalibration, why=why))
            for station, calibrations_made in zip(month, made, strict=True):
                station.events.append(
                    {"day": day, "event": "flexible sensor replaced, wizard recalibration",
                     "calibrations": calibrations_made}
                )  # fmt: skip
            watch.swap_hand_eye_id = made[0][0]["id"]
            say(f"day {day}: flexible sensor replaced and recalibrated by the wizard's flow")
        if day >= 1:
            hand_eye_id = _hand_eye_in_force(watched)
            check = drift_check(watched, cell, float(day))
            watch.check_drift(check, hand_eye_id)
            say(f"day {day}: drift check {check['verdict']}, {check['residual_rms_mm']} mm RMS "
                f"-> {check['residual_rms_after_mm']} mm, applied {check['applied']}"
                f"{', alarm: ' + check['alarm'] if check['alarm'] else ''}")  # fmt: skip
        if plan.master_every_days and day >= 1 and day % plan.master_every_days == 0:
            mc = master_check(watched, cell, float(day), master_repeat)
            master_repeat += mc["loads"]
            watch.check_master(mc)
            alarm = f", alarm: {mc['alarm']}" if mc["alarm"] else ""
            say(f"day {day}: master check {mc['verdict']}, largest shift {mc['shift_max_mm']} "
                f"mm, applied {mc['applied']}{alarm}")  # fmt: skip
        for k in range(plan.per_day):
            moment = day + k / plan.per_day
            if day == plan.knock_day and k == plan.per_day // 2:
                cell.knock_sensor(
                    plan.knock_sensor,
                    np.asarray(plan.knock_translation_mm),
                    np.asarray(plan.knock_rotation_deg),
                )
                watch.knocked_at = round(moment, 4)
                say(f"day {moment:.2f}: sensor {plan.knock_sensor} knocked")
            serial = f"M{plan.seed:03d}-{day:02d}-{k:03d}"
            product_seed = 1000 * day + k
            cell.set_day(moment)
            reading = cell.measure_product(serial, product_seed)
            cmm = cell.cmm_measure(serial, product_seed)
            truth = np.array([cmm[n] for n in names])
            for station in month:
                answer = station.record(reading, moment)
                work = np.array([p["work_mm"] for p in answer["points"]])
                station.grades.add(day // 7 + 1, work - truth)
            if (k + 1) % CHANGE_POINT_EVERY == 0 or k == plan.per_day - 1:
                _watch_sensors(watched, watch, moment, say)
        say(f"day {day}: {plan.per_day} products ({time.perf_counter() - started:.0f} s)")
    robot_s = [c["robot_s"] for c in watch.checks]
    master_s = [c["robot_s"] for c in watch.master_checks]
    return {
        "seed": plan.seed,
        "days": plan.days,
        "per_day": plan.per_day,
        "vectors": 3 * len(names),
        "store": url.split(":", 1)[0],
        "swap": {
            "day": plan.swap_day,
            "translation_mm": list(plan.swap_translation_mm),
            "rotation_deg": list(plan.swap_rotation_deg),
        },
        "knocked": watch.knocked(),
        "weeks": watched.grades.weeks(names),
        "false_alarms": [a for a in watch.alarms if a["explained_by"] is None],
        "alarms": watch.alarms,
        "drift_checks": watch.checks,
        "drift_check_robot_s_max": max(robot_s) if robot_s else None,
        "master_reference": reference,
        "master_checks": watch.master_checks,
        "master_check_robot_s_max": max(master_s) if master_s else None,
        "wall_s": round(time.perf_counter() - started, 1),
        "events": watched.events,
        "baseline_no_watch": {
            "weeks": baseline.grades.weeks(names),
            "events": baseline.events,
        },
    }


def _pct(value: float) -> str:
    return f"{100.0 * value:6.1f}%"


def format_month(report: dict[str, Any]) -> str:
    """The month as a table: per week the products and the fractions of vectors within
    0.3 and 0.5 mm, watched beside the baseline; then the knock and the alarms."""
    lines = [
        f"Simulated month, seed {report['seed']}: {report['days']} days x {report['per_day']} "
        f"products, {report['vectors']} vectors graded by the CMM's truth (mean |hybrid - CMM| "
        "per week, no CMM offsets)",
        f"{'week':>4} {'products':>8} {'watch 0.3':>10} {'watch 0.5':>10} "
        f"{'base 0.3':>10} {'base 0.5':>10}  worst vector (watch)",
    ]
    base = {w["week"]: w for w in report["baseline_no_watch"]["weeks"]}
    for w in report["weeks"]:
        b = base[w["week"]]
        lines.append(
            f"{w['week']:>4} {w['products']:>8} {_pct(w['within_0_3_mm']):>10} "
            f"{_pct(w['within_0_5_mm']):>10} {_pct(b['within_0_3_mm']):>10} "
            f"{_pct(b['within_0_5_mm']):>10}  {w['worst_vector']} "
            f"{w['worst_mean_abs_mm']:.3f} mm"
        )
    k = report["knocked"]
    if k["sensor"] is not None:
        lines.append(
            f"knocked: {k['sensor']} on day {k['day']}; flagged: {k['flagged_sensor']} on day "
            f"{k['flagged_day']}"
        )
    checks = report["drift_checks"]
    if checks:
        out = sum(c["verdict"] == "out" for c in checks)
        applied = sum(c["applied"] for c in checks)
        lines.append(
            f"drift checks: {len(checks)}, {out} out of their limit, {applied} put in force; "
            f"robot time at most {report['drift_check_robot_s_max']:.1f} s"
        )
    masters = report["master_checks"]
    if masters:
        out = sum(c["verdict"] == "out" for c in masters)
        applied = sum(len(c["applied"]) for c in masters)
        refused = sum(len(c["refused"]) for c in masters)
        lines.append(
            f"master checks: {len(masters)}, {out} out of their limit, {applied} sensor updates "
            f"put in force, {refused} refused; robot time at most "
            f"{report['master_check_robot_s_max']:.1f} s"
        )
    lines.append(f"false alarms: {len(report['false_alarms'])}")
    return "\n".join(lines)
