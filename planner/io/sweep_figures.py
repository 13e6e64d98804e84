"""Figures of sweeps and comparisons (matplotlib's object API, headless, thread-safe).

* :func:`decision_map`: a 2-axis sweep as a map; colour = the obstacle with the largest share of
  J1 ("what the car hits") or the manoeuvre class; contours of J1*; the paper's settings and
  conditions marked where they lie on the axes.
* :func:`sweep_curve`: a 1-axis sweep as curves of J1*, J1 and J2 (for ε: the price of caution).
* :func:`compare_figures`: two plans side by side, after the paper's Figures 13 and 16–18.

The figures take a finished :class:`planner.studies.sweep_result.SweepResult` and draw; the CLI and the
service call them (``studies`` never imports ``io``).
"""

from __future__ import annotations

import io
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from planner.io.figure_text import AS_TYPED, as_typed
from planner.studies.sweep_spec import Axis, axis_label, paper_marks, paper_points, parse_axis_path

if TYPE_CHECKING:
    from matplotlib.axis import Axis as MplAxis

    from planner.model.scenario import Scenario
    from planner.result import PlanResult
    from planner.studies.sweep_result import SweepResult

PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94"]


def _edges(v: np.ndarray, log: bool, floor: float | None = None) -> np.ndarray:
    """Cell edges around the values ``v`` (midpoints; the ends mirrored), none below ``floor``."""
    w = np.log(v) if log else np.asarray(v, dtype=float)
    if w.size == 1:
        e = np.array([w[0] - 0.5, w[0] + 0.5]) if not log else np.array([w[0] - 0.1, w[0] + 0.1])
    else:
        mid = (w[1:] + w[:-1]) / 2
        e = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
    if not log and floor is not None:
        e[0] = max(e[0], floor)
    return np.exp(e) if log else e


NON_NEGATIVE = {"kind_severity", "obstacle_severity", "obstacle_sigma", "epsilon", "ego_speed"}
"""What a sweep's axis may set that cannot be negative: its map's cells stop at 0."""


def _floor(result: SweepResult, k: int) -> float | None:
    axis = result.spec.axes[k]
    return 0.0 if parse_axis_path(axis.path, result.scenario).kind in NON_NEGATIVE else None


TITLE_CHARS = 95
"""Characters of a title line on a full-size figure (fewer on a smaller one)."""


def swept_title(result: SweepResult, scale: float = 1.0) -> str:
    """What the figure shows, from the values swept (the scene's name may state a value the sweep
    replaces), in lines that fit a figure ``scale`` times the full size."""
    swept = " and ".join(axis_label(a, result.scenario) for a in result.spec.axes)
    return textwrap.fill(f"Over {swept}; the rest as in: {result.scenario.name[:60]}",
                         width=max(30, int(TITLE_CHARS * scale)))


def _is_log(result: SweepResult, k: int) -> bool:
    axis = result.spec.axes[k]
    return axis.scale == "log" and not axis.categorical


def _word_ticks(axis: Axis, ticks: MplAxis) -> None:
    """A categorical axis's words at its cells' positions (the principle's cells named, not numbered)."""
    if axis.categorical:
        ticks.set_ticks(axis.grid(), [str(w) for w in axis.settings()], **AS_TYPED)


LEGEND_WIDTH = 75
"""[characters] legend entries are wrapped to this width so that long manoeuvre names stay inside the figure."""


def _wrapped(label: str) -> str:
    return textwrap.fill(label, LEGEND_WIDTH, break_on_hyphens=False)


def level_format(levels: np.ndarray) -> Callable[[float], str]:
    """The contour-label format of ``levels``: 3 significant digits, more where fewer would print two
    levels alike (J1* of a sweep often spans 1 %: 24 700, 24 750, 24 800)."""
    for digits in range(3, 10):
        if len({f"{x:.{digits}g}" for x in levels}) == len(levels):
            break
    return lambda x: f"{x:.{digits}g}"


def _png(fig: Figure, path: Path | None) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    data = buf.getvalue()
    if path is not None:
        path.write_bytes(data)
    return data


