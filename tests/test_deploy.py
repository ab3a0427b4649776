"""The deployment files: docker-compose.yml and the Dockerfile it builds.

No Docker engine runs on these machines, so the image is not built here; the compose file
is validated by Debian's ``docker-compose config`` (installed by ``make test``) and its
commands are checked against the ``hvi`` command line.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import typer.main
import yaml

from backend.cli import app
from backend.settings import Settings

ROOT = Path(__file__).resolve().parent.parent


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_compose_file_is_valid_for_docker_compose() -> None:
    exe = shutil.which("docker-compose")
    assert exe, "docker-compose is missing: `make test` installs it with apt-get"
    result = subprocess.run(
        [exe, "-f", str(ROOT / "docker-compose.yml"), "config", "-q"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr


def test_compose_has_api_wizard_and_postgres_from_the_built_image() -> None:
    services = _compose()["services"]
    assert set(services) == {"api", "wizard", "postgres"}
    assert services["api"]["build"] == "."
    assert services["wizard"]["image"] == services["api"]["image"]
    url = services["api"]["environment"]["DATABASE_URL"]
    assert Settings(DATABASE_URL=url).database_url == url  # type: ignore[call-arg]


def test_api_service_runs_existing_hvi_commands() -> None:
    commands = set(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
    script = _compose()["services"]["api"]["command"][-1]
    used = re.findall(r"\bhvi (\w+)", script)
    assert used == ["migrate", "serve"]
    assert set(used) <= commands


def test_dockerfile_copies_what_exists_and_runs_the_api() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text().splitlines()
    for line in dockerfile:
        if line.startswith("COPY "):
            for source in shlex.split(line)[1:-1]:
                assert (ROOT / source).exists(), f"Dockerfile copies missing {source}"
    cmd = next(line for line in dockerfile if line.startswith("CMD "))
    assert '"hvi", "serve"' in cmd
    base = next(line for line in dockerfile if line.startswith("FROM "))
    assert "python:3.11" in base
