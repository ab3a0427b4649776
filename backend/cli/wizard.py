"""``hvi wizard``: serve the technician's recalibration wizard (viser) in the browser."""

from __future__ import annotations

import threading
from typing import Annotated

import typer

from backend.settings import get_settings


def wizard(
    host: Annotated[str, typer.Option(help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int | None, typer.Option(help="TCP port (default HVI_WIZARD_PORT).")] = None,
    api_url: Annotated[
        str | None, typer.Option(help="The station's REST API (default: HVI_API_HOST:PORT).")
    ] = None,
) -> None:
    """Serve the recalibration wizard; it talks to the station through its REST API."""
    from frontend.wizard.app import serve

    settings = get_settings()
    url = api_url or f"http://{settings.api_host}:{settings.api_port}"
    serve(host, port or settings.wizard_port, url)
    typer.echo(f"wizard on http://{host}:{port or settings.wizard_port} (API {url})")
    threading.Event().wait()


def register(app: typer.Typer) -> None:
    """Add ``wizard`` to ``app``."""
    app.command()(wizard)
