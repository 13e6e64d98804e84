"""Load on the API at a workshop's rate: participants who plan, re-plan warm, ask for severity
maps and save to the library, all at once against one ``csplan serve``.

Each participant owns one library scenario and, every ``--think`` seconds on average, does one of:
a plan of their edited scenario (cold, or warm from their last ``plan_id``), a severity map, or a
save of a new revision. Reports throughput, p50/p99 latency per kind and the share of 503s; any
status other than 200/201/503 is a failure. Afterwards every revision written is read back and
compared with what was sent. Writes ``bench/results/load_results.json``::

    .venv/bin/python bench/bench_load.py --participants 20 --duration 60
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import statistics
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import httpx

from app.pool import usable_cores

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench._serve import ROOT, serve  # noqa: E402

SCENARIO = json.loads((ROOT / "scenarios" / "scenario1.json").read_text())
TOKEN = "bench-facilitator"


def edited(rng: random.Random) -> dict[str, Any]:
    """Scenario 1 with one obstacle moved, as a participant's drag leaves it."""
    d = json.loads(json.dumps(SCENARIO))
    o = rng.choice(d["obstacles"])
    o["position"] = [o["position"][0] + rng.uniform(-1.5, 1.5), o["position"][1] + rng.uniform(-1.0, 1.0)]
    return d


class Participant:
    def __init__(self, i: int, client: httpx.AsyncClient, seed: int, think: float) -> None:
        self.i, self.c, self.rng, self.think = i, client, random.Random(seed + i), think
        self.sid: str | None = None
        self.revision = 0
        self.plan_id: str | None = None
        self.written: list[tuple[int, dict[str, Any]]] = []

    async def act(self, log: list[tuple[str, int, float]]) -> None:
        r = self.rng.random()
        body = edited(self.rng)
        t = time.perf_counter()
        if self.sid is None or r < 0.15:
            kind, resp = await self.save(body)
        elif r < 0.75:
            warm = self.plan_id is not None and self.rng.random() < 0.6
            kind = "plan_warm" if warm else "plan"
            req = {"scenario": body, "previous_plan_id": self.plan_id} if warm else body
            resp = await self.c.post("/api/plan", json=req)
            if resp.status_code == 200:
                self.plan_id = resp.json()["plan_id"]
        else:
            kind = "severity_map"
            resp = await self.c.post("/api/severity-map", json={
                "scenario": body, "t": self.rng.uniform(0, 2.5),
                "grid": {"x": [-10.0, 60.0], "y": [-12.0, 12.0], "resolution": 0.5}})
        log.append((kind, resp.status_code, time.perf_counter() - t))

    async def save(self, body: dict[str, Any]) -> tuple[str, httpx.Response]:
        auth = {"Authorization": f"Bearer {TOKEN}"}
        body["name"] = f"participant {self.i} rev {self.revision + 1}"
        if self.sid is None:
            resp = await self.c.post("/api/scenarios", json=body, headers=auth)
            if resp.status_code == 201:
                self.sid, self.revision = resp.json()["id"], 1
                self.written.append((1, resp.json()["scenario"]))
            return "save_new", resp
        resp = await self.c.put(f"/api/scenarios/{self.sid}", json={"scenario": body, "base_revision": self.revision},
                                headers=auth)
        if resp.status_code == 200:
            self.revision = resp.json()["revision"]
            self.written.append((self.revision, resp.json()["scenario"]))
        return "save_revision", resp

    async def run(self, until: float, log: list[tuple[str, int, float]]) -> None:
        await asyncio.sleep(self.rng.uniform(0, self.think))  # everybody joins within one think time
        while time.perf_counter() < until:
            await self.act(log)
            await asyncio.sleep(self.rng.expovariate(1 / self.think))


def pct(samples: list[float], q: float) -> float:
    s = sorted(samples)
    return s[min(len(s) - 1, max(0, int(round(q * (len(s) - 1)))))]


async def run(base: str, participants: int, duration: float, think: float, seed: int) -> dict[str, Any]:
    log: list[tuple[str, int, float]] = []
    limits = httpx.Limits(max_connections=participants + 4)
    async with httpx.AsyncClient(base_url=base, timeout=120, limits=limits) as c:
        people = [Participant(i, c, seed, think) for i in range(participants)]
        t0 = time.perf_counter()
        await asyncio.gather(*(p.run(t0 + duration, log) for p in people))
        wall = time.perf_counter() - t0
        # every revision written reads back whole
        checked, mismatched = 0, []
        for p in people:
            for rev, sent in p.written:
                r = await c.get(f"/api/scenarios/{p.sid}", params={"revision": rev})
                checked += 1
                if r.status_code != 200 or r.json()["scenario"] != sent:
                    mismatched.append((p.sid, rev, r.status_code))
    by_kind: dict[str, list[float]] = defaultdict(list)
    statuses: Counter[int] = Counter()
    for kind, code, dt in log:
        statuses[code] += 1
        if code in (200, 201):
            by_kind[kind].append(dt)
    unexpected = {k: v for k, v in statuses.items() if k not in (200, 201, 503)}
    return {
        "participants": participants, "duration_s": duration, "think_s": think, "wall_s": wall,
        "requests": len(log), "throughput_rps": len(log) / wall,
        "statuses": {str(k): v for k, v in sorted(statuses.items())},
        "share_503": statuses[503] / max(1, len(log)), "unexpected_statuses": unexpected,
        "latency_ms": {k: {"n": len(v), "p50": 1000 * statistics.median(v), "p99": 1000 * pct(v, 0.99)}
                       for k, v in sorted(by_kind.items())},
        "revisions_checked": checked, "revisions_mismatched": mismatched,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--participants", type=int, default=20)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--think", type=float, default=3.0, help="mean seconds between one participant's actions")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "load_results.json")
    args = ap.parse_args()
    env = {"CSPLAN_API_TOKEN": TOKEN, "CSPLAN_WORKERS": str(usable_cores())}
    with serve(**env) as (base, _pid):
        got = asyncio.run(run(base, args.participants, args.duration, args.think, args.seed))
    got["cores"] = usable_cores()
    args.out.write_text(json.dumps(got, indent=2) + "\n")
    print(json.dumps(got, indent=2))
    if got["unexpected_statuses"] or got["revisions_mismatched"]:
        raise SystemExit("FAILED: unexpected statuses or revisions that do not read back")


if __name__ == "__main__":
    main()
