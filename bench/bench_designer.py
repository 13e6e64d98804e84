"""Designer benchmark: a room of participants joining one designer server at once.

For 1, 5, 10 and 20 participants joining together (websocket clients speaking viser 1.1.1's
protocol, ``tests/app/designer/viser_wire.py``) on a fresh server over the service's solve pool
(``app.pool.SolvePool``, 2 workers, as ``csplan serve``): seconds from each one's connect to its
scene and to its first plan handed to viser (server side), the slowest of them, the number of
solves, and the server's resident memory per participant.  Then the same with headless Chromium
tabs (software WebGL) for 1 and 3 tabs: from connect (server side) to the first plan being in the
page's scene tree.  Writes ``bench/results/designer_results.json``.

    .venv/bin/python bench/bench_designer.py [--out bench/results/designer_results.json] [--no-browser]
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.designer.__main__ import serve_static  # noqa: E402
from app.designer.seams import FileLibrary  # noqa: E402
from app.designer.server import DesignerServer  # noqa: E402
from app.pool import SolvePool  # noqa: E402
from planner import PlannerOptions  # noqa: E402
from tests.app.designer.viser_wire import WireParticipant  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--headless=new", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist", "--no-first-run"]
DRAWN_JS = """() => { const t = window.__viserSceneTree; if (!t || !t.getState()['/plan/level2']) return false;
  window.__csplanPlanAt = window.__csplanPlanAt || (performance.timeOrigin + performance.now()); return true; }"""


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    import os

    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def measure_room(n: int) -> dict[str, Any]:
    pool = SolvePool(workers=2, queue_limit=64, options=PlannerOptions(time_budget_s=10.0), cache_ttl_s=0)
    server = DesignerServer(pool.submit, FileLibrary(ROOT / "scenarios"), port=0)
    port = server.start()
    gc.collect()
    rss0 = rss_mb()
    timelines: list[dict[str, float]] = []
    rss_full = 0.0

    async def go() -> None:
        nonlocal rss_full
        ps = [WireParticipant(f"ws://127.0.0.1:{port}") for _ in range(n)]
        await asyncio.gather(*(p.connect() for p in ps))
        await asyncio.gather(*(p.wait_for(lambda q: "/plan/level2" in q.scene, 300) for p in ps))
        while len(server.clients) < n or any("first_plan_sent" not in c.timeline for c in server.clients.values()):
            await asyncio.sleep(0.05)
        timelines.extend(dict(c.timeline) for c in server.clients.values())
        gc.collect()
        rss_full = rss_mb()
        await asyncio.gather(*(p.close() for p in ps))

    t_first = time.perf_counter()
    asyncio.run(go())
    solves = server.plans.solves
    server.stop()
    pool.shutdown(wait=False)
    scene = [t["scene_sent"] - t["connect"] for t in timelines]
    plan = [t["first_plan_sent"] - t["connect"] for t in timelines]
    all_sent = max(t["first_plan_sent"] for t in timelines) - min(t["connect"] for t in timelines)
    res = {
        "participants": n,
        "connect_to_scene_sent_s": {"median": round(statistics.median(scene), 3), "max": round(max(scene), 3)},
        "connect_to_first_plan_sent_s": {"median": round(statistics.median(plan), 3), "max": round(max(plan), 3)},
        "first_connect_to_last_first_plan_s": round(all_sent, 3),
        "solves_for_first_plans": solves,
        "server_rss_mb_per_participant": round((rss_full - rss0) / n, 2),
        "wall_s": round(time.perf_counter() - t_first, 2),
    }
    print(json.dumps(res), flush=True)
    return res


def measure_browser(tabs: int) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    pool = SolvePool(workers=2, queue_limit=64, options=PlannerOptions(time_budget_s=10.0), cache_ttl_s=0)
    server = DesignerServer(pool.submit, FileLibrary(ROOT / "scenarios"), port=0)
    vport = server.start()
    httpd = serve_static("127.0.0.1", 0)
    url = f"http://127.0.0.1:{httpd.server_address[1]}/?viser_port={vport}"
    epoch_minus_perf = time.time() - time.perf_counter()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pages = []
        t_goto = time.perf_counter()
        for _ in range(tabs):
            page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
            page.goto(url)
            pages.append(page)
        frames = []
        for page in pages:
            deadline = time.monotonic() + 60
            while not any(f":{vport}" in f.url for f in page.frames) and time.monotonic() < deadline:
                time.sleep(0.1)
            frames.append(next(f for f in page.frames if f":{vport}" in f.url))
        for f in frames:
            f.wait_for_function(DRAWN_JS, timeout=600_000, polling=50)
        drawn = [f.evaluate("() => window.__csplanPlanAt") / 1000.0 - epoch_minus_perf for f in frames]
        while len(server.clients) < tabs:
            time.sleep(0.05)
        tl = sorted((dict(c.timeline) for c in server.clients.values()), key=lambda t: t["connect"])
        browser.close()
    httpd.shutdown()
    server.stop()
    pool.shutdown(wait=False)
    drawn.sort()
    connect = [t["connect"] for t in tl]
    res = {
        "tabs": tabs,
        "connect_to_first_plan_sent_s": [round(t["first_plan_sent"] - t["connect"], 3) for t in tl],
        "connect_to_plan_in_page_s": [round(d - c, 3) for d, c in zip(drawn, connect, strict=False)],
        "page_open_to_plan_in_page_s": [round(d - t_goto, 3) for d in drawn],
    }
    print(json.dumps(res), flush=True)
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "designer_results.json"))
    ap.add_argument("--sizes", default="1,5,10,20")
    ap.add_argument("--no-browser", action="store_true")
    a = ap.parse_args()
    measure_room(1)  # warm-up: kernels compiled and cached, imports done
    rooms = [measure_room(int(n)) for n in a.sizes.split(",")]
    browsers = [] if a.no_browser else [measure_browser(t) for t in (1, 3)]
    body = {
        "what": "participants joining one designer server at once (scenario 1, solve pool of 2 workers). "
                "Server side: from a participant's connect (its first camera message) to its scene and "
                "its first plan handed to viser. Browser: headless Chromium with software WebGL, from "
                "connect to the first plan in the page's scene tree.",
        "machine": {"cpus": __import__("os").cpu_count(), "python": platform.python_version(),
                    "load_avg_at_start": __import__("os").getloadavg()},
        "target": "10 participants joining at once: every first plan sent within 5 s",
        "rooms": rooms,
        "browser": browsers,
    }
    Path(a.out).write_text(json.dumps(body, indent=2) + "\n")
    print("wrote", a.out)


if __name__ == "__main__":
    main()
