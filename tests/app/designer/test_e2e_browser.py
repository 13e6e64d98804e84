"""End to end in headless Chromium: the page, the scene, a drag, a severity edit, two isolated browsers.

The drag is driven with the client's own transform-control messages (drag start, pose updates,
drag end) sent from inside the viser client, exactly as its gizmo sends them; the severity edit
types into the panel's number field.  The drag-end to new-path-on-screen latency is measured in
the browser and written to ``out/designer_latency.json`` (a benchmark figure, not an assertion).
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.designer import geometry as geo
from app.designer.__main__ import serve_static
from app.designer.seams import FileLibrary, LocalPlanner
from app.designer.server import DesignerServer

from .conftest import ROOT, SCENARIOS

pytestmark = pytest.mark.browser

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--no-sandbox", "--headless=new", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist", "--disable-background-networking", "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding", "--disable-backgrounding-occluded-windows", "--no-first-run",
]
PLAN_TIMEOUT = 180.0
# waits for the page to show what the server sent: generous, because software WebGL on a loaded
# 2-core machine (CI runs this beside the rest of the suite) can take many seconds per frame
UI_TIMEOUT_MS = 90_000
JOIN_TIMEOUT = 600.0


def _browser_or_skip() -> Any:
    missing = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as err:
        missing = f"playwright not installed: {err}"
    if missing is None and not Path(CHROMIUM).exists():
        missing = f"{CHROMIUM} not found (apt-get install chromium)"
    if missing:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true and the browser test cannot run: {missing}")
        pytest.skip(missing)
    return sync_playwright


@pytest.fixture(scope="module")
def designer():
    planner = LocalPlanner(workers=1, queue_limit=16, time_budget_s=20.0)
    server = DesignerServer(planner, FileLibrary(SCENARIOS), port=0, drag_replan_interval_s=0.5)
    vport = server.start()
    httpd = serve_static("127.0.0.1", 0, designer_port=vport)
    page_port = httpd.server_address[1]
    yield server, f"http://127.0.0.1:{page_port}/?viser_port={vport}", vport
    httpd.shutdown()
    server.stop()
    planner.shutdown()


FINGERPRINT_JS = """(name) => {
  const n = window.__viserSceneTree.getState()[name];
  if (!n) return null;
  const v = n.message.props.vertices;
  const f = new Float32Array(v.buffer.slice(v.byteOffset, v.byteOffset + v.byteLength));
  let sx = 0, sy = 0;
  for (let i = 0; i < f.length; i += 3) { sx += f[i]; sy += f[i + 1]; }
  return [sx, sy, f.length / 3];  // sums of all ribbon vertices: any change of the path shows
}"""

WATCH_JS = """(name) => {
  const fp = (""" + FINGERPRINT_JS + """);
  const w = {t0: performance.now(), changes: [], last: JSON.stringify(fp(name))};
  window.__csplanWatch = w;
  w.timer = setInterval(() => {
    const now = JSON.stringify(fp(name));
    if (now !== w.last) { w.last = now; w.changes.push([performance.now() - w.t0, JSON.parse(now)]); }
  }, 5);
}"""


def _designer_frame(page: Any, vport: int) -> Any:
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        for f in page.frames:
            if f":{vport}" in f.url:
                return f
        time.sleep(0.1)
    raise AssertionError("the page has no designer iframe")


def _open_designer(browser: Any, url: str, vport: int, size: tuple[int, int], server: Any) -> tuple[Any, Any, Any]:
    """A fresh browser context (its own participant) on the designer page, once its plan is drawn.

    Returns (page, frame, the server's ClientDesigner of that tab)."""
    known = set(server.clients)
    ctx = browser.new_context(viewport={"width": size[0], "height": size[1]})
    page = ctx.new_page()
    page.goto(url)
    frame = _designer_frame(page, vport)
    client = _wait_participant(frame, server, known)
    return page, frame, client


def _wait_participant(frame: Any, server: Any, known: set[int]) -> Any:
    """Wait until a new participant has its own scene and first plan: on the server (its session
    exists and has sent its scene and first plan) and in its browser (the level-2 path of *that*
    plan is in the page's scene tree).

    The browser side gets the long ceiling: software WebGL on a loaded 2-core machine may take a
    minute to bring up a tab.  Whether the page's status line says "Connecting" is not the test:
    with a panel label viser shows the label whatever the socket's state, and the text appears
    only between a dropped socket and its retry."""
    deadline = time.monotonic() + JOIN_TIMEOUT
    client = None
    while time.monotonic() < deadline:
        new = [c for cid, c in list(server.clients.items()) if cid not in known]
        if new and "first_plan_sent" in new[0].timeline:
            client = new[0]
            break
        time.sleep(0.05)
    assert client is not None, "the server never sent the new tab its first plan"
    cid = client.client.client_id
    want = _expected_end(client)
    frame.wait_for_function(
        "(a) => { const t = window.__viserSceneTree; if (!t || !t.getState()[a.n]) return false; "
        "const f = (" + FINGERPRINT_JS + ")(a.n); return Math.abs(f[0] - a.w[0]) < 1e-2 && "
        "Math.abs(f[1] - a.w[1]) < 1e-2; }", arg={"n": "/plan/level2", "w": want},
        timeout=max(1.0, deadline - time.monotonic()) * 1000,
    )
    client.timeline.setdefault("browser_plan_drawn", time.perf_counter())
    assert server.clients.get(cid) is client, "the tab reconnected: a new session replaced its own"
    return client


def _converged(state: Any) -> bool:
    """The full plan is shown (not a follow step of the drag)."""
    return state.result is not None and state.result.info.get("phase", "converged") == "converged"


def _expected_end(client: Any) -> list[float]:
    """The browser fingerprint (vertex sums) of the level-2 ribbon the server drew for its current plan."""
    st = client.replanner.state
    l2 = st.result.level2.states
    v, _ = geo.ribbon(l2[:, 0], l2[:, 1], 0.7, 0.11)
    return [float(v[:, 0].astype(np.float64).sum()), float(v[:, 1].astype(np.float64).sum())]


def _send_drag(frame: Any, name: str, path: list[tuple[float, float, float]], yaw: float) -> None:
    q = list(geo.yaw_wxyz(yaw))
    frame.evaluate(
        "(a) => window.__viserMutable.sendMessage({type: 'TransformControlsDragStartMessage', name: a.name, "
        "owner: a.owner})", {"name": name, "owner": a_owner(frame, name)},
    )
    for p in path:
        frame.evaluate(
            "(a) => window.__viserMutable.sendMessage({type: 'TransformControlsUpdateMessage', name: a.name, "
            "wxyz: a.wxyz, position: a.position, owner: a.owner})",
            {"name": name, "wxyz": q, "position": list(p), "owner": a_owner(frame, name)},
        )
        time.sleep(0.06)


def a_owner(frame: Any, name: str) -> str:
    return frame.evaluate("(n) => window.__viserSceneTree.getState()[n].message.owner || ''", name)


def _end_drag_and_time(frame: Any, server_client: Any, name: str) -> float | None:
    """Send drag end, wait for the plan of the moved scenario, return ms until it was on screen
    (None when the new path happens to end where the old one did: nothing to see change)."""
    gen0 = server_client.replanner.generation
    frame.evaluate(WATCH_JS, "/plan/level2")
    start_fp = frame.evaluate(FINGERPRINT_JS, "/plan/level2")
    frame.evaluate(
        "(a) => window.__viserMutable.sendMessage({type: 'TransformControlsDragEndMessage', name: a.name, "
        "owner: a.owner})", {"name": name, "owner": a_owner(frame, name)},
    )
    deadline = time.monotonic() + PLAN_TIMEOUT
    while time.monotonic() < deadline:
        rp = server_client.replanner
        st = rp.state
        if rp.generation > gen0 and st.current and st.status != "busy" and _converged(st):
            break
        time.sleep(0.02)
    else:
        raise AssertionError("no plan for the moved obstacle")
    want = _expected_end(server_client)
    if np.allclose(start_fp[:2], want, atol=1e-4):
        return None
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        w = frame.evaluate("() => window.__csplanWatch.changes")
        for t, fp in w:
            if np.allclose(fp[:2], want, atol=1e-2):
                frame.evaluate("() => clearInterval(window.__csplanWatch.timer)")
                return float(t)
        time.sleep(0.05)
    raise AssertionError(f"the browser never drew the new path ending at {want}")


def test_designer_in_browser(designer: Any, tmp_path: Path) -> None:
    sync_playwright = _browser_or_skip()
    server, url, vport = designer
    out_dir = ROOT / "out"
    out_dir.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page_a, frame_a, client_a = _open_designer(browser, url, vport, (1200, 760), server)
        assert len(server.clients) == 1
        client_a.replanner.wait_current(PLAN_TIMEOUT)
        frame_a.wait_for_function(
            "(n) => window.__viserSceneTree.getState()[n] !== undefined", arg="/obs/static_car_3", timeout=UI_TIMEOUT_MS
        )
        before = frame_a.evaluate(FINGERPRINT_JS, "/plan/level2")
        gen_before = client_a.replanner.generation

        # ------------------------------------------------------------ drag static_car_3 out of the ego lane
        name = "/obs/static_car_3"
        x0, y0 = client_a.session.scenario.obstacle("static_car_3").position
        latencies: list[float | None] = []
        steps = [(x0, y0 - 0.6 * k, 0.0) for k in range(1, 7)]  # to y0 - 3.6 m: the oncoming lane
        _send_drag(frame_a, name, steps, np.pi)
        latencies.append(_end_drag_and_time(frame_a, client_a, name))
        moved = client_a.session.scenario.obstacle("static_car_3").position
        assert moved == pytest.approx((x0, y0 - 3.6), abs=1e-6)
        assert client_a.replanner.generation > gen_before  # the plan was recomputed ...
        after = frame_a.evaluate(FINGERPRINT_JS, "/plan/level2")
        assert not np.allclose(after[:2], before[:2], atol=1e-2), (before, after)  # ... and the drawn path moved

        # more drags, for a median latency figure
        for dy in (3.6, -3.6, 3.6, -3.6):  # back into the ego lane and out again: each changes the path
            y = client_a.session.scenario.obstacle("static_car_3").position[1]
            _send_drag(frame_a, name, [(x0, y + dy * k / 4, 0.0) for k in range(1, 5)], np.pi)
            latencies.append(_end_drag_and_time(frame_a, client_a, name))
        assert client_a.session.can_undo

        # ------------------------------------------------------------ severity edit in the panel
        before_sev = frame_a.evaluate(FINGERPRINT_JS, "/plan/level2")
        gen = client_a.replanner.generation
        frame_a.get_by_role("tab", name="Severity").click()
        field = frame_a.get_by_label("C car", exact=True)
        field.fill("0")
        field.press("Enter")
        deadline = time.monotonic() + PLAN_TIMEOUT
        while time.monotonic() < deadline:
            st = client_a.replanner.state
            if client_a.replanner.generation > gen and st.current:
                break
            time.sleep(0.05)
        assert client_a.session.scenario.severity_table["car"] == 0.0
        want = _expected_end(client_a)
        frame_a.wait_for_function(
            "(a) => { const f = (" + FINGERPRINT_JS + ")(a.n); return Math.abs(f[0] - a.w[0]) < 1e-2 && "
            "Math.abs(f[1] - a.w[1]) < 1e-2; }", arg={"n": "/plan/level2", "w": want}, timeout=UI_TIMEOUT_MS,
        )
        after_sev = frame_a.evaluate(FINGERPRINT_JS, "/plan/level2")
        assert not np.allclose(after_sev[:2], before_sev[:2], atol=1e-2), (before_sev, after_sev)
        label = frame_a.evaluate("() => window.__viserSceneTree.getState()['/obs/static_car_1/label']"
                                 ".message.props.text")
        assert "C = 0" in label

        # ------------------------------------------------------------ play animates the obstacles over time
        frame_a.get_by_role("tab", name="Scene").click()
        pose_js = "() => window.__viserMutable.nodePoseData['/obs/moving_car_1'].position"
        y_start = frame_a.evaluate(pose_js)[1]
        frame_a.get_by_role("button", name="Play / pause").click()
        frame_a.wait_for_function(f"() => ({pose_js})()[1] < {y_start - 3.0}", timeout=UI_TIMEOUT_MS)  # drives south
        frame_a.get_by_role("button", name="Play / pause").click()
        deadline = time.monotonic() + 10
        while client_a.playing and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not client_a.playing
        time.sleep(1.0)
        t_paused = client_a.t
        car = client_a.session.scenario.obstacle("moving_car_1")
        want_y = car.position[1] - car.speed * t_paused  # heading -pi/2: southbound
        frame_a.wait_for_function(f"() => Math.abs(({pose_js})()[1] - {want_y}) < 1e-3", timeout=UI_TIMEOUT_MS)
        time.sleep(0.5)
        assert client_a.t == t_paused  # paused: time stands still

        # ------------------------------------------------------------ save twice: a new scenario, then revision 2
        frame_a.get_by_role("tab", name="Library").click()
        name_field = frame_a.locator("label", has_text="Name").first.locator("xpath=following::input[1]")
        name_field.fill("the car at C = 0")  # (viser's label does not name its input)
        frame_a.get_by_role("button", name="Save as a new scenario").click()
        frame_a.get_by_text("saved the car at C = 0 as a new scenario of your own").wait_for(timeout=UI_TIMEOUT_MS)
        frame_a.get_by_role("button", name="Save over it (a new revision)").click()
        frame_a.get_by_text("saved the car at C = 0 as revision 2").wait_for(timeout=UI_TIMEOUT_MS)
        saved = server.library.get("user-1").scenario
        assert saved.obstacle("static_car_3").position == client_a.session.scenario.obstacle("static_car_3").position
        assert saved.severity_table["car"] == 0.0

        # ------------------------------------------------------------ load another library scenario (undoable)
        frame_a.get_by_label("Scenario", exact=True).click()
        scenario2 = server.library.get("scenario2").scenario
        frame_a.get_by_role("option", name=f"{scenario2.name} · built-in", exact=True).first.click()
        frame_a.get_by_role("button", name="Load (replaces the working copy; undoable)").click()
        frame_a.get_by_text(f"loaded {scenario2.name} (built-in)").wait_for(timeout=UI_TIMEOUT_MS)
        assert client_a.session.scenario.name == scenario2.name
        client_a.replanner.wait_current(PLAN_TIMEOUT)
        assert client_a.session.undo() is not None  # back to the edited scenario 1
        assert client_a.session.scenario.severity_table["car"] == 0.0
        client_a.replanner.request(client_a.session.scenario)
        client_a.replanner.wait_current(PLAN_TIMEOUT)

        frame_a.get_by_role("tab", name="Results").click()
        time.sleep(1.0)
        shot = tmp_path / "designer.png"
        page_a.screenshot(path=str(shot), timeout=90_000)  # software WebGL on a loaded machine is slow
        shutil.copy(shot, out_dir / "designer_e2e.png")
        assert shot.stat().st_size > 50_000  # a rendered scene, not a blank page

        # ------------------------------------------------------------ another browser joins, with its own copy
        # Tab A is frozen meanwhile (as a backgrounded tab is): its idle software-WebGL GPU process
        # would otherwise take a core from the tab starting up beside the rest of the suite.  (That
        # the first plans of tabs that join with one scenario are one solve is tested without a
        # browser: tests/app/designer/test_many_participants.py.)
        cdp_a = page_a.context.new_cdp_session(page_a)
        cdp_a.send("Page.setWebLifecycleState", {"state": "frozen"})
        known = set(server.clients)
        joined: list[Any] = []
        for size in ((960, 600),):
            ctx = browser.new_context(viewport={"width": size[0], "height": size[1]})
            page = ctx.new_page()
            page.goto(url)
            frame_b = _designer_frame(page, vport)
            client_b = _wait_participant(frame_b, server, known | {c.client.client_id for c in joined})
            joined.append(client_b)
            assert server.clients.get(client_a.client.client_id) is client_a  # A is still connected (frozen)
            assert client_b is not client_a
            assert client_b.session.scenario.obstacle("static_car_3").position == pytest.approx((x0, y0))
            assert client_b.session.scenario.severity_table["car"] == 20.0
            label_b = frame_b.evaluate("() => window.__viserSceneTree.getState()['/obs/static_car_1/label']"
                                       ".message.props.text")
            assert "C = 20" in label_b
            pos_b = frame_b.evaluate("() => window.__viserMutable.nodePoseData['/obs/static_car_3'].position")
            assert pos_b[:2] == pytest.approx([x0, y0], abs=1e-6)
            ctx.close()
        for c in joined:  # the scene was sent before the first plan
            assert c.timeline["scene_sent"] <= c.timeline["first_plan_sent"]
        cdp_a.send("Page.setWebLifecycleState", {"state": "active"})
        pos_a = frame_a.evaluate("() => window.__viserMutable.nodePoseData['/obs/static_car_3'].position")
        assert pos_a[1] != pytest.approx(y0, abs=0.1)  # A kept its own moved copy
        assert client_a.session.scenario.severity_table["car"] == 0.0
        join_figures = [{k: round(v - c.timeline["connect"], 3) for k, v in c.timeline.items()} for c in joined]
        browser.close()
    deadline = time.monotonic() + 20
    while server.clients and time.monotonic() < deadline:  # both disconnects were handled
        time.sleep(0.1)
    assert not server.clients

    measured = [x for x in latencies if x is not None]
    figures = {
        "what": "drag end -> new level-2 path drawn in the browser [ms] (headless Chromium, SwiftShader, scenario 1)",
        "latencies_ms": [round(x, 1) for x in measured],
        "median_ms": round(statistics.median(measured), 1),
        "server_side_s": [round(x, 3) for x in client_a.latencies],
        "join_s": {"what": "another tab joining while the first is connected: "
                           "seconds from connect (server side) to scene and first "
                           "plan handed to viser, and to the plan drawn in the browser", "tabs": join_figures},
    }
    (out_dir / "designer_latency.json").write_text(json.dumps(figures, indent=2) + "\n")
    print("\ndesigner latency:", json.dumps(figures))