def category_grid(result: SweepResult, by: str) -> tuple[np.ndarray, list[str]]:
    """The map's categories: per cell the index into the returned labels (NaN: not planned), by
    ``by`` ("dominant": the obstacle with the largest share of J1, or "manoeuvre"); label i has the
    colour ``PALETTE[i % len(PALETTE)]`` in every map."""
    labels: list[str] = []
    grid = np.full(result.spec.shape, np.nan)
    counts: dict[str, int] = {}
    for r in result.cells.values():
        lab = _category(result, r, by)
        counts[lab] = counts.get(lab, 0) + 1
    labels = sorted(counts, key=lambda k: -counts[k])
    for k, r in result.cells.items():
        grid[k] = labels.index(_category(result, r, by))
    return grid, labels


def _category(result: SweepResult, r: Any, by: str) -> str:
    if by == "manoeuvre":
        return str(r.manoeuvre)
    if r.dominant == "none":
        return "nothing: the path stays clear"
    o = result.scenario.obstacle(r.dominant)
    return f"{o.display_name} ({o.kind.value.replace('_', ' ')})"


def _j1_contours(ax: Any, result: SweepResult, v0: np.ndarray, v1: np.ndarray) -> None:
    """J1* contours over a two-axis map, labelled with their values (where J1* varies over 4 cells or more)."""
    j1 = result.grid_of(lambda r: r.J1_star)
    if not (np.isfinite(j1).sum() >= 4 and len(v0) > 1 and len(v1) > 1 and np.nanmax(j1) > np.nanmin(j1)):
        return
    lo, hi = np.nanmin(j1), np.nanmax(j1)
    levels = np.geomspace(max(lo, hi * 1e-4), hi, 5) if lo > 0 and hi / max(lo, 1e-300) > 20 else \
        np.linspace(lo, hi, 6)[1:-1]  # few lines: their written values must not overlap
    cs = ax.contour(v0, v1, np.ma.masked_invalid(j1.T), levels=levels, colors="black", linewidths=0.8, alpha=0.75)
    ax.clabel(cs, fmt=level_format(levels), fontsize=7)


