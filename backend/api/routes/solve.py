"""``POST /api/v1/solve/{kind}``: the solver contract over REST (``../shared/CONTRACT.md``).

The body and the answer are the contract's JSON; files a body would name by path come as
``image_base64``. Bad input answers 422 with ``{"error", "field"}`` (the app's
``InputError`` handler). The route stores nothing and reads no file, so it needs no key:
integrators and the acceptance checks call it as the contract states.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body

from backend.api.schemas.common import Message
from backend.engine.contract import solve as solve_contract

router = APIRouter(prefix="/solve", tags=["solve"])


@router.post("/{kind}", responses={422: {"model": Message}})
def solve(kind: str, body: Annotated[dict[str, Any], Body()]) -> dict[str, Any]:
    """Solve one calibration step: ``flexible``, ``stationary``, ``workpiece`` or
    ``accuracy``. Runs in the thread pool (the solvers are CPU-bound and synchronous)."""
    return solve_contract(kind, body, base_dir=None)
