"""What a hostile browser can send the designer over viser's wire.

Uploads: an upload that declares too much, one whose parts add up to more than it declared, a
second at once, one into a locked tab, and a websocket message larger than any upload part are
refused before they are buffered (at most the body limit is held). GUI updates: only a value an
enabled input could have produced is applied (no ``disabled: false`` from the browser, no dropdown
value outside its options, no 100 kB string)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

import pytest
import websockets

from app.designer.clients import MAX_MESSAGE_BYTES
from app.designer.panels.library import DEFAULT_MAX_UPLOAD_BYTES
from app.designer.seams import FileLibrary
from app.designer.wire_guard import MAX_TEXT, upload_refusal

from .conftest import SCENARIOS, WAIT_CEILING_S, FakePlanner, wait_for
from .viser_wire import WireParticipant, with_one_participant

PART = 512 * 1024  # what viser's web client sends per part


def _run(write_check: Any, body: Callable[[Any, WireParticipant, Any], Any]) -> None:
    """``body(designer, p, imported)``: ``imported`` lists the sizes of the files the tab's panel got."""
    async def with_imports(designer: Any, p: WireParticipant, cd: Any) -> None:
        imported: list[int] = []
        cd.library_panel.import_file = lambda name, data: imported.append(len(data))
        await body(designer, p, imported)

    with_one_participant(write_check, with_imports)


def _states(designer: Any) -> dict[str, Any]:
    cd = next(iter(designer.clients.values()))
    states: dict[str, Any] = cd.client.gui._current_file_upload_states
    return states


def test_uploads_are_bounded_before_they_are_buffered() -> None:
    async def body(designer: Any, p: WireParticipant, imported: list[int]) -> None:
        states = _states(designer)
        await p.start_upload(10 * 2**30, 20_480)  # declares 10 GB
        await p.start_upload(100, 10**9)  # more parts than bytes
        liar = await p.start_upload(1000, 2)
        for i in range(2):
            await p.send_part(liar, i, b"x" * PART)  # parts beyond what it declared
        first = await p.start_upload(PART + 1000, 2)  # an honest one, after them: viser handles them in order
        await p.send_part(first, 0, b"a" * PART)
        await asyncio.to_thread(wait_for, lambda: first in states)
        assert list(states) == [first] and imported == []  # none of the others was taken
        second = await p.start_upload(10, 1)  # a second upload while the first is arriving
        await p.send_part(second, 0, b"b" * 10)
        await p.send_part(first, 1, b"a" * 1000)
        await asyncio.to_thread(wait_for, lambda: PART + 1000 in imported)  # the honest one arrives whole
        assert imported == [PART + 1000] and states == {}  # the second was refused, not imported before it

    _run(None, body)


def test_a_locked_upload_button_takes_no_bytes() -> None:
    async def body(designer: Any, p: WireParticipant, imported: list[int]) -> None:
        lib = next(iter(designer.clients.values())).library_panel
        tid = await p.start_upload(1000, 1)
        await p.send_part(tid, 0, b"x" * 1000)
        await p.set_value(lib.token._impl.uuid, "sync")
        await asyncio.to_thread(wait_for, lambda: lib.token.value == "sync")  # handled in order: so were the parts
        assert _states(designer) == {} and imported == []

    _run(lambda token, client: token == "s3cret", body)


def test_a_websocket_message_larger_than_an_upload_part_closes_the_connection() -> None:
    async def body(designer: Any, p: WireParticipant, imported: list[int]) -> None:
        tid = await p.start_upload(4 * MAX_MESSAGE_BYTES, 1)
        await p.send_part(tid, 0, b"x" * (MAX_MESSAGE_BYTES + 1))
        with pytest.raises(websockets.ConnectionClosed):
            await asyncio.wait_for(p._ws.wait_closed(), WAIT_CEILING_S)
            await p._ws.send(b"")
        assert p._ws.close_code == 1009  # message too big
        assert imported == []

    _run(None, body)


