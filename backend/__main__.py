"""``python -m backend`` is the ``hvi`` command."""

from backend.cli import app

app()
