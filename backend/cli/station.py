"""``hvi serve``, ``hvi migrate`` and ``hvi run``: start the station's processes.

``hvi run`` migrates the store, prepares the demo (``backend.services.demo``: the station,
its sensors commissioned on the simulated cell, a PLC, a quality and a technician key),
starts the REST API and the wizard, and once the API answers its health route, the
simulated line posting products to it. ``hvi serve`` runs one API worker process per CPU
unless told otherwise; with more than one, it also runs the process holding the cell that
every worker's ``/cell`` routes drive (:mod:`backend.services.cell_host`) and stops it
when the workers have stopped.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated

import httpx
import typer

from backend.settings import get_settings

if TYPE_CHECKING:
    from backend.services.demo import DemoStore

#: How long ``hvi run`` waits for the REST API's health before giving up.
API_START_S = 60.0
#: ``hvi serve``'s worker processes unless told: one per CPU (the ingest's rate scales so).
DEFAULT_WORKERS = max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Process:
    """One process ``hvi run`` supervises: a name, what it serves (a URL), its command."""

    name: str
    url: str
    argv: list[str]


def serve(
    host: Annotated[str, typer.Option(help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
    workers: Annotated[
        int,
        typer.Option(
            min=1,
            help="API worker processes (default: one per CPU, which the ingest rate needs). "
            "With more than 1, one more process holds the cell (/api/v1/cell, the "
            "wizard's robot), so every worker drives the same robot.",
        ),
    ] = DEFAULT_WORKERS,
) -> None:
    """Start the REST API alone (the database must be migrated: ``hvi migrate``)."""
    import uvicorn

    with contextlib.ExitStack() as stack:
        if workers > 1:
            from backend.services.cell_host import hosted_cell
            from backend.sim.driver import SimDriver

            cell = stack.enter_context(hosted_cell(SimDriver))
            typer.echo(f"the cell: process {cell.pid}, shared by the {workers} workers")
        uvicorn.run(
            "backend.api.main:create_app",
            factory=True,
            host=host,
            port=port,
            workers=workers,
            log_level="info",
        )


def migrate() -> None:
    """Migrate the database of ``DATABASE_URL`` to the newest revision."""
    from db.migrate import head_revision, upgrade

    url = get_settings().database_url
    upgrade(url)
    typer.echo(f"database migrated to {head_revision()}")


def _api_url() -> str:
    settings = get_settings()
    return f"http://{settings.api_host}:{settings.api_port}"


def _station_processes() -> list[Process]:
    settings = get_settings()
    hvi = [sys.executable, "-m", "backend"]
    return [
        Process(
            "REST API",
            f"{_api_url()}/api/v1/docs",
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
                _api_url(),
            ],
        ),
    ]


def _line_process(store: DemoStore) -> Process:
    """The simulated line, continuing after the products it posted on earlier runs."""
    from backend.services.demo import LINE_SEED

    every = get_settings().line_every
    return Process(
        "sim line",
        f"one product every {every:g} s, every 20th also measured by the CMM",
        [
            *(sys.executable, "-m", "backend", "sim", "line", "--url", _api_url()),
            *("--key", store.keys["plc"], "--cmm-key", store.keys["quality"]),
            *("--every", str(every), "--seed", str(LINE_SEED), "--first", str(store.line_products)),
            *("--drift-every", str(get_settings().drift_every)),
        ],
    )


def _prepare_demo() -> DemoStore:
    """Import, calibrate and make keys for the demo (``backend.services.demo``)."""
    from backend.services import demo
    from backend.sim.driver import SimDriver
    from db.session import make_engine, make_sessionmaker, transaction

    url = get_settings().database_url
    engine = make_engine(url)
    try:
        with transaction(make_sessionmaker(engine)) as session:
            store = demo.prepare(session, demo.keys_path(url), SimDriver)
    finally:
        engine.dispose()
    done = [
        text
        for text, happened in (
            ("station imported", store.imported),
            (f"commissioned {len(store.calibrated)} sensors", store.calibrated),
            ("demo keys created", store.keys_created),
        )
        if happened
    ]
    typer.echo(f"demo store: {'; '.join(done) or 'ready from an earlier run'}")
    return store


def _answers_health(api_url: str) -> bool:
    try:
        return httpx.get(f"{api_url}/api/v1/health", timeout=2).status_code == 200
    except httpx.TransportError:
        return False


class _Supervisor:
    """The station's children: started in their own process groups, stopped together."""

    def __init__(self) -> None:
        self.children: list[tuple[Process, subprocess.Popen[bytes]]] = []
        self.stopping = False
        self.exit_code = 0

    def start(self, process: Process) -> None:
        self.children.append((process, subprocess.Popen(process.argv, start_new_session=True)))

    def stop(self, _signum: int = 0, _frame: object = None) -> None:
        self.stopping = True

    def watch(self, until: Callable[[], bool] = lambda: False, timeout_s: float = 1e12) -> bool:
        """Wait for ``until`` (checked every 0.2 s); False on Ctrl-C, a child's exit or timeout."""
        deadline = time.monotonic() + timeout_s
        while not self.stopping:
            for process, child in self.children:
                if child.poll() is not None:
                    typer.echo(f"{process.name} exited with code {child.returncode}", err=True)
                    self.stopping, self.exit_code = True, 1
            if not self.stopping and until():
                return True
            if time.monotonic() > deadline:
                self.stopping, self.exit_code = True, 1
                return False
            time.sleep(0.2)
        return False

    def shutdown(self) -> None:
        """SIGTERM every child's group, wait up to 10 s in all, then SIGKILL what is left."""
        for _, child in self.children:
            if child.poll() is None:
                os.killpg(child.pid, signal.SIGTERM)
        deadline = time.monotonic() + 10
        for _, child in self.children:
            try:
                child.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(child.pid, signal.SIGKILL)


def run() -> None:
    """Migrate, prepare the demo store, start every part of the station; Ctrl-C stops them."""
    from backend.services.demo import keys_path

    migrate()
    store = _prepare_demo()
    supervisor = _Supervisor()
    signal.signal(signal.SIGINT, supervisor.stop)
    signal.signal(signal.SIGTERM, supervisor.stop)
    for process in _station_processes():
        supervisor.start(process)
    if supervisor.watch(lambda: _answers_health(_api_url()), timeout_s=API_START_S):
        supervisor.start(_line_process(store))
        for process, _ in supervisor.children:
            typer.echo(f"{process.name:<10} {process.url}")
        typer.echo(f"{'dashboard':<10} {_api_url()}/dashboard (sign in with the quality key)")
        typer.echo(f"demo keys  {keys_path(get_settings().database_url)}")
        for role, key in store.keys.items():
            typer.echo(f"  {role:<8} {key}")
        typer.echo("Ctrl-C stops the station.")
        supervisor.watch()
    elif supervisor.exit_code:
        typer.echo(f"the REST API did not answer {_api_url()}/api/v1/health", err=True)
    supervisor.shutdown()
    typer.echo("station stopped")
    raise typer.Exit(supervisor.exit_code)


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
    app.command()(serve)
    app.command()(migrate)
    app.command()(run)
