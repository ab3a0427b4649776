"""ORM models of the station's store (one table per resource of DESIGN.md's Data section).

Importing this module registers every table on :data:`db.base.Base.metadata`, which
Alembic's autogenerate compares against the database.

Write-once tables: ``calibrations``, ``products``, ``point_measurements``, ``cmm_results``,
``offset_sets``/``offset_values`` and ``activation_events`` are only ever inserted into;
what is *in force* lives in the small pointer tables ``active_calibrations`` (primary key
= sensor, so at most one active calibration per sensor), ``active_offset_sets`` and
``active_robot_models`` (primary key = station; ``robot_models`` is write-once too).
Coordinates are millimetres; ``raw`` is the sensor frame, ``base`` the robot base frame,
``work`` the workpiece frame (3-2-1), ``comp`` the work frame after the Eq. 25 offset,
``dev`` = ``comp`` - nominal.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.ext.associationproxy import AssociationProxy, association_proxy
from sqlalchemy.orm import Mapped, mapped_column, relationship

from db.base import Base

__all__ = [
    "ActivationEvent",
    "ActiveCalibration",
    "ActiveOffsetSet",
    "ActiveRobotModel",
    "ApiKey",
    "Base",
    "Calibration",
    "CalibrationInputs",
    "CalibrationSession",
    "CmmDaily",
    "CmmResult",
    "DriftCheckRow",
    "FeaturePoint",
    "IdempotencyRecord",
    "MasterCheckRow",
    "MasterReference",
    "MsaStudy",
    "OffsetSet",
    "OffsetValue",
    "PointDaily",
    "PointMeasurement",
    "Product",
    "RobotModel",
    "Sensor",
    "SessionInput",
    "Station",
]


def utcnow() -> datetime:
    """Timezone-aware now (UTC); every timestamp of the store is UTC."""
    return datetime.now(UTC)


Stamp = DateTime(timezone=True)


class Station(Base):
    """One inspection cell; ``config`` keeps the imported YAML's parsed content whole."""

    __tablename__ = "stations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    config: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class Sensor(Base):
    """A laser-line sensor of a station: the robot-carried ``flexible`` one or a ``stationary``."""

    __tablename__ = "sensors"
    __table_args__ = (UniqueConstraint("station_id", "name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(ForeignKey("stations.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(100))
    kind: Mapped[str] = mapped_column(String(20))
    #: Intrinsics and laser plane as the station YAML gives them (``K``, ``dist``, ...).
    params: Mapped[dict[str, Any]] = mapped_column(JSON)


class FeaturePoint(Base):
    """A feature point: nominal in the work frame (mm), per-axis tolerance (+/- mm)."""

    __tablename__ = "feature_points"
    __table_args__ = (UniqueConstraint("station_id", "name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(ForeignKey("stations.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(100))
    ordinal: Mapped[int] = mapped_column(Integer)
    sensor_id: Mapped[int] = mapped_column(ForeignKey("sensors.id"))
    nominal_x: Mapped[float] = mapped_column(Float)
    nominal_y: Mapped[float] = mapped_column(Float)
    nominal_z: Mapped[float] = mapped_column(Float)
    tol_x: Mapped[float] = mapped_column(Float)
    tol_y: Mapped[float] = mapped_column(Float)
    tol_z: Mapped[float] = mapped_column(Float)
    #: "A" (slot), "B" (hole) or "C" (plane) for the 3-2-1 locating points, else NULL.
    rps_role: Mapped[str | None] = mapped_column(String(1), nullable=True)
    #: Taught robot pose for flexible-sensor points (KUKA xyzabc), else NULL.
    robot_pose: Mapped[list[float] | None] = mapped_column(JSON, nullable=True)


class CalibrationSession(Base):
    """A technician's calibration run: its inputs accumulate, each solve makes a calibration."""

    __tablename__ = "calibration_sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(ForeignKey("stations.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(20))
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_by: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class SessionInput(Base):
    """One sphere scan or target capture added to a session (never edited)."""

    __tablename__ = "session_inputs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(
        ForeignKey("calibration_sessions.id", ondelete="CASCADE"), index=True
    )
    kind: Mapped[str] = mapped_column(String(20))
    sensor_id: Mapped[int | None] = mapped_column(ForeignKey("sensors.id"), nullable=True)
    body: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class CalibrationInputs(Base):
    """A calibration's inputs, in their own table: a stationary calibration's carry both
    target images (base64, about 1.5 MB), which in the calibration's row made every read
    of the row's later columns walk them (SQLite keeps a row's columns in order, the large
    ones in overflow pages): ingest's "what is in force" read 11 such rows a product.
    Read only where the inputs are asked for (a calibration's review, a sensor's history,
    a session's review, a re-solve of its scans); written once, with the calibration."""

    __tablename__ = "calibration_inputs"

    calibration_id: Mapped[int] = mapped_column(
        ForeignKey("calibrations.id", ondelete="CASCADE"), primary_key=True
    )
    inputs: Mapped[dict[str, Any]] = mapped_column(JSON)


