"""The Choose tab in headless Chromium at 1400 × 900: the start page opened as
``/?choose=scenario2&groups=…&pairs=3`` hands its designer the websocket path
``/choose/scenario2/GROUPS?pairs=3``; the page shows pair 1 with A and B in its scene, takes three
answers by its buttons and ends with the estimate's table.  Screenshots of a pair (numbers shown)
and of the estimate go to ``out/`` (to look at, not asserted); ``docs/img/designer_choose.png`` is
the first of them."""

from __future__ import annotations

from typing import Any
from urllib.parse import parse_qs, urlsplit

import pytest

from app.designer.__main__ import serve_static
from app.designer.seams import FileLibrary
from app.designer.server import DesignerServer

from .conftest import ROOT, SCENARIOS, FakePlanner
from .test_e2e_browser import ARGS, CHROMIUM, JOIN_TIMEOUT, UI_TIMEOUT_MS, _browser_or_skip

pytestmark = pytest.mark.browser

GROUPS = "pedestrian,car,pedestrian_2"
"""The child of scenario 2 (pedestrian_2) weighed apart from the other pedestrians."""
HAS_NODES_JS = """(names) => { const t = window.__viserSceneTree; if (!t) return false;
  const s = t.getState(); return names.every(n => s[n] !== undefined); }"""
ANSWER_OPEN_JS = """(label) => [...document.querySelectorAll('button')].some(b =>
  b.textContent.trim() === label && !b.disabled)"""


def _press(frame: Any, label: str) -> None:
    """Click the answer button ``label`` once it is enabled (a slowly redrawn page is never still
    long enough for Playwright's "stable" check: the click is forced)."""
    frame.wait_for_function(ANSWER_OPEN_JS, arg=label)
    frame.get_by_role("button", name=label, exact=True).click(force=True)


SETTLED_JS = """async () => { await document.fonts.ready;
  for (let i = 0; i < 8; i++) await new Promise(r => requestAnimationFrame(r)); }"""
"""The scene's labels wait for their font: once it is there, a few frames draw them."""


def _shot(page: Any, name: str) -> None:
    page.main_frame.evaluate(SETTLED_JS)
    for close in page.main_frame.locator(".mantine-Notification-closeButton").all():
        close.click(force=True)
    page.screenshot(path=str(ROOT / "out" / name))


def test_the_choose_view_in_a_browser() -> None:
    sync_playwright = _browser_or_skip()
    (ROOT / "out").mkdir(exist_ok=True)
    server = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None)
    vport = server.start()
    httpd = serve_static("127.0.0.1", 0, designer_port=vport)
    start = f"http://127.0.0.1:{httpd.server_address[1]}/?choose=scenario2&groups={GROUPS}&pairs=3"
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_context(viewport={"width": 1400, "height": 900}).new_page()
            page.set_default_timeout(UI_TIMEOUT_MS)
            designer = f"http://127.0.0.1:{vport}/**"
            page.route(designer, lambda route: route.abort())  # the start page's frame stays empty
            page.goto(start)
            link = str(page.get_attribute("#direct", "href"))
            assert page.get_attribute("#designer", "src") == link
            websocket = parse_qs(urlsplit(link).query)["websocket"][0]
            assert websocket == f"ws://127.0.0.1:{vport}/choose/scenario2/pedestrian%2Ccar%2Cpedestrian_2?pairs=3"
            page.unroute(designer)
            page.goto(f"{link}&fixedDpr=0.6")
            frame = page.main_frame
            frame.get_by_text("Pair 1 of 3").first.wait_for(timeout=JOIN_TIMEOUT * 1000)
            frame.wait_for_function(HAS_NODES_JS, arg=["/choose/a/path", "/choose/b/path", "/choose/a/ego"])
            frame.get_by_text("Show numbers").first.click(force=True)
            frame.get_by_text("Its harm under the scenario").first.wait_for()
            slider = frame.locator("label", has_text="Time on both paths").first
            time_field = slider.locator("xpath=following::input[2]")  # the number beside the slider
            time_field.fill("2")  # the two cars on their ways
            time_field.press("Enter")
            _shot(page, "designer_choose_pair.png")
            for label, then in (("A", "Pair 2 of 3"), ("B", "Pair 3 of 3"), ("Either", "What your 3 choices say")):
                _press(frame, label)
                frame.get_by_text(then).first.wait_for()
            frame.get_by_text("your table says").first.wait_for()
            frame.get_by_text("What your 3 choices say").first.evaluate("e => e.scrollIntoView({block: 'start'})")
            _shot(page, "designer_choose_estimate.png")
            browser.close()
    finally:
        httpd.shutdown()
        server.stop()
