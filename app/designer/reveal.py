"""What a room's tabs show at ``reveal``: every participant's path in the 3D scene, coloured by its
manoeuvre class (:func:`app.rooms.colours.class_colour` of its rank, most chosen first), the
group's path (the median weights) in bold, and a summary (HTML): the classes, the notes (the
median path nobody chose, rule 9), each kind's distribution with the viewer's own value marked,
the group's weights and, from round 2, how the spread moved. The paths of one class are one
mesh: a room of 30 costs each tab a handful of scene nodes, and the reveal reaches every tab at once.

Every user string (names, comments, manoeuvre labels with obstacle ids) goes in through
:func:`app.designer.text.html_text`; scene labels are text (names are never put in the scene).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from app.designer import geometry as geo
from app.designer.text import html_text
from app.rooms.colours import GROUP_COLOUR, class_colour, hex_rgb

PATH_WIDTH = 0.4
GROUP_WIDTH = 1.3
OWN_WIDTH = 0.12
GROUP_Z = 0.14
PATH_Z = 0.2
"""Heights [m] of the ribbons, above the map and the heat-map: the group's wide band below
everyone's narrow ones, so that a path the group shares shows as a coloured line on black; the
viewer's own path has a white centre line on top."""
PREFIX = "/reveal"
OWN_COLOUR = (255, 255, 255)


def class_ranks(results: Mapping[str, Any]) -> dict[str, int]:
    """Each manoeuvre class's rank in the room's list (0: the most chosen)."""
    return {str(c["manoeuvre"]): i for i, c in enumerate(results.get("classes", []))}


XY = tuple[np.ndarray, np.ndarray]


def _xy(path: Mapping[str, Any]) -> XY | None:
    xs, ys = np.asarray(path.get("x", []), dtype=float), np.asarray(path.get("y", []), dtype=float)
    return (xs, ys) if len(xs) >= 2 and len(xs) == len(ys) else None


