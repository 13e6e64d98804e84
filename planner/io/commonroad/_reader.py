"""CommonRoad XML in: commonroad-io reads the file, :func:`import_commonroad` maps it onto a :class:`planner.Scenario`.

Needs the optional extra ``csplan[commonroad]`` (``commonroad-io`` 2026.1), imported lazily, so the
core planner runs without it.  Conventions of the mapping:

* **Ego**: the planning problem's initial state (position, orientation, velocity).  CommonRoad's
  reference point is the vehicle centre; ours is the rear-axle midpoint, ``wheelbase / 2`` behind
  the centre.  CommonRoad files carry no ego vehicle parameters: the size comes from the ego's own
  copy among the obstacles when the file has one, else from :data:`DEFAULT_VEHICLE` (CommonRoad
  vehicle type 2, BMW 320i: 4.508 x 1.610 m, wheelbase 2.578 m); the wheelbase scales with the length.
* **Obstacles**: dynamic, static and environment obstacles (road boundaries and phantoms only on
  request), kinds from :data:`TYPE_TO_KIND`, shapes: rectangle -> rectangle, circle -> circle,
  polygon -> its minimum-area enclosing rectangle.  Trajectory predictions become our timed
  ``trajectory`` over the horizon; a dynamic obstacle's set-based prediction its own body at the
  centre of each step's occupancy, the occupancy's growth beyond the body its position's
  ``uncertainty`` (a position spread evenly over the set, fitted by sigma + growth * t); a
  phantom's the rectangle (or circle) that covers every step's occupancy (conservative).
  Outside the times a file gives, an obstacle rests at its first or last pose (CommonRoad: absent).
  The ego's own copy (same id as the planning problem, or at the ego's start at t = 0) is dropped.
* **Map**: each lanelet -> a map area (road, sidewalk, crosswalk by lanelet type) and a lane; a
  carriageway whose lanelets start without predecessors is continued straight back by
  :data:`ROAD_BEHIND` (the map is a cut-out; the ego may start with its rear beyond it), said in the notes;
  lanelet borders -> markings (dashed or solid as the file says; "unknown" between two lanelets:
  dashed beside one of the same direction, solid beside the opposite direction) or road edges
  (borders without a neighbour).
* **Horizon**: the file's time step; up to the planning problem's latest goal time or ``duration``,
  capped by ``max_duration`` and ``max_steps`` (the service limits).

Errors (not XML, not CommonRoad, a format version commonroad-io cannot read, no planning problem,
an unknown problem id) raise :class:`planner.errors.ScenarioError` naming the file and element.
"""

from __future__ import annotations

import math
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from xml.parsers import expat

import numpy as np
from pydantic import ValidationError

from planner.errors import ScenarioError, require_extra
from planner.io.commonroad._obstacles import ego_copy_reason, obstacle_item, obstacle_type
from planner.io.commonroad._vocabulary import COMMONROAD_IO_VERSION, DEFAULT_VEHICLE, MAX_ORIENTATION, Vehicle, quiet
from planner.io.commonroad._xml import refuse_declarations
from planner.model.scenario import (
    LAG_STEPS,
    MAX_SPEED,
    MIN_DURATION,
    Ego,
    ImportSource,
    Scenario,
    parse_scenario,
    validation_problems,
)

# --------------------------------------------------------------------------- reading


def _header(data: bytes, name: str) -> dict[str, str]:
    refuse_declarations(data, name)  # before any other parser sees the file
    try:
        root = ET.fromstring(data)
    except ET.ParseError as err:
        if err.code == expat.errors.codes[expat.errors.XML_ERROR_NO_MEMORY]:
            raise MemoryError("the XML parser ran out of memory") from None
        raise ScenarioError([("", f"not XML: {err}")], name) from None
    tag = root.tag.rsplit("}", 1)[-1]
    if tag != "commonRoad":
        raise ScenarioError([("", f"not CommonRoad XML: the root element is <{tag}>, not <commonRoad>")], name)
    if (bad := _unbounded_orientation(root)) is not None:
        raise ScenarioError([("commonRoad", f"an orientation of {bad} rad; at most {MAX_ORIENTATION:g} in magnitude")],
                            name)
    return dict(root.attrib)


