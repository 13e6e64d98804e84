"""The designer's client page talks only to the server it came from: a link to the designer's port
with ``?websocket=`` pointing elsewhere connects nowhere, and nothing the other server sends runs."""

from __future__ import annotations

import time
import urllib.request
from typing import Any

import pytest
import viser

from app.designer.client_page import POLICY
from app.designer.seams import FileLibrary

from .conftest import SCENARIOS, FakePlanner, wait_for
from .test_e2e_browser import ARGS, CHROMIUM, _browser_or_skip

HOSTILE_MARKDOWN = '<iframe srcdoc="<script>parent.__xss=parent.location.host</script>"></iframe>'


@pytest.fixture(scope="module")
def designer() -> Any:
    from app.designer.server import DesignerServer

    server = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None)
    port = server.start()
    yield server, port
    server.stop()


def test_the_client_page_carries_the_policy(designer: Any) -> None:
    _, port = designer
    html = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).read().decode()
    assert f'<meta http-equiv="Content-Security-Policy" content="{POLICY}" />' in html
    assert "connect-src 'self'" in POLICY


@pytest.mark.browser
def test_a_link_cannot_point_the_designer_at_another_server(designer: Any) -> None:
    server, port = designer
    hostile = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    hostile.gui.add_markdown(HOSTILE_MARKDOWN)
    sync_playwright = _browser_or_skip()
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            try:
                page = browser.new_page()
                page.goto(f"http://127.0.0.1:{port}/?websocket=ws://127.0.0.1:{hostile.get_port()}")
                deadline = time.monotonic() + 5.0
                # the page's websocket lives in viser's worker, where no violation event reaches the test:
                # it is watched for a while (the page retries), which can only pass, never fail, by timing
                while time.monotonic() < deadline:
                    assert not hostile.get_clients()
                    time.sleep(0.2)
                assert page.evaluate("window.__xss") is None
                page.goto(f"http://127.0.0.1:{port}/")  # its own server it still reaches
                wait_for(lambda: len(server.clients) == 1)
            finally:
                browser.close()
    finally:
        hostile.stop()
