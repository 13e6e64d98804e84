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
from tests.app.api.test_server import serve
from tests.app.designer.conftest import wait_for
from tests.app.designer.viser_wire import WireParticipant, with_one_participant

PART_BYTES = 1_000_000
PARTS_SENT = 3


def _buffered_upload_bytes(designer: Any) -> int:
    """Bytes of uploads the designer's viser server holds for transfers not yet complete (viser
    keeps them per GUI: the server's and each client's)."""
    guis = [designer.server.gui, *(c.gui for c in designer.server.get_clients().values())]
    return sum(len(part) for gui in guis for state in gui._current_file_upload_states.values()
               for part in state["parts"].values())


def test_an_upload_into_a_locked_tab_holds_no_more_than_the_body_limit() -> None:
    held: list[int] = []

    async def body(designer: Any, p: WireParticipant, cd: Any) -> None:
        lib = cd.library_panel
        assert not lib.unlocked
        # a declared size and part count far past any limit, as a hostile client sends them
        tid = await p.start_upload(10**12, 10**6, "big.xml")
        for i in range(PARTS_SENT):
            await p.send_part(tid, i, b"x" * PART_BYTES)
        await p.set_value(lib.token._impl.uuid, "sync")
        await asyncio.to_thread(wait_for, lambda: lib.token.value == "sync")  # every part has been handled
        held.append(_buffered_upload_bytes(designer))

    with_one_participant(lambda token, _client: token == "s3cret", body)
    assert held[0] <= DEFAULT_MAX_UPLOAD_BYTES, (
        f"the server holds {held[0]} bytes of an upload into a locked tab; at most {DEFAULT_MAX_UPLOAD_BYTES}")


@pytest.mark.slow
def test_x_forwarded_for_does_not_change_the_address_the_guess_limit_counts(tmp_path: Path) -> None:
    with serve(tmp_path, tmp_path / "db.sqlite3", CSPLAN_API_TOKEN="t0ken") as (base, _):
        statuses = [httpx.delete(f"{base}/api/scenarios/no-such-id", timeout=30,
                                 headers={"Authorization": "Bearer wrong", "X-Forwarded-For": f"10.0.0.{i}"}
                                 ).status_code for i in range(8)]
    assert statuses[:6] == [403] * 6
    assert statuses[6:] == [429, 429], f"wrong tokens from one peer, each with another X-Forwarded-For: {statuses}"
