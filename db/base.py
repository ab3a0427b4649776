"""Declarative base shared by every ORM model, with a naming convention for constraints.

The naming convention gives every index and constraint a stable name, which Alembic's
batch mode needs to alter tables on SQLite.
"""

from __future__ import annotations

from sqlalchemy import MetaData
from sqlalchemy.orm import DeclarativeBase

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    """Base class of the station's ORM models."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
