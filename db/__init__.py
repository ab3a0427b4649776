"""The station's store: SQLAlchemy 2 models, sessions and Alembic migrations.

SQLite in WAL mode by default; PostgreSQL by ``DATABASE_URL``.
"""
