"""The FastAPI application: wires settings, the store, error handling and the routers."""

from __future__ import annotations

import functools
import gc
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, FastAPI

from backend import __version__
from backend.api.errors import BodyGuard, document_error_answers, install_error_handlers
from backend.api.routes import (
    calibration_sessions,
    calibrations,
    cell,
    cmm,
    dashboard_page,
    dashboards,
    drift_checks,
    exports,
    health,
    master_checks,
    msa,
    offsets,
    products,
    robot_models,
    solve,
    stations,
)
from backend.api.routes.docs_pages import install_docs
from backend.services.cell import Simulator
from backend.settings import Settings, get_settings
from backend.sim.driver import SimDriver
from db.session import make_engine, make_sessionmaker

API_PREFIX = "/api/v1"

_frozen = False


@asynccontextmanager
async def _lifespan(_app: FastAPI) -> AsyncIterator[None]:
    """At a process's first start, move everything imported so far out of the garbage
    collector's reach (``gc.freeze``): a full collection then walks only what requests
    made, instead of the whole of numpy, scipy, SQLAlchemy and FastAPI (docs/api.md: that
    walk was the ingest's p99). Once per process, so that test runs creating many apps
    do not keep the earlier ones alive."""
    global _frozen
    if not _frozen:
        _frozen = True
        gc.collect()
        gc.freeze()
    yield


def create_app(settings: Settings | None = None, simulator: Simulator = SimDriver) -> FastAPI:
    """The station's REST API for ``settings`` (default: from the environment); its cell
    (``/cell``) is simulated by ``simulator`` unless a cell process holds it."""
    settings = settings or get_settings()
    app = FastAPI(
        title="Hybrid visual inspection station",
        version=__version__,
        description="Calibration, inspection and CMM correlation for a hybrid visual "
        "inspection cell (Liu et al., Sensors 2017). Every route but health needs an API "
        "key (`X-API-Key` or `Authorization: Bearer`) of one of the roles it names.",
        openapi_url=f"{API_PREFIX}/openapi.json",
        docs_url=None,  # served by routes/docs_pages.py, from the station's own files
        redoc_url=None,
        lifespan=_lifespan,
    )
    app.state.settings = settings
    app.state.engine = make_engine(
        settings.database_url, checkpoint_in_background=True, writer_gate=True
    )
    app.state.sessionmaker = make_sessionmaker(app.state.engine)
    app.state.simulator = simulator
    install_error_handlers(app)
    app.add_middleware(BodyGuard, max_bytes=settings.max_body_bytes)

    api = APIRouter(prefix=API_PREFIX)
    for routes in (
        health, stations, products, calibrations, calibration_sessions, cmm, dashboards,
        exports, offsets, robot_models, solve, cell, drift_checks, master_checks, msa,
    ):  # fmt: skip
        api.include_router(routes.router)
    app.include_router(api)
    app.include_router(dashboard_page.router)
    install_docs(app, API_PREFIX, app.openapi_url or "")
    app.openapi = functools.partial(_openapi, app)  # type: ignore[method-assign]
    return app


def _openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's document, with the schemas of the bodies routes read themselves and the
    refusals every operation may answer (401, 403, 413, 422, 503)."""
    if app.openapi_schema is None:
        document = products.document_request_bodies(FastAPI.openapi(app))
        app.openapi_schema = document_error_answers(document)
    return app.openapi_schema
