"""The designer's "Import CommonRoad file" needs the facilitator's token wherever the REST import
does: on a server with ``CSPLAN_API_TOKEN`` an upload into a locked tab is refused (and its button
is disabled) until the tab is unlocked.  Over viser's wire, as a participant's browser sends it."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from app.designer.panels.library import IMPORT_LOCKED
from app.designer.text import md_text

from .conftest import WAIT_CEILING_S, wait_for
from .viser_wire import WireParticipant, with_one_participant

pytest.importorskip("commonroad")

TUTORIAL = Path(__file__).resolve().parents[2] / "data" / "commonroad" / "ZAM_Tutorial-1_2_T-1.xml"


def _upload_disabled(p: WireParticipant) -> bool:
    return bool(p.gui[p.upload_button()]["props"].get("disabled"))


def test_an_upload_into_a_locked_tab_is_refused_until_the_token_unlocks_it() -> None:
    data = TUTORIAL.read_bytes()

    async def body(designer: Any, p: WireParticipant, cd: Any) -> None:
        lib = cd.library_panel
        assert not lib.unlocked and _upload_disabled(p)
        before = cd.session.scenario

        await p.upload(data, TUTORIAL.name)  # a client can send it even with the button disabled
        await p.set_value(lib.token._impl.uuid, "sync")
        await asyncio.to_thread(wait_for, lambda: lib.token.value == "sync")  # every part has been handled
        assert cd.client.gui._current_file_upload_states == {}  # not a byte of it is held
        assert cd.session.scenario == before  # the working copy is not the file
        assert lib.import_file(TUTORIAL.name, data) is None  # nor when the panel is called with it
        await p.wait_for(lambda q: any(md_text(IMPORT_LOCKED) in m for m in q.markdown()), WAIT_CEILING_S)
        assert cd.session.scenario == before

        lib.token.value = "s3cret"
        lib._unlock()
        assert lib.unlocked
        await p.wait_for(lambda q: not _upload_disabled(q), WAIT_CEILING_S)  # _unlock enabled the button
        await p.upload(data, TUTORIAL.name)
        await p.wait_for(lambda q: any("ZAM_Tutorial-1_2_T-1" in m and "planning problem" in m
                                       for m in q.markdown()), WAIT_CEILING_S)
        src = cd.session.scenario.source
        assert src is not None and src.file == TUTORIAL.name

    with_one_participant(lambda token, _client: token == "s3cret", body)
