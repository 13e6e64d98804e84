"""Live drag in the designer: path updates per second during a drag, and drag end -> converged path.

The targets: during a drag the path follows at 10 Hz or more; from drag end to the new path drawn
at most 300 ms.  For each scenario a fresh designer server over the service's solve pool (``app.pool.SolvePool``,
2 workers, as ``csplan serve``) gets one websocket client speaking viser 1.1.1's protocol
(``tests/app/designer/viser_wire.py``).  It waits for its first plan, then drags the gizmo of the
obstacle a user would drag (the largest contributor to J1 that is not a building) with the
messages the web client's transform controls send: drag start, one pose update every 1/30 s for
4 s moving it 6 m across the road, drag end.  The client records, with its receive time, every
message that changes the ego path (the vertices of ``/plan/level2``).

Which layout a drawn path belongs to is known from the server side: the follow step and the full
plan are wrapped so that each result's path (the ribbon vertices the scene panel makes of it) is
noted with the dragged obstacle's position in the scenario it was planned for; the client matches
the vertices it receives.  Reported per scenario:

* path updates received during the drag (from the first pose update to drag end) and per second;
  the gaps between them (median, max), and the first one's delay after the drag started;
* the pointer events that got a follow step of their own (the others were coalesced);
* drag end -> the converged path (the full plan of the final position) received;
* stale overwrites: a path of an older pointer position received after one of a newer position,
  or any follow path received after the converged one; and whether the last path shown is the
  full plan of the final position;
* the server's follow-step time (median) and render time per path update (median);
* the follow steps that moved the path (``info["path_moved"]``; the others answered with the path
  shown, whose optimum did not move), the share of their paths the client received, and new paths
  a second over the stretch of the drag in which the path moves;
* the machine's load (``os.getloadavg``) before and after: the machine is shared.

``--client browser``: the client is headless Chromium with the designer's real page (viser's web
client, rendering with SwiftShader): the pointer events go out on the page's own websocket and the
path updates are counted as that websocket receives them (playwright's frame events, decoded as
the wire client decodes them).

Writes ``bench/results/drag_results.json``.

    nice -n 5 .venv/bin/python bench/bench_drag.py [--scenarios scenario1 scenario2] [--rate 30] [--seconds 4]

Measured results and what they show: docs/performance.md.
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import threading
import time
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.designer import geometry as geo  # noqa: E402
from app.designer.seams import FileLibrary, follow_step  # noqa: E402
from app.designer.server import DesignerServer  # noqa: E402
from app.pool import SolvePool  # noqa: E402
from planner import PlannerOptions, PlanResult, Scenario, load_scenario  # noqa: E402
from planner.model.scenario import PRINCIPLES, save_scenario  # noqa: E402
from tests.app.designer.viser_wire import WireParticipant  # noqa: E402

PATH_NODE = "/plan/level2"
MEDIANS = ("path_updates_per_s", "new_paths_per_s_while_the_path_moves", "moved_paths_received_share",
           "follow_steps_per_s", "follow_step_ms_median", "drag_end_to_converged_ms",
           "of_which_full_plan_ms", "of_which_designer_ms", "first_update_after_start_ms",
           "follow_done_to_received_ms_median")
"""Reported per scenario as the median over the repeated drags (each drag is in ``runs``)."""


def path_key(vertices: Any) -> str:
    """Fingerprint of a path ribbon's vertices as they go over the wire (float32)."""
    return hashlib.sha1(np.ascontiguousarray(np.asarray(vertices, dtype=np.float32).reshape(-1)).tobytes()).hexdigest()


def result_key(result: PlanResult) -> str:
    l2 = result.level2.states
    v, _f = geo.ribbon(l2[:, 0], l2[:, 1], 0.7, 0.11)  # as ScenePanel._draw_plan draws level 2
    return path_key(v)


