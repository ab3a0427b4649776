"""The quality dashboard's page at ``/dashboard``: static files, no build step.

``frontend/dashboard/`` holds the HTML, JS modules and CSS; ``/dashboard/vendor/plotly.min.js``
is the plotly.js bundle shipped inside the pinned ``plotly`` Python package, so the page
draws its charts without reaching the internet (the line has none). The page reads
everything else from ``/api/v1`` with the quality key the user signs in with; these
routes serve files only and need no key.
"""

from __future__ import annotations

from pathlib import Path

import plotly
from fastapi import APIRouter, HTTPException, status
from fastapi.responses import FileResponse, RedirectResponse

from backend.settings import REPO_ROOT

router = APIRouter(tags=["dashboard page"], include_in_schema=False)

PAGE_DIR = REPO_ROOT / "frontend" / "dashboard"
PLOTLY_JS = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
}
#: The page's files change with the station's version; the browser asks again each time.
NO_CACHE = {"Cache-Control": "no-cache"}


@router.get("/dashboard")
def page_root() -> RedirectResponse:
    """``/dashboard`` -> ``/dashboard/`` so the page's relative module paths resolve."""
    return RedirectResponse("/dashboard/", status_code=status.HTTP_308_PERMANENT_REDIRECT)


@router.get("/dashboard/")
def page() -> FileResponse:
    """The dashboard's single page."""
    return FileResponse(PAGE_DIR / "index.html", media_type=MEDIA_TYPES[".html"], headers=NO_CACHE)


@router.get("/dashboard/vendor/plotly.min.js")
def plotly_bundle() -> FileResponse:
    """plotly.js from the ``plotly`` package (a year's cache: it changes only with the pin)."""
    return FileResponse(
        PLOTLY_JS,
        media_type=MEDIA_TYPES[".js"],
        headers={"Cache-Control": "public, max-age=31536000"},
    )


@router.get("/dashboard/{path:path}")
def asset(path: str) -> FileResponse:
    """A file of ``frontend/dashboard/``; nothing outside it, only the page's file types."""
    target = (PAGE_DIR / path).resolve()
    if (
        not target.is_relative_to(PAGE_DIR.resolve())
        or not target.is_file()
        or target.suffix not in MEDIA_TYPES
    ):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no dashboard file {path!r}")
    return FileResponse(target, media_type=MEDIA_TYPES[target.suffix], headers=NO_CACHE)
