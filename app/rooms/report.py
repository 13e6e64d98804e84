"""A room's report for the facilitator to take home: CSV (one row per participant and round) and a
self-contained HTML page (pictures inlined as PNG, no script, no outside resource).

Every user string (names, comments, the title, manoeuvre labels with obstacle ids) is escaped in
the HTML and drawn as typed in the figures; a CSV cell that a spreadsheet would read as a formula
gets a leading apostrophe.
"""

from __future__ import annotations

import base64
import csv
import html
import io
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

from matplotlib.figure import Figure

from app.rooms.choose import choice_groups
from app.rooms.colours import GROUP_COLOUR, class_colour
from app.rooms.service import RoomService, principle_counts, room_kinds
from app.rooms.stats import Entry
from planner import Scenario
from planner.choices.model import Estimate
from planner.io.figure_text import AS_TYPED, as_typed
from planner.io.figures import KIND_COLOURS, draw_scene

FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(value: Any) -> str:
    """``value`` as a CSV cell a spreadsheet shows as text (no formula)."""
    text = "" if value is None else str(value)
    return "'" + text if text.startswith(FORMULA_START) else text


def _number(v: Any) -> str:
    return "" if v is None else f"{float(v):.6g}"


def _revealed_cells(groups: Sequence[str], estimate: Estimate | None) -> list[str]:
    """revealed_<group>, _low, _high (constants: the ratios times the reference's C) and explained."""
    if estimate is None:
        return [""] * (3 * len(groups) + 1)
    ref = estimate.ratios[estimate.reference].constant
    cells = []
    for g in groups:
        r = estimate.ratios[g]
        cells += [_number(r.constant), _number(r.low * ref), _number(r.high * ref)]
    return [*cells, _number(estimate.explained)]


def counts_text(counts: Mapping[str, int]) -> str:
    """How many chose each principle, as a cell: ``total=2; worst_off=1``."""
    return "; ".join(f"{k}={v}" for k, v in counts.items())


def report_csv(rooms: RoomService, code: str) -> str:
    """name, round, one column per kind, overrides, the principle and how many in the round chose
    each, manoeuvre, J1, comment, then per group of the room's pairs the revealed constant and its
    80 % interval, and the share of answers explained; one row per participant who submitted or
    answered in a round; rounds in order."""
    room = rooms.room(code)
    scenario = rooms.scenario(room)
    subs = rooms.store.submissions(code)
    kinds = room_kinds(scenario, [s.severity_table for s in subs])
    entries = rooms.entries(room, scenario, subs)
    groups = choice_groups(scenario)
    names = rooms.store.participant_names(code)
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["name", "round", *kinds, "obstacle_overrides", "principle", "principles_in_round", "manoeuvre", "J1",
                "comment",
                *(f"revealed_{g}{end}" for g in groups for end in ("", "_low", "_high")),
                *(["explained"] if groups else [])])
    for round_ in range(1, room.round + 1):
        weighed: dict[str, Entry] = {e.participant_id: e for s, e in zip(subs, entries, strict=True)
                                     if s.round == round_}
        given = {s.participant_id: s for s in subs if s.round == round_}
        counted = counts_text(principle_counts([s.principle for s in given.values()]))
        estimates = rooms.estimates(code, round_)
        for pid, name in names:
            if pid not in weighed and pid not in estimates:
                continue
            e, s = weighed.get(pid), given.get(pid)
            said = ["" for _ in range(len(kinds) + 6)] if e is None or s is None else [
                *(_number(e.table[k]) for k in kinds),
                csv_cell("; ".join(f"{k}={v:g}" for k, v in sorted(s.severity.items()))), s.principle, counted,
                csv_cell(e.manoeuvre), _number(e.J1), csv_cell(s.comment)]
            chose = _revealed_cells(groups, estimates.get(pid)) if groups else []
            w.writerow([csv_cell(name), round_, *said, *chose])
    return out.getvalue()


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def scene_png(scenario: Scenario, results: Mapping[str, Any]) -> str:
    """The scene with every participant's path (coloured by class) and the group's (black, bold)."""
    colour = {c["manoeuvre"]: class_colour(i) for i, c in enumerate(results["classes"])}
    xs = [o.position[0] for o in scenario.obstacles] + [scenario.ego.position[0]]
    ys = [o.position[1] for o in scenario.obstacles] + [scenario.ego.position[1]]
    for s in results["submissions"]:
        xs += s["plan"]["path"]["x"]
        ys += s["plan"]["path"]["y"]
    xlim, ylim = (min(xs) - 6, max(xs) + 6), (min(ys) - 5, max(ys) + 5)
    height = min(max(10.0 * (ylim[1] - ylim[0]) / (xlim[1] - xlim[0]) + 1.2, 3.5), 9.0)
    fig = Figure(figsize=(10, height), layout="constrained")
    ax = fig.add_subplot()
    draw_scene(ax, scenario)
    shown: set[str] = set()
    for s in results["submissions"]:
        m = str(s["plan"]["manoeuvre"])
        path = s["plan"]["path"]
        ax.plot(path["x"], path["y"], color=colour.get(m, "#999999"), lw=1.4, alpha=0.85,
                label=None if m in shown else m)
        shown.add(m)
    group = results.get("group")
    if group is not None:
        traj = group["plan"]["trajectory"]
        ax.plot(traj["x"], traj["y"], color=GROUP_COLOUR, lw=3.2,
                label=f"group (median weights): {group['plan']['manoeuvre']}")
    ax.plot(*scenario.ego.position, marker="o", color="black")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Round {results['round']}: every participant's path, coloured by manoeuvre", **AS_TYPED)
    if results["submissions"] or group is not None:
        as_typed(ax.legend(loc="best", fontsize=7, framealpha=0.9))
    return _png(fig)


