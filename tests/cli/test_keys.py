"""``hvi keys list`` and ``hvi keys revoke``: a revoked key is refused at its next request,
and who, why and when are in the audit; on both stores, through typer's CliRunner."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from backend.api.main import create_app
from backend.cli import app
from backend.services.keys import create_key, read_audit
from backend.settings import Settings, get_settings
from db.session import transaction

runner = CliRunner()


@pytest.fixture
def station(settings: Settings) -> Iterator[tuple[TestClient, dict[str, str], str]]:
    """The API on the store, two keys made there (role: key), and the store's URL."""
    get_settings.cache_clear()
    api = create_app(settings)
    with transaction(api.state.sessionmaker) as session:
        made = {name: create_key(session, role, name)[1] for name, role in (
            ("line-3-bridge", "plc"), ("qe-anna", "quality"))}  # fmt: skip
    with TestClient(api) as client:
        yield client, made, settings.database_url
    api.state.engine.dispose()
    get_settings.cache_clear()


def _hvi(url: str, *args: str) -> tuple[int, str]:
    result = runner.invoke(app, ["keys", *args], env={"DATABASE_URL": url})
    return result.exit_code, result.output


def test_list_revoke_and_the_audit(
    station: tuple[TestClient, dict[str, str], str], tmp_path: Path
) -> None:
    client, made, url = station
    audit = str(tmp_path / "audit.jsonl")
    code, listing = _hvi(url, "list")
    assert code == 0, listing
    rows = [line.split() for line in listing.splitlines()[1:]]
    assert [(r[2], r[3]) for r in rows] == [("plc", "line-3-bridge"), ("quality", "qe-anna")]
    assert all(r[5] == "-" for r in rows)
    bridge_prefix = made["line-3-bridge"].split("_")[1]
    assert rows[0][1] == bridge_prefix
    assert all(key not in listing for key in made.values())  # keys are never shown
    created = datetime.fromisoformat(rows[0][4])
    assert created.utcoffset() == timedelta(0)

    headers = {"X-API-Key": made["line-3-bridge"]}
    assert client.get("/api/v1/stations", headers=headers).status_code == 200
    before = datetime.now(UTC).replace(microsecond=0)
    code, out = _hvi(
        url, "revoke", bridge_prefix, "--why", "bridge replaced", "--by", "ops-jo",
        "--audit-file", audit,
    )  # fmt: skip
    assert code == 0, out
    assert f"revoked key {rows[0][0]} (plc line-3-bridge)" in out
    refused = client.get("/api/v1/stations", headers=headers)
    assert refused.status_code == 401
    other = client.get("/api/v1/stations", headers={"X-API-Key": made["qe-anna"]})
    assert other.status_code == 200

    (record,) = read_audit(Path(audit))
    assert {k: record[k] for k in ("action", "key_id", "role", "name", "who", "why")} == {
        "action": "revoke",
        "key_id": int(rows[0][0]),
        "role": "plc",
        "name": "line-3-bridge",
        "who": "ops-jo",
        "why": "bridge replaced",
    }
    assert before <= datetime.fromisoformat(str(record["at"])) <= datetime.now(UTC)

    code, listing = _hvi(url, "list")
    assert [line.split()[3] for line in listing.splitlines()[1:]] == ["qe-anna"]
    code, listing = _hvi(url, "list", "--revoked", "--audit", "--audit-file", audit)
    lines = listing.splitlines()
    assert lines[1].split()[5] == record["at"].split(".")[0].split("+")[0] + "+00:00"
    assert lines[-1].endswith("revoke key 1 (plc line-3-bridge) by ops-jo: bridge replaced")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["revoke", "999", "--why", "x"], "no key '999'"),
        (["revoke", "abcdef12", "--why", "x"], "no key 'abcdef12'"),
        (["revoke", "1", "--why", " "], "say why"),
        (["revoke", "1"], "Missing option '--why'"),
    ],
)
def test_revoke_refusals(
    station: tuple[TestClient, dict[str, str], str], tmp_path: Path, args: list[str], message: str
) -> None:
    _, _, url = station
    code, out = _hvi(url, *args, "--audit-file", str(tmp_path / "audit.jsonl"))
    assert code == 2
    assert message in out
    assert not (tmp_path / "audit.jsonl").exists()


def test_revoked_twice_is_refused(
    station: tuple[TestClient, dict[str, str], str], tmp_path: Path
) -> None:
    _, made, url = station
    audit = str(tmp_path / "audit.jsonl")
    assert _hvi(url, "revoke", made["qe-anna"], "--why", "left", "--audit-file", audit)[0] == 0
    code, out = _hvi(url, "revoke", "2", "--why", "again", "--audit-file", audit)
    assert code == 2
    assert "key 2 was revoked at" in out
    assert len(read_audit(Path(audit))) == 1


@pytest.mark.parametrize(
    "args",
    [("list",), ("create", "--role", "plc"), ("revoke", "1", "--why", "lost")],
)
def test_a_store_not_migrated_is_said_not_a_traceback(
    tmp_path: Path, args: tuple[str, ...]
) -> None:
    code, output = _hvi(f"sqlite:///{tmp_path / 'new.db'}", *args)
    assert code == 2
    assert "the store is not migrated" in output and "hvi migrate" in output
    assert "Traceback" not in output
