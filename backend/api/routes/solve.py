"""``POST /api/v1/solve/{kind}``: the solver contract over REST (``../shared/CONTRACT.md``).

``kind`` is ``flexible``, ``stationary``, ``workpiece``, ``accuracy`` or ``msa`` (the
last has its own operation, ``POST /solve/msa``, for its body's schema in the OpenAPI
document; it is answered the same way). The body and the answer are the contract's JSON;
files a body would name by path come as ``image_base64``. Bad input answers 422 with
``{"error", "field"}`` (the app's ``InputError`` handler). The route stores nothing and
reads no file, but a solve costs about 0.3 s of CPU: it needs a key of any role, and each
server process runs at most :data:`SOLVES` at once (one per core), with at most
:data:`WAITING` more waiting their turn; past that it answers 503 with ``Retry-After`` at
once.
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
from backend.engine.msa import MIN_PARTS, MIN_REPEATS, MIN_TYPE1_VALUES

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


async def _solve(
    kind: str, body: dict[str, Any], request: Request
) -> dict[str, Any] | JSONResponse:
    """``contract.solve`` in a worker thread under the app's bound (503 past it)."""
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


_NUMBER = {"type": "number"}
#: The contract's ``hvi solve msa`` bodies and answers (``../shared/CONTRACT.md``), for
#: the OpenAPI document; the engine checks the body and names the field it refuses.
MSA_BODY = {
    "oneOf": [
        {
            "title": "Type-1 study",
            "type": "object",
            "required": ["study", "values_mm", "reference_mm", "tolerance_mm"],
            "properties": {
                "study": {"const": "type1"},
                "values_mm": {"type": "array", "items": _NUMBER, "minItems": MIN_TYPE1_VALUES},
                "reference_mm": _NUMBER,
                "tolerance_mm": {**_NUMBER, "exclusiveMinimum": 0, "description": "USL - LSL"},
            },
        },
        {
            "title": "Gauge R&R (one-way ANOVA, no operator factor)",
            "type": "object",
            "required": ["study", "values_mm", "tolerance_mm"],
            "properties": {
                "study": {"const": "grr"},
                "values_mm": {
                    "type": "array",
                    "description": "one row per part, one value per repeat, balanced",
                    "minItems": MIN_PARTS,
                    "items": {"type": "array", "items": _NUMBER, "minItems": MIN_REPEATS},
                },
                "tolerance_mm": {**_NUMBER, "exclusiveMinimum": 0, "description": "USL - LSL"},
            },
        },
    ]
}
MSA_ANSWER = {
    "oneOf": [
        {
            "title": "Type-1 study",
            "type": "object",
            "properties": {
                "study": {"const": "type1"},
                "n": {"type": "integer"},
                **{k: _NUMBER for k in ("mean_mm", "bias_mm", "std_mm", "cg", "cgk")},
                "capable": {"type": "boolean", "description": "cg >= 1.33 and cgk >= 1.33"},
            },
        },
        {
            "title": "Gauge R&R",
            "type": "object",
            "properties": {
                "study": {"const": "grr"},
                "parts": {"type": "integer"},
                "repeats": {"type": "integer"},
                **{
                    k: _NUMBER
                    for k in (
                        "ev_mm",
                        "pv_mm",
                        "grr_mm",
                        "tv_mm",
                        "grr_percent_tolerance",
                        "grr_percent_tv",
                    )
                },
                "ndc": {"type": "integer"},
                "verdict": {"enum": ["acceptable", "conditional", "unacceptable"]},
            },
        },
    ]
}


@router.post(
    "/msa",
    response_model=dict[str, Any],
    responses={
        200: {"content": {"application/json": {"schema": MSA_ANSWER}}},
        422: {"model": Message},
        503: {"model": Message},
    },
    openapi_extra={
        "requestBody": {"required": True, "content": {"application/json": {"schema": MSA_BODY}}}
    },
)
async def solve_msa(
    body: Annotated[dict[str, Any], Body()], request: Request, _caller: AnyCaller
) -> dict[str, Any] | JSONResponse:
    """Measurement system analysis of the gauge (AIAG MSA): a Type-1 study (Cg, Cgk of a
    master part measured n >= 25 times) or a gauge R&R of p >= 2 parts x r >= 2 repeats by
    one-way ANOVA (EV, PV, %GRR, ndc, verdict < 10 / 10-30 / > 30 %), under the same key
    rule and bound as every solve."""
    return await _solve("msa", body, request)


@router.post(
    "/{kind}",
    response_model=dict[str, Any],
    responses={422: {"model": Message}, 503: {"model": Message}},
)
async def solve(
    kind: str, body: Annotated[dict[str, Any], Body()], request: Request, _caller: AnyCaller
) -> dict[str, Any] | JSONResponse:
    """Solve one calibration step: ``flexible``, ``stationary``, ``workpiece``,
    ``accuracy`` or ``msa``, in a worker thread, at most one a core at once."""
    return await _solve(kind, body, request)
