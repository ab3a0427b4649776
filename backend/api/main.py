"""The FastAPI application: wires settings, the store and the routers. Nothing else."""

from __future__ import annotations

from fastapi import APIRouter, FastAPI

from backend import __version__
from backend.api.routes import health
from backend.settings import Settings, get_settings
from db.session import make_engine, make_sessionmaker

API_PREFIX = "/api/v1"


def create_app(settings: Settings | None = None) -> FastAPI:
    """The station's REST API for ``settings`` (default: from the environment)."""
    settings = settings or get_settings()
    app = FastAPI(
        title="Hybrid visual inspection station",
        version=__version__,
        description="Calibration, inspection and CMM correlation for a hybrid visual "
        "inspection cell (Liu et al., Sensors 2017).",
        openapi_url=f"{API_PREFIX}/openapi.json",
        docs_url=f"{API_PREFIX}/docs",
    )
    app.state.settings = settings
    app.state.engine = make_engine(settings.database_url)
    app.state.sessionmaker = make_sessionmaker(app.state.engine)

    api = APIRouter(prefix=API_PREFIX)
    api.include_router(health.router)
    app.include_router(api)
    return app
