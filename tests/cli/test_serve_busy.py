"""``hvi serve --workers 2`` starts on a busy machine: its workers come up once each and
serve; uvicorn's supervisor kills none of them as unresponsive while they start ("Child
process ... died" in a loop, with its 5 s default health-check timeout, issue 16).

Two ways: every core taken by spinning processes (load about 3 a core, as the issue's
machine with the test suite beside it); and, since this machine's spinners did not slow a
worker's start past 5 s (load 20), workers that do not answer the supervisor for 8 s at
their start, as a worker does while its interpreter and imports start on a loaded machine
(a ``sitecustomize`` that sleeps in each spawned worker before it runs anything, so before
its answering thread starts). Each test fails at once when a worker is replaced.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from db.migrate import upgrade
from tests.utils.processes import uvicorn_workers
from tests.utils.servers import free_port, wait_healthy

#: Spinning processes a core while the station starts.
SPINNERS_PER_CORE = 3
#: How long each worker stays silent at its start: past uvicorn's default of 5 s.
SILENT_START_S = 8
SLOW_START = f"""
import time
from pathlib import Path

if b"spawn_main" in Path("/proc/self/cmdline").read_bytes():  # a uvicorn worker
    time.sleep({SILENT_START_S})  # no answer to the supervisor's health ping meanwhile
"""


@contextmanager
def _serving_two_workers(tmp_path: Path, env: dict[str, str]) -> Iterator[None]:
    """``hvi serve --workers 2`` on a fresh store until both workers are up and it answers
    health (180 s at most); then the workers are the first two (none replaced), and after
    the block its log says no worker died and two servers started."""
    url = f"sqlite:///{tmp_path / 'hvi.db'}"
    upgrade(url)
    port = free_port()
    log = (tmp_path / "serve.log").open("w+b")
    serve = subprocess.Popen(
        [sys.executable, "-m", "backend", "serve", "--port", str(port), "--workers", "2"],
        env={**os.environ, "DATABASE_URL": url, **env},
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        first: set[int] = set()

        def both_up() -> bool:
            assert serve.poll() is None, "serve exited"
            workers = uvicorn_workers(serve.pid)
            first.update(workers)
            assert len(first) <= 2, f"a worker was replaced: {sorted(first)}"
            return len(workers) == 2

        wait_healthy(f"http://127.0.0.1:{port}/api/v1", timeout_s=180, ready=both_up)
        assert set(uvicorn_workers(serve.pid)) == first  # none replaced
        yield
    finally:
        os.killpg(serve.pid, signal.SIGTERM)
        serve.wait(timeout=60)
        log.seek(0)
        output = log.read().decode()
    assert "died" not in output, output[-3000:]
    assert output.count("Started server process") == 2, output[-3000:]


def test_serve_starts_with_every_core_busy(tmp_path: Path) -> None:
    spin = [sys.executable, "-c", "while True: pass"]
    spinners = [subprocess.Popen(spin) for _ in range(SPINNERS_PER_CORE * (os.cpu_count() or 1))]
    try:
        with _serving_two_workers(tmp_path, {}):
            pass
    finally:
        for spinner in spinners:
            spinner.kill()
            spinner.wait()


def test_serve_keeps_workers_that_start_slowly(tmp_path: Path) -> None:
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(SLOW_START)
    path = os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")]))
    with _serving_two_workers(tmp_path, {"PYTHONPATH": path}):
        pass


def test_serve_gives_workers_a_generous_health_check(monkeypatch: pytest.MonkeyPatch) -> None:
    """The bound ``hvi serve`` hands uvicorn: far above its 5 s, which a worker's imports
    outlast on a loaded machine."""
    import uvicorn
    from typer.testing import CliRunner

    from backend.cli import app
    from backend.cli.station import WORKER_HEALTHCHECK_S

    calls: list[dict[str, object]] = []
    monkeypatch.setattr(uvicorn, "run", lambda *_a, **kw: calls.append(kw))
    result = CliRunner().invoke(app, ["serve", "--workers", "1", "--port", "1"])
    assert result.exit_code == 0, result.output
    (call,) = calls
    assert call["timeout_worker_healthcheck"] == WORKER_HEALTHCHECK_S >= 60