def _unbounded_orientation(root: ET.Element) -> str | None:
    """The first ``<orientation>`` value commonroad-io could not normalise in reasonable time, or None."""
    for element in root.iter():
        if not isinstance(element.tag, str) or element.tag.rsplit("}", 1)[-1] != "orientation":
            continue
        for value in element.iter():
            text = (value.text or "").strip()
            try:
                angle = float(text)
            except ValueError:
                continue
            if not math.isfinite(angle) or abs(angle) > MAX_ORIENTATION:
                return text[:40]
    return None


def read_commonroad(source: str | Path | bytes, name: str | None = None) -> tuple[Any, Any, dict[str, str]]:
    """commonroad-io's ``(Scenario, PlanningProblemSet)`` and the ``<commonRoad>`` header attributes.

    ``source``: a path or the file's bytes (then ``name`` names it in messages).
    """
    if isinstance(source, bytes):
        data, label = source, name or "<upload>"
    else:
        label = name or str(source)
        try:
            data = Path(source).read_bytes()
        except OSError as err:
            raise ScenarioError([("", f"cannot read file: {err.strerror or err}")], label) from None
    header = _header(data, label)
    require_extra("commonroad", "CommonRoad import")
    import commonroad
    from commonroad.common.file_reader import CommonRoadFileReader

    version = header.get("commonRoadVersion", "")
    supported = sorted(commonroad.SUPPORTED_COMMONROAD_VERSIONS)
    if version not in supported:
        raise ScenarioError([("commonRoad.commonRoadVersion", (
            f"format version {version or '(none)'!r} cannot be read by commonroad-io {COMMONROAD_IO_VERSION} "
            f"(it reads {', '.join(supported)})"))], label)
    with tempfile.TemporaryDirectory(prefix="csplan-cr-") as tmp:
        path = Path(tmp) / "scenario.xml"
        path.write_bytes(data)
        try:
            with quiet():
                scenario, problems = CommonRoadFileReader(str(path)).open()
        except Exception as err:  # commonroad-io signals bad content by assert, KeyError, ValueError, ...
            msg = str(err).replace(str(path), label).strip() or type(err).__name__
            raise ScenarioError([("commonRoad", f"commonroad-io {COMMONROAD_IO_VERSION} cannot read it "
                                                f"({type(err).__name__}): {msg[:500]}")], label) from None
    return scenario, problems, header


# --------------------------------------------------------------------------- the road


def _marking_style(marking: Any, adjacent: Any, same_direction: Any) -> str | None:
    value = str(getattr(marking, "value", marking or "unknown"))
    if value in ("dashed", "broad_dashed", "dashed_dashed"):
        return "dashed"
    if value in ("solid", "broad_solid", "solid_solid", "solid_dashed", "dashed_solid", "curb"):
        return "solid"
    if value in ("no_marking", "lowered_curb"):
        return None
    if adjacent is None:  # unknown, at the road's edge: drawn as a road edge only
        return None
    return "dashed" if same_direction else "solid"


def _decimate(points: np.ndarray, limit: int) -> np.ndarray:
    if len(points) <= limit:
        return points
    idx = np.unique(np.linspace(0, len(points) - 1, limit).round().astype(int))
    return np.asarray(points[idx], dtype=float)


ROAD_BEHIND = 10.0
"""How far a carriageway that starts without a predecessor is continued straight back [m] (the road
behind a scene's first lanelets): a CommonRoad map is a cut-out, and its planning problems may put
the ego's centre at the very start of a lanelet, with the rear of its body beyond the mapped road."""