def _calibration_inputs(inputs: dict[str, Any]) -> CalibrationInputs:
    return CalibrationInputs(inputs=inputs)


class Calibration(Base):
    """One solve's outcome, immutable: inputs, contract answer, residuals and warnings.

    ``T`` is the pose the calibration gives its sensor: ``T_flange_sensor`` for the
    flexible sensor, ``T_base_sensor`` for a stationary one (4x4 nested lists, mm).
    ``inputs`` live in :class:`CalibrationInputs` (loaded when first read, not with the
    row: ``inputs_row`` is a lazy relationship; ``selectinload(Calibration.inputs_row)``
    loads a list's in one query).
    """

    __tablename__ = "calibrations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(ForeignKey("stations.id", ondelete="CASCADE"))
    sensor_id: Mapped[int] = mapped_column(ForeignKey("sensors.id"), index=True)
    session_id: Mapped[int | None] = mapped_column(
        ForeignKey("calibration_sessions.id"), nullable=True
    )
    kind: Mapped[str] = mapped_column(String(20))
    T: Mapped[list[list[float]]] = mapped_column(JSON)
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    residuals: Mapped[Any] = mapped_column(JSON)
    residual_rms: Mapped[float | None] = mapped_column(Float, nullable=True)
    warnings: Mapped[list[str]] = mapped_column(JSON)
    created_by: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)

    inputs_row: Mapped[CalibrationInputs] = relationship(
        lazy="select", cascade="all, delete-orphan", passive_deletes=True
    )
    #: The solve's inputs (``inputs_row.inputs``); setting them makes the row.
    inputs: AssociationProxy[dict[str, Any]] = association_proxy(
        "inputs_row", "inputs", creator=_calibration_inputs
    )


class ActiveCalibration(Base):
    """The calibration in force for a sensor: the primary key makes it at most one."""

    __tablename__ = "active_calibrations"

    sensor_id: Mapped[int] = mapped_column(
        ForeignKey("sensors.id", ondelete="CASCADE"), primary_key=True
    )
    calibration_id: Mapped[int] = mapped_column(ForeignKey("calibrations.id"))


class RobotModel(Base):
    """A model of the station's robot (the robot layer of the calibration state).

    ``model`` is :meth:`~backend.engine.robot_calibration.RobotCalibration.as_json`.
    ``source`` is ``"identified"`` (a robot session's solve: ``calibration_id`` is the
    flexible sensor's ``kind="robot"`` calibration identified with it) or ``"drift"`` (a
    drift check's update of ``parent_id``; ``calibration_id`` is then its parent's).
    """

    __tablename__ = "robot_models"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(
        ForeignKey("stations.id", ondelete="CASCADE"), index=True
    )
    source: Mapped[str] = mapped_column(String(20))
    calibration_id: Mapped[int | None] = mapped_column(ForeignKey("calibrations.id"), nullable=True)
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("robot_models.id"), nullable=True)
    #: The drift check that proposed it (a plain integer: that table is not here yet).
    drift_check_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    model: Mapped[dict[str, Any]] = mapped_column(JSON)
    note: Mapped[str] = mapped_column(Text, default="")
    created_by: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class ActiveRobotModel(Base):
    """The robot model in force for a station; no row: the nominal robot (the controller's
    own kinematics)."""

    __tablename__ = "active_robot_models"

    station_id: Mapped[int] = mapped_column(
        ForeignKey("stations.id", ondelete="CASCADE"), primary_key=True
    )
    robot_model_id: Mapped[int] = mapped_column(ForeignKey("robot_models.id"))