@pytest.mark.parametrize(("size", "parts", "disabled", "busy", "says"), [
    (DEFAULT_MAX_UPLOAD_BYTES + 1, 3, False, 0, "at most"),
    (-1, 0, False, 0, "at most"),
    (10, 11, False, 0, "parts"),
    (10, 1, True, 0, "locked"),
    (10, 1, False, 1, "another upload"),
    (0, 0, False, 0, None),
    (DEFAULT_MAX_UPLOAD_BYTES, 2, False, 0, None),
])
def test_upload_refusals_name_the_reason(size: int, parts: int, disabled: bool, busy: int, says: str | None) -> None:
    from types import SimpleNamespace

    from viser import _messages

    msg = _messages.FileTransferStartUpload("b", "t", "f.xml", "text/xml", parts, size)
    button = SimpleNamespace(_impl=SimpleNamespace(props=SimpleNamespace(disabled=disabled)))
    refusal = upload_refusal(msg, DEFAULT_MAX_UPLOAD_BYTES, button, busy)
    assert (refusal is None) if says is None else (refusal is not None and says in refusal)


def test_only_a_value_an_enabled_input_could_send_is_applied() -> None:
    async def body(designer: Any, p: WireParticipant, imported: list[int]) -> None:
        cd = next(iter(designer.clients.values()))
        ed, lib = cd.editor, cd.library_panel
        uuid_of = {id(h): h._impl.uuid for h in (ed.kind, lib.token, lib.save_over, lib.cr_upload)}

        async def update(handle: Any, **updates: Any) -> None:  # any property, as a hostile client sends it
            await p.send({"type": "GuiUpdateMessage", "uuid": uuid_of[id(handle)], "updates": updates})

        await update(lib.cr_upload, disabled=False)  # unlock the import from the browser
        await update(lib.save_over, disabled=False)
        await update(ed.kind, value="x" * 100_000)  # not one of the kinds
        await update(lib.token, value="y" * (MAX_TEXT + 1))
        await update(lib.token, value="typed")  # what a browser sends
        await asyncio.to_thread(wait_for, lambda: lib.token.value == "typed")  # in order: the rest has arrived
        assert lib.cr_upload.disabled and lib.save_over.disabled and ed.kind.value in ed.kind.options

    _run(lambda token, client: token == "s3cret", body)


def test_tabs_past_the_limits_get_a_note_instead_of_a_session() -> None:
    from app.designer.server import DesignerServer

    designer = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None,
                              max_tabs=3, max_tabs_per_address=2, unlimited_addresses=())
    port = designer.start()
    try:
        async def run() -> None:
            tabs = [WireParticipant(f"ws://127.0.0.1:{port}") for _ in range(3)]
            for t in tabs[:2]:
                await t.connect()
            await asyncio.to_thread(wait_for, lambda: len(designer.clients) == 2)
            await tabs[2].connect()  # the machine's third
            await tabs[2].wait_for(lambda q: any("No designer session" in m for m in q.markdown()), WAIT_CEILING_S)
            assert any("limit per machine" in m for m in tabs[2].markdown())
            await asyncio.to_thread(wait_for, lambda: len(designer.clients) == 2)
            await tabs[0].close()  # a tab closes: the machine may open another
            await asyncio.to_thread(wait_for, lambda: len(designer.clients) == 1)
            again = WireParticipant(f"ws://127.0.0.1:{port}")
            await again.connect()
            await asyncio.to_thread(wait_for, lambda: len(designer.clients) == 2)
            for t in (*tabs[1:], again):
                await t.close()
            await asyncio.to_thread(wait_for, lambda: not designer.clients and not designer._addresses)

        asyncio.run(run())
        loopback = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None,
                                  max_tabs=3, max_tabs_per_address=1)
        assert loopback.unlimited_addresses == {"127.0.0.1", "::1"}  # the laptop's own tabs count only in total
    finally:
        designer.stop()
