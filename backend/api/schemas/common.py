"""Building blocks of the schemas: finite numbers only, clean text, poses, times.

The plausible ranges (docs/api.md, "Plausible values"): a coordinate or a pose's number
is a JSON number (not a string, not ``true``) within +/- :data:`MAX_COORDINATE_MM`; a
cycle is a JSON integer; a product's time is an ISO 8601 string between
:data:`~backend.services.times.EARLIEST` and a day after now; a query's bound an ISO 8601
string within the years 1970-2099 (UTC).
"""

from __future__ import annotations

import re
from datetime import datetime
from typing import Annotated, Any, TypeVar

from fastapi import Path as PathParam
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    StringConstraints,
    Tag,
)

from backend.services.times import measured_at_problem, query_bound_problem, utc


class Strict(BaseModel):
    """Input models: unknown fields refused, NaN and infinities refused."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def _printable(text: str) -> str:
    if any(ord(c) < 32 for c in text):
        raise ValueError("control characters are not allowed")
    return text


#: A short name: 1-100 characters, no control characters.
Name = Annotated[str, StringConstraints(min_length=1, max_length=100), AfterValidator(_printable)]


def _text(text: str) -> str:
    _printable(text.replace("\n", " ").replace("\t", " "))
    return text


#: Free text (reasons, notes): no control characters except newline and tab.
Text = Annotated[str, StringConstraints(max_length=2000), AfterValidator(_text)]
#: A JSON number (not a string such as ``"7"``, not ``true``), finite.
FiniteFloat = Annotated[float, Field(strict=True, allow_inf_nan=False)]
#: The largest coordinate (mm) in a reading, a pose or a centre: a cell is some metres.
MAX_COORDINATE_MM = 10_000.0
#: A coordinate (mm), or any number of a pose: finite, within +/- 10,000.
Coordinate = Annotated[
    float,
    Field(strict=True, allow_inf_nan=False, ge=-MAX_COORDINATE_MM, le=MAX_COORDINATE_MM),
]
Vec3 = tuple[Coordinate, Coordinate, Coordinate]
Matrix4 = Annotated[
    list[Annotated[list[Coordinate], Field(min_length=4, max_length=4)]],
    Field(min_length=4, max_length=4),
]
#: A count or a cycle: a JSON integer (``true``, ``7.0`` and ``"7"`` are refused).
Cycle = Annotated[int, Field(strict=True, ge=0, le=2**31 - 1)]


class XyzAbc(Strict):
    """KUKA pose ``[x, y, z, a, b, c]``: mm and degrees, ``R = Rz(a) Ry(b) Rx(c)``."""

    xyzabc: tuple[Coordinate, Coordinate, Coordinate, Coordinate, Coordinate, Coordinate]


def _pose_form(value: Any) -> str:
    return "<xyzabc>" if isinstance(value, dict | XyzAbc) else "<4x4>"


#: A pose: a 4x4 matrix or ``{"xyzabc"}``, told apart by its JSON form, so that a refusal
#: names the one form meant (``T_base_flange[0][3]``), not both. The tags, in ``<>``, are
#: left out of a refusal's field (``backend.api.errors.field_path``).
Pose = Annotated[
    Annotated[Matrix4, Tag("<4x4>")] | Annotated[XyzAbc, Tag("<xyzabc>")],
    Discriminator(_pose_form),
]


_NUMBER = re.compile(r"\s*[+-]?[0-9.eE+-]+\s*")


def _iso_text(value: Any) -> Any:
    """Times come as ISO 8601 text: a number, or a string of one (seconds since 1970?
    milliseconds?), is refused rather than guessed."""
    if isinstance(value, datetime) or (isinstance(value, str) and not _NUMBER.fullmatch(value)):
        return value
    raise ValueError("a time is an ISO 8601 string, e.g. 2026-03-01T08:00:00Z")


def _checked(problem: Any) -> Any:
    def check(moment: datetime) -> datetime:
        found = problem(moment)
        if found is not None:
            raise ValueError(found)
        return moment

    return check


#: When a product was measured: ISO 8601 text, from 2000-01-01 to a day after now (UTC).
MeasuredAt = Annotated[
    datetime, BeforeValidator(_iso_text), AfterValidator(_checked(measured_at_problem))
]
#: A query's time bound: ISO 8601 text within the years 1970-2099 (UTC when naive).
QueryTime = Annotated[
    datetime, BeforeValidator(_iso_text), AfterValidator(_checked(query_bound_problem))
]
#: A stored time in an answer: always with its UTC offset (SQLite gives them back naive).
UtcTime = Annotated[datetime, AfterValidator(utc)]


class Message(BaseModel):
    """An error answer: what is wrong and the field at fault."""

    error: str
    field: str


#: A row id in a path: positive and within the store's 32-bit integers.
RowId = Annotated[int, PathParam(ge=1, le=2**31 - 1)]


#: The errors a read documents: an unknown station or row (404), a refused filter (422).
READ_ERRORS: dict[int | str, dict[str, Any]] = {404: {"model": Message}, 422: {"model": Message}}


Public = TypeVar("Public", bound=BaseModel)


def from_row(model: type[Public], row: object, **computed: Any) -> Public:
    """An answer ``model`` from a stored ``row``: each field from the row's attribute of
    its name, but those given in ``computed``."""
    fields = {name: getattr(row, name) for name in model.model_fields if name not in computed}
    return model.model_validate({**fields, **computed})
