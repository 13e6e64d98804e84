"""A workshop room at full size: 30 participants join, all submit at once with different weights on
a paper scenario, then the facilitator reveals and the room reads the results.

Runs one ``csplan serve`` with the default settings on a temporary SQLite database. Measures each
submission's latency (from sending to its answer with the plan), GET results after the reveal:
the first one (which may wait for the group's plan) and the median of a few more, and how long the
reveal scene takes to reach designer tabs in the room (wire clients on the same machine, from the
facilitator's PUT of the phase to the first reveal node). Issue 20's targets: every submission
answered with its plan, p95 <= 10 s; results <= 1 s; the reveal scene in a tab <= 3 s. Writes
``bench/results/bench_room.json``::

    .venv/bin/python bench/bench_room.py
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import statistics
import sys
import time
from importlib.metadata import version
from pathlib import Path
from typing import Any

import httpx

from app.pool import usable_cores

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench._serve import ROOT, cpu_seconds, free_port, serve  # noqa: E402
from tests.app.designer.viser_wire import WireParticipant  # noqa: E402

TARGET_P95_S = 10.0
TARGET_RESULTS_S = 1.0
TARGET_JOIN_S = 10.0
TARGET_REVEAL_S = 3.0
REVEAL_PREFIX = "/reveal"


def weights(i: int, n: int) -> dict[str, Any]:
    """Participant ``i`` of ``n``: a table of their own (pedestrians 10-200, cars and buses
    spread too), and a child override for pedestrian_2 for every fourth."""
    f = i / max(1, n - 1)
    body: dict[str, Any] = {"severity_table": {"pedestrian": round(10 + 190 * f, 3), "car": round(60 - 50 * f, 3),
                                               "bus": round(15 + 40 * ((i * 7) % n) / n, 3)},
                            "comment": f"bench participant {i}"}
    if i % 4 == 0:
        body["severity"] = {"pedestrian_2": round(250 - 3 * i, 3)}
    return body


def percentile(values: list[float], q: float) -> float:
    """The ``q``-quantile (0..1) by linear interpolation."""
    s = sorted(values)
    pos = q * (len(s) - 1)
    lo, hi = int(pos), min(int(pos) + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


async def join_all(c: httpx.AsyncClient, code: str, n: int) -> tuple[list[dict[str, str]], float]:
    t = time.perf_counter()
    answers = await asyncio.gather(*(c.post(f"/api/rooms/{code}/participants", json={"name": f"participant {i:02d}"})
                                     for i in range(n)))
    wall = time.perf_counter() - t
    assert all(a.status_code == 201 for a in answers), [a.text for a in answers if a.status_code != 201]
    return [a.json() for a in answers], wall


async def submit_all(c: httpx.AsyncClient, code: str, people: list[dict[str, str]]) -> dict[str, Any]:
    n = len(people)

    async def one(i: int, p: dict[str, str]) -> tuple[float, httpx.Response]:
        t = time.perf_counter()
        r = await c.put(f"/api/rooms/{code}/participants/{p['participant_id']}/submission", json=weights(i, n),
                        headers={"X-Participant-Key": p["participant_key"]})
        return time.perf_counter() - t, r

    t = time.perf_counter()
    answers = await asyncio.gather(*(one(i, p) for i, p in enumerate(people)))
    wall = time.perf_counter() - t
    latencies = [s for s, _ in answers]
    failed = [f"{r.status_code} {r.text[:200]}" for _, r in answers if r.status_code != 200]
    plans = [r.json()["plan"] for _, r in answers if r.status_code == 200]
    with_plan = sum(1 for p in plans if p.get("trajectory") and p.get("manoeuvre") and p.get("status"))
    return {"n": n, "answered_200": len(plans), "answered_with_plan": with_plan, "failures": failed,
            "statuses": sorted({p["status"] for p in plans}), "classes": len({p["manoeuvre"] for p in plans}),
            "wall_s": wall, "latency_p50_s": percentile(latencies, 0.5), "latency_p95_s": percentile(latencies, 0.95),
            "latency_max_s": max(latencies), "latency_min_s": min(latencies), "latencies_s": sorted(latencies)}


async def open_tabs(viser_port: int, code: str, n: int) -> list[WireParticipant]:
    """``n`` designer tabs in the room, each with its page and first plan arrived."""
    tabs = [WireParticipant(f"ws://127.0.0.1:{viser_port}/room/{code}") for _ in range(n)]
    for t in tabs:
        await t.connect()
    for t in tabs:
        await t.wait_for(lambda p: any(name.startswith("/plan") for name in p.scene), timeout=120)
    return tabs


async def reveal_reaches(tabs: list[WireParticipant], since: float) -> dict[str, Any]:
    """How long after ``since`` each tab got its first reveal node."""
    for t in tabs:
        await t.wait_for(lambda p: any(name.startswith(REVEAL_PREFIX) for name in p.arrivals), timeout=60)
    waits = [min(at for name, at in t.arrivals.items() if name.startswith(REVEAL_PREFIX)) - since for t in tabs]
    for t in tabs:
        await t.close()
    return {"tabs": len(tabs), "median_s": statistics.median(waits), "max_s": max(waits)}


async def results_after_reveal(c: httpx.AsyncClient, code: str, key: str, repeats: int,
                               tabs: list[WireParticipant]) -> dict[str, Any]:
    since = time.perf_counter()
    r = await c.put(f"/api/rooms/{code}/phase", json={"phase": "reveal"}, headers={"X-Facilitator-Key": key})
    assert r.status_code == 200, r.text
    times, size = [], 0
    for _ in range(1 + repeats):
        t = time.perf_counter()
        r = await c.get(f"/api/rooms/{code}/results")
        times.append(time.perf_counter() - t)
        assert r.status_code == 200, r.text
        size = len(r.content)
    body = r.json()
    return {"first_s": times[0], "median_s": statistics.median(times[1:]), "max_s": max(times[1:]),
            "repeats": repeats, "bytes": size, "n": body["n"], "classes": len(body["classes"]),
            "group_matches_majority": body["group_matches_majority"],
            "reveal_scene": await reveal_reaches(tabs, since)}


async def run(base: str, pid: int, viser_port: int, scenario_id: str, n: int, repeats: int,
              n_tabs: int) -> dict[str, Any]:
    async with httpx.AsyncClient(base_url=base, timeout=600,
                                 limits=httpx.Limits(max_connections=n + 4, max_keepalive_connections=n + 4)) as c:
        made = await c.post("/api/rooms", json={"scenario_id": scenario_id, "title": "bench room"})
        assert made.status_code == 201, made.text
        code, key = made.json()["code"], made.json()["facilitator_key"]
        people, join_wall = await join_all(c, code, n)
        r = await c.put(f"/api/rooms/{code}/phase", json={"phase": "weigh"}, headers={"X-Facilitator-Key": key})
        assert r.status_code == 200, r.text
        cpu0 = cpu_seconds(pid)
        submissions = await submit_all(c, code, people)
        submissions["server_cpu_s"] = cpu_seconds(pid) - cpu0
        tabs = await open_tabs(viser_port, code, n_tabs)
        results = await results_after_reveal(c, code, key, repeats, tabs)
        health = (await c.get("/api/health")).json()
    return {"join_wall_s": join_wall, "submissions": submissions, "results": results, "pool": health["pool"]}


def _load() -> list[float] | None:
    try:
        return [float(v) for v in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--participants", type=int, default=30)
    ap.add_argument("--scenario", default="builtin-scenario2")
    ap.add_argument("--repeats", type=int, default=5, help="GET results after the first")
    ap.add_argument("--tabs", type=int, default=5, help="designer tabs in the room that watch the reveal")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "bench_room.json")
    args = ap.parse_args()
    load_start = _load()
    viser_port = free_port()
    with serve(CSPLAN_DESIGNER="true", CSPLAN_VISER_PORT=str(viser_port)) as (base, pid):
        got = asyncio.run(run(base, pid, viser_port, args.scenario, args.participants, args.repeats, args.tabs))
    s, res = got["submissions"], got["results"]
    targets = {"join_within_s": TARGET_JOIN_S, "submission_p95_s": TARGET_P95_S, "results_s": TARGET_RESULTS_S,
               "join_met": got["join_wall_s"] <= TARGET_JOIN_S,
               "every_submission_answered_with_plan": s["answered_with_plan"] == s["n"],
               "submission_p95_met": s["latency_p95_s"] <= TARGET_P95_S,
               "results_met": res["median_s"] <= TARGET_RESULTS_S,
               "results_first_met": res["first_s"] <= TARGET_RESULTS_S,
               "reveal_scene_s": TARGET_REVEAL_S, "reveal_scene_met": res["reveal_scene"]["max_s"] <= TARGET_REVEAL_S}
    out = {"machine": {"cores": usable_cores(), "python": platform.python_version(), "casadi": version("casadi"),
                       "load_avg_at_start": load_start, "load_avg_at_end": _load()},
           "settings": "csplan serve defaults (CSPLAN_WORKERS=2, plan budget 10 s, the designer on), SQLite in a "
                       "temporary folder",
           "scenario": args.scenario, "participants": args.participants, **got, "targets": targets}
    print(f"{args.participants} joined in {got['join_wall_s']:.2f} s; all submitted at once: "
          f"{s['answered_with_plan']}/{s['n']} answered with a plan ({s['classes']} manoeuvre classes) in "
          f"{s['wall_s']:.1f} s; latency p50 {s['latency_p50_s']:.2f} s, p95 {s['latency_p95_s']:.2f} s, "
          f"max {s['latency_max_s']:.2f} s; server CPU {s['server_cpu_s']:.1f} s")
    print(f"results after reveal: first {res['first_s']:.3f} s, then median {res['median_s']:.3f} s "
          f"(max {res['max_s']:.3f} s, {res['bytes']} bytes); the reveal scene reached {res['reveal_scene']['tabs']} "
          f"tabs in {res['reveal_scene']['median_s']:.2f} s median, {res['reveal_scene']['max_s']:.2f} s max")
    print("targets: " + ", ".join(f"{k} {v}" for k, v in targets.items() if k.endswith("met")))
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
