"""Dependencies shared by the routers, as ``Annotated`` aliases.

``SessionDep`` is the request's one unit of work: routes that write call
``session.commit()`` once, at the end, so a failure anywhere leaves nothing written (the
session rolls back when it closes). ``Caller`` dependencies admit only the roles a route
declares: no key is 401, a key of another role is 403. The key is looked up in the
request's own session (FastAPI gives a request one ``SessionDep``), not a second one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request, Security, status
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


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
EngineDep = Annotated[Engine, Depends(get_engine)]
SessionDep = Annotated[Session, Depends(get_session)]

_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, scheme_name="ApiKey")
_bearer = HTTPBearer(auto_error=False, scheme_name="Bearer")


def caller(*roles: str) -> Callable[..., Principal]:
    """A dependency admitting keys of ``roles`` (``X-API-Key`` or ``Authorization: Bearer``)."""

    def dependency(
        request: Request,
        api_key: Annotated[str | None, Security(_api_key_header)],
        bearer: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)],
        session: Annotated[Session | None, Depends(get_session)] = None,
    ) -> Principal:
        key = api_key or (bearer.credentials if bearer is not None else None)
        if not key:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "an API key is required (X-API-Key header)",
                headers={"WWW-Authenticate": "Bearer"},
            )
        if session is not None:
            principal = authenticate(session, key)
        else:  # called directly, outside FastAPI's injection
            factory: sessionmaker[Session] = request.app.state.sessionmaker
            with factory() as own:
                principal = authenticate(own, key)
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

    dependency.__name__ = f"caller_{'_'.join(roles)}"
    return dependency


READERS = ("admin", "technician", "quality")

#: Who may do what: every route names one of these.
AdminCaller = Annotated[Principal, Depends(caller("admin"))]
TechnicianCaller = Annotated[Principal, Depends(caller("admin", "technician"))]
QualityCaller = Annotated[Principal, Depends(caller("admin", "quality"))]
PlcCaller = Annotated[Principal, Depends(caller("plc"))]
ReaderCaller = Annotated[Principal, Depends(caller(*READERS))]
AnyCaller = Annotated[Principal, Depends(caller(*READERS, "plc"))]
