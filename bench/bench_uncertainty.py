"""Uncertain obstacle positions: what the parts cost and how close they come (docs/uncertainty.md).

* **Time**: for each paper scenario, a cold plan and a warm re-plan (after the obstacle a participant
  would drag moved 1 m, as ``bench_planner.py``) of the scene as it is against the same scene with an
  uncertain position on its three largest contributors (sigma [0.3, 0.3] m, growth [0.2, 0.2] m/s),
  the two timed in turn, pair by pair; medians and the median of the pairs' ratios.
* **Accuracy**: each obstacle's expected term of J1 by its parts (``fine_j1_by_obstacle``) against a
  Monte-Carlo expectation (standard error below 1 %), for circle, ellipse and rectangle, paths that
  hit, graze and pass near, sigma a tenth of the obstacle, as large as the obstacle, and growing;
  and the same against the number of strata per dimension and against tensor Gauss-Hermite rules,
  the trade-off that chose :data:`planner.formulation.uncertainty.NODE_RULE`.

    PYTHONPATH=. python bench/bench_uncertainty.py --out bench/results/uncertainty_results.json
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from planner import PlanResult, Scenario, load_scenario, plan
from planner.formulation import uncertainty as unc
from planner.formulation.evaluate import fine_j1_by_obstacle, fine_states, footprint_of, obstacle_geometry
from planner.formulation.geometry import shape_code
from planner.formulation.problem import j1_quadrature
from planner.model.scenario import parse_scenario
from planner.model.severity import obstacle_severity
from planner.runtime.problem_cache import DEFAULT_CACHE

ROOT = Path(__file__).resolve().parents[1]
PAPER = ["scenario1.json", "scenario2.json", "scenario2_child.json"]
SIGMA, GROWTH = (0.3, 0.3), (0.2, 0.2)
SHAPES = {
    "circle": {"kind": "pedestrian", "shape": "circle", "length": 0.6, "width": 0.6},
    "ellipse": {"kind": "car", "shape": "ellipse", "length": 4.0, "width": 1.6},
    "rectangle": {"kind": "car", "shape": "rectangle", "length": 4.5, "width": 1.8},
}
HEADING = 0.5


# --------------------------------------------------------------------------- time


def with_uncertainty(sc: Scenario, ids: set[str]) -> Scenario:
    data = sc.model_dump(mode="json")
    for o in data["obstacles"]:
        if o["id"] in ids:
            o["uncertainty"] = {"sigma": list(SIGMA), "growth": list(GROWTH)}
    return Scenario.model_validate(data)


def dragged(sc: Scenario, top: list[str]) -> Scenario:
    """``sc`` with the obstacle a participant would drag (the largest contributor that is no
    building) moved 1 m across the road."""
    movable = [o for o in sc.obstacles if o.kind.value not in ("building", "bus_station")]
    target = min(movable, key=lambda o: top.index(o.id) if o.id in top else len(top))
    return sc.with_obstacle_moved(target.id, 0.0, 1.0)


def _timed(fn: Any) -> tuple[float, PlanResult]:
    t = time.perf_counter()
    got = fn()
    return time.perf_counter() - t, got


@contextmanager
def strata_rule(n: int | None) -> Iterator[None]:
    """Within it, every uncertain dimension has ``n`` strata (None: :data:`NODE_RULE`'s)."""
    saved = unc.NODE_RULE, unc.MAX_NODES
    if n is not None:
        unc.NODE_RULE, unc.MAX_NODES = (), n
    try:
        yield
    finally:
        unc.NODE_RULE, unc.MAX_NODES = saved


VARIANTS: dict[str, int | None] = {"certain": None, "uncertain": None, "uncertain_3_strata": 3}
"""The scenes timed: as it is, sigma on three obstacles with the chosen rule, and with 3 strata."""


def bench_time(name: str, repeats: int) -> dict[str, Any]:
    sc = load_scenario(ROOT / "scenarios" / name)
    base = plan(sc)
    top = [oid for oid, _, _ in base.top_contributors(len(sc.obstacles))]
    scenes = {k: sc if k == "certain" else with_uncertainty(sc, set(top[:3])) for k in VARIANTS}
    out: dict[str, Any] = {"scenario": name, "uncertain_obstacles": top[:3],
                           "parts": {o.id: unc.part_count(scenes["uncertain"], o)
                                     for o in scenes["uncertain"].obstacles if o.id in top[:3]}}
    times: dict[str, list[float]] = {f"{k}_{w}": [] for k in scenes for w in ("cold", "warm")}
    bases = {}
    for k, s in scenes.items():
        with strata_rule(VARIANTS[k]):
            bases[k] = plan(s)  # builds each problem once
    moved = {k: dragged(s, top) for k, s in scenes.items()}
    for _ in range(repeats):
        for k, s in scenes.items():
            with strata_rule(VARIANTS[k]):
                DEFAULT_CACHE.forget_global_stages()
                dt, got = _timed(lambda s=s: plan(s))
                times[f"{k}_cold"].append(dt)
                out[f"J1_{k}"] = got.J1_level1
                out[f"status_{k}"] = f"{got.status} (level 2: {got.info.get('level2_solver', '')})"
                DEFAULT_CACHE.forget_global_stages()
                plan(s)  # the stage cache holds the plan before the drag
                dt, _ = _timed(lambda k=k: plan(moved[k], previous=bases[k]))
                times[f"{k}_warm"].append(dt)
    for w in ("cold", "warm"):
        for k in scenes:
            out[f"{w}_{k}_ms"] = 1000 * statistics.median(times[f"{k}_{w}"])
            out[f"{w}_{k}_ratio"] = statistics.median(
                u / c for u, c in zip(times[f"{k}_{w}"], times[f"certain_{w}"], strict=True))
        out[f"{w}_ratio"] = out[f"{w}_uncertain_ratio"]
    return out


# --------------------------------------------------------------------------- accuracy


def scene(shape: str, lateral: float, sigma: tuple[float, float], growth: tuple[float, float]) -> Scenario:
    o = {"id": "o", **SHAPES[shape], "position": [12.0, lateral], "heading": HEADING, "fuzziness": 0.5,
         "uncertainty": {"sigma": list(sigma), "growth": list(growth)}}
    return parse_scenario({"name": "uncertainty bench", "horizon": {"duration": 2.0, "steps": 20},
                           "ego": {"position": [0.0, 0.0], "heading": 0.0, "speed": 10.0},
                           "severity_table": "setting_1", "obstacles": [o]})


def half_across(shape: str) -> float:
    sc = scene(shape, 0.0, (0.0, 0.0), (0.0, 0.0))
    g = obstacle_geometry(sc.obstacles[0], footprint_of(sc.ego))
    c, s = abs(math.cos(HEADING)), abs(math.sin(HEADING))
    return g.a * s + g.b * c if shape == "rectangle" else math.hypot(g.a * s, g.b * c)


def levels(shape: str) -> dict[str, tuple[tuple[float, float], tuple[float, float]]]:
    length, width = float(SHAPES[shape]["length"]), float(SHAPES[shape]["width"])  # type: ignore[arg-type]
    return {"small": ((0.1 * length, 0.1 * width), (0.0, 0.0)), "obstacle": ((length, width), (0.0, 0.0)),
            "growth": ((0.0, 0.0), (0.5 * length, 0.5 * width))}


def monte_carlo(sc: Scenario, controls: np.ndarray) -> tuple[float, float]:
    t, xs = fine_states(sc, controls, 10)
    for n in (8000, 32000, 96000):
        mean, se = unc.monte_carlo_j1(sc, sc.obstacles[0], t, xs, n, seed=7)
        if se < 0.01 * mean:
            break
    return mean, se


def fixed_rule_j1(sc: Scenario, controls: np.ndarray, xi: np.ndarray, w: np.ndarray) -> float:
    """The obstacle's expected term by a fixed rule (nodes ``xi`` (K, 2), weights ``w``) on the MC's grid."""
    o = sc.obstacles[0]
    fp = footprint_of(sc.ego)
    g = obstacle_geometry(o, fp)
    t, xs = fine_states(sc, controls, 10)
    s = unc.displaced_samples(o, t, xi)
    cs = np.asarray(obstacle_severity(shape_code(o), xs[:, 0], xs[:, 1], xs[:, 2], xs[:, 3], fp.offsets,
                                      s[..., 0], s[..., 1], s[..., 2], s[..., 3], s[..., 4], s[..., 5],
                                      g.a, g.b, g.d, sc.severity_value(o)))
    return float(sum(wk * j1_quadrature(r * r, t[1] - t[0], rule="simpson") for wk, r in zip(w, cs, strict=True)))


def gauss_hermite(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.hermite_e.hermegauss(n)
    xi = np.stack(np.meshgrid(x, x, indexing="ij"), axis=-1).reshape(-1, 2)
    return xi, np.outer(w, w).reshape(-1) / w.sum() ** 2


def forced_strata(sc: Scenario, controls: np.ndarray, n: int) -> float:
    """The parts' expected term with ``n`` strata per dimension (instead of :data:`NODE_RULE`'s)."""
    with strata_rule(n):
        return fine_j1_by_obstacle(sc, controls)["o"]


def bench_accuracy() -> list[dict[str, Any]]:
    rows = []
    for shape in SHAPES:
        edge = half_across(shape)
        for level, (sigma, growth) in levels(shape).items():
            s_pass = math.hypot(*(s + g * 1.2 for s, g in zip(sigma, growth, strict=True))) / math.sqrt(2.0)
            for path, lateral in (("hit", 0.0), ("graze", edge), ("near", edge + 0.5 * s_pass),
                                  ("near_1sigma", edge + s_pass)):
                sc = scene(shape, lateral, sigma, growth)
                controls = np.zeros((sc.horizon.steps, 2))
                mc, se = monte_carlo(sc, controls)
                g = obstacle_geometry(sc.obstacles[0], footprint_of(sc.ego))
                sa, sc_ = unc.largest_sigma(sc.obstacles[0].uncertainty, sc.horizon.duration)  # type: ignore[arg-type]
                row: dict[str, Any] = {
                    "shape": shape, "sigma": level, "path": path, "ratio": [sa / g.a, sc_ / g.b],
                    "parts": unc.part_count(sc, sc.obstacles[0]), "mc": mc, "mc_se": se / mc,
                    "error": fine_j1_by_obstacle(sc, controls)["o"] / mc - 1.0,
                    "error_by_strata": {n: forced_strata(sc, controls, n) / mc - 1.0 for n in (2, 3, 4, 5)},
                    "error_gauss_hermite": {n: fixed_rule_j1(sc, controls, *gauss_hermite(n)) / mc - 1.0
                                            for n in (3, 5, 9)},
                }
                rows.append(row)
                print(f"{shape:<10}{level:<9}{path:<12}parts {row['parts']:>3}  error {100 * row['error']:+6.1f} %  "
                      f"(MC se {100 * row['mc_se']:.2f} %)  strata 2-5: "
                      + " ".join(f"{100 * e:+5.1f}" for e in row["error_by_strata"].values())
                      + "  GH 3,5,9: " + " ".join(f"{100 * e:+6.1f}" for e in row["error_gauss_hermite"].values()),
                      flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "uncertainty_results.json")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--skip-time", action="store_true")
    ap.add_argument("--skip-accuracy", action="store_true")
    args = ap.parse_args()
    out: dict[str, Any] = {"machine": platform.processor() or platform.machine(), "python": platform.python_version(),
                           "sigma": SIGMA, "growth": GROWTH, "node_rule": unc.NODE_RULE, "max_nodes": unc.MAX_NODES}
    if not args.skip_time:
        out["time"] = []
        for name in PAPER:
            row = bench_time(name, args.repeats)
            out["time"].append(row)
            print(f"{name:<22} parts {row['parts']}  cold {row['cold_certain_ms']:.0f} -> "
                  f"{row['cold_uncertain_ms']:.0f} ms (x{row['cold_ratio']:.2f}; 3 strata "
                  f"x{row['cold_uncertain_3_strata_ratio']:.2f})  warm {row['warm_certain_ms']:.0f} -> "
                  f"{row['warm_uncertain_ms']:.0f} ms (x{row['warm_ratio']:.2f}; 3 strata "
                  f"x{row['warm_uncertain_3_strata_ratio']:.2f})", flush=True)
    if not args.skip_accuracy:
        out["accuracy"] = bench_accuracy()
        out["worst_error"] = max(abs(r["error"]) for r in out["accuracy"] if r["path"] != "near_1sigma")
    args.out.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
