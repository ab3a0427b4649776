"""``hvi --help``, ``hvi migrate`` and ``hvi run`` as a new user meets them."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

from typer.testing import CliRunner

from backend.cli import app
from db.migrate import head_revision

runner = CliRunner()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_help_lists_the_commands() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    for command in ("serve", "migrate", "run"):
        assert command in result.output


def test_migrate_creates_and_migrates_an_sqlite_store(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'sub' / 'hvi.db'}"
    result = runner.invoke(app, ["migrate"], env={"DATABASE_URL": url})
    assert result.exit_code == 0, result.output
    assert f"database migrated to {head_revision()}" in result.output
    assert (tmp_path / "sub" / "hvi.db").exists()


def _get_json(url: str, deadline: float) -> dict:
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                return json.loads(response.read())
        except (urllib.error.URLError, ConnectionError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_run_serves_health_and_stops_cleanly_on_ctrl_c(tmp_path: Path) -> None:
    port = _free_port()
    env = {
        **os.environ,
        "DATABASE_URL": f"sqlite:///{tmp_path / 'hvi.db'}",
        "HVI_API_PORT": str(port),
    }
    process = subprocess.Popen(
        [sys.executable, "-m", "backend", "run"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        health = _get_json(f"http://127.0.0.1:{port}/api/v1/health", time.monotonic() + 60)
        assert health["status"] == "ok"
        assert health["migration"] == head_revision()
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 0, output
    assert f"http://127.0.0.1:{port}/api/v1/docs" in output
    assert "station stopped" in output
    with socket.socket() as sock:
        assert sock.connect_ex(("127.0.0.1", port)) != 0, "the API outlived hvi run"
