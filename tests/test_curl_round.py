"""The README's and docs/api.md's curl round, run for real against a live server.

``scripts/curl_round.sh`` imports the station, calibrates every sensor from a simulated
calibration set, posts a product twice (the replay answers the same), imports its CMM
result and reads the dashboard; this test checks what each step printed.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from tests.utils.servers import free_port

ROOT = Path(__file__).resolve().parents[1]


def _json_lines(text: str) -> list[dict[str, object]]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


@pytest.mark.timeout(600)
def test_the_documented_round_runs_end_to_end(database_url: str, tmp_path: Path) -> None:
    env = {
        **os.environ,
        "DATABASE_URL": database_url,
        "PORT": str(free_port()),
        "IMAGE_SCALE": "0.5",
    }
    run = subprocess.run(
        [str(ROOT / "scripts" / "curl_round.sh"), str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=580,
    )
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert run.stdout.rstrip().endswith("# round complete")
    health, station, flexible, activation, stationary, post, replay, cmm, corr, points = (
        _json_lines(run.stdout)
    )
    assert health["status"] == "ok"
    assert station == {"name": "paper_cell", "sensors": 11, "points": 58}
    assert flexible["kind"] == "flexible" and flexible["warnings"] == []
    assert 0.0 < float(flexible["residual_rms"]) < 1.0  # type: ignore[arg-type]
    assert activation["action"] == "activate" and activation["why"] == "commissioning"
    assert stationary["calibrations"] == 10
    assert post == replay and post["points"] == 58
    assert cmm == {"products": 1, "points": 58, "unchanged": 0}
    assert corr["products"] == 1 and corr["vectors"] == 174
    assert points["points"] == 58
