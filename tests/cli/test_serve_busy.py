"""``hvi serve --workers 2`` starts on a busy machine: with every core taken by spinning
processes (load about 3 a core), its workers come up once each and serve; uvicorn's
supervisor kills none of them as unresponsive while they import ("Child process ...
died" in a loop, with its 5 s default health-check timeout)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from db.migrate import upgrade
from tests.utils.processes import uvicorn_workers
from tests.utils.servers import free_port, wait_healthy

#: Spinning processes a core while the station starts.
SPINNERS_PER_CORE = 3


def test_serve_starts_with_every_core_busy(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'hvi.db'}"
    upgrade(url)
    port = free_port()
    log = (tmp_path / "serve.log").open("w+b")
    spin = [sys.executable, "-c", "while True: pass"]
    spinners = [subprocess.Popen(spin) for _ in range(SPINNERS_PER_CORE * (os.cpu_count() or 1))]
    serve = subprocess.Popen(
        [sys.executable, "-m", "backend", "serve", "--port", str(port), "--workers", "2"],
        env={**os.environ, "DATABASE_URL": url},
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        first: set[int] = set()

        def both_up() -> bool:
            assert serve.poll() is None, "serve exited"
            first.update(uvicorn_workers(serve.pid))
            return len(uvicorn_workers(serve.pid)) == 2

        wait_healthy(f"http://127.0.0.1:{port}/api/v1", timeout_s=180, ready=both_up)
        assert set(uvicorn_workers(serve.pid)) == first  # none replaced
    finally:
        for spinner in spinners:
            spinner.kill()
            spinner.wait()
        os.killpg(serve.pid, signal.SIGTERM)
        serve.wait(timeout=60)
    log.seek(0)
    output = log.read().decode()
    assert "died" not in output, output[-3000:]
    assert output.count("Started server process") == 2, output[-3000:]


def test_serve_gives_workers_a_generous_health_check(monkeypatch: pytest.MonkeyPatch) -> None:
    """The bound ``hvi serve`` hands uvicorn: far above its 5 s, which a worker's imports
    outlast on a loaded machine (the test above did not reproduce that here at load 20,
    so the bound itself is checked)."""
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
