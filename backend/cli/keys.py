"""``hvi keys create --role ROLE``: make an API key and print it (it is shown only once)."""

from __future__ import annotations

from typing import Annotated

import typer

from backend.services.keys import ROLES

keys_app = typer.Typer(name="keys", help="API keys per role (stored hashed).", no_args_is_help=True)


@keys_app.command("create")
def create(
    role: Annotated[str, typer.Option(help=f"One of: {', '.join(ROLES)}.")],
    name: Annotated[str, typer.Option(help="Who or what holds the key (shown in audits).")] = "",
) -> None:
    """Create a key for ROLE in the store of ``DATABASE_URL`` and print it."""
    from backend.services.errors import ServiceError
    from backend.services.keys import create_key
    from backend.settings import get_settings
    from db.session import make_engine, make_sessionmaker, transaction

    engine = make_engine(get_settings().database_url)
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


def register(app: typer.Typer) -> None:
    """Add the ``keys`` group to ``app``."""
    app.add_typer(keys_app)
