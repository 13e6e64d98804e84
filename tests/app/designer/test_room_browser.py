"""Issue 20 in headless Chromium against ``csplan serve``: one facilitator and two participants, each
in a browser context of their own, through lobby → weigh → reveal → the second round.

Each opens the start page (``/?room=CODE&key=KEY`` for the facilitator, ``/?room=CODE`` for Ann
and Ben) and follows its "designer alone" link (the same address as its frame). Each participant
joins under a name in the Room tab, weighs
pedestrians in the Severity tab and submits. Before the reveal each page's scene holds only that
tab's own path; at the reveal every page (the facilitator's too) holds every participant's path
and the group's. Ben then closes his tab (his submission stays); the next round clears the others'
drawing and Ann submits again. What each page holds is read from viser's scene tree in that page.

An idle viser page redraws its scene about once a second, which in software WebGL at full
resolution takes most of a core: the pages draw their scenes at a fraction of their pixels
(viser's ``fixedDpr``; the panels' text stays sharp), and they wait for conditions, never sleep.
Screenshots of the facilitator's and Ann's reveal go to ``out/`` (to look at, not asserted)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import httpx
import pytest

from tests.app.api.test_server import serve

from .conftest import ROOT
from .test_e2e_browser import ARGS, CHROMIUM, JOIN_TIMEOUT, UI_TIMEOUT_MS, _browser_or_skip

pytestmark = pytest.mark.browser

REVEAL_NODES_JS = """() => Object.keys(window.__viserSceneTree.getState())
  .filter(n => n.startsWith('/reveal/class/') || n === '/reveal/group')"""
PATH_VERTICES_JS = """() => { const s = window.__viserSceneTree.getState();
  return Object.keys(s).filter(n => n.startsWith('/reveal/class/'))
    .reduce((sum, n) => sum + s[n].message.props.vertices.byteLength / 12, 0); }"""
"""How many vertices the class meshes hold: two per point of every path drawn."""
HAS_NODES_JS = """(names) => { const t = window.__viserSceneTree; if (!t) return false;
  const s = t.getState(); return names.every(n => s[n] !== undefined); }"""
NO_REVEAL_JS = "() => !Object.keys(window.__viserSceneTree.getState()).some(n => n.startsWith('/reveal/class/'))"
LABEL_JS = """(a) => { const n = window.__viserSceneTree.getState()[a.n];
  return n !== undefined && n.message.props.text.endsWith('C = ' + a.c); }"""
SUBMIT_OPEN_JS = """() => [...document.querySelectorAll('button')].some(b =>
  b.textContent.includes('Submit my weights') && !b.disabled)"""
WEIGH = "Phase → weigh (people submit)"
REVEAL = "Phase → reveal (everyone sees the results)"
ANN, BEN = ("Ann", "10"), ("Ben", "400")
"""Names and their C for pedestrians: one weighs them low, one high."""


class Tab:
    """One browser context of its own (a participant's or the facilitator's machine) on the
    designer, opened the way the start page links it: the start page ``url`` is loaded (its frame
    kept empty), and its "designer alone" link (the frame's address too) is opened with the scene
    drawn at ``dpr`` of the page's pixels."""

    def __init__(self, browser: Any, url: str, vport: int, dpr: float, ready: str) -> None:
        """``ready``: the label of an element whose presence says the page has come up."""
        self.page = browser.new_context(viewport={"width": 1100, "height": 720}).new_page()
        self.page.set_default_timeout(UI_TIMEOUT_MS)
        designer = f"http://127.0.0.1:{vport}/**"
        self.page.route(designer, lambda route: route.abort())
        self.page.goto(url)
        link = str(self.page.get_attribute("#direct", "href"))
        assert self.page.get_attribute("#designer", "src") == link
        self.websocket = parse_qs(urlsplit(link).query)["websocket"][0]
        """The designer's websocket address the start page built."""
        self.page.unroute(designer)
        self.page.goto(f"{link}&fixedDpr={dpr}")
        self.frame = self.page.main_frame
        # coming up takes software WebGL long on a loaded machine: the ceiling of the e2e test's tabs
        self.frame.get_by_text(ready, exact=True).first.wait_for(timeout=JOIN_TIMEOUT * 1000)

    def text_field(self, label: str) -> Any:
        """viser's text input after its label (the label's ``for`` does not name the input)."""
        return self.frame.locator("label", has_text=label).first.locator("xpath=following::input[1]")

    def button(self, name: str) -> Any:
        return self.frame.get_by_role("button", name=name)

    def press(self, role: str, name: str) -> None:
        """Click the button or tab ``name`` where it is: a page that redraws slowly never holds it
        still for long enough to pass Playwright's "stable" check."""
        self.frame.get_by_role(role, name=name).click(force=True)

    def join(self, name: str) -> None:
        self.text_field("Your name").fill(name)
        self.press("button", "Join the room")
        self.frame.get_by_text(f"You are {name}.").first.wait_for()

    def weigh_and_submit(self, c: str, round_: int) -> None:
        """Weigh pedestrians at ``c`` in the Severity tab, wait until the tab has taken it (its
        scene's label says so), and submit."""
        f = self.frame
        self.press("tab", "Severity")
        field = f.get_by_label("C pedestrian", exact=True)
        field.fill(c)
        field.press("Enter")
        f.wait_for_function(LABEL_JS, arg={"n": "/obs/pedestrian_1/label", "c": c})
        f.wait_for_function(SUBMIT_OPEN_JS)
        self.press("button", "Submit my weights")
        f.get_by_text(f"submitted (round {round_})").first.wait_for()

    def reveal_nodes(self) -> list[str]:
        return sorted(self.frame.evaluate(REVEAL_NODES_JS))

    def shot(self, name: str) -> None:
        """A screenshot into ``out/``, with the reveal's summary in view and the browser's
        software-rendering notice closed."""
        for close in self.frame.locator(".mantine-Notification-closeButton").all():
            close.click(force=True)
        self.frame.get_by_text("what the room's weights decide").evaluate("e => e.scrollIntoView({block: 'start'})")
        self.page.screenshot(path=str(ROOT / "out" / name))


def test_a_workshop_in_three_browsers(tmp_path: Path) -> None:
    sync_playwright = _browser_or_skip()
    (ROOT / "out").mkdir(exist_ok=True)
    with serve(tmp_path, tmp_path / "db.sqlite3", CSPLAN_DESIGNER="true") as (base, _):
        vport = int(re.search(r'csplan-viser-port" content="(\d+)"', httpx.get(f"{base}/", timeout=30).text)[1])
        made = httpx.post(f"{base}/api/rooms", json={"scenario_id": "builtin-scenario1",
                                                      "title": "Bus stop: who should the car spare?"}, timeout=30)
        assert made.status_code == 201, made.text
        room = made.json()
        code = room["code"]
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            # one page comes up at a time: each takes the cores while it does
            fac = Tab(browser, room["facilitator_url"], vport, 0.5, WEIGH)
            ann = Tab(browser, room["join_url"], vport, 0.5, "Join the room")
            ben = Tab(browser, room["join_url"], vport, 0.3, "Join the room")
            assert fac.websocket == f"ws://127.0.0.1:{vport}/room/{code}?key={room['facilitator_key']}"
            assert ann.websocket == ben.websocket == f"ws://127.0.0.1:{vport}/room/{code}"
            _round_one(fac, ann, ben)
            want = _reveal(fac, ann, ben, base, code)
            ben.page.context.close()  # Ben leaves; his submission stays
            _screenshots(fac, ann)
            fac.press("button", "Next round (everyone weighs again)")
            for tab in (fac, ann):
                tab.frame.wait_for_function(NO_REVEAL_JS)
            ann.weigh_and_submit("60", 2)
            browser.close()
        after = httpx.get(f"{base}/api/rooms/{code}", timeout=30).json()
        rounds = httpx.get(f"{base}/api/rooms/{code}/results", params={"round": 1},
                           headers={"X-Facilitator-Key": room["facilitator_key"]}, timeout=30).json()
    assert len(want) == 3  # two classes (pedestrians weighed at 10 and at 400) and the group
    assert (after["phase"], after["round"], after["participants"], after["submitted"]) == ("weigh", 2, 2, 1)
    assert sorted(s["name"] for s in rounds["submissions"]) == ["Ann", "Ben"]


def _round_one(fac: Tab, ann: Tab, ben: Tab) -> None:
    """Both join in the lobby; in phase weigh both submit, and before the reveal each page holds
    its own path and nobody else's."""
    ann.join(ANN[0])
    ben.join(BEN[0])
    fac.frame.wait_for_function("() => document.body.textContent.includes('2 joined')")
    fac.press("button", WEIGH)
    for tab, (_name, c) in ((ann, ANN), (ben, BEN)):
        tab.weigh_and_submit(c, 1)
    for tab in (ann, ben):
        assert tab.reveal_nodes() == []
        assert tab.frame.evaluate("() => window.__viserSceneTree.getState()['/plan/level2'] !== undefined")


def _reveal(fac: Tab, ann: Tab, ben: Tab, base: str, code: str) -> list[str]:
    """The facilitator reveals: every page gets every path (in its class's mesh) and the group's;
    the reveal's node names."""
    fac.press("button", REVEAL)
    results = httpx.get(f"{base}/api/rooms/{code}/results", timeout=30).json()
    want = sorted([f"/reveal/class/{i}" for i in range(len(results["classes"]))] + ["/reveal/group"])
    points = sum(2 * len(s["plan"]["path"]["x"]) for s in results["submissions"])
    for tab in (fac, ann, ben):
        tab.frame.wait_for_function(HAS_NODES_JS, arg=want)
        assert tab.reveal_nodes() == want
        assert tab.frame.evaluate(PATH_VERTICES_JS) == points  # both participants' paths
    return want


def _screenshots(fac: Tab, ann: Tab) -> None:
    """The facilitator's Room tab (who chose what) and Ann's (her own values marked), each
    scrolled to the reveal's summary."""
    fac.frame.get_by_text("Who chose what").wait_for()
    fac.shot("room_facilitator.png")
    ann.press("tab", "Room")
    ann.frame.get_by_text("yours").first.wait_for()
    ann.shot("room_participant_reveal.png")