class Recorder:
    """Server side: which layout (dragged obstacle's position) each drawn path was planned for."""

    def __init__(self) -> None:
        self.oid: str | None = None
        self.paths: dict[str, tuple[str, tuple[float, float]]] = {}
        self.follow_s: list[float] = []
        self.plans: list[dict[str, Any]] = []
        """Each full plan: submitted and finished (perf_counter), status, the planner's timing."""
        self.follows: list[tuple[float, str]] = []
        """Each follow step: finished (perf_counter) and its path's key."""
        self.moved: list[bool] = []
        """Per follow step: whether it moved the path (``info["path_moved"]``; False: its optimum is the path shown)."""
        self.lock = threading.Lock()

    def note(self, kind: str, scenario: Scenario, result: PlanResult) -> None:
        if self.oid is None:
            return
        pos = tuple(scenario.obstacle(self.oid).position)
        with self.lock:
            key, val = result_key(result), (kind, (float(pos[0]), float(pos[1])))
            if kind == "plan":  # the same path as a step's: it is the converged one now
                self.paths[key] = val
            else:
                self.paths.setdefault(key, val)

    def follow(self, scenario: Scenario, previous: PlanResult) -> PlanResult:
        t = time.perf_counter()
        res = follow_step(scenario, previous)
        self.follow_s.append(time.perf_counter() - t)
        self.note("follow", scenario, res)
        with self.lock:
            self.follows.append((time.perf_counter(), result_key(res)))
            self.moved.append(bool(res.info.get("path_moved", True)))
        return res

    def wrap_submit(self, submit: Any) -> Any:
        def sub(scenario: Scenario, previous: PlanResult | None = None) -> Future[PlanResult]:
            t0 = time.perf_counter()
            fut: Future[PlanResult] = submit(scenario, previous)

            def done(f: Future[PlanResult]) -> None:
                if not f.cancelled() and f.exception() is None:
                    res = f.result()
                    self.note("plan", scenario, res)
                    warm = None if previous is None else previous.info.get("phase", "converged")
                    self.plans.append({"submitted": t0, "done": time.perf_counter(), "status": res.status,
                                       "timing_s": dict(res.timing), "previous": warm})

            fut.add_done_callback(done)
            return fut

        return sub


class PathWatcher(WireParticipant):
    """A wire participant that also logs every change of the ego path with its receive time."""

    def __init__(self, url: str) -> None:
        super().__init__(url)
        self.path_log: list[tuple[float, str]] = []

    def _apply(self, m: dict[str, Any], now: float) -> None:
        super()._apply(m, now)
        if m.get("name") != PATH_NODE:
            return
        t = m.get("type", "")
        if t == "SceneNodeUpdateMessage" and "vertices" in m["updates"]:
            self.path_log.append((now, path_key(m["updates"]["vertices"])))
        elif t != "SceneNodeUpdateMessage" and "props" in m and "vertices" in m["props"]:
            self.path_log.append((now, path_key(m["props"]["vertices"])))


CLIENT_WORDS = {"wire": "a viser wire client", "browser": "the designer's page in headless Chromium"}
CAPTURE_SOCKET_JS = r"""(() => {
  // viser's web client opens its websocket in a Web Worker made from a Blob of its source: prepend
  // to that source a WebSocket that keeps its instances, so the bench can send on the page's socket
  const keep = "if (!self.__csplanSockets) { const N = self.WebSocket; self.__csplanSockets = [];"
    + " self.WebSocket = class extends N { constructor(...a) { super(...a); self.__csplanSockets.push(this); } }; }\n";
  const NativeBlob = window.Blob;
  window.Blob = class extends NativeBlob {
    constructor(parts, opts) {
      if (parts && parts.some(p => typeof p === "string" && p.includes("WebSocket"))) parts = [keep, ...parts];
      super(parts, opts);
    }
  };
})();"""
SEND_JS = "(b) => self.__csplanSockets.at(-1).send(new Uint8Array(b))"


class BrowserWatcher(PathWatcher):
    """:class:`PathWatcher` in a real browser: the designer's page in headless Chromium; what its
    websocket receives is decoded into the same scene view, and :meth:`send` sends on it."""

    def __init__(self, url: str, page_url: str) -> None:
        super().__init__(url)
        self.page_url = page_url
        self._pw: Any = None
        self._browser: Any = None
        self.page: Any = None
        self._worker: Any = None

    async def connect(self) -> None:
        from playwright.async_api import async_playwright

        from tests.app.designer.viser_wire import decode_window

        def frame(payload: Any) -> None:
            if isinstance(payload, bytes | bytearray):
                now = time.perf_counter()
                for m in decode_window(bytes(payload)):
                    self._apply(m, now)
                self._changed.set()

        self._pw = await async_playwright().start()
        from bench.bench_designer import ARGS, CHROMIUM

        self._browser = await self._pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        self.page = await (await self._browser.new_context(viewport={"width": 1280, "height": 800})).new_page()
        await self.page.add_init_script(CAPTURE_SOCKET_JS)
        self.page.on("websocket", lambda ws: ws.on("framereceived", frame))
        self.connected_at = time.perf_counter()
        await self.page.goto(self.page_url)

    async def send(self, message: dict[str, Any]) -> None:
        import msgspec.msgpack

        if self._worker is None:
            for w in self.page.workers:
                if await w.evaluate("() => !!self.__csplanSockets"):
                    self._worker = w
        assert self._worker is not None, "the page's websocket worker was not found"
        await self._worker.evaluate(SEND_JS, list(msgspec.msgpack.encode(message)))

    async def close(self) -> None:
        await self._browser.close()
        await self._pw.stop()


