"""``/dashboards``: the quality engineer's statistics over a time range (UTC), and the
read-only views the dashboard page builds on.

The statistics (tag ``dashboards``): per point and axis deviation and Cp/Cpk, hybrid
against CMM per vector with the paper's Table 1 (section 4.3), and one point's trend.
The change points (tag ``dashboards``): per sensor, whether it moved, from which product.
The views (tag ``dashboard views``): who signed in, what the filters offer, the window of
the filters, products, overview, individuals chart and one vector against the CMM.
Queries and statistics are :mod:`backend.services.dashboards`,
:mod:`backend.services.dashboard_views` and :mod:`backend.services.change_points`; the
answers are ``api/schemas/dashboards.py``.
"""

from __future__ import annotations

from enum import Enum
from typing import Literal

from fastapi import APIRouter, Query

from backend.api.deps import AnyCaller, End, RangeDep, ReaderCaller, SessionDep, Start
from backend.api.schemas.common import READ_ERRORS as ERRORS
from backend.api.schemas.common import Message, Name, QueryTime
from backend.api.schemas.dashboards import (
    ChangePointsPublic,
    ContextPublic,
    CorrelationPublic,
    IndividualsPublic,
    OverviewPublic,
    PointsPublic,
    ProductsPublic,
    SignedIn,
    SpcAlarmsPublic,
    TimelinePublic,
    TrendPublic,
    VectorPublic,
    WindowPublic,
)
from backend.services import change_points as change_point_service
from backend.services import dashboard_views as views
from backend.services import dashboards as service
from backend.services import spc_alarms, timeline

router = APIRouter(prefix="/dashboards")
STATISTICS: list[str | Enum] = ["dashboards"]
VIEWS: list[str | Enum] = ["dashboard views"]
Axis = Literal["x", "y", "z"]
FirstSerial = Query(default=None, description="First product of a range (its serial).")
LastSerial = Query(default=None, description="Last product of a range (its serial).")


@router.get("/{station}/points", response_model=PointsPublic, responses=ERRORS, tags=STATISTICS)
def points(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    span: RangeDep,
) -> PointsPublic:
    """Per point and axis: deviation from nominal, NOK count, Cp/Cpk against tolerance."""
    data = service.point_statistics(session, station, span.start, span.end)
    return PointsPublic.model_validate({"data": data, "count": len(data)})


@router.get(
    "/{station}/correlation", response_model=CorrelationPublic, responses=ERRORS, tags=STATISTICS
)
def correlation(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    span: RangeDep,
) -> CorrelationPublic:
    """Hybrid against CMM per vector (Eq. 26 r, Lilliefors p) and the paper's Table 1 bins."""
    result = service.correlation(session, station, span.start, span.end)
    return CorrelationPublic.model_validate(result.__dict__)


@router.get("/{station}/trend", response_model=TrendPublic, responses=ERRORS, tags=STATISTICS)
def trend(
    station: Name,
    point: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    span: RangeDep,
    bucket: Literal["hour", "day"] = "day",
) -> TrendPublic:
    """One point's mean deviation and NOK count per hour or day."""
    data = service.trend(session, station, point, span.start, span.end, bucket)
    return TrendPublic.model_validate({"point": point, "bucket": bucket, "data": data})


@router.get(
    "/{station}/change-points",
    response_model=ChangePointsPublic,
    responses=ERRORS,
    tags=STATISTICS,
)
def change_points(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    series: int = Query(
        default=change_point_service.SERIES_PRODUCTS,
        ge=1,
        le=50_000,
        description="How many of the latest CUSUM values per sensor to give (a chart's).",
    ),
    window: int = Query(
        default=change_point_service.WINDOW_PRODUCTS,
        ge=1,
        le=100_000,
        description="Test each sensor on the latest products of its calibration, this many.",
    ),
) -> ChangePointsPublic:
    """Per sensor, a CUSUM change-point test on its points' deviations across the products
    of its calibration in force: in control, or the product from which it moved."""
    found = change_point_service.station_change_points(
        session, station, series=series, window=window
    )
    return ChangePointsPublic.model_validate(found)


@router.get("/{station}/alarms", response_model=SpcAlarmsPublic, responses=ERRORS, tags=STATISTICS)
def alarms(
    station: Name,
    session: SessionDep,
    _caller: AnyCaller,
    start: QueryTime | None = Start,
    end: QueryTime | None = End,
    window: int | None = Query(
        default=None,
        ge=20,
        le=5000,
        description="Read the latest products of the range, this many (default: the "
        "station's spc.window_products).",
    ),
) -> SpcAlarmsPublic:
    """The station's run rules (Western Electric, Nelson; its YAML's ``spc.rules``) on
    every point and axis's individuals chart: the runs that broke one, newest first."""
    found = spc_alarms.station_alarms(session, station, start, end, window)
    return SpcAlarmsPublic.model_validate(found)


