"""The start page frames the designer from its own port only: ``?viser_port=`` cannot point it at
another host, nor frame another service of the host (headless Chromium reads what the page built)."""

from __future__ import annotations

import urllib.request

import pytest

from app.designer.__main__ import serve_static

from .test_e2e_browser import ARGS, CHROMIUM, _browser_or_skip

OWN_PORT = 18431


@pytest.fixture(scope="module")
def page_url():
    httpd = serve_static("127.0.0.1", 0, designer_port=OWN_PORT)
    yield f"http://127.0.0.1:{httpd.server_address[1]}/"
    httpd.shutdown()


def test_the_page_is_served_with_the_designers_port(page_url: str) -> None:
    html = urllib.request.urlopen(page_url, timeout=10).read().decode()
    assert f'<meta name="csplan-viser-port" content="{OWN_PORT}">' in html


HOSTILE = ["1@localhost:18420", "18420", "18431@evil.example", "javascript:alert(1)", "%2F%2Fevil.example",
           "018431", ""]


@pytest.mark.browser
def test_viser_port_names_only_the_designers_own_port(page_url: str) -> None:
    sync_playwright = _browser_or_skip()
    want = f"http://127.0.0.1:{OWN_PORT}/?websocket=ws%3A%2F%2F127.0.0.1%3A{OWN_PORT}"
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page()
            page.route("**/*", lambda route: route.abort() if f":{OWN_PORT}" in route.request.url
                       else route.continue_())
            for asked in [*HOSTILE, str(OWN_PORT)]:
                page.goto(f"{page_url}?viser_port={asked}")
                built = page.get_attribute("#designer", "src"), page.get_attribute("#direct", "href")
                assert built == (want, want), asked
        finally:
            browser.close()
