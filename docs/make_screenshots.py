"""The designer's screenshots in docs/img/, from a short workshop run in headless Chromium.

A facilitator names a prepared scenario and labels the child; three participants load it, each
changes a severity value and sees what changed, and saves a copy of their own under a name; one
compares the two principles, then sweeps. Windows of 1400 x 900 and (one participant) 900 x 700.

    .venv/bin/python docs/make_screenshots.py            # writes docs/img/designer_*.png

Needs Debian's chromium (/usr/bin/chromium) and playwright (the test extra).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.designer.__main__ import serve_static  # noqa: E402
from app.designer.panels import sweep_panels  # noqa: E402
from app.designer.panels.base import set_value  # noqa: E402
from app.designer.panels.sweep import NONE  # noqa: E402
from app.designer.seams import FileLibrary, LocalPlanner  # noqa: E402
from app.designer.server import DesignerServer  # noqa: E402
from app.designer.sweeping import SweepRunner  # noqa: E402

OUT = ROOT / "docs" / "img"
CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--headless=new", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist"]
WAIT_S = 180.0


def until(cond: Callable[[], object], what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"waited {WAIT_S:.0f} s for {what}")
        time.sleep(0.1)


class Tab:
    """One browser tab of the workshop and its designer session on the server."""

    def __init__(self, browser: Any, server: DesignerServer, url: str, size: tuple[int, int]) -> None:
        before = set(server.clients)
        self.page = browser.new_context(viewport={"width": size[0], "height": size[1]}).new_page()
        self.page.goto(url)
        until(lambda: set(server.clients) - before, "the tab's session")
        self.cd = server.clients[next(iter(set(server.clients) - before))]
        self.frame = next(f for f in self.page.frames if f"{server.port}" in f.url)
        self.settle()

    def settle(self) -> None:
        until(lambda: self.cd.replanner.state.current, "the plan of the working copy")
        time.sleep(3.0)  # the browser draws it

    def tab(self, name: str) -> None:
        self.frame.get_by_role("tab", name=name).click()
        time.sleep(1.0)

    def field(self, label: str) -> Any:
        """viser's input after its label (the label's ``for`` does not name the input)."""
        return self.frame.locator("label", has_text=label).first.locator("xpath=following::input[1]")

    def close(self) -> None:
        """Leave (the screenshots run one tab at a time: software WebGL draws one page at a time well)."""
        self.page.context.close()

    def shot(self, name: str) -> None:
        self.page.screenshot(path=str(OUT / f"designer_{name}.png"))
        print("wrote", OUT / f"designer_{name}.png")


def prepare(fac: Tab) -> str:
    """The facilitator labels the child and saves the scene under a name; the saved id."""
    cd = fac.cd
    cd.ctx.select("pedestrian_2")
    set_value(cd.editor.label, "child")
    cd.editor.apply_label()
    until(lambda: cd.session.scenario.obstacle("pedestrian_2").label == "child", "the label")
    fac.tab("Library")
    fac.field("Name").fill("Workshop: the child steps out")
    time.sleep(0.5)
    fac.frame.get_by_role("button", name="Save as a new scenario").click()
    until(lambda: cd.session.source is not None and not cd.session.source[2], "the facilitator's save")
    fac.settle()
    fac.shot("library_named_save")
    return cd.session.source[0]


def participant_edits(p: Tab, sid: str, kind: str, value: str, name: str, shot: str | None) -> None:
    cd = p.cd
    lib = cd.library_panel
    until(lambda: sid in lib._entries.values(), "the saved scenario in the list")
    set_value(lib.library, next(k for k, v in lib._entries.items() if v == sid))
    lib._load()
    p.settle()
    p.tab("Severity")
    field = p.frame.get_by_label(f"C {kind}", exact=True)
    field.fill(value)
    field.press("Enter")
    until(lambda: "What changed" in cd.change.line.content, "the what-changed line")
    until(lambda: "Checking" not in cd.change.line.content, "the walk along the constant")
    p.settle()
    p.tab("Scene")
    if shot is not None:
        p.shot(shot)
    p.tab("Library")
    p.field("Name").fill(name)
    time.sleep(0.5)
    p.frame.get_by_role("button", name="Save as a new scenario").click()
    until(lambda: cd.session.source is not None and cd.session.source[0] != sid, "the participant's own save")


def compare_then_sweep(p: Tab) -> None:
    p.tab("Compare")
    p.frame.get_by_role("button", name="Total vs worst-off").first.click()
    cmp = next(x for x in p.cd.panels if type(x).__name__ == "ComparePanel")
    until(lambda: cmp.rows is not None, "the comparison")
    time.sleep(3.0)
    p.shot("compare")
    sweep = next(x for x in p.cd.panels if type(x).__name__ == "SweepPanel")
    sweep.set_axis(1, NONE)
    set_value(sweep.count[0], 4)
    p.tab("Sweep")
    p.frame.get_by_role("button", name="Start sweep").click()
    until(lambda: sweep.job is not None and not sweep.job.running, "the sweep")
    time.sleep(4.0)
    p.shot("sweep")
    p.tab("Compare")
    p.frame.get_by_role("button", name="Total vs worst-off").first.click()
    time.sleep(4.0)
    p.shot("compare_after_sweep")


def main() -> None:
    from playwright.sync_api import sync_playwright

    OUT.mkdir(parents=True, exist_ok=True)
    planner = LocalPlanner(workers=1, queue_limit=32, time_budget_s=60.0)
    server = DesignerServer(planner, FileLibrary(ROOT / "scenarios"), port=0, default_scenario="scenario2",
                            panels=sweep_panels(SweepRunner(workers=1)))
    vport = server.start()
    httpd = serve_static("127.0.0.1", 0, designer_port=vport)
    url = f"http://127.0.0.1:{httpd.server_address[1]}/"
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            fac = Tab(browser, server, url, (1400, 900))
            fac.shot("scene_1400")
            sid = prepare(fac)
            fac.close()
            for who, size, kind, value, name, shot in (
                    ("ann", (1400, 900), "pedestrian", "5", "Ann: pedestrians at C = 5", "what_changed_stays"),
                    ("bob", (900, 700), "car", "0", "Bob: cars cost nothing", "what_changed_moves_900"),
                    ("eve", (1400, 900), "bus", "200", "Eve: the bus at C = 200", None)):
                tab = Tab(browser, server, url, size)
                participant_edits(tab, sid, kind, value, name, shot)
                if who == "eve":
                    compare_then_sweep(tab)
                tab.close()
            browser.close()
    finally:
        httpd.shutdown()
        server.stop()
        planner.shutdown()


if __name__ == "__main__":
    main()