def decision_map(result: SweepResult, by: str = "dominant", path: Path | None = None, scale: float = 1.0) -> bytes:
    """PNG of a two-axis sweep: colour by ``by`` ("dominant" obstacle or "manoeuvre"), J1* contours;
    ``scale`` < 1 a smaller figure with text of the same size (one shown in a narrow panel)."""
    if len(result.spec.axes) != 2:
        raise ValueError("a decision map needs two axes; use sweep_curve for one")
    ax0, ax1 = result.spec.axes
    v0, v1 = ax0.grid(), ax1.grid()
    log0, log1 = _is_log(result, 0), _is_log(result, 1)
    grid, labels = category_grid(result, by)
    colours = [PALETTE[i % len(PALETTE)] for i in range(len(labels))]
    shown = [_wrapped(lab) for lab in labels]
    fig = Figure(figsize=(9.5 * scale, (7.2 + 0.22 * sum(lab.count("\n") + 1 for lab in shown)) * scale),
                 layout="constrained")
    ax = fig.add_subplot()
    cmap = ListedColormap(colours)
    norm = BoundaryNorm(np.arange(len(labels) + 1) - 0.5, len(labels))
    ax.pcolormesh(_edges(v0, log0, _floor(result, 0)), _edges(v1, log1, _floor(result, 1)),
                  np.ma.masked_invalid(grid.T), cmap=cmap, norm=norm,
                  edgecolors="white", linewidth=0.3)
    if log0:
        ax.set_xscale("log")
    if log1:
        ax.set_yscale("log")
    numeric = not (ax0.categorical or ax1.categorical)  # no contours across words
    if numeric:
        _j1_contours(ax, result, v0, v1)
    at = [(r, (ax0.coordinate(r.values[0]), ax1.coordinate(r.values[1]))) for r in result.cells.values()]
    bad = [p for r, p in at if r.status in ("best_effort", "failed")]
    broken = [p for r, p in at if r.problems]
    if bad:
        ax.scatter([p[0] for p in bad], [p[1] for p in bad], marker="x", s=18, color="black", linewidths=0.8, zorder=4)
    if broken:
        ax.scatter([p[0] for p in broken], [p[1] for p in broken], marker="s", s=30,
                   facecolors="none", edgecolors="red", zorder=4)
    m0, m1 = paper_marks(result.scenario, ax0), paper_marks(result.scenario, ax1)
    for val, text in m0:
        if v0.min() <= val <= v0.max():
            ax.axvline(val, color="white", lw=1.6, ls="--", zorder=3)
            ax.axvline(val, color="black", lw=0.7, ls="--", zorder=3)
            ax.annotate(text, (val, 0.01), xycoords=("data", "axes fraction"), xytext=(3, 2),
                        textcoords="offset points", fontsize=7, rotation=90, ha="left", va="bottom",
                        bbox={"boxstyle": "round,pad=0.1", "fc": "white", "alpha": 0.7, "ec": "none"})
    for val, text in m1:
        if v1.min() <= val <= v1.max():
            ax.axhline(val, color="white", lw=1.6, ls="--", zorder=3)
            ax.axhline(val, color="black", lw=0.7, ls="--", zorder=3)
            ax.annotate(text, (0.99, val), xycoords=("axes fraction", "data"), xytext=(0, 3),
                        textcoords="offset points", fontsize=7, ha="right", va="bottom",
                        bbox={"boxstyle": "round,pad=0.1", "fc": "white", "alpha": 0.7, "ec": "none"})
    points = [(a, b, lab) for a, b, lab in paper_points(result.scenario, result.spec)
              if v0.min() <= a <= v0.max() and v1.min() <= b <= v1.max()]
    for a, b, lab in points:
        ax.plot(a, b, marker="*", ms=13, color="yellow", mec="black", mew=0.9, zorder=5)
        ax.annotate(lab, (a, b), xytext=(7, -12), textcoords="offset points", fontsize=8, zorder=6,
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "alpha": 0.85, "ec": "none"})
    ax.set_xlabel(axis_label(ax0, result.scenario), **AS_TYPED)
    ax.set_ylabel(axis_label(ax1, result.scenario), **AS_TYPED)
    _word_ticks(ax0, ax.xaxis)
    _word_ticks(ax1, ax.yaxis)
    what = "which obstacle takes the largest share of the collision severity J1" if by == "dominant" else \
        "which way the vehicle goes (manoeuvre class of the chosen path)"
    lines = "black lines: J1* (least total squared severity, eq. 12), " if numeric else ""
    ax.set_title(f"{swept_title(result, scale)}\nColour: {what}\n{lines}{len(result.cells)} plans", fontsize=9,
                 **AS_TYPED)
    handles: list[Any] = [Patch(facecolor=c, label=lab) for c, lab in zip(colours, shown, strict=True)]
    if numeric:
        handles.append(Line2D([], [], color="black", lw=0.8, label="contour of J1* (value written on it)"))
    if points:
        handles.append(Line2D([], [], marker="*", ls="", ms=11, color="yellow", mec="black",
                              label="the paper's cases (Table 1 settings, case study 2 conditions)"))
    if bad:
        handles.append(Line2D([], [], marker="x", ls="", color="black", label="plan is best effort or failed"))
    if broken:
        handles.append(Line2D([], [], marker="s", ls="", mfc="none", mec="red", label="fails a consistency check"))
    one_column = len(labels) > 3 or any("\n" in lab for lab in shown)
    as_typed(fig.legend(handles=handles, loc="outside lower center", fontsize=8, ncols=1 if one_column else 2,
                        frameon=False))
    return _png(fig, path)


