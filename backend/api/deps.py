"""Dependencies shared by the routers, as ``Annotated`` aliases.

``SessionDep`` is the request's one unit of work: routes that write call
``session.commit()`` once, at the end, so a failure anywhere leaves nothing written (the
session rolls back when it closes). ``Caller`` dependencies admit only the roles a route
declares: no key is 401, a key of another role is 403. The key is looked up in the
request's own session (FastAPI gives a request one ``SessionDep``), not a second one. The
ingest route, which does all of its store work in one hop to a worker thread, reads the
key with :func:`deferred_caller` and checks it first thing in that hop, with the same
answers.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine, Iterator
from dataclasses import dataclass
from datetime import datetime
from typing import Annotated, Any, TypeVar

from fastapi import Depends, HTTPException, Query, Request, Security, status
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from backend.services.keys import Principal, authenticate
from backend.settings import Settings


def get_settings_dep(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def get_engine(request: Request) -> Engine:
    engine: Engine = request.app.state.engine
    return engine


def get_session(request: Request) -> Iterator[Session]:
    """The request's session; uncommitted work is rolled back when it closes."""
    factory: sessionmaker[Session] = request.app.state.sessionmaker
    with factory() as session:
        yield session


Answer = TypeVar("Answer")


def committed(session: Session, answer: Answer) -> Answer:
    """Commit the request's unit of work and give back ``answer``, built before: a commit
    expires the rows it was read from."""
    session.commit()
    return answer


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
EngineDep = Annotated[Engine, Depends(get_engine)]
SessionDep = Annotated[Session, Depends(get_session)]

_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, scheme_name="ApiKey")
_bearer = HTTPBearer(auto_error=False, scheme_name="Bearer")


def presented_key(api_key: str | None, bearer: HTTPAuthorizationCredentials | None) -> str:
    """The key a request presents (``X-API-Key`` or ``Authorization: Bearer``); 401 if none."""
    key = api_key or (bearer.credentials if bearer is not None else None)
    if not key:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "an API key is required (X-API-Key header)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return key


def authorize(session: Session, key: str, roles: tuple[str, ...]) -> Principal:
    """The principal of ``key`` if its role is one of ``roles``: else 401 (unknown or
    revoked key) or 403 (another role)."""
    principal = authenticate(session, key)
    if principal is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "unknown or revoked API key",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if principal.role not in roles:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            f"role {principal.role!r} may not do this; allowed: {', '.join(roles)}",
        )
    return principal


def caller(*roles: str) -> Callable[..., Principal]:
    """A dependency admitting keys of ``roles`` (``X-API-Key`` or ``Authorization: Bearer``)."""

    def dependency(
        request: Request,
        api_key: Annotated[str | None, Security(_api_key_header)],
        bearer: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)],
        session: Annotated[Session | None, Depends(get_session)] = None,
    ) -> Principal:
        key = presented_key(api_key, bearer)
        if session is not None:
            return authorize(session, key, roles)
        factory: sessionmaker[Session] = request.app.state.sessionmaker  # called directly
        with factory() as own:
            return authorize(own, key, roles)

    dependency.__name__ = f"caller_{'_'.join(roles)}"
    return dependency


@dataclass(frozen=True)
class KeyCheck:
    """A presented key and the roles a route admits, checked later by :meth:`authorize`
    in the session the route opens itself (:func:`deferred_caller`)."""

    key: str
    roles: tuple[str, ...]

    def authorize(self, session: Session) -> Principal:
        return authorize(session, self.key, self.roles)


def deferred_caller(*roles: str) -> Callable[..., Coroutine[Any, Any, KeyCheck]]:
    """:func:`caller` for a route that does all its store work in one hop to a worker
    thread (the ingest): the key is read on the event loop (401 without one, as
    :func:`caller`), looked up by :meth:`KeyCheck.authorize` first thing in that thread,
    with the same 401 and 403. FastAPI documents both alike (the same security schemes).
    """

    async def dependency(
        api_key: Annotated[str | None, Security(_api_key_header)],
        bearer: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)],
    ) -> KeyCheck:
        return KeyCheck(presented_key(api_key, bearer), roles)

    dependency.__name__ = f"caller_{'_'.join(roles)}"
    return dependency


READERS = ("admin", "technician", "quality")

#: Who may do what: every route names one of these.
AdminCaller = Annotated[Principal, Depends(caller("admin"))]
TechnicianCaller = Annotated[Principal, Depends(caller("admin", "technician"))]
QualityCaller = Annotated[Principal, Depends(caller("admin", "quality"))]
#: The PLC's (the ingest): checked in the route's own session (:func:`deferred_caller`).
PlcKey = Annotated[KeyCheck, Depends(deferred_caller("plc"))]
ReaderCaller = Annotated[Principal, Depends(caller(*READERS))]
AnyCaller = Annotated[Principal, Depends(caller(*READERS, "plc"))]
#: The PLC bridge between products and the technician (a drift check).
PlcTechnicianCaller = Annotated[Principal, Depends(caller("admin", "technician", "plc"))]

#: A time range's bounds as query parameters (UTC when naive): ``[start, end)``.
Start = Query(default=None, description="From this time (inclusive, ISO 8601).")
End = Query(default=None, description="Up to this time (exclusive, ISO 8601).")


@dataclass(frozen=True)
class TimeRange:
    """The ``start`` and ``end`` query parameters of a read over ``[start, end)``.

    FastAPI lists a dependency's parameters after the route's own: routes with parameters
    after the range take ``Start`` and ``End`` themselves, which keeps their documented
    order.
    """

    start: datetime | None = Start
    end: datetime | None = End


RangeDep = Annotated[TimeRange, Depends()]
