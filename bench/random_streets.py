"""Seeded random streets for an independent check of globality (``bench/global_check.py``).

The stress scenarios were made by the planner's authors, who knew which layouts the planner finds
hard; these are not chosen at all: a straight street, an ego at 8-14 m/s with one of the three ego
models of ``scenarios/stress`` (paper-literal point, dry road with 3 discs, icy road), and 8-16
obstacles drawn ahead of it (x 8-30 m, y -5..3 m: pedestrians standing or walking, parked, crossing
or oncoming cars, buses, bus stations) between the two building fronts, severity setting 1 or 2.
Obstacles within 5 m of the ego's start are dropped.  A seed always gives the same street::

    python bench/random_streets.py --out /tmp/streets 201 202 203
    python bench/global_check.py --methods global --reference /tmp/streets/reference.json --write /tmp/streets/*.json

Measured results: docs/performance.md.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scenarios" / "stress"))

from build_stress_scenarios import (  # noqa: E402
    EGO_DRY,
    EGO_ICY,
    EGO_LITERAL,
    EPSILON,
    HORIZON,
    _buildings,
    _car,
    _obs,
    _ped,
)

from planner import Scenario, parse_scenario, save_scenario  # noqa: E402
from planner.model.presets import SEVERITY_PRESETS  # noqa: E402


def random_street(seed: int, count: tuple[int, int] = (8, 16), x_range: tuple[float, float] = (8.0, 30.0),
                  y_range: tuple[float, float] = (-5.0, 3.0)) -> Scenario:
    """The street of ``seed`` (see the module docstring)."""
    r = random.Random(seed)
    ego = {**r.choice([EGO_LITERAL, EGO_DRY, EGO_ICY]), "speed": r.uniform(8.0, 14.0)}
    obstacles: list[dict[str, Any]] = []
    for i in range(r.randint(*count)):
        x, y = r.uniform(*x_range), r.uniform(*y_range)
        kind = r.choice(["pedestrian", "pedestrian", "car", "car", "bus", "bus_station"])
        if kind == "pedestrian":
            speed = r.choice([0, 0, 1.2, 1.5])
            obstacles.append(_ped(f"p{i}", x, y, r.choice([math.pi / 2, -math.pi / 2, 0.0]), speed))
        elif kind == "car":
            speed = r.choice([0, 0, 5, 8])
            obstacles.append(_car(f"c{i}", x, y, r.choice([0.0, math.pi, math.pi / 2]), speed))
        elif kind == "bus":
            obstacles.append(_obs(f"b{i}", "bus", x, y, r.choice([0.0, math.pi]), r.choice([0, 0, 4]),
                                  shape="rectangle", length=12.0, width=2.5))
        else:
            obstacles.append(_obs(f"s{i}", "bus_station", x, r.choice([-7.5, 5.0]), 0.0,
                                  shape="rectangle", length=4.0, width=1.5))
    start = (float(ego["position"][0]), float(ego["position"][1]))
    obstacles = [o for o in obstacles if math.dist(o["position"], start) > 5.0]
    return parse_scenario({
        "schema_version": 1, "name": f"random street {seed}",
        "description": "a seeded random street (bench/random_streets.py), for the independent globality check",
        "horizon": HORIZON, "ego": ego, "epsilon": EPSILON, "obstacles": obstacles + _buildings(),
        "severity_table": SEVERITY_PRESETS["setting_1" if seed % 2 else "setting_2"],
    })


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("seeds", nargs="+", type=int)
    ap.add_argument("--out", type=Path, required=True, help="directory for random_street_SEED.json")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        sc = random_street(seed)
        path = args.out / f"random_street_{seed}.json"
        save_scenario(sc, path)
        print(f"{path}: {len(sc.obstacles)} obstacles, footprint {sc.ego.footprint}, "
              f"lateral limit {sc.ego.lateral_accel_limit}")


if __name__ == "__main__":
    main()