def sweep_curve(result: SweepResult, path: Path | None = None, scale: float = 1.0) -> bytes:
    """PNG of a one-axis sweep: J1*, J1 of the chosen path and J2 against the axis, with class bands.

    For ``epsilon`` this is the price of caution: how much severity (J1 - J1*) level 2 may spend
    for how much less steering (J2), on a log axis with the scenario's ε marked.
    """
    axis = result.spec.axes[0]
    recs = result.ordered()
    x = np.array([axis.coordinate(r.values[0]) for r in recs])
    order = np.argsort(x)
    x = x[order]
    recs = [recs[i] for i in order]
    log = not axis.categorical and (axis.scale == "log" or (axis.path == "epsilon" and x.min() > 0
                                                             and x.max() / x.min() > 50))
    line = "" if axis.categorical else "-"  # words: points, no line between them
    fig = Figure(figsize=(9 * scale, 6.2 * scale), layout="constrained")
    ax, strip = fig.subplots(2, 1, height_ratios=[5, 1], sharex=True)
    j1s = np.array([r.J1_star for r in recs])
    j1 = np.array([r.J1 for r in recs])
    j2 = np.array([r.J2 for r in recs])
    worst = np.array([r.J1_worst for r in recs])
    ms = 6 if axis.categorical else 3
    ax.plot(x, j1s, line + "o", ms=ms, color="#1f77b4", label="J1* (level 1's path: total squared severity)")
    ax.plot(x, j1, line + "s", ms=ms, color="#17becf", label="J1 of the chosen path (level 2, ≤ J1* + ε)")
    ax.plot(x, worst, line + "D", ms=ms, color="#9467bd",
            label="J1_worst of the chosen path (its largest single obstacle's term)")
    ax.set_ylabel("J1 [C² m²/s²·s]")
    ax2 = ax.twinx()
    ax2.plot(x, j2, line + "^", ms=ms, color="#d62728", label="J2 (level 2: steering effort, eq. 15)")
    ax2.set_ylabel("J2 [rad² s]", color="#d62728")
    if log:
        ax.set_xscale("log")
    for val, text in paper_marks(result.scenario, axis):
        if x.min() <= val <= x.max():
            ax.axvline(val, color="black", ls="--", lw=0.8)
            ax.annotate(text, (val, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -12),
                        textcoords="offset points", fontsize=8)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    title = "The price of caution: severity against steering as ε grows" if axis.path == "epsilon" else \
        "What changes with it"
    ax.set_title(f"{swept_title(result, scale)}\n{title}", fontsize=9, **AS_TYPED)
    labels: list[str] = []
    for r in recs:
        if r.manoeuvre not in labels:
            labels.append(r.manoeuvre)
    edges = _edges(x, log, _floor(result, 0))
    for k, r in enumerate(recs):
        strip.axvspan(edges[k], edges[k + 1], color=PALETTE[labels.index(r.manoeuvre) % len(PALETTE)])
    strip.set_yticks([])
    strip.set_ylabel("manoeuvre", fontsize=8)
    strip.set_xlabel(axis_label(axis, result.scenario), **AS_TYPED)
    _word_ticks(axis, strip.xaxis)
    as_typed(strip.legend(handles=[Patch(facecolor=PALETTE[i % len(PALETTE)], label=_wrapped(lab))
                                   for i, lab in enumerate(labels)],
                          fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.9), ncols=1, frameon=False))
    return _png(fig, path)


def write_sweep(result: SweepResult, out: Path) -> list[Path]:
    """Every file of a sweep in ``out``: its data (:meth:`SweepResult.write`) and, where a cell was
    planned, its maps (:func:`write_sweep_figures`)."""
    written = result.write(out)
    if result.cells:
        written += write_sweep_figures(result, out)
    return written


def write_sweep_figures(result: SweepResult, out: Path) -> list[Path]:
    """The sweep's PNGs in ``out``: two decision maps (2 axes) or the curve (1 axis)."""
    out.mkdir(parents=True, exist_ok=True)
    if len(result.spec.axes) == 2:
        files = [out / "decision_map.png", out / "manoeuvre_map.png"]
        decision_map(result, "dominant", files[0])
        decision_map(result, "manoeuvre", files[1])
        return files
    f = out / "sweep_curve.png"
    sweep_curve(result, f)
    return [f]


# --------------------------------------------------------------------------- comparison


