"""What the routes call: service limits, scenario references and severity maps.

Routes stay thin; this module translates between request bodies and ``planner``.
It never computes severity itself (``planner.formulation.evaluate.severity_field`` does).
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from app.imports import IMPORTS
from app.schemas import Grid, ScenarioRef, SeverityMapRequest
from app.settings import Limits
from app.store import ScenarioStore
from planner import Scenario, ScenarioError, parse_scenario
from planner.formulation.evaluate import severity_field

COLOUR_MAP = "viridis"
SEVERITY_UNITS = "C * m/s (severity constant times relative speed, eq. 6)"


class LimitExceeded(ValueError):
    """A service limit is exceeded; ``problems`` are ``(field_path, rule)`` pairs like ScenarioError's."""

    def __init__(self, problems: list[tuple[str, str]]) -> None:
        self.problems = problems
        super().__init__("; ".join(f"{p}: {m}" for p, m in problems))


def scenario_limit_problems(scenario: Scenario, limits: Limits, prefix: str = "") -> list[tuple[str, str]]:
    """The service limits the scenario model does not enforce itself (or enforces more loosely)."""
    out = []
    if len(scenario.obstacles) > limits.max_obstacles:
        out.append((prefix + "obstacles",
                    f"at most {limits.max_obstacles} obstacles (service limit); got {len(scenario.obstacles)}"))
    if scenario.horizon.steps > limits.max_steps:
        out.append((prefix + "horizon.steps", f"at most {limits.max_steps} steps (service limit)"))
    if scenario.horizon.duration > limits.max_duration_s:
        out.append((prefix + "horizon.duration", f"at most {limits.max_duration_s:g} s (service limit)"))
    return out


def check_scenario(scenario: Scenario, limits: Limits, prefix: str = "") -> Scenario:
    problems = scenario_limit_problems(scenario, limits, prefix)
    if problems:
        raise LimitExceeded(problems)
    return scenario


def check_grid(grid: Grid, limits: Limits) -> tuple[int, int]:
    nx, ny = grid.axes()
    if nx * ny > limits.max_grid_cells:
        raise LimitExceeded([("grid.resolution", (
            f"the grid has {nx} x {ny} = {nx * ny} points; at most {limits.max_grid_cells} "
            "(service limit): coarsen the resolution or shrink the bounds"))])
    return nx, ny


def resolve_ref(ref: ScenarioRef, store: ScenarioStore) -> Scenario:
    """The stored scenario ``ref`` names, with its overrides applied and validated again."""
    stored = store.get(ref.scenario_id, ref.revision)
    assert stored.scenario is not None
    overrides = ref.model_dump(exclude_none=True, include={"severity_table", "epsilon", "horizon", "principle"})
    if not overrides:
        return stored.scenario
    data: dict[str, Any] = stored.scenario.to_json_dict()
    if "horizon" in overrides:
        data["horizon"] = {**data["horizon"], **overrides.pop("horizon")}
    data.update(overrides)
    return parse_scenario(data)


def severity_grid(req: SeverityMapRequest, limits: Limits) -> dict[str, Any]:
    """The severity map as JSON-ready lists (rows along y)."""
    check_scenario(req.scenario, limits, "scenario.")
    nx, ny = check_grid(req.grid, limits)
    xs = req.grid.x[0] + req.grid.resolution * np.arange(nx)
    ys = req.grid.y[0] + req.grid.resolution * np.arange(ny)
    gx, gy = np.meshgrid(xs, ys)
    field = severity_field(req.scenario, req.t, gx, gy, req.ego_speed, req.ego_heading)
    if not np.all(np.isfinite(field)):
        raise ScenarioError([("scenario", "the severity map is not finite for these inputs")])
    ego = req.scenario.ego
    return {
        "t": req.t,
        "x": xs.tolist(),
        "y": ys.tolist(),
        "severity": field.tolist(),
        "max": float(field.max()) if field.size else 0.0,
        "ego_speed": ego.speed if req.ego_speed is None else req.ego_speed,
        "ego_heading": ego.heading if req.ego_heading is None else req.ego_heading,
        "units": SEVERITY_UNITS,
    }


def severity_png(req: SeverityMapRequest, grid: dict[str, Any], vmax: float | None = None) -> tuple[bytes, float]:
    """A PNG of the map with axes in metres and a colour bar (viridis, 0 .. ``vmax``); returns (png, vmax)."""
    from matplotlib.figure import Figure  # the OO API: no pyplot state, safe in worker threads

    from planner.io.figure_text import AS_TYPED

    field = np.asarray(grid["severity"], dtype=float)
    top = float(vmax) if vmax is not None else (grid["max"] if grid["max"] > 0 else 1.0)
    xs, ys = grid["x"], grid["y"]
    res = req.grid.resolution
    span_x, span_y = xs[-1] - xs[0] + res, ys[-1] - ys[0] + res
    width = 9.0
    height = min(9.0, max(3.0, (width - 1.8) * span_y / span_x + 1.2))  # axes about the grid's aspect
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    ax = fig.add_subplot()
    im = ax.imshow(field, origin="lower", cmap=COLOUR_MAP, vmin=0.0, vmax=top, interpolation="nearest",
                   extent=(xs[0] - res / 2, xs[-1] + res / 2, ys[0] - res / 2, ys[-1] + res / 2))
    bar = fig.colorbar(im, ax=ax)
    bar.set_label(r"total severity $\sum_i C_i\,V_{r,i}\,f_i$ (eq. 6)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    ax.set_title(f"{req.scenario.name[:60]}: severity map at t = {req.t:g} s, ego {grid['ego_speed']:g} m/s\n"
                 f"colour scale: viridis, 0 (dark) to {top:.4g} (yellow)", fontsize=10, **AS_TYPED)  # the name as typed
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue(), top


def import_file(data: bytes, name: str, **kwargs: Any) -> Scenario:
    """``planner.io.commonroad.import_commonroad`` for an untrusted upload, read in an import worker
    process (:data:`app.imports.IMPORTS`: memory and time capped, a few at once): every way a file
    can be unreadable is a :class:`ScenarioError` (a 422) naming the file, never a 500 or a hang;
    :class:`app.imports.ImportsBusy` when no worker can take it now."""
    return parse_scenario(IMPORTS.run(data, name, kwargs), name)
