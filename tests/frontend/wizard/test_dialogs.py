"""The one confirmation dialog: Confirm closes it and acts, Cancel closes it only."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest

from frontend.wizard.dialogs import confirm


class _Button:
    def __init__(self, label: str) -> None:
        self.label = label
        self.clicked: Callable[[Any], None] | None = None

    def on_click(self, fn: Callable[[Any], None]) -> None:
        self.clicked = fn


class _Modal:
    closed = False

    def close(self) -> None:
        self.closed = True


class _Gui:
    """The part of viser's GuiApi a dialog uses, recording what was added."""

    def __init__(self) -> None:
        self.modal = _Modal()
        self.titles: list[str] = []
        self.texts: list[str] = []
        self.buttons: dict[str, _Button] = {}

    @contextmanager
    def add_modal(self, title: str) -> Iterator[_Modal]:
        self.titles.append(title)
        yield self.modal

    def add_markdown(self, text: str) -> None:
        self.texts.append(text)

    def add_button(self, label: str, **_: Any) -> _Button:
        self.buttons[label] = _Button(label)
        return self.buttons[label]


@pytest.mark.parametrize(("press", "acted"), [("Confirm activation", True), ("Cancel", False)])
def test_confirm_acts_only_when_confirmed(press: str, acted: bool) -> None:
    gui, calls = _Gui(), []
    confirm(gui, "Activate?", "2 sensors", lambda: calls.append(1), "Confirm activation")  # type: ignore[arg-type]
    assert gui.titles == ["Activate?"] and gui.texts == ["2 sensors"]
    assert sorted(gui.buttons) == ["Cancel", "Confirm activation"]
    assert not gui.modal.closed and not calls
    clicked = gui.buttons[press].clicked
    assert clicked is not None
    clicked(None)
    assert gui.modal.closed and calls == ([1] if acted else [])