class DriftCheckRow(Base):
    """One drift check of the robot model in force against the spheres (its scans, residuals,
    verdict and proposed update); the ``applied_*`` columns are set once, when its update
    is put in force (a ``source="drift"`` robot model and the hand-eye it moves)."""

    __tablename__ = "drift_checks"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(
        ForeignKey("stations.id", ondelete="CASCADE"), index=True
    )
    robot_model_id: Mapped[int] = mapped_column(ForeignKey("robot_models.id"))
    hand_eye_calibration_id: Mapped[int] = mapped_column(ForeignKey("calibrations.id"))
    scans: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    limit_mm: Mapped[float] = mapped_column(Float)
    #: "ok" or "out".
    verdict: Mapped[str] = mapped_column(String(10))
    residual_rms_mm: Mapped[float] = mapped_column(Float)
    residual_max_mm: Mapped[float] = mapped_column(Float)
    residual_rms_after_mm: Mapped[float] = mapped_column(Float)
    plausible: Mapped[bool] = mapped_column(Boolean)
    #: Raised when the update is not plausible: its reason (empty: no alarm).
    alarm: Mapped[str] = mapped_column(Text, default="")
    #: :meth:`~backend.engine.drift_check.DriftCheck.as_json`.
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: The updated :class:`~backend.engine.robot_calibration.RobotCalibration` (``as_json``).
    proposed: Mapped[dict[str, Any]] = mapped_column(JSON)
    applied_robot_model_id: Mapped[int | None] = mapped_column(
        ForeignKey("robot_models.id"), nullable=True
    )
    applied_calibration_id: Mapped[int | None] = mapped_column(
        ForeignKey("calibrations.id"), nullable=True
    )
    applied_by: Mapped[str | None] = mapped_column(String(100), nullable=True)
    applied_at: Mapped[datetime | None] = mapped_column(Stamp, nullable=True)
    created_by: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class MsaStudy(Base):
    """A measurement system analysis over stored products (``backend.services.msa``): a
    Type-1 study of one master part measured repeatedly, or a gauge R&R of p parts x r
    repeats, computed per point and axis when it is created; products are write-once, so
    the result is stored, never recomputed."""

    __tablename__ = "msa_studies"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(
        ForeignKey("stations.id", ondelete="CASCADE"), index=True
    )
    #: "type1" or "grr".
    study: Mapped[str] = mapped_column(String(10))
    #: Type 1: the master part's products in order; R&R: one list per part (its repeats).
    product_ids: Mapped[list[Any]] = mapped_column(JSON)
    #: Type 1: the master part's reference per point ``{name: [x, y, z]}`` (work frame).
    reference_mm: Mapped[dict[str, list[float]] | None] = mapped_column(JSON, nullable=True)
    #: The whole tolerance width given for every vector; ``None``: each point's (2 x tol).
    tolerance_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    #: One entry per point and axis (``backend.services.msa``), the worst first.
    result: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    #: The worst verdict of the vectors studied ("acceptable", "conditional",
    #: "unacceptable"; Type 1: "capable" or "not capable").
    verdict: Mapped[str] = mapped_column(String(20))
    note: Mapped[str] = mapped_column(Text, default="")
    created_by: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class MasterReference(Base):
    """A master part's reference: its points in the base frame as the calibrations then in
    force measured them (``points``: name to [x, y, z] mm), recorded once after
    commissioning; the latest of a station is the one its checks compare against."""

    __tablename__ = "master_references"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(
        ForeignKey("stations.id", ondelete="CASCADE"), index=True
    )
    serial: Mapped[str] = mapped_column(String(100))
    loads: Mapped[int] = mapped_column(Integer)
    points: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: Sensor name to the calibration in force when it was recorded; the robot model's id.
    calibration_ids: Mapped[dict[str, Any]] = mapped_column(JSON)
    robot_model_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    why: Mapped[str] = mapped_column(Text, default="")
    created_by: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class MasterCheckRow(Base):
    """One master-part check against a reference: per stationary sensor its motion, the
    residuals, the verdict against the limit and the proposed update; ``applied_*`` set
    once, when the update is put in force (``applied_calibration_ids``: sensor name to the
    new stationary calibration)."""

    __tablename__ = "master_checks"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(
        ForeignKey("stations.id", ondelete="CASCADE"), index=True
    )
    reference_id: Mapped[int] = mapped_column(ForeignKey("master_references.id"))
    loads: Mapped[int] = mapped_column(Integer)
    calibration_ids: Mapped[dict[str, Any]] = mapped_column(JSON)
    limit_mm: Mapped[float] = mapped_column(Float)
    #: "ok" or "out".
    verdict: Mapped[str] = mapped_column(String(10))
    shift_max_mm: Mapped[float] = mapped_column(Float)
    flexible_residual_rms_mm: Mapped[float] = mapped_column(Float)
    plausible: Mapped[bool] = mapped_column(Boolean)
    #: Raised when (part of) the update is not plausible: its reason (empty: no alarm).
    alarm: Mapped[str] = mapped_column(Text, default="")
    #: :meth:`~backend.engine.master_check.MasterCheck.as_json`.
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: Sensor name to its proposed ``T_base_sensor`` (the sensors out and plausible).
    proposed: Mapped[dict[str, Any]] = mapped_column(JSON)
    applied_calibration_ids: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    applied_by: Mapped[str | None] = mapped_column(String(100), nullable=True)
    applied_at: Mapped[datetime | None] = mapped_column(Stamp, nullable=True)
    created_by: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class OffsetSet(Base):
    """Per-point Eq. 24 offsets computed from chosen products (values in ``offset_values``)."""

    __tablename__ = "offset_sets"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(ForeignKey("stations.id", ondelete="CASCADE"))
    product_ids: Mapped[list[int]] = mapped_column(JSON)
    note: Mapped[str] = mapped_column(Text, default="")
    created_by: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class OffsetValue(Base):
    """One point's offset (dx, dy, dz) in mm: the mean of CMM minus hybrid (Eq. 24)."""

    __tablename__ = "offset_values"

    offset_set_id: Mapped[int] = mapped_column(
        ForeignKey("offset_sets.id", ondelete="CASCADE"), primary_key=True
    )
    point_id: Mapped[int] = mapped_column(ForeignKey("feature_points.id"), primary_key=True)
    dx: Mapped[float] = mapped_column(Float)
    dy: Mapped[float] = mapped_column(Float)
    dz: Mapped[float] = mapped_column(Float)


