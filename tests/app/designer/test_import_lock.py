"""The designer's "Import CommonRoad file" needs the facilitator's token wherever the REST import
does: on a server with ``CSPLAN_API_TOKEN`` an upload into a locked tab is refused (and its button
is disabled) until the tab is unlocked.  Over viser's wire, as a participant's browser sends it."""

from __future__ import annotations

import asyncio
import uuid
from pathlib import Path

import pytest

from app.designer.panels.library import IMPORT_LOCKED
from app.designer.seams import FileLibrary
from app.designer.text import md_text

from .conftest import SCENARIOS, WAIT_CEILING_S, FakePlanner, wait_for
from .viser_wire import WireParticipant

pytest.importorskip("commonroad")

TUTORIAL = Path(__file__).resolve().parents[2] / "data" / "commonroad" / "ZAM_Tutorial-1_2_T-1.xml"


async def _upload(p: WireParticipant, data: bytes, filename: str) -> None:
    """What the web client's upload button sends: FileTransferStartUpload, then the parts."""
    button = next(u for u, e in p.gui.items() if e.get("type") == "GuiUploadButtonMessage")
    tid = str(uuid.uuid4())
    chunk = 64 * 1024
    parts = [data[i:i + chunk] for i in range(0, len(data), chunk)]
    await p.send({"type": "FileTransferStartUpload", "source_component_uuid": button, "transfer_uuid": tid,
                  "filename": filename, "mime_type": "text/xml", "part_count": len(parts), "size_bytes": len(data)})
    for i, part in enumerate(parts):
        await p.send({"type": "FileTransferPart", "source_component_uuid": button, "transfer_uuid": tid,
                      "part_index": i, "content": part})


def _upload_disabled(p: WireParticipant) -> bool:
    button = next(e for e in p.gui.values() if e.get("type") == "GuiUploadButtonMessage")
    return bool(button["props"].get("disabled"))


def test_an_upload_into_a_locked_tab_is_refused_until_the_token_unlocks_it() -> None:
    from app.designer.server import DesignerServer

    designer = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None,
                              write_check=lambda token, _client: token == "s3cret")
    port = designer.start()
    data = TUTORIAL.read_bytes()
    try:
        async def run() -> None:
            p = WireParticipant(f"ws://127.0.0.1:{port}")
            await p.connect()
            await p.wait_for(lambda q: any(e.get("type") == "GuiUploadButtonMessage" for e in q.gui.values()),
                             WAIT_CEILING_S)
            wait_for(lambda: len(designer.clients) == 1)
            cd = next(iter(designer.clients.values()))
            lib = cd.library_panel
            assert not lib.unlocked and _upload_disabled(p)
            before = cd.session.scenario

            await _upload(p, data, TUTORIAL.name)  # a client can send it even with the button disabled
            await asyncio.sleep(0.3)
            assert cd.client.gui._current_file_upload_states == {}  # not a byte of it is held
            assert cd.session.scenario == before  # the working copy is not the file
            assert lib.import_file(TUTORIAL.name, data) is None  # nor when the panel is called with it
            await p.wait_for(lambda q: any(md_text(IMPORT_LOCKED) in m for m in q.markdown()), WAIT_CEILING_S)
            assert cd.session.scenario == before

            lib.token.value = "s3cret"
            lib._unlock()
            lib._apply_lock()  # (what _unlock does once unlocked)
            assert lib.unlocked
            await p.wait_for(lambda q: not _upload_disabled(q), WAIT_CEILING_S)
            await _upload(p, data, TUTORIAL.name)
            await p.wait_for(lambda q: any("ZAM_Tutorial-1_2_T-1" in m and "planning problem" in m
                                           for m in q.markdown()), WAIT_CEILING_S)
            src = cd.session.scenario.source
            assert src is not None and src.file == TUTORIAL.name
            await p.close()

        asyncio.run(run())
    finally:
        designer.stop()

