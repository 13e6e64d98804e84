"""Issue 24, finding 1, in headless Chromium against ``csplan serve``: a scenario saved over the
REST API with script in its name and description is loaded in the designer's Library tab and
planned; nothing of it runs or becomes an element, and the name is on the page as text."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.app.api.test_server import serve

from .conftest import ROOT, SCENARIOS
from .test_e2e_browser import ARGS, CHROMIUM, UI_TIMEOUT_MS, _browser_or_skip, _designer_frame

pytestmark = pytest.mark.browser

HOSTILE_NAME = ('Xs <iframe srcdoc="<script>parent.document.title=&quot;XSS-&quot;+parent.location.host;'
                'parent.__xss=1</script>"></iframe>')
"""The name of the issue's reproduction, character for character."""
HOSTILE_DESCRIPTION = ('<img src=x onerror="window.__xss=2"> [x](javascript:window.__xss=3) '
                       '![i](x) <script>window.__xss=4</script>')
HOSTILE_OBSTACLE_ID = '<img src=x onerror="window.__xss=5">'

INJECTED_JS = """() => ({
  xss: window.__xss === undefined ? null : window.__xss,
  title: document.title,
  elements: document.querySelectorAll('iframe, [onerror], [srcdoc], img[src="x"]').length,
})"""
"""What the injection would change in a window (the designer's frame, whose parent the
name's iframe writes to, or the start page around it)."""
PLAN_NUMBER = re.compile(r"plan #(\d+)")
DONE_JS = """(before) => {
  const text = document.body.textContent;
  const m = [...text.matchAll(/plan #(\\d+)/g)].map(x => Number(x[1]));
  return m.length > 0 && Math.max(...m) > before && /Status: (OPTIMAL|ACCEPTABLE|BEST EFFORT)/.test(text);
}"""
"""The Results tab (shown) says that a plan newer than ``before`` is done."""


def _save_hostile(base: str) -> str:
    body = json.loads((SCENARIOS / "scenario1.json").read_text())
    bad_id = json.loads(json.dumps(body))
    bad_id["obstacles"][0]["id"] = HOSTILE_OBSTACLE_ID
    refused = httpx.post(f"{base}/api/scenarios", json=bad_id, timeout=30)
    assert refused.status_code == 422 and "obstacles.0.id" in refused.text  # ids are [A-Za-z0-9_.-] only
    body["name"], body["description"] = HOSTILE_NAME, HOSTILE_DESCRIPTION
    r = httpx.post(f"{base}/api/scenarios", json=body, timeout=30)
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def _plan_number(frame: Any) -> int:
    return max((int(n) for n in PLAN_NUMBER.findall(frame.evaluate("() => document.body.textContent"))), default=0)


def test_a_scenario_named_with_script_loads_and_plans_as_text(tmp_path: Path) -> None:
    sync_playwright = _browser_or_skip()
    with serve(tmp_path, tmp_path / "db.sqlite3", CSPLAN_DESIGNER="true") as (base, _):
        _save_hostile(base)
        vport = int(re.search(r'csplan-viser-port" content="(\d+)"', httpx.get(f"{base}/", timeout=30).text)[1])
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(f"{base}/")
            frame = _designer_frame(page, vport)
            frame.get_by_role("tab", name="Results").click(timeout=UI_TIMEOUT_MS)
            frame.wait_for_function(DONE_JS, arg=0, timeout=UI_TIMEOUT_MS)  # the built-in's first plan
            before = (frame.evaluate(INJECTED_JS), page.evaluate(INJECTED_JS))
            first_plan = _plan_number(frame)

            frame.get_by_role("tab", name="Library").click()
            frame.get_by_label("Scenario", exact=True).click()
            frame.get_by_role("option", name=f"{HOSTILE_NAME[:40]}", exact=False).first.click()
            frame.get_by_role("button", name="Load (replaces the working copy; undoable)").click()
            frame.get_by_text("(revision 1)", exact=False).wait_for(timeout=UI_TIMEOUT_MS)
            frame.get_by_role("tab", name="Results").click()
            frame.wait_for_function(DONE_JS, arg=first_plan, timeout=UI_TIMEOUT_MS)  # its plan is shown
            frame.get_by_role("tab", name="Library").click()
            frame.get_by_text("revision 1 in the library").wait_for(timeout=UI_TIMEOUT_MS)

            after = (frame.evaluate(INJECTED_JS), page.evaluate(INJECTED_JS))
            shown = frame.evaluate("(n) => [...document.querySelectorAll('strong')].some(e => e.textContent === n)",
                                   HOSTILE_NAME)
            (ROOT / "out").mkdir(exist_ok=True)
            page.screenshot(path=str(ROOT / "out" / "designer_hostile_name.png"))  # to look at, not asserted
            browser.close()
    assert after == before, f"something of the name ran or became an element: {before} -> {after}"
    (designer, start_page) = after
    assert designer["xss"] is None and designer["elements"] == 0 and "XSS" not in designer["title"]
    assert start_page["xss"] is None and start_page["elements"] == 1  # the start page's own designer iframe
    assert shown, "the Library tab must show the loaded scenario's name, character for character"