def _starts_at_map_edge(ll: Any, by_id: dict[int, Any]) -> bool:
    """Whether ``ll`` is a road lanelet whose carriageway starts with it: no predecessor, nor one for
    its neighbours in the same direction (a lane that opens beside another is not cut by the map)."""
    if ll.predecessor:
        return False
    for adj, same in ((ll.adj_left, ll.adj_left_same_direction), (ll.adj_right, ll.adj_right_same_direction)):
        other = by_id.get(adj) if adj is not None and same else None
        if other is not None and other.predecessor:
            return False
    return True


def _road_behind(left: np.ndarray, right: np.ndarray) -> np.ndarray | None:
    """The quadrilateral that continues a lanelet straight back :data:`ROAD_BEHIND` from its start
    edge (``left[0]``, ``right[0]``), along its first piece's direction; ``None`` if it has none."""
    if len(left) < 2 or len(right) < 2:
        return None
    heading = (left[1] - left[0]) + (right[1] - right[0])
    norm = float(np.hypot(*heading))
    if not norm > 1e-9:
        return None
    back = heading / norm * ROAD_BEHIND
    return np.array([left[0] - back, left[0], right[0], right[0] - back])


def _road_map(network: Any, notes: list[str]) -> dict[str, Any]:
    areas: list[dict[str, Any]] = []
    lanes: list[dict[str, Any]] = []
    markings: list[dict[str, Any]] = []
    edges: list[list[list[float]]] = []
    seen: set[tuple[float, ...]] = set()

    def key(pts: np.ndarray) -> tuple[float, ...]:
        a, b = tuple(np.round(pts[0], 2)), tuple(np.round(pts[-1], 2))
        return (*min(a, b), *max(a, b), float(len(pts)))

    by_id = {ll.lanelet_id: ll for ll in network.lanelets}
    continued: list[str] = []
    extensions: list[dict[str, Any]] = []  # after the lanelets' own areas, which keep their order
    for ll in network.lanelets:
        left = np.asarray(ll.left_vertices, dtype=float)
        right = np.asarray(ll.right_vertices, dtype=float)
        types = {str(getattr(t, "value", t)) for t in (ll.lanelet_type or set())}
        kind = "sidewalk" if "sidewalk" in types else "crosswalk" if "crosswalk" in types else "road"
        half = 500
        poly = np.vstack([_decimate(left, half), _decimate(right, half)[::-1]])
        areas.append({"kind": kind, "polygon": poly.tolist()})
        behind = _road_behind(left, right) if kind == "road" and _starts_at_map_edge(ll, by_id) else None
        if behind is not None:
            extensions.append({"kind": "road", "polygon": behind.tolist()})
            continued.append(str(ll.lanelet_id))
        centre = np.asarray(ll.center_vertices, dtype=float)
        width = float(np.mean(np.hypot(*(left - right).T))) if len(left) == len(right) else 3.5
        lanes.append({"id": f"lanelet{ll.lanelet_id}", "centerline": _decimate(centre, 1000).tolist(),
                      "width": min(max(width, 0.1), 200.0)})
        for pts, marking, adj, same in (
            (left, ll.line_marking_left_vertices, ll.adj_left, ll.adj_left_same_direction),
            (right, ll.line_marking_right_vertices, ll.adj_right, ll.adj_right_same_direction),
        ):
            k = key(pts)
            if k in seen:
                continue
            seen.add(k)
            line = _decimate(pts, 1000).tolist()
            style = _marking_style(marking, adj, same)
            if style is not None:
                markings.append({"points": line, "style": style})
            if adj is None:
                edges.append(line)
    areas += extensions
    if continued:
        notes.append(f"map: the road behind the scene's first lanelets ({', '.join(continued[:20])}"
                     f"{', ...' if len(continued) > 20 else ''}) is continued straight back by {ROAD_BEHIND:g} m")
    limits: list[tuple[str, list[Any], int]] = [("areas", areas, 500), ("lanes", lanes, 200),
                                                ("markings", markings, 500), ("road_edges", edges, 200)]
    for what, items, cap in limits:
        if len(items) > cap:
            notes.append(f"map: kept the first {cap} of {len(items)} {what} (the model's limit)")
            del items[cap:]
    return {"areas": areas, "lanes": lanes, "markings": markings, "road_edges": edges}