class ActiveOffsetSet(Base):
    """The offset set in force for a station (at most one: the primary key)."""

    __tablename__ = "active_offset_sets"

    station_id: Mapped[int] = mapped_column(
        ForeignKey("stations.id", ondelete="CASCADE"), primary_key=True
    )
    offset_set_id: Mapped[int] = mapped_column(ForeignKey("offset_sets.id"))


class ActivationEvent(Base):
    """Audit trail: who put which calibration, offset set or robot model in force, when, why.

    The robot layer's events (``subject="robot"``, no sensor) are ``activate``,
    ``rollback`` and ``nominal`` (back to the nominal robot); their ``activated_id`` and
    ``previous_id`` are robot model ids, ``None`` standing for the nominal robot.
    """

    __tablename__ = "activation_events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(ForeignKey("stations.id", ondelete="CASCADE"))
    #: "calibration", "offset_set" or "robot".
    subject: Mapped[str] = mapped_column(String(20))
    #: "activate" or "rollback"; the robot layer also "nominal".
    action: Mapped[str] = mapped_column(String(20))
    sensor_id: Mapped[int | None] = mapped_column(ForeignKey("sensors.id"), nullable=True)
    #: ``None`` only for the robot layer's "nominal" (the nominal robot put in force).
    activated_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    previous_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    who: Mapped[str] = mapped_column(String(100))
    why: Mapped[str] = mapped_column(Text)
    at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class Product(Base):
    """One measured product (one cycle of the line); never rewritten."""

    __tablename__ = "products"
    __table_args__ = (
        UniqueConstraint("station_id", "serial", "cycle"),
        Index("ix_products_station_measured", "station_id", "measured_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    station_id: Mapped[int] = mapped_column(ForeignKey("stations.id", ondelete="CASCADE"))
    serial: Mapped[str] = mapped_column(String(100), index=True)
    cycle: Mapped[int] = mapped_column(Integer)
    measured_at: Mapped[datetime] = mapped_column(Stamp)
    received_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)
    ok: Mapped[bool] = mapped_column(Boolean)
    T_work_base: Mapped[list[list[float]]] = mapped_column(JSON)
    rps_residuals: Mapped[dict[str, list[float]]] = mapped_column(JSON)
    #: ``{sensor name: calibration id}`` of every calibration the product used.
    calibration_ids: Mapped[dict[str, int]] = mapped_column(JSON)
    offset_set_id: Mapped[int | None] = mapped_column(ForeignKey("offset_sets.id"), nullable=True)
    #: The robot model in force when the product was judged (``None``: the nominal robot);
    #: no foreign key, so that migration 0005 added it without rebuilding the table.
    robot_model_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    #: The request body as received (the PLC's raw readings).
    raw: Mapped[dict[str, Any]] = mapped_column(JSON)
    request_hash: Mapped[str] = mapped_column(String(64))


class PointMeasurement(Base):
    """One point of one product: raw, base, work, compensated and deviation, mm; OK/NOK."""

    __tablename__ = "point_measurements"
    __table_args__ = (
        UniqueConstraint("product_id", "point_id"),
        Index("ix_point_measurements_point_measured", "point_id", "measured_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    product_id: Mapped[int] = mapped_column(ForeignKey("products.id", ondelete="CASCADE"))
    point_id: Mapped[int] = mapped_column(ForeignKey("feature_points.id"))
    #: Copied from the product so a time range is one index range per point.
    measured_at: Mapped[datetime] = mapped_column(Stamp)
    calibration_id: Mapped[int] = mapped_column(ForeignKey("calibrations.id"))
    raw_x: Mapped[float] = mapped_column(Float)
    raw_y: Mapped[float] = mapped_column(Float)
    raw_z: Mapped[float] = mapped_column(Float)
    base_x: Mapped[float] = mapped_column(Float)
    base_y: Mapped[float] = mapped_column(Float)
    base_z: Mapped[float] = mapped_column(Float)
    work_x: Mapped[float] = mapped_column(Float)
    work_y: Mapped[float] = mapped_column(Float)
    work_z: Mapped[float] = mapped_column(Float)
    comp_x: Mapped[float] = mapped_column(Float)
    comp_y: Mapped[float] = mapped_column(Float)
    comp_z: Mapped[float] = mapped_column(Float)
    dev_x: Mapped[float] = mapped_column(Float)
    dev_y: Mapped[float] = mapped_column(Float)
    dev_z: Mapped[float] = mapped_column(Float)
    ok: Mapped[bool] = mapped_column(Boolean)


class CmmResult(Base):
    """A CMM measurement of one point of one product, work frame, mm.

    ``measured_at`` and ``hybrid_*`` copy the product's time and compensated values of the
    point (they never change: products are write-once), so the correlation dashboard reads
    this one table by its (point, time) index.
    """

    __tablename__ = "cmm_results"
    __table_args__ = (
        UniqueConstraint("product_id", "point_id"),
        Index("ix_cmm_results_point_measured", "point_id", "measured_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    product_id: Mapped[int] = mapped_column(ForeignKey("products.id", ondelete="CASCADE"))
    point_id: Mapped[int] = mapped_column(ForeignKey("feature_points.id"), index=True)
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    measured_at: Mapped[datetime] = mapped_column(Stamp)
    hybrid_x: Mapped[float] = mapped_column(Float)
    hybrid_y: Mapped[float] = mapped_column(Float)
    hybrid_z: Mapped[float] = mapped_column(Float)
    source: Mapped[str] = mapped_column(String(200))
    imported_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class PointDaily(Base):
    """Per point and UTC day, sums of the deviations (``dev_*``) of its products.

    Added to by every ingest in the same transaction, so the dashboards over a year read
    58 x 365 rows instead of millions. ``s_*`` sum, ``ss_*`` sum of squares, mm and mm^2.
    On PostgreSQL a point's day has several rows (``shard``, so that concurrent products
    do not queue on one row's lock); a day's figures are the sums over them.
    """

    __tablename__ = "point_daily"

    point_id: Mapped[int] = mapped_column(
        ForeignKey("feature_points.id", ondelete="CASCADE"), primary_key=True
    )
    #: ``YYYY-MM-DD``, UTC.
    day: Mapped[str] = mapped_column(String(10), primary_key=True)
    #: Which of the day's rows of the point (``rollups.daily_shard``): readers sum them.
    shard: Mapped[int] = mapped_column(Integer, primary_key=True, server_default=text("0"))
    n: Mapped[int] = mapped_column(Integer)
    nok: Mapped[int] = mapped_column(Integer)
    s_x: Mapped[float] = mapped_column(Float)
    s_y: Mapped[float] = mapped_column(Float)
    s_z: Mapped[float] = mapped_column(Float)
    ss_x: Mapped[float] = mapped_column(Float)
    ss_y: Mapped[float] = mapped_column(Float)
    ss_z: Mapped[float] = mapped_column(Float)
    min_x: Mapped[float] = mapped_column(Float)
    min_y: Mapped[float] = mapped_column(Float)
    min_z: Mapped[float] = mapped_column(Float)
    max_x: Mapped[float] = mapped_column(Float)
    max_y: Mapped[float] = mapped_column(Float)
    max_z: Mapped[float] = mapped_column(Float)


class CmmDaily(Base):
    """Per point and UTC day (of the products' measurement), sums over the CMM'd products.

    With ``h`` = compensated hybrid - nominal and ``c`` = CMM - nominal per axis: ``n``,
    ``sh``, ``sc``, ``shh``, ``scc``, ``shc`` (mm, mm^2) give the mean deviation
    ``(sh - sc) / n`` and Pearson's r (Eq. 26, sums form). Added to by every CMM import.
    """

    __tablename__ = "cmm_daily"

    point_id: Mapped[int] = mapped_column(
        ForeignKey("feature_points.id", ondelete="CASCADE"), primary_key=True
    )
    day: Mapped[str] = mapped_column(String(10), primary_key=True)
    n: Mapped[int] = mapped_column(Integer)
    sh_x: Mapped[float] = mapped_column(Float)
    sh_y: Mapped[float] = mapped_column(Float)
    sh_z: Mapped[float] = mapped_column(Float)
    sc_x: Mapped[float] = mapped_column(Float)
    sc_y: Mapped[float] = mapped_column(Float)
    sc_z: Mapped[float] = mapped_column(Float)
    shh_x: Mapped[float] = mapped_column(Float)
    shh_y: Mapped[float] = mapped_column(Float)
    shh_z: Mapped[float] = mapped_column(Float)
    scc_x: Mapped[float] = mapped_column(Float)
    scc_y: Mapped[float] = mapped_column(Float)
    scc_z: Mapped[float] = mapped_column(Float)
    shc_x: Mapped[float] = mapped_column(Float)
    shc_y: Mapped[float] = mapped_column(Float)
    shc_z: Mapped[float] = mapped_column(Float)


class IdempotencyRecord(Base):
    """An ``Idempotency-Key`` and the product it created; a retry is answered from it."""

    __tablename__ = "idempotency_records"

    key: Mapped[str] = mapped_column(String(200), primary_key=True)
    #: SHA-256 of the canonical request (serial + body): the same key with another is 409.
    request_hash: Mapped[str] = mapped_column(String(64))
    product_id: Mapped[int] = mapped_column(ForeignKey("products.id", ondelete="CASCADE"))
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)


class ApiKey(Base):
    """An API key: only its SHA-256 is stored; ``prefix`` lets people tell keys apart."""

    __tablename__ = "api_keys"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    prefix: Mapped[str] = mapped_column(String(16))
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(20))
    name: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(Stamp, default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(Stamp, nullable=True)
