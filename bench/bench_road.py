"""The road as a limit on real maps: every CommonRoad file in ``tests/data/commonroad/`` imported with
``drivable_area: road`` against the same file without the limit, in one run.

Per file (and ``at_start``: ZAM_Tutorial's planning problem moved to the very start of its lanelets,
where ZAM_Ramp-1_1_T-1 puts its ego), medians over ``--repeats`` runs, each pair in turn:

* a cold plan (no global-stage cache of the ego) with and without the road;
* a warm re-plan after moving the obstacle a participant would drag 1 m, from the plan before;
* the ratios road / none of both, J1* of both, and how far the road plan's path leaves the road
  (:meth:`planner.model.drivable.DrivableArea.check`; the target keeps it within 1 cm);
* a file the import refuses with the road is reported with the import's message.

Writes ``bench/results/road_results.json`` (or ``--out``).  These machines are shared: quote the
medians and ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_planner import _dragged  # noqa: E402
from planner import PlannerOptions, PlanResult, Scenario, ScenarioError, plan  # noqa: E402
from planner.io.commonroad import import_commonroad  # noqa: E402
from planner.model.drivable import drivable_constraints  # noqa: E402
from planner.runtime.problem_cache import DEFAULT_CACHE  # noqa: E402

DATA = ROOT / "tests" / "data" / "commonroad"
AT_START = ("<x>15.0</x>\n          <y>0.0</y>", "<x>0.0</x>\n          <y>0.0</y>")
"""ZAM_Tutorial's initial position, and the start of its lanelets."""


def sources() -> list[tuple[str, bytes]]:
    """The files to import, by name: each file of :data:`DATA`, and ``at_start``."""
    out = [(p.name, p.read_bytes()) for p in sorted(DATA.glob("*.xml"))]
    tutorial = (DATA / "ZAM_Tutorial-1_2_T-1.xml").read_text()
    out.append(("at_start (ZAM_Tutorial, ego at its lanelets' start)", tutorial.replace(*AT_START).encode()))
    return out


def _timed(fn: Any) -> tuple[float, PlanResult]:
    t = time.perf_counter()
    got = fn()
    return time.perf_counter() - t, got


def _pair(scenes: dict[str, Scenario], opts: PlannerOptions, repeats: int) -> dict[str, Any]:
    """Cold plans and warm re-plans of each scene in ``scenes``, in turn, ``repeats`` times."""
    base = {k: plan(sc, options=opts) for k, sc in scenes.items()}  # compiles, fills the caches
    moved = {k: _dragged(sc, [o for o, _, _ in base[k].top_contributors(len(sc.obstacles))])
             for k, sc in scenes.items()} if all(sc.obstacles for sc in scenes.values()) else dict(scenes)
    times: dict[str, list[float]] = {f"{k}_{w}": [] for k in scenes for w in ("cold", "warm")}
    last: dict[str, PlanResult] = {}
    for _ in range(repeats):
        for k, sc in scenes.items():
            DEFAULT_CACHE.forget_global_stages()
            t, last[k] = _timed(lambda sc=sc: plan(sc, options=opts))  # type: ignore[misc]
            times[f"{k}_cold"].append(t)
            t, _ = _timed(lambda k=k: plan(moved[k], previous=base[k], options=opts))  # type: ignore[misc]
            times[f"{k}_warm"].append(t)
    out: dict[str, Any] = {k: {"median_ms": 1000 * statistics.median(v), "n": len(v)} for k, v in times.items()}
    for k, res in last.items():
        out[f"{k}_J1"] = res.J1_level1
        out[f"{k}_status"] = res.status
        out[f"{k}_solver"] = res.info.get("local_solver")
    return out


def bench_file(name: str, data: bytes, repeats: int, opts: PlannerOptions) -> dict[str, Any]:
    row: dict[str, Any] = {"file": name}
    none = import_commonroad(data, name=name)
    try:
        road = import_commonroad(data, name=name, drivable_area="road")
    except ScenarioError as err:
        row["refused"] = str(err)
        return row
    row["notes"] = [n for n in (road.source.notes if road.source else []) if n.startswith("map:")]
    got = _pair({"none": none, "road": road}, opts, repeats)
    row.update(got)
    for w in ("cold", "warm"):
        row[f"{w}_road_over_none"] = got[f"road_{w}"]["median_ms"] / got[f"none_{w}"]["median_ms"]
    area = drivable_constraints(road)
    assert area is not None
    row["road_leaves_by_m"] = area.check(plan(road, options=opts).trajectory.states)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", nargs="*", help="file names (prefixes) to run")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "road_results.json")
    args = ap.parse_args()
    opts = PlannerOptions(time_budget_s=60.0)
    rows = []
    print(f"{'file':<56}{'cold none':>10}{'road':>8}{'ratio':>7}{'warm none':>10}{'road':>8}{'ratio':>7}"
          f"{'J1 none':>11}{'J1 road':>11}{'off road':>9}")
    for name, data in sources():
        if args.only and not any(name.startswith(p) for p in args.only):
            continue
        row = bench_file(name, data, args.repeats, opts)
        rows.append(row)
        if "refused" in row:
            print(f"{name:<56}refused: {row['refused'][:120]}", flush=True)
            continue
        print(f"{name:<56}{row['none_cold']['median_ms']:>10.0f}{row['road_cold']['median_ms']:>8.0f}"
              f"{row['cold_road_over_none']:>7.2f}{row['none_warm']['median_ms']:>10.0f}"
              f"{row['road_warm']['median_ms']:>8.0f}{row['warm_road_over_none']:>7.2f}"
              f"{row['none_J1']:>11.4g}{row['road_J1']:>11.4g}{row['road_leaves_by_m']:>9.3f}", flush=True)
    meta = {"python": platform.python_version(), "date": time.strftime("%Y-%m-%d %H:%M"), "repeats": args.repeats}
    args.out.write_text(json.dumps({"meta": meta, "files": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
