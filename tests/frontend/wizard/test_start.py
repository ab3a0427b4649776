"""The start step's key field shows dots, never the key; a new recalibration starts with
empty reasons; a warning goes when what answers it comes: the next action, the target
ticked mounted, the reason given, the end of the action a "Busy" note waited for."""

from __future__ import annotations

from typing import Any

import viser

from frontend.wizard.app import Notifications, Wizard
from frontend.wizard.steps.start import MASK
from tests.frontend.wizard.conftest import Station, connected_wizard, new_wizard


def test_the_key_is_shown_as_dots_and_still_signs_in(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, notes = new_wizard(server, station.url)
    key = station.keys["technician"]
    wizard.start.gui.key_in.value = key  # type: ignore[misc]  (pasted)
    assert wizard.start.gui.key_in.value == MASK * len(key)
    assert wizard.start.key == key
    wizard._action("Connecting", wizard.start.connect)
    assert wizard.state.step == 1, notes
    assert key not in wizard.start.gui.key_in.value


def test_typing_and_backspace_edit_the_kept_key(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, _ = new_wizard(server, station.url)
    gui = wizard.start.gui
    for shown, kept in (
        ("h", "h"),
        (MASK + "v", "hv"),
        (MASK * 2 + "i_", "hvi_"),
        (MASK * 3, "hvi"),  # backspace
        ("", ""),
        ("other", "other"),  # replaced
    ):
        gui.key_in.value = shown  # type: ignore[misc]
        assert (wizard.start.key, gui.key_in.value) == (kept, MASK * len(kept)), shown


def test_a_new_recalibration_asks_its_own_reason(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, _ = connected_wizard(server, station)
    reasons = (wizard.review.gui.reason_in, wizard.robot.gui.reason_in, wizard.drift.gui.reason_in)
    for reason, text in zip(reasons, ("quarterly check", "arm serviced", "drift"), strict=True):
        reason.value = text  # type: ignore[misc]
    wizard._action("Restarting", wizard.start.restart)
    assert [reason.value for reason in reasons] == ["", "", ""]


class _Note:
    def __init__(self, title: str) -> None:
        self.title, self.removed = title, False

    def remove(self) -> None:
        self.removed = True


class _Client:
    """What :class:`Notifications` uses of a viser client: notes with a ``remove``."""

    def __init__(self) -> None:
        self.notes: list[_Note] = []

    def add_notification(self, title: str, body: str, **_kwargs: Any) -> _Note:
        self.notes.append(_Note(title))
        return self.notes[-1]


def _noted_wizard(server: viser.ViserServer, station: Station) -> tuple[Wizard, _Client]:
    client = _Client()
    notes = Notifications(client)
    server.gui.reset()
    server.scene.reset()
    wizard = Wizard(
        server.gui, server.scene, notes, station.url, poll_s=3600.0,
        clear_warnings=notes.clear_warnings,
    )  # fmt: skip
    return wizard, client


def test_the_next_action_takes_down_the_warnings(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, client = _noted_wizard(server, station)
    wizard.start.gui.key_in.value = "hvi_0_wrong"  # type: ignore[misc]
    wizard._action("Connecting", wizard.start.connect)
    (refused,) = client.notes
    assert refused.title == "The station refused" and not refused.removed
    wizard.start.gui.key_in.value = station.keys["technician"]  # type: ignore[misc]
    wizard._action("Connecting", wizard.start.connect)
    assert refused.removed
    assert [(n.title, n.removed) for n in client.notes[1:]] == [("Connected", False)]
    wizard._action("Restarting", wizard.start.restart)
    assert not client.notes[1].removed  # a green note stays until it is closed
    wizard.close()


def test_a_warning_goes_with_what_answers_it(server: viser.ViserServer, station: Station) -> None:
    wizard, client = _noted_wizard(server, station)
    wizard.start.gui.key_in.value = station.keys["technician"]  # type: ignore[misc]
    wizard._action("Connecting", wizard.start.connect)
    assert [n.title for n in client.notes] == ["Connected"]

    # The reason: asked for, then given (the confirmation opens without the warning).
    wizard.review.ask_activation()
    asked = client.notes[-1]
    assert asked.title == "A reason is needed" and not asked.removed
    wizard.review.gui.reason_in.value = "quarterly check"  # type: ignore[misc]
    wizard.review.ask_activation()
    assert asked.removed

    # The target: a capture refused until it is mounted, then ticked mounted.
    wizard._action("Capturing", lambda: wizard.target.capture_target("S01"))
    refused = client.notes[-1]
    assert refused.title == "The station refused" and not refused.removed
    wizard.target.gui.mounted_in.value = True  # type: ignore[misc]
    assert refused.removed

    # A click while an action runs: its "Busy" goes when that action ends, the action's
    # own warning stays.
    def clicked_meanwhile() -> None:
        wizard._action("Scanning", lambda: None)
        assert client.notes[-1].title == "Busy" and not client.notes[-1].removed
        wizard.notify("Scan 3 is bad", "no stripe: retake it", "orange")

    wizard._action("Planning", clicked_meanwhile)
    busy, bad = client.notes[-2:]
    assert (busy.title, busy.removed) == ("Busy", True)
    assert (bad.title, bad.removed) == ("Scan 3 is bad", False)
    assert not client.notes[0].removed  # "Connected" (green) stays until it is closed
    wizard.close()