def compare_figures(a: tuple[str, Scenario, PlanResult], b: tuple[str, Scenario, PlanResult], out: Path) -> list[Path]:
    """Paired figures of two plans, like the paper's Figs. 13 and 16–18: paths, severity, steering, velocity."""
    from planner.io.figures import AREA_COLOURS, draw_obstacle

    out.mkdir(parents=True, exist_ok=True)
    colours = ("#1f3a93", "#e67e22")
    (na, sa, ra), (nb, sb, rb) = a, b
    files: list[Path] = []

    fig = Figure(figsize=(11, 5.5), layout="constrained")
    ax = fig.add_subplot()
    for area in sa.map.areas:
        ax.fill(*zip(*area.polygon, strict=True), color=AREA_COLOURS[area.kind], zorder=0, lw=0)
    placed: list[tuple[float, float]] = []
    for o in sorted(sa.obstacles, key=lambda o: abs(o.position[1] - sa.ego.position[1])):
        draw_obstacle(ax, o, sa, sa.horizon.duration, placed)  # labelled with A's C
    changed = [f"{o.id}: C {sa.severity_value(sa.obstacle(o.id)):g} → {sb.severity_value(o):g}"
               for o in sb.obstacles if o.id in {q.id for q in sa.obstacles}
               and sb.severity_value(o) != sa.severity_value(sa.obstacle(o.id))]
    only_b = [o for o in sb.obstacles if o.id not in {q.id for q in sa.obstacles}]
    for o in only_b:
        draw_obstacle(ax, o, sb, sb.horizon.duration, placed)
    for (name, res), c, ls, lw in zip(((na, ra), (nb, rb)), colours, ("-", "--"), (3.2, 1.8), strict=True):
        ax.plot(res.level2.states[:, 0], res.level2.states[:, 1], color=c, lw=lw, ls=ls,
                label=f"{name}: J1* = {res.J1_level1:.4g}, J2 = {res.J2_level2:.3g} rad²s ({res.status})")
    ax.plot(*sa.ego.position, "ko")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    note = ("; B changes " + ", ".join(changed[:4]) + (" …" if len(changed) > 4 else "")) if changed else ""
    note += ("; B adds " + ", ".join(o.id for o in only_b)) if only_b else ""
    ax.set_title(f"Planned paths of A and B (cf. the paper's Fig. 13); obstacles labelled with A's C{note}",
                 fontsize=9, **AS_TYPED)
    as_typed(ax.legend(fontsize=8, loc="best"))  # the names of A and B
    xs = np.concatenate([ra.level2.states[:, 0], rb.level2.states[:, 0]])
    ys = np.concatenate([ra.level2.states[:, 1], rb.level2.states[:, 1]])
    ax.set_xlim(xs.min() - 6, xs.max() + 6)
    ax.set_ylim(ys.min() - 7, ys.max() + 7)
    files.append(out / "compare_paths.png")
    _png(fig, files[-1])

    series: list[tuple[str, str, str, Callable[[PlanResult], tuple[np.ndarray, np.ndarray]]]] = [
        ("compare_severity.png", "Total collision severity along the path (cf. Fig. 16)",
         "cs = Σ C·V_r·f_d", lambda r: (r.severity.t, r.severity.total)),
        ("compare_steering.png", "Steering angle (cf. Fig. 17)", "δ [rad]",
         lambda r: (r.level2.t, r.level2.states[:, 4])),
        ("compare_velocity.png", "Velocity (cf. Fig. 18)", "v [m/s]", lambda r: (r.level2.t, r.level2.states[:, 3])),
    ]
    for name, title, ylabel, get in series:
        fig = Figure(figsize=(8, 3.6), layout="constrained")
        ax = fig.add_subplot()
        for (label, res), c, ls in zip(((na, ra), (nb, rb)), colours, ("-", "--"), strict=True):
            t, y = get(res)
            ax.plot(t, y, color=c, ls=ls, lw=1.8, label=label)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        as_typed(ax.legend(fontsize=8))
        files.append(out / name)
        _png(fig, files[-1])
    return files
