"""Errors of the calibration engine.

Every failure the engine reports on bad or degenerate input is an :class:`InputError`
naming the offending field of the solver contract (``../shared/CONTRACT.md``), so the
command line can exit 2 and the REST API answer 422 with ``{"error", "field"}``.
"""

from __future__ import annotations


class FieldError(Exception):
    """A failure that names the input at fault (the engine's, and the services' refusals).

    Parameters
    ----------
    message : str
        What is wrong, in words a technician can act on.
    field : str
        Dotted/indexed path of the offending field, e.g. ``"scans[3].T_base_flange"``.
    """

    def __init__(self, message: str, field: str = "") -> None:
        super().__init__(message)
        self.message = message
        self.field = field

    def as_json(self) -> dict[str, str]:
        """The contract's error body ``{"error": ..., "field": ...}``."""
        return {"error": self.message, "field": self.field}


class InputError(FieldError, ValueError):
    """Input the engine cannot solve, with the contract field it concerns."""
