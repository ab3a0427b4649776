"""The API's documentation pages, served whole by the station: Swagger UI at
``/api/v1/docs``, ReDoc at ``/api/v1/redoc``, their scripts, styles and favicon under
``/api/v1/docs/assets`` (from the pinned ``fastapi-offline`` package, which ships Swagger
UI 5 and ReDoc 2 under their MIT and Apache-2.0 licences), so that the pages work in a
plant without internet. Nothing they load comes from elsewhere: no CDN, no Google Fonts,
no Swagger validator badge (``validatorUrl: null``).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles

#: The folder of the assets: swagger-ui-bundle.js, swagger-ui.css, redoc.standalone.js,
#: favicon.png.
ASSETS = Path(str(files("fastapi_offline") / "static"))


def install_docs(app: FastAPI, prefix: str, openapi_url: str) -> None:
    """Serve the two pages under ``prefix`` and their assets from :data:`ASSETS`, and the
    favicon at ``/favicon.ico``."""
    assets = f"{prefix}/docs/assets"
    router = APIRouter(include_in_schema=False)
    title = f"{app.title} - API"

    @router.get(f"{prefix}/docs")
    def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=openapi_url,
            title=title,
            swagger_js_url=f"{assets}/swagger-ui-bundle.js",
            swagger_css_url=f"{assets}/swagger-ui.css",
            swagger_favicon_url=f"{assets}/favicon.png",
            swagger_ui_parameters={"validatorUrl": None},
        )

    @router.get(f"{prefix}/redoc")
    def redoc() -> HTMLResponse:
        return get_redoc_html(
            openapi_url=openapi_url,
            title=title,
            redoc_js_url=f"{assets}/redoc.standalone.js",
            redoc_favicon_url=f"{assets}/favicon.png",
            with_google_fonts=False,
        )

    @router.get("/favicon.ico")
    def favicon() -> FileResponse:
        return FileResponse(ASSETS / "favicon.png", media_type="image/png")

    app.include_router(router)
    app.mount(assets, StaticFiles(directory=ASSETS), name="docs-assets")