def _has_plan(p: WireParticipant) -> bool:
    return PATH_NODE in p.scene


async def _drag(server: DesignerServer, rec: Recorder, url: str, rate: float, seconds: float,
                across: float, page_url: str | None = None) -> dict[str, Any]:
    p = PathWatcher(url) if page_url is None else BrowserWatcher(url, page_url)
    await p.connect()
    await p.wait_for(_has_plan, 300.0)
    while not server.clients:
        await asyncio.sleep(0.01)
    cd = next(iter(server.clients.values()))
    while not (cd.replanner.state.current and cd.replanner.state.status != "busy"):
        await asyncio.sleep(0.01)
    sc = cd.session.scenario
    result = cd.replanner.state.result
    assert result is not None
    movable = [o for o in sc.obstacles if o.kind.value not in ("building", "bus_station")]
    top = [k for k, *_ in result.top_contributors(len(sc.obstacles))]
    target = min(movable, key=lambda o: top.index(o.id) if o.id in top else len(top))
    rec.oid = target.id
    x0, y0 = target.position
    name = f"/obs/{target.id}"
    await p.wait_for(lambda q: name in q.scene, 60.0)
    wxyz = list(geo.yaw_wxyz(target.heading))
    owner = p.scene[name].get("owner", "")
    n = int(round(rate * seconds))
    direction = -1.0 if y0 > 0 else 1.0  # across the road, towards and past its centre line
    positions = [(x0, y0 + direction * across * (k + 1) / n) for k in range(n)]
    await asyncio.sleep(1.0)  # let the first plan's redraws settle
    p.path_log.clear()
    render0 = _render_count(cd)
    t_start = time.perf_counter()
    await p.send({"type": "TransformControlsDragStartMessage", "name": name, "owner": owner})
    sent: list[float] = []
    for k, (x, y) in enumerate(positions):
        target_t = t_start + (k + 1) / rate
        delay = target_t - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        await p.send({"type": "TransformControlsUpdateMessage", "name": name, "wxyz": wxyz,
                      "position": [x, y, 0.0], "owner": owner})
        sent.append(time.perf_counter())
    await p.send({"type": "TransformControlsDragEndMessage", "name": name, "owner": owner})
    t_end = time.perf_counter()
    final = positions[-1]

    def converged(q: PathWatcher) -> bool:
        for _t, key in q.path_log:
            kind, pos = rec.paths.get(key, ("?", (math.nan, math.nan)))
            if kind == "plan" and math.dist(pos, final) < 1e-6:
                return True
        return False

    await p.wait_for(converged, 120.0)
    await asyncio.sleep(1.0)  # anything arriving late (a stale step) would show up now
    log = list(p.path_log)
    renders = _render_count(cd) - render0
    heat_passes = int(getattr(cd, "heat_passes", -1))
    await p.close()

    index = {pos: k for k, pos in enumerate(positions)}

    def classify(key: str) -> tuple[str, int | None]:
        kind, pos = rec.paths.get(key, ("?", (math.nan, math.nan)))
        if kind == "?":
            return kind, None
        nearest = min(index, key=lambda q: math.dist(q, pos))
        if math.dist(nearest, pos) > 1e-6:
            return kind, None  # a layout from before the drag
        return kind, index[nearest]

    rows = [(t, *classify(key)) for t, key in log]
    during = [r for r in rows if t_start <= r[0] <= t_end]
    t_conv = next(t for t, kind, k in rows if kind == "plan" and k == n - 1)
    stale = 0
    newest = -1
    seen_conv = False
    for _t, kind, k in rows:
        if seen_conv and kind == "follow":
            stale += 1
        if kind == "plan" and k == n - 1:
            seen_conv = True
        if k is not None:
            if k < newest:
                stale += 1
            newest = max(newest, k)
    last_kind, last_k = rows[-1][1], rows[-1][2]
    times = [r[0] for r in during]
    gaps = [b - a for a, b in zip([t_start, *times], [*times, t_end], strict=True)]
    followed = sorted({k for _t, kind, k in rows if kind == "follow" and k is not None})
    received = {}
    for t, key in log:
        received.setdefault(key, t)
    drawn = [received[key] - t for t, key in rec.follows if key in received and received[key] >= t]
    in_drag = [(t, key) for t, key in rec.follows if t_start <= t <= t_end]
    ft = [t for t, _key in in_drag]
    fgaps = [b - a for a, b in zip([t_start, *ft], [*ft, t_end], strict=True)]
    same = sum(1 for (_a, k0), (_b, k1) in zip(in_drag, in_drag[1:], strict=False) if k0 == k1)
    # the steps that answered the pointer with a new path, and how many of those paths reached the client
    with rec.lock:
        steps = list(zip(rec.follows, rec.moved, strict=True))
    moving = [(t, key) for (t, key), moved in steps if moved and t_start <= t <= t_end]
    moved_received = sum(1 for _t, key in moving if key in received)
    moving_s = (moving[-1][0] - moving[0][0]) if len(moving) > 1 else math.nan
    release = [pl for pl in rec.plans if pl["submitted"] >= t_start]
    conv_ms = 1000 * (t_conv - t_end)
    release_wall = 1000 * (release[-1]["done"] - release[-1]["submitted"]) if release else math.nan
    return {
        "dragged": target.id,
        "from": [x0, y0],
        "to": list(final),
        "pointer_events": n,
        "pointer_rate_hz": (n - 1) / (sent[-1] - sent[0]),
        "drag_s": t_end - t_start,
        "path_updates_during_drag": len(during),
        "path_updates_per_s": len(during) / (t_end - t_start),
        "first_update_after_start_ms": 1000 * (times[0] - t_start) if times else None,
        "gap_ms": {"median": 1000 * statistics.median(gaps), "max": 1000 * max(gaps)} if gaps else None,
        "pointer_events_with_own_follow_path": len(followed),
        "unmatched_path_updates": sum(1 for r in rows if r[1] == "?"),
        "drag_end_to_converged_ms": conv_ms,
        "of_which_full_plan_ms": release_wall,
        "of_which_designer_ms": conv_ms - release_wall,
        "last_pointer_event_to_converged_ms": 1000 * (t_conv - sent[-1]),
        "stale_overwrites": stale,
        "last_path_is_converged_final": last_kind == "plan" and last_k == n - 1,
        "follow_step_ms_median": 1000 * statistics.median(rec.follow_s) if rec.follow_s else None,
        "follow_steps": len(rec.follow_s),
        "follow_step_ms_max": 1000 * max(rec.follow_s) if rec.follow_s else None,
        "follow_step_ms_all": [round(1000 * x, 1) for x in rec.follow_s],
        "renders_during_and_after": renders,
        "heat_map_passes_in_session": heat_passes,
        "follow_steps_drawn": len(drawn),
        "follow_steps_during_drag": len(in_drag),
        "follow_steps_per_s": len(in_drag) / (t_end - t_start),
        "follow_steps_same_path_as_the_step_before": same,
        "follow_steps_that_moved_the_path": len(moving),
        "moved_paths_received": moved_received,
        "moved_paths_received_share": moved_received / len(moving) if moving else math.nan,
        "new_paths_per_s_while_the_path_moves": moved_received / moving_s if moving_s > 0 else math.nan,
        "follow_gap_ms": {"median": 1000 * statistics.median(fgaps), "max": 1000 * max(fgaps)},
        "follow_done_to_received_ms_median": 1000 * statistics.median(drawn) if drawn else None,
        "release_plans": [{"wall_ms": 1000 * (pl["done"] - pl["submitted"]), "status": pl["status"],
                           "planner_total_ms": 1000 * pl["timing_s"].get("total_s", math.nan),
                           "warm_from": pl["previous"]} for pl in release],
    }


