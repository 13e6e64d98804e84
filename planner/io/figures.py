"""Figures of a plan, after the paper's Figures 6 and 9–12 (matplotlib, headless Agg backend)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patches  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402

from planner.io.figure_text import AS_TYPED, as_typed  # noqa: E402
from planner.model.scenario import Obstacle, Scenario  # noqa: E402
from planner.result import PlanResult  # noqa: E402

KIND_COLOURS = {
    "pedestrian": "#d62728",
    "bicycle": "#e377c2",
    "car": "#1f77b4",
    "bus": "#ff7f0e",
    "truck": "#8c564b",
    "bus_station": "#bcbd22",
    "building": "#7f7f7f",
    "tree": "#2ca02c",
    "unknown": "#9467bd",
}
AREA_COLOURS = {
    "road": "#d9d9d9", "sidewalk": "#f2efe6", "crosswalk": "#ffffff", "grass": "#dcefd2", "parking": "#cfd8dc",
}


def _label_position(x: float, y: float, step: float, placed: list[tuple[float, float]]) -> tuple[float, float]:
    """Move a label by ``step`` until it clears the labels already placed (about 4 m wide, 1.6 m tall)."""
    while any(abs(x - px) < 4.0 and abs(y - py) < 1.6 for px, py in placed):
        y += step
    placed.append((x, y))
    return x, y


def draw_obstacle(ax: Axes, o: Obstacle, scenario: Scenario, t_end: float,
                  placed: list[tuple[float, float]]) -> None:
    """Draw ``o`` at its initial pose, an arrow to where it is at ``t_end`` [s], and its id and C as a
    label placed clear of the labels in ``placed`` (which it extends)."""
    colour = KIND_COLOURS[o.kind.value]
    a, b = o.semi_axes
    if o.shape == "rectangle":
        c, s = math.cos(o.heading), math.sin(o.heading)
        corner = (o.position[0] - a * c + b * s, o.position[1] - a * s - b * c)
        art: patches.Patch = patches.Rectangle(corner, o.length, o.width, angle=math.degrees(o.heading),
                                               facecolor=colour, alpha=0.55, edgecolor="black", lw=0.6)
    else:
        art = patches.Ellipse(o.position, o.length, o.width, angle=math.degrees(o.heading),
                              facecolor=colour, alpha=0.75, edgecolor="black", lw=0.6)
    ax.add_patch(art)
    x, y, *_ = o.states(np.array([0.0, t_end]))
    if abs(x[1] - x[0]) + abs(y[1] - y[0]) > 0.05:
        ax.annotate("", xy=(x[1], y[1]), xytext=(x[0], y[0]),
                    arrowprops={"arrowstyle": "->", "color": colour, "alpha": 0.7, "lw": 1.2})
    # labels go away from the ego's line: above the objects north of it, below those south of it
    above = o.position[1] >= scenario.ego.position[1]
    edge = o.position[1] + (b if above else -b)
    lx, ly = _label_position(o.position[0], edge + (0.4 if above else -0.4), 1.6 if above else -1.6, placed)
    if abs(ly - edge) > 0.5:  # moved away from its object: a thin leader line
        ax.plot([o.position[0], lx], [edge, ly], color="#777777", lw=0.4, zorder=2)
    ax.text(lx, ly, f"{o.id}\nC={scenario.severity_value(o):g}", fontsize=6, ha="center",
            va="bottom" if above else "top",
            bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "alpha": 0.7, "edgecolor": "none"}, **AS_TYPED)


def draw_scene(ax: Axes, scenario: Scenario) -> None:
    """The map (areas, markings, road edges) and every obstacle with its label (:func:`draw_obstacle`)."""
    for area in scenario.map.areas:
        colour = AREA_COLOURS[area.kind]
        ax.add_patch(patches.Polygon(area.polygon, closed=True, facecolor=colour, edgecolor="none", zorder=0))
    for mk in scenario.map.markings:
        xs, ys = zip(*mk.points, strict=True)
        ax.plot(xs, ys, color="white", lw=1.2, ls="--" if mk.style == "dashed" else "-", zorder=1)
    for edge in scenario.map.road_edges:
        xs, ys = zip(*edge, strict=True)
        ax.plot(xs, ys, color="#555555", lw=1.0, zorder=1)
    t_end = scenario.horizon.duration
    placed: list[tuple[float, float]] = []
    for o in sorted(scenario.obstacles, key=lambda o: abs(o.position[1] - scenario.ego.position[1])):
        draw_obstacle(ax, o, scenario, t_end, placed)


def plot_paths(scenario: Scenario, result: PlanResult, path: Path) -> None:
    """Fig. 6: the scene, the level-2 plan, the level-1 plan and the other local minima found."""
    ext_x = [o.position[0] for o in scenario.obstacles] + [float(v) for v in result.level2.states[:, 0]]
    ext_y = [o.position[1] for o in scenario.obstacles] + [float(v) for v in result.level2.states[:, 1]]
    xlim = (min(ext_x) - 8, max(ext_x) + 8)
    ylim = (min(ext_y) - 6, max(ext_y) + 6)
    height = min(max(11.0 * (ylim[1] - ylim[0]) / (xlim[1] - xlim[0]) + 0.8, 4.0), 10.0)
    fig, ax = plt.subplots(figsize=(11, height))
    draw_scene(ax, scenario)
    for i, c in enumerate(result.candidates):
        ax.plot(c.trajectory.states[:, 0], c.trajectory.states[:, 1], color="#444444", lw=0.7, alpha=0.35,
                label="other local minima found" if i == 0 else None)
    ax.plot(result.level1.states[:, 0], result.level1.states[:, 1], color="#2ca02c", lw=1.5, ls="--",
            label=f"level 1: least severity, J1* = {result.J1_level1:.4g}")
    ax.plot(result.level2.states[:, 0], result.level2.states[:, 1], color="black", lw=2.5,
            label=f"level 2 (plan): least steering, J2 = {result.J2_level2:.3g} rad²s")
    ego = scenario.ego
    ax.plot(*ego.position, marker="o", color="black")
    ax.text(ego.position[0], ego.position[1] - 1.2, "ego start", fontsize=7, ha="center")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{scenario.name}: planned path ({result.status})", **AS_TYPED)
    ax.legend(loc="best", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_severity(scenario: Scenario, result: PlanResult, path: Path, top: int = 6) -> None:
    """Fig. 9: collision severity cs_i(t) (eq. 6) along the plan, per obstacle, and the total."""
    fig, ax = plt.subplots(figsize=(8, 4))
    sev = result.severity
    ranked = sorted(sev.by_obstacle, key=lambda k: -float(sev.by_obstacle[k].max(initial=0.0)))
    styles = ["-", "--", ":", "-."]
    for i, k in enumerate(k for k in ranked[:top] if sev.by_obstacle[k].max(initial=0.0) > 1e-6):
        o = scenario.obstacle(k)
        # colour by kind (as in the path figure), line style tells obstacles of one kind apart
        ax.plot(sev.t, sev.by_obstacle[k], color=KIND_COLOURS[o.kind.value], ls=styles[i % len(styles)], lw=1.5,
                label=f"{k} ({o.kind.value}, C={scenario.severity_value(o):g})", zorder=2)
    ax.plot(sev.t, sev.total, color="black", lw=2.5, alpha=0.45, label="total", zorder=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("collision severity cs = C·V_r·f_d")
    ax.set_title("Collision severity along the planned path")
    as_typed(ax.legend(fontsize=7))  # obstacle ids
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _plot_series(path: Path, title: str, ylabel: str, series: list[tuple[Any, Any, str, bool]]) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for x, y, label, steps in series:
        if steps:
            ax.step(x, y, where="post", label=label, lw=1.3)
        else:
            ax.plot(x, y, label=label, lw=1.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def write_figures(scenario: Scenario, result: PlanResult, out: Path) -> list[Path]:
    """All figures as PNG files in ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    tr = result.level2
    t, tu = tr.t, list(tr.t[:-1]) + [tr.t[-1]]
    u_ext = list(tr.controls[:, 1]) + [tr.controls[-1, 1]]
    a_ext = list(tr.controls[:, 0]) + [tr.controls[-1, 0]]
    files: dict[str, Callable[[Path], None]] = {
        "paths.png": lambda p: plot_paths(scenario, result, p),
        "severity.png": lambda p: plot_severity(scenario, result, p),
        "steering.png": lambda p: _plot_series(p, "Steering angle (Fig. 10)", "[rad]", [
            (t, tr.states[:, 4], "steering angle δ", False), (tu, u_ext, "steering command δ_s", True)]),
        "velocity.png": lambda p: _plot_series(p, "Velocity (Fig. 11)", "v [m/s]", [(t, tr.states[:, 3], "v", False)]),
        "acceleration.png": lambda p: _plot_series(p, "Acceleration (Fig. 12)", "a [m/s²]", [(tu, a_ext, "a", True)]),
    }
    paths = []
    for name, draw in files.items():
        p = out / name
        draw(p)
        paths.append(p)
    return paths
