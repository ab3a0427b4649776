"""``hvi solve KIND FILE.json``: the solver contract on the command line.

KIND is ``flexible``, ``stationary``, ``workpiece``, ``accuracy`` or ``msa``
(``../shared/CONTRACT.md``; ``msa`` is the gauge's Type-1 study or gauge R&R,
``backend.engine.msa``). The answer is JSON on stdout, exit 0. Bad input prints the
contract's error ``{"error": ..., "field": ...}`` on stdout and exits 2, never with a
traceback; paths inside FILE are relative to FILE's folder.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer

from backend.engine.errors import InputError

KINDS = ("flexible", "stationary", "workpiece", "accuracy", "msa")


def _non_finite_path(value: Any, path: str = "") -> str | None:
    """Path of the first NaN or infinity in a parsed JSON document (Python's parser
    accepts them; the contract does not)."""
    if isinstance(value, float):
        return None if math.isfinite(value) else path
    if isinstance(value, dict):
        items = ((f"{path}.{k}" if path else str(k), v) for k, v in value.items())
    elif isinstance(value, list):
        items = ((f"{path}[{i}]", v) for i, v in enumerate(value))
    else:
        return None
    for where, item in items:
        found = _non_finite_path(item, where)
        if found is not None:
            return found
    return None


def _read_body(file: Path) -> Any:
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {str(file)!r}: {exc}", "file") from exc
    try:
        body = json.loads(text)
    except ValueError as exc:
        raise InputError(f"not valid JSON: {exc}", "file") from exc
    where = _non_finite_path(body)
    if where is not None:
        raise InputError("NaN and infinities are not numbers here", where)
    return body


def solve(
    kind: Annotated[str, typer.Argument(help=f"One of: {', '.join(KINDS)}.")],
    file: Annotated[Path, typer.Argument(help="The JSON body of the command.")],
) -> None:
    """Solve one calibration step from FILE.json and print the answer as JSON."""
    from backend.engine.contract import solve as solve_contract

    try:
        answer = solve_contract(kind, _read_body(file), file.resolve().parent)
    except InputError as exc:
        typer.echo(json.dumps(exc.as_json()))
        raise typer.Exit(2) from exc
    except Exception as exc:  # a bug, not bad input: still no traceback for the caller
        typer.echo(
            json.dumps({"error": f"internal error: {type(exc).__name__}: {exc}", "field": ""})
        )
        raise typer.Exit(1) from exc
    typer.echo(json.dumps(answer, allow_nan=False))


def register(app: typer.Typer) -> None:
    """Add ``hvi solve`` to ``app``."""
    app.command()(solve)
