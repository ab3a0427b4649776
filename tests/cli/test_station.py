"""``hvi --help``, ``hvi migrate`` and ``hvi run`` as a new user meets them."""

from __future__ import annotations

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from backend.cli import app
from db.migrate import head_revision, upgrade
from db.models import ActivationEvent, ApiKey, Calibration, Product, RobotModel
from tests.utils.processes import start_serve, uvicorn_workers
from tests.utils.servers import free_port
from tests.utils.store import row_counts

runner = CliRunner()
#: The tables counted after each start of ``hvi run``.
COUNTED = (ApiKey, Calibration, ActivationEvent, Product, RobotModel)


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


def _get_json(url: str, deadline: float, headers: dict[str, str] | None = None) -> Any:
    """GET ``url`` until it answers 200 (unreachable or 404 until ``deadline``)."""
    while True:
        try:
            request = urllib.request.Request(url, headers=headers or {})
            with urllib.request.urlopen(request, timeout=2) as response:
                return json.loads(response.read())
        except urllib.error.HTTPError as exc:
            if exc.code != 404 or time.monotonic() > deadline:
                raise
        except (urllib.error.URLError, ConnectionError):
            if time.monotonic() > deadline:
                raise
        time.sleep(0.2)


def _start_run(env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "backend", "run"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def _stop_run(process: subprocess.Popen[str]) -> None:
    """After a failure: ctrl-c first, as ``hvi run`` stops the servers it started (each in a
    session of its own, which killing its group would leave running), then kill the rest."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)


def _ctrl_c(process: subprocess.Popen[str]) -> str:
    process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=30)
    assert process.returncode == 0, output
    assert "station stopped" in output
    return output


def test_run_serves_health_fills_the_store_and_stops_cleanly_on_ctrl_c(tmp_path: Path) -> None:
    port = free_port()
    database_url = f"sqlite:///{tmp_path / 'hvi.db'}"
    env = {
        **os.environ,
        "DATABASE_URL": database_url,
        "HVI_API_PORT": str(port),
        "HVI_WIZARD_PORT": str(free_port()),
        "HVI_LINE_EVERY": "0.5",
    }
    api = f"http://127.0.0.1:{port}/api/v1"
    keys_file = tmp_path / "demo-keys.txt"
    process = _start_run(env)
    try:
        # The first start commissions the simulated cell first (20-45 s on 2 loaded cores).
        health = _get_json(f"{api}/health", time.monotonic() + 180)
        assert health["status"] == "ok"
        assert health["migration"] == head_revision()
        assert stat.S_IMODE(keys_file.stat().st_mode) == 0o600
        keys = dict(line.split("=", 1) for line in keys_file.read_text().split() if "=" in line)
        assert set(keys) == {"plc", "quality", "technician"}
        quality = {"X-API-Key": keys["quality"]}
        # The line's first product, judged with the commissioned calibrations in force.
        (product,) = _get_json(
            f"{api}/products/SIM000-000000?station=paper_cell", time.monotonic() + 60, quality
        )
        assert len(product["points"]) == 58
        assert len(product["calibration_ids"]) == 11
        output = _ctrl_c(process)
    finally:
        _stop_run(process)
    assert f"{api}/docs" in output
    assert "commissioned 11 sensors; demo keys created" in output
    assert "commissioning the simulated cell (seed 0): 11 sensors" in output
    assert "commissioned 11 sensors in" in output
    assert keys["quality"] in output and str(keys_file) in output
    assert f"http://127.0.0.1:{port}/dashboard" in output
    with socket.socket() as sock:
        assert sock.connect_ex(("127.0.0.1", port)) != 0, "the API outlived hvi run"
    first = row_counts(database_url, *COUNTED)
    assert first["ApiKey"] == 3
    # The hand-eye, the robot calibration that replaced it, and 10 stationary sensors; the
    # robot calibration's model in force on the robot layer (its own activation event).
    assert first["Calibration"] == 12 and first["RobotModel"] == 1
    assert first["ActivationEvent"] == 12 + 1
    assert first["Product"] >= 1

    # A second start on the same store: same keys, no new calibration, the line goes on
    # after the products it posted (a replayed serial would be refused with 409).
    process = _start_run(env)
    try:
        # Ready from the store, but the line's next product takes its time on loaded cores.
        _get_json(
            f"{api}/products/SIM000-{first['Product']:06d}?station=paper_cell",
            time.monotonic() + 120,
            quality,
        )
        output = _ctrl_c(process)
    finally:
        _stop_run(process)
    assert "demo store: ready from an earlier run" in output
    assert "commissioning" not in output
    assert dict(line.split("=", 1) for line in keys_file.read_text().split() if "=" in line) == keys
    second = row_counts(database_url, *COUNTED)
    assert (second["ApiKey"], second["Calibration"], second["ActivationEvent"]) == (3, 12, 13)
    assert second["RobotModel"] == 1
    assert second["Product"] > first["Product"]


def test_serve_runs_the_workers_asked_for(tmp_path: Path) -> None:
    database_url = f"sqlite:///{tmp_path / 'hvi.db'}"
    upgrade(database_url)
    port = free_port()
    process = start_serve(database_url, port, workers=2)
    try:
        health = _get_json(f"http://127.0.0.1:{port}/api/v1/health", time.monotonic() + 180)
        assert health["status"] == "ok"
        deadline = time.monotonic() + 120
        while True:
            workers = uvicorn_workers(process.pid)
            if len(workers) == 2 or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert len(workers) == 2
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=30) == 0
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    refused = runner.invoke(app, ["serve", "--workers", "0"], env={"DATABASE_URL": database_url})
    assert refused.exit_code == 2
