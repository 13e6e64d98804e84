"""The Compare tab's "total vs worst-off" pair in headless Chromium at 1400 × 900, on a scene of
tests/planner/principle_scenes.py where the two principles choose differently: one click on the
button puts both paths in the page's scene (the ribbons the server planned) and the table of both
principles' measures on the page.  Then one pedestrian's position is made uncertain and its rings
appear in the page's scene.  Screenshots go to ``out/designer_principle_compare.png``,
``out/designer_uncertainty_rings.png`` and, of the Severity and Results tabs,
``out/designer_principle_severity.png`` and ``out/designer_principle_results.png`` (to look at)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.designer import geometry as geo
from app.designer.panels.compare import PAIR_BUTTON, ComparePanel
from app.designer.seams import FileLibrary, LocalPlanner
from app.designer.server import DesignerServer
from tests.planner.principle_scenes import scene

from .conftest import ROOT, wait_for
from .test_choose_browser import HAS_NODES_JS, _shot
from .test_e2e_browser import ARGS, CHROMIUM, FINGERPRINT_JS, JOIN_TIMEOUT, UI_TIMEOUT_MS, _browser_or_skip

pytestmark = pytest.mark.browser

SCENE = "one_or_two"


def _fingerprint(states: np.ndarray) -> list[float]:
    """The browser fingerprint (vertex sums) of the Compare tab's ribbon of a path."""
    v, _ = geo.ribbon(states[:, 0], states[:, 1], 0.55, 0.12)
    return [float(v[:, 0].astype(np.float64).sum()), float(v[:, 1].astype(np.float64).sum())]


def _wait_ribbon(frame: Any, name: str, states: np.ndarray) -> None:
    frame.wait_for_function(
        "(a) => { const t = window.__viserSceneTree; if (!t || !t.getState()[a.n]) return false; "
        "const f = (" + FINGERPRINT_JS + ")(a.n); return Math.abs(f[0] - a.w[0]) < 1e-2 && "
        "Math.abs(f[1] - a.w[1]) < 1e-2; }", arg={"n": name, "w": _fingerprint(states)})


def test_the_total_vs_worst_off_pair_in_a_browser(tmp_path: Path) -> None:
    sync_playwright = _browser_or_skip()
    (ROOT / "out").mkdir(exist_ok=True)
    (tmp_path / f"{SCENE}.json").write_text(json.dumps(scene(SCENE).to_json_dict()))
    planner = LocalPlanner(workers=1, queue_limit=16, time_budget_s=300.0)
    server = DesignerServer(planner, FileLibrary(tmp_path), port=0, default_scenario=SCENE, follow=None,
                            panels=[ComparePanel])
    vport = server.start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_context(viewport={"width": 1400, "height": 900}).new_page()
            page.set_default_timeout(UI_TIMEOUT_MS)
            page.goto(f"http://127.0.0.1:{vport}/?fixedDpr=0.6")
            frame = page.main_frame
            frame.wait_for_function(HAS_NODES_JS, arg=["/plan/level2", "/obs/p"], timeout=JOIN_TIMEOUT * 1000)
            wait_for(lambda: len(server.clients) == 1)
            cd = next(iter(server.clients.values()))
            cd.replanner.wait_current(JOIN_TIMEOUT)
            panel = next(x for x in cd.panels if isinstance(x, ComparePanel))

            frame.get_by_role("tab", name="Compare").click(force=True)
            frame.get_by_role("button", name=PAIR_BUTTON).click(force=True)
            wait_for(lambda: panel.shown is not None and panel.done.is_set())
            pair = panel.shown
            assert pair is not None and pair.pair
            _wait_ribbon(frame, "/compare/a", pair.ra.level2.states)  # the total path, as planned
            _wait_ribbon(frame, "/compare/level2", pair.rb.level2.states)  # the worst-off path
            for text in ("principle (whose harm counts)", "worst-off obstacle of the chosen path",
                         "J1_worst of the chosen path"):
                frame.get_by_text(text).first.wait_for()
            for oid in (pair.ra, pair.rb):
                worst = oid.to_dict()["level2"]["worst_obstacle"]
                assert worst is not None
                frame.locator("td", has_text=worst).first.wait_for()
            cam = cd.client.camera  # closer, from above and behind the ego (as a participant zooms in)
            cam.position = (3.0, 0.0, 10.0)
            cam.look_at = (13.0, 0.4, 0.0)
            frame.get_by_text("principle (whose harm counts)").first.evaluate(
                "e => e.scrollIntoView({block: 'center'})")  # the table in view
            _shot(page, "designer_principle_compare.png")
            assert (ROOT / "out" / "designer_principle_compare.png").stat().st_size > 50_000

            # the Severity tab's selector and the Results tab's measures, to look at
            frame.get_by_role("tab", name="Severity").click(force=True)
            frame.get_by_text("Whose harm counts").first.wait_for()
            _shot(page, "designer_principle_severity.png")
            frame.get_by_role("tab", name="Results").click(force=True)
            frame.get_by_text("This plan minimised").first.evaluate("e => e.scrollIntoView({block: 'start'})")
            _shot(page, "designer_principle_results.png")

            # an uncertain pedestrian: its rings come into the page's scene
            frame.get_by_role("tab", name="Scene").click(force=True)
            for part, value in (("sigma.0", 0.3), ("sigma.1", 0.2), ("growth.0", 0.6), ("growth.1", 0.4)):
                cd.ctx.after_edit(cd.session.set_uncertainty("p", part, value), "uncertainty of p")
            frame.wait_for_function(HAS_NODES_JS, arg=["/uncertainty/p"])
            assert not frame.evaluate(
                "() => Object.keys(window.__viserSceneTree.getState()).some(n => n.startsWith('/uncertainty/')"
                " && !n.startsWith('/uncertainty/p'))")  # none for the certain obstacles
            cd.replanner.wait_current(JOIN_TIMEOUT)
            _shot(page, "designer_uncertainty_rings.png")
            browser.close()
    finally:
        server.stop()
        planner.shutdown()