@router.get("/{station}/events", response_model=TimelinePublic, responses=ERRORS, tags=VIEWS)
def events(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    start: QueryTime | None = Start,
    end: QueryTime | None = End,
) -> TimelinePublic:
    """What changed the measurement in the range: calibrations, robot models (robot
    calibrations, drift-check updates, the nominal robot) and offset sets put in force or
    rolled back, oldest first, each with a label for the trend charts."""
    return TimelinePublic.model_validate(timeline.station_events(session, station, start, end))


@router.get("/me", response_model=SignedIn, responses={401: {"model": Message}}, tags=VIEWS)
def me(caller: ReaderCaller) -> SignedIn:
    """Who the key belongs to: the dashboard signs in the keys that may read dashboards
    (admin, technician, quality)."""
    return SignedIn(name=caller.name, role=caller.role)


@router.get("/{station}/context", response_model=ContextPublic, responses=ERRORS, tags=VIEWS)
def context(station: Name, session: SessionDep, _caller: ReaderCaller) -> ContextPublic:
    """What the dashboard's filters offer, and the panel outline for the map."""
    return ContextPublic.model_validate(views.context(session, station))


@router.get("/{station}/window", response_model=WindowPublic, responses=ERRORS, tags=VIEWS)
def window(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    start: QueryTime | None = Start,
    end: QueryTime | None = End,
    first_serial: Name | None = FirstSerial,
    last_serial: Name | None = LastSerial,
    calibration: int | None = Query(
        default=None, ge=1, le=2**31 - 1, description="Products measured with this calibration."
    ),
    offset_set: int | None = Query(
        default=None, ge=1, le=2**31 - 1, description="Products compensated by this offset set."
    ),
) -> WindowPublic:
    """The time window the dashboard's filters select (give it to the other routes)."""
    found = views.resolve_window(
        session, station, start, end, first_serial, last_serial, calibration, offset_set
    )
    return WindowPublic.model_validate(found)


@router.get("/{station}/products", response_model=ProductsPublic, responses=ERRORS, tags=VIEWS)
def products(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    start: QueryTime | None = Start,
    end: QueryTime | None = End,
    limit: int = Query(default=50, ge=1, le=5000),
    cmm_only: bool = Query(default=False, description="Only products with a CMM result."),
) -> ProductsPublic:
    """The products of a window, newest first, with their NOK points and CMM coverage."""
    return ProductsPublic.model_validate(
        views.products(session, station, start, end, limit, cmm_only)
    )


@router.get("/{station}/overview", response_model=OverviewPublic, responses=ERRORS, tags=VIEWS)
def overview(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    start: QueryTime | None = Start,
    end: QueryTime | None = End,
    max_calibration_age_days: float = Query(default=90.0, gt=0, le=36500),
    recent: int = Query(default=20, ge=2, le=10_000, description="Latest products for drift."),
    latest: int = Query(default=10, ge=1, le=200),
) -> OverviewPublic:
    """Counts, OK/NOK rate, latest products, what is in force, and warnings."""
    found = views.overview(session, station, start, end, max_calibration_age_days, recent, latest)
    return OverviewPublic.model_validate(found)


@router.get(
    "/{station}/individuals", response_model=IndividualsPublic, responses=ERRORS, tags=VIEWS
)
def individuals(
    station: Name,
    point: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    axis: Axis = "z",
    start: QueryTime | None = Start,
    end: QueryTime | None = End,
    limit: int = Query(default=2000, ge=2, le=50_000),
) -> IndividualsPublic:
    """One point's deviation per product, the latest ``limit`` of the window, with the
    individuals chart's centre line and control limits over those products."""
    found = views.individuals(session, station, point, axis, start, end, limit)
    return IndividualsPublic.model_validate(found)


@router.get("/{station}/vector", response_model=VectorPublic, responses=ERRORS, tags=VIEWS)
def vector(
    station: Name,
    point: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    span: RangeDep,
    axis: Axis = "z",
) -> VectorPublic:
    """One vector's hybrid against CMM pairs with r, the fitted line and the deviations."""
    found = views.vector(session, station, point, axis, span.start, span.end)
    return VectorPublic.model_validate(found)