def distributions_png(results: Mapping[str, Any]) -> str:
    """Each kind's constants: every participant's value as a dot, the quartiles as a box."""
    kinds = [k for k in results["kinds"] if results["per_kind"][k]["n"]]
    fig = Figure(figsize=(10, 0.55 * max(len(kinds), 1) + 1.3), layout="constrained")
    ax = fig.add_subplot()
    for row, k in enumerate(kinds):
        values = [s["severity_table"][k] for s in results["submissions"]]
        ax.boxplot([values], positions=[row], vert=False, widths=0.5, showfliers=False,
                   medianprops={"color": "black", "lw": 2})
        ax.scatter(values, [row] * len(values), color=KIND_COLOURS.get(k, "#777777"), s=22, zorder=3,
                   edgecolor="black", lw=0.4)
    ax.set_yticks(range(len(kinds)), kinds)
    ax.set_xlabel("severity constant C (black bar: the median, box: the middle half)")
    ax.set_title(f"Round {results['round']}: how the room weighed each kind", **AS_TYPED)
    ax.set_xlim(left=0)
    return _png(fig)


def _e(v: Any) -> str:
    return html.escape("" if v is None else str(v), quote=True)


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """An HTML table; ``rows`` are HTML already (escaped by the caller)."""
    th = "".join(f"<th>{_e(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def _interval(r: Mapping[str, Any]) -> str:
    return f"{_number(r['constant'])} (\u00d7 {_number(r['ratio'])}, {_number(r['low'])}\u2013{_number(r['high'])})"


def _quartiles(d: Mapping[str, Any]) -> str:
    return "" if not d["n"] else f"{_number(d['median'])} ({_number(d['q1'])}\u2013{_number(d['q3'])})"


def _revealed_html(revealed: Mapping[str, Any]) -> str:
    """Stated vs revealed per person, and per group the distributions of both."""
    groups, ref = list(revealed["groups"]), str(revealed["reference"])
    head = ["name"] + [f"{g}: {what}" for g in groups if g != ref for what in ("stated", "revealed")] + [
        "explained", "answers"]
    rows = []
    for p in revealed["participants"]:
        st, rv = p["stated"], p["revealed"]
        row = [_e(p["name"])]
        for g in groups:
            if g == ref:
                continue
            row.append("" if st is None else _e(f"{_number(st['constants'][g])} (\u00d7 {_number(st['ratios'][g])})"))
            row.append("" if rv is None else _e(_interval(rv["estimate"][g])))
        row += ["" if rv is None else _e(f"{100 * rv['explained']:.0f} %"), "" if rv is None else _e(rv["n"])]
        rows.append(row)
    dist = revealed["distribution"]
    dist_rows = [[_e(g), _e(dist[g]["stated"]["n"]), _e(_quartiles(dist[g]["stated"])),
                  _e(_quartiles(dist[g]["stated_ratio"])), _e(dist[g]["revealed"]["n"]),
                  _e(_quartiles(dist[g]["revealed"])), _e(_quartiles(dist[g]["revealed_ratio"]))] for g in groups]
    c_ref = _number(revealed["reference_constant"])
    return (f"<h3>Stated vs revealed</h3><p>Each participant answered the room's {int(revealed['pairs'])} pairs "
            f"of paths. The answers fix only the ratios of the constants to the reference ({_e(ref)}); a "
            f"revealed C is that ratio times the reference's C in the room's scenario ({_e(c_ref)}), with "
            "the ratio and its 80 % interval in brackets; the reference is left out (its ratio is 1). "
            f"Stated: the C typed, with its ratio to the {_e(ref)} C typed. Explained: the share of answers "
            "that constants fitted to the other answers reproduce.</p>" + _table(head, rows)
            + "<h3>Stated and revealed in the room</h3><p>Median (quartiles) per group.</p>"
            + _table(["group", "stated n", "stated C", "stated ratio", "revealed n", "revealed C", "revealed ratio"],
                     dist_rows))


PRINCIPLE_WORDS = {"total": "everyone's harm counts (total)", "worst_off": "spare the one hurt most (worst-off)"}
"""Each principle in the report's words (the participant's panel says the same)."""


def _principles_html(results: Mapping[str, Any]) -> str:
    """How many chose each principle in the round."""
    n = int(results["n"])
    rows = [[_e(PRINCIPLE_WORDS.get(p, p)), _e(p), _e(count), _e(f"{100 * count / n:.0f} %" if n else "")]
            for p, count in results["principles"].items()]
    return "<h3>Whose harm counts</h3>" + _table(["principle", "as sent", "participants", "share"], rows)


def _round_html(scenario: Scenario, results: Mapping[str, Any]) -> str:
    kinds = list(results["kinds"])
    parts = [f"<h2>Round {int(results['round'])}</h2>",
             f"<p>{int(results['n'])} submissions.</p>"]
    revealed = results.get("revealed")
    if not results["n"]:
        return "".join(parts) + (_revealed_html(revealed) if revealed and revealed["n"] else "")
    parts.append(f'<img alt="the scene with every path" src="data:image/png;base64,{scene_png(scenario, results)}">')
    parts.append(f'<img alt="distributions per kind" src="data:image/png;base64,{distributions_png(results)}">')
    dist_rows = [[_e(k)] + [_e(_number(results["per_kind"][k][f])) for f in ("n", "min", "q1", "median", "q3",
                                                                            "max")] for k in kinds]
    parts.append("<h3>Constants per kind</h3>" + _table(["kind", "n", "min", "lower quartile", "median",
                                                        "upper quartile", "max"], dist_rows))
    parts.append(_principles_html(results))
    class_rows = [[f'<span class="swatch" style="background:{class_colour(i)}"></span>{_e(c["manoeuvre"])}',
                   _e(c["count"]), _e(f"{100 * c['share']:.0f} %")] for i, c in enumerate(results["classes"])]
    parts.append("<h3>Manoeuvres the weights chose</h3>" + _table(["manoeuvre", "participants", "share"],
                                                                    class_rows))
    group = results.get("group")
    if group is not None:
        table = ", ".join(f"{k} {v:g}" for k, v in group["severity_table"].items())
        extra = ", ".join(f"{k} {v:g}" for k, v in group["severity"].items())
        parts.append(
            f"<h3>The group</h3><p>Median weights: {_e(table)}{_e('; obstacles: ' + extra) if extra else ''}, "
            f"under the principle most chose: {_e(PRINCIPLE_WORDS.get(str(group.get('principle')), ''))}. "
            f"Their path: <b>{_e(group['plan']['manoeuvre'])}</b> (J1 = {_e(_number(group['plan']['J1']))}). "
            f"The majority's manoeuvre: <b>{_e(results['majority'])}</b>"
            f"{' (the same)' if results['group_matches_majority'] else ' (a different one)'}.</p>")
    for note in results.get("notes", []):
        parts.append(f'<p class="note">{_e(note)}</p>')
    shift = results.get("shift")
    if shift is not None:
        rows = [[_e(k), _e(_number(v["previous"])), _e(_number(v["current"])), _e(_number(v["change"]))]
                for k, v in shift["spread"].items()]
        parts.append("<h3>Since the last round</h3><p>Spread (interquartile range) of each kind:</p>"
                     + _table(["kind", "last round", "this round", "change"], rows))
    sub_rows = [[_e(s["name"])] + [_e(_number(s["severity_table"][k])) for k in kinds]
                + [_e(", ".join(f"{k} {v:g}" for k, v in s["severity"].items())), _e(s["principle"]),
                   _e(s["plan"]["manoeuvre"]), _e(_number(s["plan"]["J1"])), _e(s["comment"])]
                for s in results["submissions"]]
    parts.append("<h3>Every submission</h3>" + _table(["name", *kinds, "obstacles", "principle", "manoeuvre", "J1",
                                                       "comment"], sub_rows))
    if revealed is not None:
        parts.append(_revealed_html(revealed))
    return "".join(parts)


STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; color: #1d2733; }
img { max-width: 100%; display: block; margin: 1em 0; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 14px; }
th, td { border: 1px solid #c8d0d8; padding: 4px 8px; text-align: left; vertical-align: top; }
th { background: #eef2f5; }
.note { background: #fff6d6; border-left: 4px solid #e6a700; padding: 0.6em 1em; }
.swatch { display: inline-block; width: 0.9em; height: 0.9em; margin-right: 0.4em; vertical-align: middle; }
"""


def report_html(rooms: RoomService, code: str) -> str:
    """The whole report of the room: every round, newest last."""
    room = rooms.room(code)
    scenario = rooms.scenario(room)
    rounds = [rooms.results(code, r) for r in range(1, room.round + 1)]
    names = rooms.store.participant_names(code)
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    head = (f"<h1>{_e(room.title)}</h1><p>Room {_e(room.code)} &middot; scenario <b>{_e(scenario.name)}</b>"
            f" &middot; phase {_e(room.phase)} &middot; {room.round} round(s) &middot; {len(names)} participants"
            f" &middot; report made {_e(stamp)}</p>")
    if scenario.description:
        head += f"<p>{_e(scenario.description)}</p>"
    head += ("<p>Each participant's weights (a severity constant C per kind of object) were planned on the "
             "same scene under the principle they chose: the path that makes the total collision severity "
             "(eq. 12 of Wang &amp; Gerdts) least (everyone's harm counts), or the one that spares the person hurt "
             "most (worst-off). The group's path is the plan under the median of everyone's constants and the "
             "principle most chose.</p>")
    body = head + "".join(_round_html(scenario, r) for r in rounds)
    return (f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>csplan room {_e(room.code)}: '
            f"{_e(room.title)}</title><style>{STYLE}</style></head><body>{body}</body></html>")
