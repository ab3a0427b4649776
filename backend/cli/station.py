"""``hvi serve``, ``hvi migrate`` and ``hvi run``: start the station's processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Annotated

import typer

from backend.settings import get_settings


@dataclass(frozen=True)
class Process:
    """One process ``hvi run`` supervises: a name, the URL it serves, its command."""

    name: str
    url: str
    argv: list[str]


def serve(
    host: Annotated[str, typer.Option(help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
) -> None:
    """Start the REST API alone (the database must be migrated: ``hvi migrate``)."""
    import uvicorn

    uvicorn.run("backend.api.main:create_app", factory=True, host=host, port=port, log_level="info")


def migrate() -> None:
    """Migrate the database of ``DATABASE_URL`` to the newest revision."""
    from db.migrate import head_revision, upgrade

    url = get_settings().database_url
    upgrade(url)
    typer.echo(f"database migrated to {head_revision()}")


def _station_processes() -> list[Process]:
    settings = get_settings()
    hvi = [sys.executable, "-m", "backend"]
    return [
        Process(
            "REST API",
            f"http://{settings.api_host}:{settings.api_port}/api/v1/docs",
            [*hvi, "serve", "--host", settings.api_host, "--port", str(settings.api_port)],
        ),
        Process(
            "wizard",
            f"http://{settings.api_host}:{settings.wizard_port}",
            [
                *hvi,
                "wizard",
                "--host",
                settings.api_host,
                "--port",
                str(settings.wizard_port),
                "--api-url",
                f"http://{settings.api_host}:{settings.api_port}",
            ],
        ),
    ]


def run() -> None:
    """Migrate, then start every part of the station; Ctrl-C stops them all."""
    migrate()
    processes = _station_processes()
    children: list[tuple[Process, subprocess.Popen[bytes]]] = []
    for process in processes:
        children.append((process, subprocess.Popen(process.argv, start_new_session=True)))
    for process, _ in children:
        typer.echo(f"{process.name:<10} {process.url}")
    typer.echo("Ctrl-C stops the station.")

    stopping = False

    def stop(_signum: int, _frame: object) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    exit_code = 0
    while not stopping:
        for process, child in children:
            if child.poll() is not None:
                typer.echo(f"{process.name} exited with code {child.returncode}", err=True)
                stopping, exit_code = True, 1
        time.sleep(0.2)
    for _, child in children:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGTERM)
    deadline = time.monotonic() + 10
    for _, child in children:
        try:
            child.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(child.pid, signal.SIGKILL)
    typer.echo("station stopped")
    raise typer.Exit(exit_code)


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
    app.command()(serve)
    app.command()(migrate)
    app.command()(run)