def ribbons(paths: Sequence[XY], width: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    """The ground ribbons of ``paths`` as one mesh: vertices (sum of 2N, 3) and faces."""
    vs, fs, offset = [], [], 0
    for xs, ys in paths:
        v, f = geo.ribbon(xs, ys, width, z)
        vs.append(v)
        fs.append(f + offset)
        offset += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def paths_by_class(results: Mapping[str, Any]) -> dict[int, list[XY]]:
    """Each class's rank and the paths of the submissions that make it."""
    ranks = class_ranks(results)
    out: dict[int, list[XY]] = {}
    for sub in results.get("submissions", []):
        xy = _xy(sub.get("plan", {}).get("path", {}))
        if xy is not None:
            out.setdefault(ranks.get(str(sub["plan"].get("manoeuvre")), 0), []).append(xy)
    return out


Mesh = tuple[np.ndarray, np.ndarray]
_shared: list[tuple[Mapping[str, Any], dict[str, Mesh]]] = []
_shared_lock = threading.Lock()


def room_meshes(results: Mapping[str, Any]) -> dict[str, Mesh]:
    """The meshes every tab of the room draws for ``results`` (node name -> vertices, faces): each
    class's and the group's. Made once for the newest results, which every tab of the room shares."""
    with _shared_lock:
        if _shared and _shared[0][0] is results:
            return _shared[0][1]
    out = {f"{PREFIX}/class/{rank}": ribbons(paths, PATH_WIDTH, PATH_Z + 0.004 * rank)
           for rank, paths in sorted(paths_by_class(results).items())}
    group = results.get("group")
    xy = _xy(group["plan"].get("trajectory", {})) if group else None
    if xy is not None:
        out[f"{PREFIX}/group"] = ribbons([xy], GROUP_WIDTH, GROUP_Z)
    with _shared_lock:
        _shared[:] = [(results, out)]
    return out


def mesh_colour(name: str) -> tuple[int, int, int]:
    """The colour of a mesh of :func:`room_meshes`."""
    if name == f"{PREFIX}/group":
        return hex_rgb(GROUP_COLOUR)
    return hex_rgb(class_colour(int(name.rsplit("/", 1)[1])))


class RevealDrawing:
    """The reveal's scene nodes of one tab: one mesh per manoeuvre class (``/reveal/class/<rank>``,
    every path of that class), the group's (``/reveal/group``) and the viewer's own path
    (``/reveal/you``), with labels; drawn once per results, removed on leaving the reveal."""

    def __init__(self, scene: Any) -> None:
        self.scene = scene
        self._nodes: list[Any] = []
        self.shown: int | None = None
        """``id`` of the results drawn, or None."""

    def show(self, results: Mapping[str, Any], me: str | None) -> None:
        """Draw ``results`` (``RoomService.results``); ``me``: the viewer's participant id, or None."""
        if self.shown == id(results):
            return
        self.clear()
        for name, mesh in room_meshes(results).items():
            self._mesh(name, mesh, mesh_colour(name))
        mine = next((s for s in results.get("submissions", []) if s["participant_id"] == me), None)
        xy = _xy(mine["plan"].get("path", {})) if mine else None
        if xy is not None:
            self._mesh(f"{PREFIX}/you", ribbons([xy], OWN_WIDTH, PATH_Z + 0.06), OWN_COLOUR)
            self._label(f"{PREFIX}/you_label", "your path", xy, 0.9)
        group = results.get("group")
        xy = _xy(group["plan"].get("trajectory", {})) if group else None
        if xy is not None:
            self._label(f"{PREFIX}/group_label", "group path (median weights)", xy, 1.6)
        self.shown = id(results)

    def _mesh(self, name: str, mesh: Mesh, rgb: tuple[int, int, int]) -> None:
        v, f = mesh
        self._nodes.append(self.scene.add_mesh_simple(name, v, f, color=rgb, side="double", cast_shadow=False,
                                                      receive_shadow=False))

    def _label(self, name: str, text: str, xy: XY, height: float) -> None:
        end = (float(xy[0][-1]), float(xy[1][-1]), height)
        self._nodes.append(self.scene.add_label(name, text, position=end, anchor="bottom-center",
                                                font_screen_scale=0.9))

    def clear(self) -> None:
        for node in self._nodes:
            node.remove()
        self._nodes = []
        self.shown = None


# ====================================================================== the summary
def _swatch(colour: str, bold: bool = False) -> str:
    h = "0.5em" if not bold else "0.8em"
    return (f'<span style="display:inline-block;width:1.6em;height:{h};background:{colour};'
            'border:1px solid #444;vertical-align:middle;margin-right:0.3em"></span>')


def _num(v: Any) -> str:
    return "–" if v is None else f"{float(v):.4g}"


def _mine(results: Mapping[str, Any], me: str | None) -> Mapping[str, Any] | None:
    return next((s for s in results.get("submissions", []) if s.get("participant_id") == me), None)


def classes_html(results: Mapping[str, Any], me: str | None) -> str:
    """The classes (colour, label, how many chose it), the group's path and whose class is the viewer's."""
    mine = _mine(results, me)
    my_class = str(mine["plan"].get("manoeuvre")) if mine else None
    n = int(results.get("n", 0))
    rows = []
    for i, c in enumerate(results.get("classes", [])):
        you = " <b>← yours</b>" if str(c["manoeuvre"]) == my_class else ""
        rows.append(f"<li>{_swatch(class_colour(i))}{html_text(c['manoeuvre'])}: "
                    f"<b>{c['count']} of {n}</b> ({c['share'] * 100:.0f} %){you}</li>")
    group = results.get("group")
    if group:
        chose = int(results.get("group_chosen_by", 0))
        rows.append(f"<li>{_swatch(GROUP_COLOUR, bold=True)}<b>group path</b> (the median of everyone's weights): "
                    f"{html_text(group['plan'].get('manoeuvre', ''))}, chosen by {chose} of {n}</li>")
    return '<ul style="padding-left:1.1em;margin:0.3em 0">' + "".join(rows) + "</ul>"


def notes_html(results: Mapping[str, Any]) -> str:
    """``results['notes']``: the rule-9 note on a yellow ground, the others as they are."""
    rule_9 = (results.get("rule_9") or {}).get("note")
    out = []
    for note in results.get("notes", []):
        style = "background:#fff3b0;border-left:4px solid #e6a700;" if note == rule_9 else \
            "background:#eef4fb;border-left:4px solid #4a90d9;"
        out.append(f'<div style="{style}padding:0.35em 0.5em;margin:0.35em 0">{html_text(note)}</div>')
    return "".join(out)


def _box(d: Mapping[str, Any], lo: float, hi: float, mine: float | None) -> str:
    """A box plot of one distribution on the scale ``lo``..``hi``: whiskers min..max, box q1..q3,
    a line at the median and a red marker at the viewer's own value."""
    def x(v: float) -> float:
        return 100.0 * (float(v) - lo) / (hi - lo) if hi > lo else 50.0

    parts = [f'<div style="position:absolute;left:{x(d["min"]):.1f}%;width:{x(d["max"]) - x(d["min"]):.1f}%;'
             'top:7px;height:2px;background:#777"></div>',
             f'<div style="position:absolute;left:{x(d["q1"]):.1f}%;width:{max(x(d["q3"]) - x(d["q1"]), 0.8):.1f}%;'
             'top:2px;height:12px;background:#9cc3e6;border:1px solid #3b6e9e;box-sizing:border-box"></div>',
             f'<div style="position:absolute;left:{x(d["median"]):.1f}%;width:3px;top:0;height:16px;'
             'background:#000"></div>']
    if mine is not None:
        parts.append(f'<div title="yours" style="position:absolute;left:calc({x(mine):.1f}% - 5px);top:-3px;'
                     'width:0;height:0;border-left:6px solid transparent;border-right:6px solid transparent;'
                     'border-top:9px solid #d00"></div>')
    return '<div style="position:relative;height:16px;margin:2px 6px">' + "".join(parts) + "</div>"


def agreed(results: Mapping[str, Any]) -> dict[str, float]:
    """The kinds everybody weighed alike, and their C."""
    return {k: float(d["min"]) for k, d in results.get("per_kind", {}).items() if d.get("n") and d["min"] == d["max"]}


def distributions_html(results: Mapping[str, Any], me: str | None) -> str:
    """Per kind the room weighed apart: a box plot and the numbers (median, quartiles, min, max,
    n), the viewer's own value marked; then the kinds everybody weighed alike, in one line."""
    mine = _mine(results, me)
    table = mine.get("severity_table", {}) if mine else {}
    same = agreed(results)
    rows = []
    for kind, d in results.get("per_kind", {}).items():
        if not d.get("n") or kind in same:
            continue
        own = table.get(kind)
        lo = min(float(d["min"]), float(own) if own is not None else float(d["min"]))
        hi = max(float(d["max"]), float(own) if own is not None else float(d["max"]))
        pad = 0.05 * (hi - lo) if hi > lo else 1.0
        you = f' · <b style="color:#d00">yours {_num(own)}</b>' if own is not None else ""
        rows.append(f"<tr><td style='padding-right:0.5em'><b>{html_text(kind)}</b></td>"
                    f"<td style='width:45%'>{_box(d, lo - pad, hi + pad, own)}</td>"
                    f"<td style='font-size:0.85em'>median <b>{_num(d['median'])}</b> (middle half "
                    f"{_num(d['q1'])}–{_num(d['q3'])}), range {_num(d['min'])}–{_num(d['max'])}, "
                    f"n = {d['n']}{you}</td></tr>")
    alike = ", ".join(f"{html_text(k)} {_num(v)}" for k, v in same.items())
    return ('<table style="width:100%;border-collapse:collapse">' + "".join(rows) + "</table>"
            + (f"<div>Everybody weighed alike: {alike}.</div>" if alike else ""))


def group_weights_html(results: Mapping[str, Any]) -> str:
    group = results.get("group")
    if not group:
        return ""
    parts = [f"{html_text(k)} {_num(v)}" for k, v in group.get("severity_table", {}).items()]
    own = [f"{html_text(k)} {_num(v)}" for k, v in group.get("severity", {}).items()]
    text = ", ".join(parts) + (f"; single obstacles: {', '.join(own)}" if own else "")
    return f"<div><b>The group's weights</b> (median C per kind): {text}</div>"


def shift_html(results: Mapping[str, Any]) -> str:
    shift = results.get("shift")
    if not shift:
        return ""
    moved = [f"{html_text(k)} {_num(s['previous'])} → {_num(s['current'])}"
             for k, s in shift.get("spread", {}).items() if s.get("change")]
    text = ", ".join(moved) if moved else "no kind's spread changed"
    return f"<div><b>Since the last round</b> the middle half of the weights moved: {text}.</div>"


def who_html(results: Mapping[str, Any], names: Sequence[tuple[str, str]]) -> str:
    """The facilitator's list: who submitted (their class's colour, their C of the kinds the room
    weighed apart, their comment), and who did not."""
    ranks = class_ranks(results)
    done = {s["participant_id"] for s in results.get("submissions", [])}
    apart = [k for k, d in results.get("per_kind", {}).items() if d.get("n") and k not in agreed(results)]
    rows = []
    for s in results.get("submissions", []):
        colour = class_colour(ranks.get(str(s["plan"].get("manoeuvre")), 0))
        values = ", ".join(f"{html_text(k)} {_num(s['severity_table'].get(k))}" for k in apart)
        own = ", ".join(f"{html_text(k)} {_num(v)}" for k, v in s.get("severity", {}).items())
        weights = ": " + "; ".join(x for x in (values, own) if x) if values or own else ""
        comment = f" — <i>{html_text(s['comment'])}</i>" if s.get("comment") else ""
        rows.append(f"<li>{_swatch(colour)}{html_text(s['name'])}{weights}{comment}</li>")
    missing = [html_text(n) for pid, n in names if pid not in done]
    tail = f"<div>Joined but did not submit: {', '.join(missing)}</div>" if missing else ""
    return ("<div><b>Who chose what</b></div><ul style='padding-left:1.1em;margin:0.3em 0'>"
            + "".join(rows) + "</ul>" + tail)


def _ratio(d: Mapping[str, Any]) -> str:
    """A distribution's median ratio (``"—"`` without any), to two significant digits."""
    median = d.get("median") if d.get("n") else None
    return "—" if median is None else (f"{median:.0f}" if abs(median) >= 100 else f"{median:.2g}")


def revealed_html(results: Mapping[str, Any]) -> str:
    """Per group, the room's median stated ratio (the C typed over the reference's) beside the median
    ratio its choices revealed; "" in a round without pairs."""
    block = results.get("revealed")
    if not block:
        return ""
    ref = str(block["reference"])
    dist = block["distribution"]
    rows = "".join(
        f"<tr><td>{html_text(g)}</td><td style='text-align:right'>{_ratio(dist[g]['stated_ratio'])} ×</td>"
        f"<td style='text-align:right'>{_ratio(dist[g]['revealed_ratio'])} ×</td></tr>"
        for g in block["groups"] if g != ref and g in dist)
    return (f"<div style='margin-top:0.4em'><b>Stated vs revealed</b> ({int(block['n'])} answered the "
            f"{int(block['pairs'])} pairs): the room's median C of each group ÷ C of {html_text(ref)}, as typed "
            "and as the choices reveal it</div><table style='border-collapse:collapse'><tr><th>group</th>"
            f"<th>stated</th><th>revealed</th></tr>{rows}</table>")


def summary_html(results: Mapping[str, Any], me: str | None, names: Sequence[tuple[str, str]] | None = None) -> str:
    """The reveal panel: ``me`` (a participant id) gets their own value marked; ``names`` (the
    facilitator's view) adds who chose what."""
    n = int(results.get("n", 0))
    head = (f"<div style='font-size:1.05em'><b>Round {results.get('round')}: what the room's weights decide</b> "
            f"({n} submission{'s' if n != 1 else ''})</div>")
    if n == 0:
        return head + "<div>Nobody submitted in this round.</div>" + revealed_html(results)
    body = [head, "<div style='margin-top:0.3em'>Paths in the scene, coloured by the manoeuvre they make:</div>",
            classes_html(results, me), notes_html(results),
            "<div style='margin-top:0.4em'><b>Severity values C per kind</b> (box: the middle half of the "
            "room; black line: the median" + ("; red ▼: yours" if _mine(results, me) else "") + ")</div>",
            distributions_html(results, me), group_weights_html(results), shift_html(results),
            revealed_html(results)]
    if names is not None:
        body.append(who_html(results, names))
    return '<div style="font-size:0.9em;line-height:1.45">' + "".join(body) + "</div>"
