"""A real ``hvi serve`` for tests, and the live child processes of a process and their
command lines (Linux ``/proc``), to count its workers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def start_serve(database_url: str, port: int, workers: int) -> subprocess.Popen[bytes]:
    """``hvi serve --workers`` on ``port`` over ``database_url``, quiet, in a session of its
    own (``os.killpg`` of its pid stops whatever it started)."""
    return subprocess.Popen(
        [sys.executable, "-m", "backend", "serve", "--port", str(port), "--workers", str(workers)],
        env={**os.environ, "DATABASE_URL": database_url},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def uvicorn_workers(pid: int) -> list[int]:
    """The worker processes uvicorn (``pid``) has spawned so far."""
    return [c for c in children(pid) if b"spawn_main" in cmdline(c)]


def children(pid: int) -> list[int]:
    """The process ids of ``pid``'s live children (of all its threads)."""
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def cmdline(pid: int) -> bytes:
    """``pid``'s command line as the kernel keeps it (NUL-separated); empty once it is gone."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except FileNotFoundError:
        return b""