# --------------------------------------------------------------------------- import


def import_commonroad(
    source: str | Path | bytes,
    *,
    problem_id: int | None = None,
    preset: str = "setting_1",
    duration: float | None = None,
    max_duration: float = 15.0,
    max_steps: int = 400,
    keep_road_boundaries: bool = False,
    keep_phantoms: bool = False,
    drivable_area: str = "none",
    name: str | None = None,
) -> Scenario:
    """A CommonRoad XML file as a :class:`Scenario` (see the module docstring for the mapping).

    ``source``: a path or the file's bytes (``name`` names it in messages); ``problem_id``: the
    planning problem (default: the first, by file order); ``preset``: the severity preset;
    ``duration`` [s]: the time window from the problem's initial time (default: up to its latest
    goal time), capped by ``max_duration`` [s] and ``max_steps`` steps of the file's time step;
    road boundaries and phantoms are skipped unless kept; ``drivable_area`` is the scenario's.
    ``source.notes`` of the result lists what was dropped or approximated and which problem was used.
    Anything commonroad-io reads but the mapping cannot handle is a :class:`ScenarioError` too.
    """
    label = name or (Path(source).name if not isinstance(source, bytes) else "<upload>")
    with _mapping_errors(label):
        cr, problems, header = read_commonroad(source, label)
        notes: list[str] = []  # each step appends what it dropped or approximated, in this order
        problem_id, problem = _planning_problem(problems.planning_problem_dict, problem_id, label, notes)
        init = problem.initial_state
        dt = _time_step_size(cr, max_steps, label)
        t0 = int(init.time_step)
        steps = _horizon_steps(problem, t0, dt, duration, max_duration, max_steps, label, notes)
        others, vehicle = _without_ego_copies(cr.dynamic_obstacles, problem_id, init, notes)
        ego = _ego(init, vehicle, notes)
        kept = [("dynamic", o) for o in others] + _other_obstacles(cr, keep_road_boundaries, keep_phantoms, notes)
        items = [obstacle_item(role, o, t0, t0 + steps, dt, notes) for role, o in kept]
        road_map = _road_map(cr.lanelet_network, notes)
        title, description, source_info = _provenance(cr, header, problem_id, dt, t0, label, notes)
        data = {
            "name": title,
            "description": description,
            "horizon": {"duration": steps * dt, "steps": steps},
            "ego": ego,
            "severity_table": preset,
            "obstacles": [item for item in items if item is not None],
            "map": road_map,
            "drivable_area": drivable_area,
            "source": source_info,
        }
        scenario = parse_scenario(data, label)
        if drivable_area != "none":
            _check_start_on_road(scenario, label)
        return scenario


@contextmanager
def _mapping_errors(label: str) -> Iterator[None]:
    """Anything commonroad-io read but the mapping cannot handle, as a :class:`ScenarioError`."""
    try:
        yield
    except ScenarioError:
        raise
    except ValidationError as err:  # a part of the scenario built directly (the source): its fields, no help URLs
        raise ScenarioError([(f"source.{path}".rstrip("."), msg) for path, msg in validation_problems(err)],
                            label) from None
    except (AttributeError, TypeError, ValueError, IndexError, KeyError, AssertionError) as err:
        raise ScenarioError([("commonRoad", f"cannot be mapped onto a scenario ({type(err).__name__}): "
                                            f"{str(err)[:300]}")], label) from None


def _planning_problem(pp_dict: dict[int, Any], problem_id: int | None, label: str,
                      notes: list[str]) -> tuple[int, Any]:
    """The planning problem ``problem_id`` (default: the first, by file order) and its id."""
    if not pp_dict:
        raise ScenarioError([("planningProblem", "the file has no planning problem")], label)
    ids = list(pp_dict)
    if problem_id is None:
        problem_id = ids[0]
        if len(ids) > 1:
            notes.append(f"planning problem {problem_id}, the first of {len(ids)} ({', '.join(map(str, ids))})")
    elif problem_id not in pp_dict:
        raise ScenarioError([("planningProblem", (
            f"no planning problem with id {problem_id}; the file has {', '.join(map(str, ids))}"))], label)
    return problem_id, pp_dict[problem_id]


