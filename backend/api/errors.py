"""How failures become answers: 422 naming the field, 413, 409/404, and 503 for the store.

- FastAPI's validation errors and the engine's ``InputError`` answer 422 with
  ``{"error", "field"}`` (the contract's error body), the field as a dotted/indexed path
  of the body (``readings[3].p_sensor_mm[1]``); all problems are kept under ``"errors"``.
- :class:`BodyGuard` refuses bodies over ``Settings.max_body_bytes`` (413) before the app
  reads them, and JSON bodies carrying ``NaN`` or ``Infinity`` (422, field named), which
  Python's JSON parser would otherwise accept.
- A locked, unreachable or failing database answers 503 with ``Retry-After``: the caller
  may retry; it never sees a 500 for the store's sake.
- Every other refusal (401, 403, an unknown route's 404, 405) has the same body, the field
  naming what is at fault (``X-API-Key``, ``path``); a body FastAPI cannot parse (JSON
  nested deeper than its parser goes) is 422 ``body``, not FastAPI's 400 ``{"detail"}``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, DBAPIError, DisconnectionError, IntegrityError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from backend.engine.errors import InputError
from backend.services.errors import ServiceError

RETRY_AFTER_S = "2"


def field_path(location: Sequence[int | str]) -> str:
    """``("body", "readings", 3, "point")`` -> ``"readings[3].point"``; a union's tag
    (``"<4x4>"``, ``backend.api.schemas.common.Pose``) is left out."""
    parts = [p for p in location if not (isinstance(p, str) and p.startswith("<"))]
    if parts and parts[0] in {"body", "query", "path", "header", "cookie"}:
        parts = parts[1:]
    path = ""
    for part in parts:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path


async def _validation_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [
        {"error": str(e.get("msg", "")), "field": field_path(e.get("loc", ()))}
        for e in exc.errors()
    ]
    first = errors[0] if errors else {"error": "invalid request", "field": ""}
    return JSONResponse({**first, "errors": errors}, status_code=422)


async def _input_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, InputError)
    return JSONResponse(exc.as_json(), status_code=422)


async def _service_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ServiceError)
    return JSONResponse(exc.as_json(), status_code=exc.status_code)


async def _store_unavailable(_request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse(
        {"error": f"the store is unavailable, retry later ({type(exc).__name__})", "field": ""},
        status_code=503,
        headers={"Retry-After": RETRY_AFTER_S},
    )


#: FastAPI's 400 for a body its JSON parser gave up on (RecursionError, nested ~1,000 deep).
_UNPARSED_BODY = "There was an error parsing the body"
#: What a refusal of FastAPI's or Starlette's is about, by status.
_HTTP_FIELDS = {401: "X-API-Key", 403: "X-API-Key", 404: "path", 405: "method"}


async def _http_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, HTTPException)
    if exc.status_code == 400 and exc.detail == _UNPARSED_BODY:
        body = {"error": "the body is not JSON this station reads (nested too deeply?)"}
        return JSONResponse({**body, "field": "body"}, status_code=422)
    return JSONResponse(
        {"error": str(exc.detail), "field": _HTTP_FIELDS.get(exc.status_code, "")},
        status_code=exc.status_code,
        headers=exc.headers,
    )


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers above on ``app``."""
    app.add_exception_handler(HTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(InputError, _input_error)
    app.add_exception_handler(ServiceError, _service_error)
    app.add_exception_handler(IntegrityError, _integrity_error)
    app.add_exception_handler(DataError, _data_error)
    # Any other driver error (locked, unreachable, connection lost, pool exhausted).
    for store_error in (DBAPIError, DisconnectionError, PoolTimeoutError):
        app.add_exception_handler(store_error, _store_unavailable)


async def _integrity_error(_request: Request, _exc: Exception) -> JSONResponse:
    # A concurrent request stored the same thing first: the caller should re-read.
    return JSONResponse(
        {"error": "conflicts with data stored meanwhile", "field": ""}, status_code=409
    )


async def _data_error(_request: Request, _exc: Exception) -> JSONResponse:
    return JSONResponse(
        {"error": "a value the store cannot hold (too large or not text)", "field": ""},
        status_code=422,
    )


def non_finite_path(value: Any, path: str = "") -> str | None:
    """Path of the first NaN or infinite number in a parsed JSON document, else ``None``."""
    if isinstance(value, float):
        return None if math.isfinite(value) else path
    if isinstance(value, dict):
        for key, item in value.items():
            found = non_finite_path(item, f"{path}.{key}" if path else str(key))
            if found is not None:
                return found
    elif isinstance(value, list):
        for i, item in enumerate(value):
            found = non_finite_path(item, f"{path}[{i}]")
            if found is not None:
                return found
    return None


class BodyGuard:
    """ASGI middleware: 413 over ``max_bytes``; 422 for JSON with NaN or infinities."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in {"GET", "HEAD", "OPTIONS"}:
            await self.app(scope, receive, send)
            return
        headers = dict(scope["headers"])
        length = headers.get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            await self._refuse(send, 413, self._too_large())
            return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._refuse(send, 413, self._too_large())
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        content_type = headers.get(b"content-type", b"").split(b";")[0].strip()
        # Only a body spelling NaN or Infinity somewhere can hold one: skip the parse else.
        suspicious = b"NaN" in body or b"Infinity" in body
        if content_type == b"application/json" and suspicious:
            try:
                document = json.loads(body)
            except (ValueError, RecursionError):
                document = None  # FastAPI answers malformed JSON itself (422)
            where = non_finite_path(document)
            if where is not None:
                await self._refuse(
                    send, 422, {"error": "NaN and infinities are not numbers here", "field": where}
                )
                return

        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if replayed:
                return await receive()
            replayed = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)

    def _too_large(self) -> dict[str, str]:
        return {"error": f"request body over {self.max_bytes} bytes", "field": "body"}

    @staticmethod
    async def _refuse(send: Send, status: int, body: dict[str, str]) -> None:
        payload = json.dumps(body).encode()
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(payload)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": payload})


#: The answers every operation may give besides its own, as the OpenAPI document lists
#: them: (status, when it applies, description).
_ANSWERS = (
    (401, "key", "No API key, or an unknown or revoked one."),
    (403, "key", "A key of a role the operation does not admit."),
    (413, "body", "The body is over the station's limit (HVI_MAX_BODY_BYTES)."),
    (422, "input", "Bad input: `field` names it."),
    (503, "any", "The store (or, on /cell, the cell's process) is unavailable: retry "
     "after `Retry-After` seconds."),
)  # fmt: skip
_MESSAGE_REF = {"$ref": "#/components/schemas/Message"}


def document_error_answers(document: dict[str, Any]) -> dict[str, Any]:
    """An OpenAPI ``document`` whose operations list the refusals they may answer, each
    with the ``{"error", "field"}`` body (``Message``): 401 and 403 where a key is needed,
    413 where a body is read, 422 where there is input, 503 everywhere (unless an operation
    lists them itself)."""
    for item in document.get("paths", {}).values():
        for operation in item.values():
            responses = operation.setdefault("responses", {})
            for status, where, description in _ANSWERS:
                applies = {
                    "key": bool(operation.get("security")),
                    "body": "requestBody" in operation,
                    "input": "requestBody" in operation or bool(operation.get("parameters")),
                    "any": True,
                }[where]
                if applies and str(status) not in responses:
                    responses[str(status)] = {
                        "description": description,
                        "content": {"application/json": {"schema": _MESSAGE_REF}},
                    }
    return document
