"""Building blocks of the schemas: finite numbers only, clean text, poses."""

from __future__ import annotations

from typing import Annotated, Any, TypeVar

from fastapi import Path as PathParam
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StringConstraints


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
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]
Matrix4 = Annotated[
    list[Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]],
    Field(min_length=4, max_length=4),
]


class XyzAbc(Strict):
    """KUKA pose ``[x, y, z, a, b, c]``: mm and degrees, ``R = Rz(a) Ry(b) Rx(c)``."""

    xyzabc: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]


Pose = Matrix4 | XyzAbc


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