def _render_count(cd: Any) -> int:
    return int(getattr(cd, "render_passes", 0))


def _library(principle: str, into: Path) -> Path:
    """The folder of scenarios to serve: ``scenarios/``, or copies of its files planned under ``principle``."""
    if principle == "total":
        return ROOT / "scenarios"
    for path in (ROOT / "scenarios").glob("*.json"):
        sc = load_scenario(path).model_copy(update={"principle": principle})
        save_scenario(sc, into / path.name)
    return into


def measure(scenario: str, rate: float, seconds: float, across: float, library: Path,
            client: str = "wire") -> dict[str, Any]:
    rec = Recorder()
    pool = SolvePool(workers=2, queue_limit=64, options=PlannerOptions(time_budget_s=10.0), cache_ttl_s=0)
    server = DesignerServer(rec.wrap_submit(pool.submit), FileLibrary(library), port=0,
                            default_scenario=scenario, follow=rec.follow)
    port = server.start()
    page_url = f"http://127.0.0.1:{port}/" if client == "browser" else None  # viser serves its page too
    load0 = os.getloadavg()
    try:
        out = asyncio.run(_drag(server, rec, f"ws://127.0.0.1:{port}", rate, seconds, across, page_url))
    finally:
        server.stop()
        pool.shutdown(wait=False)
    out["loadavg_before"] = load0
    out["loadavg_after"] = os.getloadavg()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="*", default=["scenario1", "scenario2"])
    ap.add_argument("--rate", type=float, default=30.0, help="pointer events per second")
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--across", type=float, default=6.0, help="metres the obstacle moves across the road")
    ap.add_argument("--repeats", type=int, default=3, help="drags per scenario (a fresh server each)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "drag_results.json"))
    ap.add_argument("--principle", choices=list(PRINCIPLES), default="total",
                    help="plan the scenarios under this principle (Scenario.principle)")
    ap.add_argument("--client", choices=["wire", "browser"], default="wire",
                    help="wire: a viser wire client; browser: the designer's page in headless Chromium")
    args = ap.parse_args()
    rows: dict[str, Any] = {}
    tmp = tempfile.TemporaryDirectory()
    library = _library(args.principle, Path(tmp.name))
    for name in args.scenarios:
        runs = [measure(name, args.rate, args.seconds, args.across, library, args.client)
                for _ in range(args.repeats)]
        r = {key: statistics.median(float(x[key]) for x in runs) for key in MEDIANS}
        r["gap_ms"] = {"median": statistics.median(x["gap_ms"]["median"] for x in runs if x["gap_ms"]),
                       "max": statistics.median(x["gap_ms"]["max"] for x in runs if x["gap_ms"])}
        r["follow_gap_ms"] = {"median": statistics.median(x["follow_gap_ms"]["median"] for x in runs),
                              "max": statistics.median(x["follow_gap_ms"]["max"] for x in runs)}
        r["stale_overwrites"] = sum(x["stale_overwrites"] for x in runs)
        r["last_path_is_converged_final"] = all(x["last_path_is_converged_final"] for x in runs)
        r["runs"] = runs
        r["loadavg_before"] = runs[0]["loadavg_before"]
        rows[name] = r
        moving = r["new_paths_per_s_while_the_path_moves"]
        share = 100 * r["moved_paths_received_share"]
        print(f"{name}: {r['path_updates_per_s']:.1f} path updates/s ({moving:.1f}/s while the path moves, "
              f"{share:.0f} % of the moved paths received), "
              f"{r['follow_steps_per_s']:.1f} follow steps/s "
              f"during the drag (gap median {r['gap_ms']['median']:.0f} ms, max {r['gap_ms']['max']:.0f} ms), "
              f"drag end -> converged {r['drag_end_to_converged_ms']:.0f} ms (full plan "
              f"{r['of_which_full_plan_ms']:.0f} ms), stale {r['stale_overwrites']}, follow step "
              f"{r['follow_step_ms_median']:.0f} ms, load {r['loadavg_before'][0]:.2f}", flush=True)
    out = {
        "what": f"bench/bench_drag.py: {CLIENT_WORDS[args.client]} drags the top contributor's gizmo at "
                f"{args.rate:g} pointer events/s for {args.seconds:g} s, {args.across:g} m across the road",
        "principle": args.principle,
        "client": args.client,
        "repeats": args.repeats,
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "nice": os.nice(0)},
        "targets": {"path_updates_per_s": ">= 10", "drag_end_to_converged_ms": "<= 300"},
        "scenarios": rows,
    }
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
