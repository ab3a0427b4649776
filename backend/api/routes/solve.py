"""``POST /api/v1/solve/{kind}``: the solver contract over REST (``../shared/CONTRACT.md``).

The body and the answer are the contract's JSON; files a body would name by path come as
``image_base64``. Bad input answers 422 with ``{"error", "field"}`` (the app's
``InputError`` handler). The route stores nothing and reads no file, but a solve costs
about 0.3 s of CPU: it needs a key of any role, and each server process runs at most
:data:`SOLVES` at once (one per core), with at most :data:`WAITING` more waiting their
turn; past that it answers 503 with ``Retry-After`` at once.
"""

from __future__ import annotations

import functools
import os
from typing import Annotated, Any

import anyio
import anyio.to_thread
from fastapi import APIRouter, Body, Request
from fastapi.responses import JSONResponse

from backend.api.deps import AnyCaller
from backend.api.errors import RETRY_AFTER_S
from backend.api.schemas.common import Message
from backend.engine.contract import solve as solve_contract

router = APIRouter(prefix="/solve", tags=["solve"])

#: Solves one process runs at once: one a core (a solve is CPU-bound numpy).
SOLVES = os.cpu_count() or 1
#: Solves that may wait for a turn; a caller beyond them gets 503 and retries.
WAITING = 4 * SOLVES


def _limiter(request: Request) -> anyio.CapacityLimiter:
    """The app's limiter of concurrent solves (made at the first solve, on the loop)."""
    state = request.app.state
    if not hasattr(state, "solve_limiter"):
        state.solve_limiter = anyio.CapacityLimiter(SOLVES)
    limiter: anyio.CapacityLimiter = state.solve_limiter
    return limiter


@router.post(
    "/{kind}",
    response_model=dict[str, Any],
    responses={422: {"model": Message}, 503: {"model": Message}},
)
async def solve(
    kind: str, body: Annotated[dict[str, Any], Body()], request: Request, _caller: AnyCaller
) -> dict[str, Any] | JSONResponse:
    """Solve one calibration step: ``flexible``, ``stationary``, ``workpiece`` or
    ``accuracy``, in a worker thread, at most one a core at once."""
    limiter = _limiter(request)
    if limiter.statistics().tasks_waiting >= WAITING:
        return JSONResponse(
            {"error": f"{SOLVES + WAITING} solves are running or waiting: retry", "field": ""},
            status_code=503,
            headers={"Retry-After": RETRY_AFTER_S},
        )
    work = functools.partial(solve_contract, kind, body, base_dir=None)
    answer: dict[str, Any] = await anyio.to_thread.run_sync(work, limiter=limiter)
    return answer
