"""``hvi keys``: create an API key (printed once), list the stored keys, revoke one.

``hvi keys revoke KEY --why TEXT [--by WHO]`` sets the key's ``revoked_at`` (refused from
the next request on) and appends who, why and when to the keys' audit file
(``backend.services.keys.audit_path``: beside an SQLite store), which ``hvi keys list
--audit`` prints.
"""

from __future__ import annotations

import getpass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from backend.services.keys import ROLES

if TYPE_CHECKING:
    from sqlalchemy.engine import Engine

AuditFile = Annotated[
    Path | None,
    typer.Option(help="The audit file (default: beside an SQLite store, else data/)."),
]
keys_app = typer.Typer(name="keys", help="API keys per role (stored hashed).", no_args_is_help=True)


def _migrated_engine(url: str) -> Engine:
    """An engine on the store at ``url``, or exit 2 saying the store is not migrated (a
    store that does not exist yet, or one of an older revision), instead of a traceback."""
    from db.migrate import current_revision, head_revision
    from db.session import make_engine

    engine = make_engine(url)
    found, head = current_revision(engine), head_revision()
    if found != head:
        engine.dispose()
        state = "is not migrated" if found is None else f"is at revision {found}"
        typer.echo(f"error: the store {state}, not {head}: run `hvi migrate` first", err=True)
        raise typer.Exit(2)
    return engine


@keys_app.command("create")
def create(
    role: Annotated[str, typer.Option(help=f"One of: {', '.join(ROLES)}.")],
    name: Annotated[str, typer.Option(help="Who or what holds the key (shown in audits).")] = "",
) -> None:
    """Create a key for ROLE in the store of ``DATABASE_URL`` and print it."""
    from backend.services.errors import ServiceError
    from backend.services.keys import create_key
    from backend.settings import get_settings
    from db.session import make_sessionmaker, transaction

    engine = _migrated_engine(get_settings().database_url)
    try:
        with transaction(make_sessionmaker(engine)) as session:
            row, key = create_key(session, role, name)
            typer.echo(f"{row.role} key {row.name}: ", err=True, nl=False)
    except ServiceError as exc:
        typer.echo(f"error: {exc.message}", err=True)
        raise typer.Exit(2) from exc
    finally:
        engine.dispose()
    typer.echo(key)


@keys_app.command("list")
def list_(
    revoked: Annotated[bool, typer.Option("--revoked", help="Also the revoked keys.")] = False,
    audit: Annotated[bool, typer.Option("--audit", help="Print the revocations' audit.")] = False,
    audit_file: AuditFile = None,
) -> None:
    """The stored keys: id, prefix (the key's ``hvi_<prefix>_``), role, name, created,
    revoked. The keys themselves are not stored and cannot be shown."""
    from backend.services.keys import audit_path, list_keys, read_audit
    from backend.settings import get_settings
    from db.session import make_sessionmaker

    url = get_settings().database_url
    engine = _migrated_engine(url)
    try:
        with make_sessionmaker(engine)() as session:
            keys = list_keys(session, include_revoked=revoked)
    finally:
        engine.dispose()
    typer.echo(f"{'id':>4}  {'prefix':8}  {'role':10}  {'name':24}  {'created':25}  revoked")
    for k in keys:
        revoked_at = k.revoked_at.isoformat(timespec="seconds") if k.revoked_at else "-"
        created = k.created_at.isoformat(timespec="seconds")
        typer.echo(f"{k.id:>4}  {k.prefix:8}  {k.role:10}  {k.name:24}  {created:25}  {revoked_at}")
    if audit:
        for record in read_audit(audit_file or audit_path(url)):
            typer.echo(
                f"{record['at']}  {record['action']} key {record['key_id']} "
                f"({record['role']} {record['name']}) by {record['who']}: {record['why']}"
            )


@keys_app.command("revoke")
def revoke(
    key: Annotated[str, typer.Argument(help="The key's id or prefix (hvi keys list), or the key.")],
    why: Annotated[str, typer.Option(help="Why it is revoked (kept in the audit).")],
    by: Annotated[str, typer.Option(help="Who revokes it (default: the login name).")] = "",
    audit_file: AuditFile = None,
) -> None:
    """Revoke a key: refused from the next request on; who, why and when are audited."""
    from backend.services.errors import ServiceError
    from backend.services.keys import append_audit, audit_path, revoke_key
    from backend.settings import get_settings
    from db.session import make_sessionmaker, transaction

    url = get_settings().database_url
    engine = _migrated_engine(url)
    try:
        with transaction(make_sessionmaker(engine)) as session:
            info, record = revoke_key(session, key, by or getpass.getuser(), why)
        append_audit(audit_file or audit_path(url), record)
    except ServiceError as exc:
        typer.echo(f"error: {exc.message}", err=True)
        raise typer.Exit(2) from exc
    finally:
        engine.dispose()
    typer.echo(f"revoked key {info.id} ({info.role} {info.name}) at {record['at']}")


def register(app: typer.Typer) -> None:
    """Add the ``keys`` group to ``app``."""
    app.add_typer(keys_app)
