"""ORM models of the station's store (one table per resource of DESIGN.md's Data section).

Importing this module registers every table on :data:`db.base.Base.metadata`, which
Alembic's autogenerate compares against the database.
"""

from __future__ import annotations

from db.base import Base

__all__ = ["Base"]
