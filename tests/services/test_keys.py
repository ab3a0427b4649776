"""API keys: ``hvi keys create`` prints a key that authenticates; only its hash is stored."""

from __future__ import annotations

import os
import subprocess
import sys

from sqlalchemy import select

from backend.services.keys import authenticate, digest
from db.models import ApiKey
from db.session import make_engine, make_sessionmaker


def test_hvi_keys_create_prints_a_working_key(migrated_url: str) -> None:
    env = {**os.environ, "DATABASE_URL": migrated_url}
    run = subprocess.run(
        [sys.executable, "-m", "backend", "keys", "create", "--role", "quality", "--name", "qe"],
        env=env, capture_output=True, text=True, check=True,
    )  # fmt: skip
    key = run.stdout.strip()
    assert key.startswith("hvi_")
    engine = make_engine(migrated_url)
    with make_sessionmaker(engine)() as session:
        principal = authenticate(session, key)
        assert principal is not None
        assert (principal.role, principal.name) == ("quality", "qe")
        row = session.scalar(select(ApiKey))
        assert row is not None
        assert row.key_hash == digest(key) != key
        assert key not in (row.prefix, row.name)
        assert authenticate(session, key + "x") is None
    engine.dispose()
    bad = subprocess.run(
        [sys.executable, "-m", "backend", "keys", "create", "--role", "boss"],
        env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert bad.returncode == 2
    assert "unknown role" in bad.stderr