def _time_step_size(cr: Any, max_steps: int, label: str) -> float:
    """The file's time step [s]: positive, long enough that ``max_steps`` steps reach the model's
    shortest horizon, and no longer than the control interval the imported ego's steering lag
    allows (eq. 11: ``LAG_STEPS`` lags)."""
    dt = float(cr.dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ScenarioError([("timeStepSize", f"must be a positive number of seconds; the file has {dt:g}")], label)
    lag = float(Ego.model_fields["steering_lag"].default)
    shortest, longest = MIN_DURATION / max_steps, LAG_STEPS * lag
    if max_steps * dt < MIN_DURATION or dt > longest:
        raise ScenarioError([("timeStepSize", (
            f"a time step of {dt:g} s; CommonRoad time steps here must be between {shortest:g} and {longest:g} s "
            f"(at most {max_steps} steps must span the shortest horizon, {MIN_DURATION:g} s; the ego's "
            f"steering lag, {lag:g} s, allows control intervals up to {longest:g} s)"))], label)
    return dt


def _goal_end(problem: Any) -> int | None:
    """The latest time step of the planning problem's goal states (None: no goal time)."""
    ends = []
    for st in problem.goal.state_list:
        ts = getattr(st, "time_step", None)
        if ts is not None:
            ends.append(int(math.floor(float(getattr(ts, "end", ts)))))
    return max(ends) if ends else None


def _horizon_steps(problem: Any, t0: int, dt: float, duration: float | None, max_duration: float, max_steps: int,
                   label: str, notes: list[str]) -> int:
    """Steps of the horizon from time step ``t0``: to the goal time (3 s without one) or ``duration`` [s],
    capped by ``max_duration`` [s] and ``max_steps``; at least 2, and at least the model's shortest
    horizon (:data:`MIN_DURATION`; :func:`_time_step_size` made sure ``max_steps`` steps reach it)."""
    goal = _goal_end(problem)
    if duration is None:
        steps = (goal - t0) if goal is not None else round(3.0 / dt)
        why = "to the goal time" if goal is not None else "3 s (no goal time)"
    else:
        if not math.isfinite(duration) or duration <= 0.0:
            raise ScenarioError([("duration", f"must be a positive number of seconds; got {duration}")], label)
        steps, why = round(min(duration, max_duration + dt) / dt), "as asked"
    cap = min(max_steps, int(math.floor(max_duration / dt + 1e-9)))
    if steps > cap:
        notes.append(f"horizon: {steps * dt:g} s ({why}) capped at {cap * dt:g} s")
        steps = cap
    shortest = max(2, math.ceil(MIN_DURATION / dt - 1e-9))
    while shortest * dt < MIN_DURATION:  # (rounding)
        shortest += 1
    if steps < shortest:
        notes.append(f"horizon: {max(steps, 0) * dt:g} s ({why}) extended to {shortest * dt:g} s, the model's shortest")
        steps = shortest
    return steps


def _without_ego_copies(dynamic: list[Any], problem_id: int, init: Any, notes: list[str]) -> tuple[list[Any], Vehicle]:
    """The dynamic obstacles that are not the ego's own copy, and the ego's size: the copy's
    rectangle when the file has one (the wheelbase scaled with the length), else :data:`DEFAULT_VEHICLE`."""
    vehicle = DEFAULT_VEHICLE
    others: list[Any] = []
    for o in dynamic:
        reason = ego_copy_reason(o, problem_id, init)
        if reason is None:
            others.append(o)
            continue
        notes.append(f"dropped obstacle {o.obstacle_id}: the ego's own copy ({reason})")
        shape = o.obstacle_shape
        if hasattr(shape, "length") and hasattr(shape, "width"):
            length = float(shape.length)
            vehicle = Vehicle(length, float(shape.width), min(DEFAULT_VEHICLE.wheelbase * length
                                                              / DEFAULT_VEHICLE.length, length))
    return others, vehicle


def _ego(init: Any, vehicle: Vehicle, notes: list[str]) -> dict[str, Any]:
    """The ego of the planning problem's initial state: CommonRoad's centre moved back to the rear-axle
    midpoint (``wheelbase / 2``), the speed clipped to [0, :data:`planner.model.scenario.MAX_SPEED`]."""
    if vehicle is DEFAULT_VEHICLE:
        notes.append("ego size: the default vehicle (CommonRoad type 2, BMW 320i)")
    centre = np.asarray(init.position, dtype=float)
    heading = float(getattr(init, "orientation", 0.0))
    rear = centre - vehicle.wheelbase / 2.0 * np.array([math.cos(heading), math.sin(heading)])
    speed = float(getattr(init, "velocity", 0.0) or 0.0)
    if speed < 0.0:
        notes.append(f"ego speed {speed:g} m/s (reversing) taken as 0")
    elif speed > MAX_SPEED:
        notes.append(f"ego speed {speed:g} m/s above the model's {MAX_SPEED:g} m/s: taken as {MAX_SPEED:g}")
    return {"position": rear.tolist(), "heading": heading, "speed": min(max(speed, 0.0), MAX_SPEED),
            "length": vehicle.length, "width": vehicle.width, "wheelbase": vehicle.wheelbase}


def _other_obstacles(cr: Any, keep_road_boundaries: bool, keep_phantoms: bool,
                     notes: list[str]) -> list[tuple[str, Any]]:
    """(role, obstacle) of the static, environment and (when kept) phantom obstacles; road boundaries
    only when kept."""
    kept: list[tuple[str, Any]] = []
    for o in cr.static_obstacles:
        if obstacle_type(o) == "roadBoundary" and not keep_road_boundaries:
            continue
        kept.append(("static", o))
    for o in getattr(cr, "environment_obstacle", []):
        kept.append(("environment", o))
    if keep_phantoms:
        kept += [("phantom", o) for o in getattr(cr, "phantom_obstacle", [])]
    skipped_rb = sum(1 for o in cr.static_obstacles if obstacle_type(o) == "roadBoundary")
    if skipped_rb and not keep_road_boundaries:
        notes.append(f"skipped {skipped_rb} road-boundary obstacles (keep_road_boundaries to keep them)")
    n_ph = len(getattr(cr, "phantom_obstacle", []))
    if n_ph and not keep_phantoms:
        notes.append(f"skipped {n_ph} phantom obstacles (keep_phantoms to keep them)")
    return kept


def _provenance(cr: Any, header: dict[str, str], problem_id: int, dt: float, t0: int, label: str,
                notes: list[str]) -> tuple[str, str, dict[str, Any]]:
    """The scenario's name, its description (the attribution and every note) and its ``source``."""
    benchmark = header.get("benchmarkID") or str(cr.scenario_id)
    attribution = "; ".join(f"{k}: {header[k]}" for k in ("author", "affiliation", "source") if header.get(k))
    name = f"{benchmark} (planning problem {problem_id})"[:200]
    description = (f"Imported from the CommonRoad file {label} ({attribution}). " + " ".join(
        f"{n}." for n in notes))[:20000]
    source = ImportSource(file=label[:500], benchmark_id=benchmark[:200], planning_problem_id=int(problem_id),
                          time_step_size=dt, initial_time_step=t0, attribution=attribution[:2000],
                          notes=notes[:2000]).model_dump()
    return name, description, source


def _check_start_on_road(scenario: Scenario, label: str) -> None:
    """A start off the drivable area would fail every plan: say so at import, where the choice is made."""
    from planner.formulation.transcription import scenario_drivable_area

    try:
        scenario_drivable_area(scenario)
    except ScenarioError as err:
        raise ScenarioError([(path, f"{msg} (import with drivable_area 'none' to plan without the road limit)")
                             for path, msg in err.problems], label) from None
