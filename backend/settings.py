"""Station settings, read once from the environment (pydantic-settings).

``DATABASE_URL`` selects the store: SQLite under ``data/`` by default, PostgreSQL for a
plant (``postgresql+psycopg://user@host:5432/db``). Other settings use the ``HVI_`` prefix.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

REPO_ROOT = Path(__file__).resolve().parent.parent


class Settings(BaseSettings):
    """Everything the station reads from its environment."""

    model_config = SettingsConfigDict(env_prefix="HVI_", extra="ignore")

    database_url: str = Field(
        default=f"sqlite:///{REPO_ROOT / 'data' / 'hvi.db'}",
        validation_alias="DATABASE_URL",
        description="SQLAlchemy URL of the store.",
    )
    api_host: str = "127.0.0.1"
    api_port: int = Field(default=8000, ge=1, le=65535)
    wizard_port: int = Field(default=8080, ge=1, le=65535)
    line_every: float = Field(
        default=5.0,
        ge=0.0,
        description="Seconds between the simulated line's products under ``hvi run`` (a real"
        " line makes one a minute; the demo shows the dashboard filling faster).",
    )
    drift_every: int = Field(
        default=50,
        ge=0,
        description="Products between the simulated line's drift checks under ``hvi run``"
        " (0: none; a check is 10 sphere scans, about 16 s of robot time).",
    )
    max_body_bytes: int = Field(
        default=32 * 1024 * 1024, gt=0, description="Requests larger than this get 413."
    )
    cell_address: str = Field(
        default="",
        description="Unix socket of the process holding the cell, which ``hvi serve`` with"
        " several workers starts and sets (``backend.services.cell_host``); empty: each API"
        " process holds its own cell.",
    )
    cell_authkey: SecretStr = Field(
        default=SecretStr(""), description="The cell process's authkey (set with the address)."
    )

    @field_validator("database_url")
    @classmethod
    def _known_dialect(cls, url: str) -> str:
        if url.startswith("postgresql://"):
            # The project's driver is psycopg 3; a bare postgresql:// would ask for psycopg2.
            url = "postgresql+psycopg://" + url.removeprefix("postgresql://")
        if not url.startswith(("sqlite:///", "postgresql+psycopg://")):
            raise ValueError("DATABASE_URL must be sqlite:///PATH or postgresql+psycopg://...")
        return url


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings (read once)."""
    return Settings()
