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
    field_validator,
    model_validator,
)

from backend.engine.errors import InputError
from backend.engine.frames import POSE_FORMS as FRAME_POSE_FORMS
from backend.engine.frames import rotation_from_wxyz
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


#: The pose forms beside a 4x4 matrix (``backend.engine.frames.POSE_FORMS``).
POSE_FORMS = tuple(FRAME_POSE_FORMS)


class _PoseForm(Strict):
    """One of the robot makers' pose forms: a mapping with exactly one key."""

    @model_validator(mode="before")
    @classmethod
    def _one_form(cls, value: Any) -> Any:
        if isinstance(value, dict):
            forms = [key for key in value if key in POSE_FORMS]
            if len(forms) > 1:
                raise ValueError(f"a pose is given in one form, not {' and '.join(forms)} at once")
        return value


class XyzAbc(_PoseForm):
    """KUKA pose ``[x, y, z, a, b, c]``: mm and degrees, ``R = Rz(a) Ry(b) Rx(c)``."""

    xyzabc: tuple[Coordinate, Coordinate, Coordinate, Coordinate, Coordinate, Coordinate]


class XyzWpr(_PoseForm):
    """FANUC pose ``[x, y, z, w, p, r]``: mm and degrees, ``R = Rz(r) Ry(p) Rx(w)``."""

    xyzwpr: tuple[Coordinate, Coordinate, Coordinate, Coordinate, Coordinate, Coordinate]


class XyzQ(_PoseForm):
    """ABB pose ``[x, y, z, q1, q2, q3, q4]``: mm and a unit quaternion, scalar first
    (``q1 = w``); within ``frames.QUATERNION_NORM_TOLERANCE`` of unit length, else refused."""

    xyzq: tuple[Coordinate, Coordinate, Coordinate, Coordinate, Coordinate, Coordinate, Coordinate]

    @field_validator("xyzq")
    @classmethod
    def _unit_quaternion(cls, xyzq: tuple[float, ...]) -> tuple[float, ...]:
        try:
            rotation_from_wxyz(xyzq[3:])
        except InputError as exc:
            raise ValueError(exc.message) from exc
        return xyzq


def _pose_form(value: Any) -> str:
    """The union's tag: a mapping's first pose-form key (``{}`` and unknown keys: KUKA's,
    whose refusal names them), a list the 4x4."""
    if isinstance(value, BaseModel):
        value = value.model_dump()
    if isinstance(value, dict):
        return f"<{next((key for key in value if key in POSE_FORMS), 'xyzabc')}>"
    return "<4x4>"


#: A pose: a 4x4 matrix, ``{"xyzabc"}`` (KUKA), ``{"xyzwpr"}`` (FANUC) or ``{"xyzq"}``
#: (ABB), told apart by its JSON form (the key of a mapping), so that a refusal names the
#: one form meant (``T_base_flange[0][3]``, ``T_base_flange.xyzq``), not all. Two forms at
#: once are refused naming the pose. The tags, in ``<>``, are left out of a refusal's
#: field (``backend.api.errors.field_path``).
Pose = Annotated[
    Annotated[Matrix4, Tag("<4x4>")]
    | Annotated[XyzAbc, Tag("<xyzabc>")]
    | Annotated[XyzWpr, Tag("<xyzwpr>")]
    | Annotated[XyzQ, Tag("<xyzq>")],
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
