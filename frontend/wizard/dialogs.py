"""The wizard's one confirmation dialog (activations ask before they act)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser


def confirm(
    gui: viser.GuiApi, title: str, body: str, on_confirm: Callable[[], None], label: str
) -> None:
    """A modal saying ``body``: **label** closes it and calls ``on_confirm``, *Cancel*
    closes it."""
    with gui.add_modal(title) as modal:
        gui.add_markdown(body)
        yes = gui.add_button(label, color="green")
        cancel = gui.add_button("Cancel")

    def on_yes(_: Any) -> None:
        modal.close()
        on_confirm()

    yes.on_click(on_yes)
    cancel.on_click(lambda _: modal.close())
