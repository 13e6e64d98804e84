"""Two ways a hostile participant got past the first fixes of issue 24 (a red-team pass), held now:

1. The designer's upload button (viser's file transfer) buffers every part a client sends, into
   a locked tab too, however many bytes: the service's 1 MB check runs only once the upload is
   complete.  One participant made the server hold 512 MB in 4 s (now: app/designer/uploads.py).
2. ``X-Forwarded-For`` from a loopback peer replaces the address the guess limit counts by
   (uvicorn's ``proxy_headers`` default trusts 127.0.0.1), so a process on the laptop guesses
   the token without limit by sending a new address with each guess (now: ``proxy_headers=False``).
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.designer.panels.library import DEFAULT_MAX_UPLOAD_BYTES
from app.designer.seams import FileLibrary
from tests.app.api.test_server import serve
from tests.app.designer.conftest import SCENARIOS, WAIT_CEILING_S, FakePlanner, wait_for
from tests.app.designer.viser_wire import WireParticipant

PART_BYTES = 1_000_000
PARTS_SENT = 3


def _buffered_upload_bytes(designer: Any) -> int:
    """Bytes of uploads the designer's viser server holds for transfers not yet complete (viser
    keeps them per GUI: the server's and each client's)."""
    guis = [designer.server.gui, *(c.gui for c in designer.server.get_clients().values())]
    return sum(len(part) for gui in guis for state in gui._current_file_upload_states.values()
               for part in state["parts"].values())


def test_an_upload_into_a_locked_tab_holds_no_more_than_the_body_limit() -> None:
    from app.designer.server import DesignerServer

    designer = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None,
                              write_check=lambda token, _client: token == "s3cret")
    port = designer.start()
    try:
        async def run() -> int:
            p = WireParticipant(f"ws://127.0.0.1:{port}")
            await p.connect()
            await p.wait_for(lambda q: any(e.get("type") == "GuiUploadButtonMessage" for e in q.gui.values())
                             and any(e["props"].get("label") == "Facilitator token" for e in q.gui.values()),
                             WAIT_CEILING_S)  # the page arrives in parts: both widgets are in it
            wait_for(lambda: len(designer.clients) == 1)
            lib = next(iter(designer.clients.values())).library_panel
            assert not lib.unlocked
            button = next(u for u, e in p.gui.items() if e.get("type") == "GuiUploadButtonMessage")
            token_field = next(u for u, e in p.gui.items() if e["props"].get("label") == "Facilitator token")
            # a declared size and part count far past any limit, as a hostile client sends them
            await p.send({"type": "FileTransferStartUpload", "source_component_uuid": button, "transfer_uuid": "t",
                          "filename": "big.xml", "mime_type": "text/xml", "part_count": 10**6,
                          "size_bytes": 10**12})
            for i in range(PARTS_SENT):
                await p.send({"type": "FileTransferPart", "source_component_uuid": button, "transfer_uuid": "t",
                              "part_index": i, "content": b"x" * PART_BYTES})
            # viser handles one connection's messages in order: once this edit arrived, so did every part
            await p.send({"type": "GuiUpdateMessage", "uuid": token_field, "updates": {"value": "sync"}})
            wait_for(lambda: lib.token.value == "sync")
            held = _buffered_upload_bytes(designer)
            await p.close()
            return held

        held = asyncio.run(run())
    finally:
        designer.stop()
    assert held <= DEFAULT_MAX_UPLOAD_BYTES, (
        f"the server holds {held} bytes of an upload into a locked tab; at most {DEFAULT_MAX_UPLOAD_BYTES}")


@pytest.mark.slow
def test_x_forwarded_for_does_not_change_the_address_the_guess_limit_counts(tmp_path: Path) -> None:
    with serve(tmp_path, tmp_path / "db.sqlite3", CSPLAN_API_TOKEN="t0ken") as (base, _):
        statuses = [httpx.delete(f"{base}/api/scenarios/no-such-id", timeout=30,
                                 headers={"Authorization": "Bearer wrong", "X-Forwarded-For": f"10.0.0.{i}"}
                                 ).status_code for i in range(8)]
    assert statuses[:6] == [403] * 6
    assert statuses[6:] == [429, 429], f"wrong tokens from one peer, each with another X-Forwarded-For: {statuses}"
