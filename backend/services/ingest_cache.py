"""What ingest reads once per engine: the rows of the store that never change.

A station's sensors and points (never edited once imported), each calibration's pose
(immutable once made), each robot model's parsed
:class:`~backend.engine.robot_calibration.RobotCalibration` (immutable) and each offset
set's values (immutable). Which calibrations, robot model and offset set are *in force*
is not kept: ingest reads it on every request, in the request's own transaction, so an
activation committed by any process (of either layer) is used by the next product. Every
entry is keyed by its row id *and* creation time, so a row id reused after a rollback
never answers with another row's data.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from backend.engine.frames import FloatArray
from backend.engine.robot_calibration import RobotCalibration
from db import ingest as queries

#: Bound on each table (entries are small; a store has a few stations and some hundred
#: calibrations over its life). Over it the table is cleared and refilled on demand.
CACHE_MAX = 4096


@dataclass(frozen=True)
class StationData:
    """A station's sensors and points, in point order (``FeaturePoint.ordinal``)."""

    id: int
    name: str
    sensor_names: dict[int, str]
    point_ids: list[int]
    point_names: list[str]
    index_of: dict[str, int]
    sensor_of: list[int]  # sensor id per point
    flexible: list[bool]  # per point: measured by the flexible sensor
    nominal: FloatArray  # (n, 3) work frame, mm
    tol: FloatArray  # (n, 3) +/- mm
    tol_lists: list[list[float]]
    datum: dict[str, int]  # RPS role -> point index


@dataclass(frozen=True)
class Pose:
    """A calibration: its pose and kind."""

    id: int
    T: FloatArray
    kind: str


@dataclass
class IngestCache:
    """One engine's immutable rows, keyed by ``(id, created_at)``."""

    stations: dict[tuple[int, Any], StationData] = field(default_factory=dict)
    poses: dict[tuple[int, Any], Pose] = field(default_factory=dict)
    robots: dict[tuple[int, Any], RobotCalibration] = field(default_factory=dict)
    offsets: dict[tuple[int, Any, int], FloatArray] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def station(self, session: Session, station_id: int, stamp: Any, name: str) -> StationData:
        key = (station_id, stamp)
        station = self.stations.get(key)
        if station is None:
            station = _load_station(session, station_id, name)
            self._remember(self.stations, key, station)
        return station

    def poses_in_force(
        self, session: Session, active: Mapping[int, tuple[int, Any]]
    ) -> dict[int, Pose]:
        """Per sensor id, the pose of its calibration ``(id, created_at)`` in force."""
        found = {sensor: self.poses.get(version) for sensor, version in active.items()}
        missing = [active[sensor][0] for sensor, pose in found.items() if pose is None]
        if not missing:
            return found  # type: ignore[return-value]  # none is None
        loaded = _load_poses(session, missing)
        out = {}
        for sensor, pose in found.items():
            if pose is None:
                pose = loaded[active[sensor][0]]
                self._remember(self.poses, active[sensor], pose)
            out[sensor] = pose
        return out

    def robot_model(self, session: Session, robot_model_id: int, stamp: Any) -> RobotCalibration:
        """The parsed robot model ``(id, created_at)`` (the one in force)."""
        key = (robot_model_id, stamp)
        robot = self.robots.get(key)
        if robot is None:
            robot = RobotCalibration.from_json(queries.robot_model_json(session, robot_model_id))
            self._remember(self.robots, key, robot)
        return robot

    def offsets_of(
        self, session: Session, offset_set_id: int, stamp: Any, station: StationData
    ) -> FloatArray:
        """The offset set's (dx, dy, dz) per point of ``station`` (n, 3), mm; a point the
        set does not name: zeros."""
        key = (offset_set_id, stamp, station.id)
        offsets = self.offsets.get(key)
        if offsets is None:
            values = {
                row.point_id: (row.dx, row.dy, row.dz)
                for row in queries.offset_values(session, offset_set_id)
            }
            offsets = np.array(
                [values.get(pid, (0.0, 0.0, 0.0)) for pid in station.point_ids], dtype=float
            ).reshape(-1, 3)
            self._remember(self.offsets, key, offsets)
        return offsets

    def _remember(self, table: dict[Any, Any], key: Any, value: Any) -> None:
        with self.lock:
            if len(table) >= CACHE_MAX:
                table.clear()
            table[key] = value


_CACHES: weakref.WeakKeyDictionary[Engine, IngestCache] = weakref.WeakKeyDictionary()
_CACHES_LOCK = threading.Lock()


def cache_of(engine: Engine) -> IngestCache:
    """The engine's :class:`IngestCache` (one per engine and process)."""
    with _CACHES_LOCK:
        return _CACHES.setdefault(engine, IngestCache())


def _load_station(session: Session, station_id: int, name: str) -> StationData:
    sensors = queries.station_sensors(session, station_id)
    points = queries.station_points(session, station_id)
    kinds = {s.id: s.kind for s in sensors}
    tol = np.array([[p.tol_x, p.tol_y, p.tol_z] for p in points], dtype=float).reshape(-1, 3)
    return StationData(
        id=station_id,
        name=name,
        sensor_names={s.id: s.name for s in sensors},
        point_ids=[p.id for p in points],
        point_names=[p.name for p in points],
        index_of={p.name: k for k, p in enumerate(points)},
        sensor_of=[p.sensor_id for p in points],
        flexible=[kinds[p.sensor_id] == "flexible" for p in points],
        nominal=np.array(
            [[p.nominal_x, p.nominal_y, p.nominal_z] for p in points], dtype=float
        ).reshape(-1, 3),
        tol=tol,
        tol_lists=tol.tolist(),
        datum={p.rps_role: k for k, p in enumerate(points) if p.rps_role is not None},
    )


def _load_poses(session: Session, ids: Sequence[int]) -> dict[int, Pose]:
    out = {}
    for row in queries.calibration_poses(session, ids):
        out[row.id] = Pose(row.id, np.asarray(row.T, dtype=float), row.kind)
    return out
