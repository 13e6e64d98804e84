"""The designer's model and controller, one per browser connection, with no viser import.

:class:`DesignSession` holds the working copy of the scenario, validates every edit through the
planner's own scenario model and keeps an undo/redo history.  :class:`Replanner` re-plans
latest-wins: every request gets a generation number, a result is applied only if no newer edit
came in meanwhile, and a queued solve of a superseded edit is cancelled.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import CancelledError, Future
from dataclasses import dataclass, field
from typing import Any, Literal

from app.designer.seams import FollowStep, PlanSubmitter
from planner import PlanResult, Scenario, ScenarioError, parse_scenario
from planner.model.presets import SEVERITY_PRESETS, ObstacleKind
from planner.model.scenario import KIND_DEFAULTS

HISTORY_LIMIT = 100

EDITABLE_FIELDS = ("label", "kind", "shape", "length", "width", "speed", "heading", "fuzziness", "severity",
                   "position", "uncertainty")
UNCERTAINTY_FIELDS = {"sigma.0": "sigma along [m]", "sigma.1": "sigma across [m]",
                      "growth.0": "growth along [m/s]", "growth.1": "growth across [m/s]"}
"""The editor's words for the parts of ``Obstacle.uncertainty`` (the model's path after ``uncertainty.``)."""


@dataclass(frozen=True)
class EditOutcome:
    """What an edit did: ``ok`` and, when refused, one readable message per broken rule."""

    ok: bool
    errors: tuple[str, ...] = ()

    def __bool__(self) -> bool:
        return self.ok


def readable_problems(err: ScenarioError, data: dict[str, Any]) -> tuple[str, ...]:
    """Turn ``obstacles.3.length: ...`` into ``obstacle 'bus' length: ...`` for the panel."""
    out = []
    obstacles = data.get("obstacles", [])
    for path, msg in err.problems:
        parts = path.split(".")
        if len(parts) >= 2 and parts[0] == "obstacles" and parts[1].isdigit() and int(parts[1]) < len(obstacles):
            oid = obstacles[int(parts[1])].get("id", parts[1])
            rest = ".".join(parts[2:]) or "obstacle"
            if parts[2:3] == ["uncertainty"]:
                rest = UNCERTAINTY_FIELDS.get(".".join(parts[3:]), rest)
            out.append(f"obstacle '{oid}' {rest}: {msg}")
        elif parts[0] == "severity_table" and len(parts) > 1:
            out.append(f"severity value of {parts[1]}: {msg}")
        else:
            out.append(f"{path or 'scenario'}: {msg}")
    return tuple(out)


class DesignSession:
    """The working copy of one participant, its undo/redo history and its change listeners.

    All mutation goes through :meth:`edit`, which validates the changed JSON form with
    :func:`planner.parse_scenario`; a refused edit leaves the working copy unchanged.
    Thread-safe (viser callbacks run on a pool).
    """

    def __init__(self, scenario: Scenario, source: tuple[str, int, bool] | None = None) -> None:
        self._lock = threading.RLock()
        self._data = scenario.to_json_dict()
        self._scenario = scenario.model_copy(deep=True)
        self._undo: list[tuple[str, dict[str, Any], tuple[str, int, bool] | None]] = []
        self._redo: list[tuple[str, dict[str, Any], tuple[str, int, bool] | None]] = []
        self._drag_base: dict[str, Any] | None = None
        self._listeners: list[Callable[[Scenario, str], None]] = []
        self.source = source
        """(library id, revision, builtin) the working copy came from, or None."""
        self.origin = scenario
        """The scenario as it was loaded (or the session began with), before any edit."""
        self.version = 0
        """Counts every change of the working copy (edits, undo, redo, drag steps)."""
        self.fixed: str | None = None
        """Why only the weights may change (a room's fixed scenario: :meth:`fix_all_but_weights`), or None."""
        self._fixed_form: dict[str, Any] | None = None

    # ------------------------------------------------------------------ reading
    @property
    def scenario(self) -> Scenario:
        """The current validated working copy (do not mutate; edit through this class)."""
        with self._lock:
            return self._scenario

    def data(self) -> dict[str, Any]:
        """A deep copy of the JSON form of the working copy."""
        with self._lock:
            return copy.deepcopy(self._data)

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    def undo_label(self) -> str | None:
        return self._undo[-1][0] if self._undo else None

    def redo_label(self) -> str | None:
        return self._redo[-1][0] if self._redo else None

    def fix_all_but_weights(self, reason: str) -> None:
        """From now on refuse every change but of the severity values C (the table's and the
        obstacles' own): a room's scenario is fixed, its participants weigh it. ``reason`` is the refusal."""
        with self._lock:
            self.fixed, self._fixed_form = reason, without_weights(self._data)

    def _refusal(self, data: dict[str, Any]) -> EditOutcome | None:
        if self._fixed_form is None or without_weights(data) == self._fixed_form:
            return None
        return EditOutcome(False, (str(self.fixed),))

    def on_change(self, fn: Callable[[Scenario, str], None]) -> None:
        """Call ``fn(scenario, label)`` after every change (from the thread that made it)."""
        self._listeners.append(fn)

    # ------------------------------------------------------------------ core
    def edit(self, label: str, mutate: Callable[[dict[str, Any]], None], record: bool = True) -> EditOutcome:
        """Apply ``mutate`` to a copy of the JSON form; keep it if it validates.

        ``record=False`` changes the working copy without a history entry (drag steps).
        """
        with self._lock:
            new = copy.deepcopy(self._data)
            try:
                mutate(new)
            except (KeyError, ValueError, TypeError) as err:
                return EditOutcome(False, (f"{label}: {err}",))
            try:
                scenario = parse_scenario(new)
            except ScenarioError as err:
                return EditOutcome(False, readable_problems(err, new))
            if scenario.to_json_dict() == self._data:  # a no-op (e.g. a widget re-sent its value)
                return EditOutcome(True)
            refused = self._refusal(scenario.to_json_dict())
            if refused is not None:
                return refused
            if record:
                self._undo.append((label, self._data, self.source))
                del self._undo[:-HISTORY_LIMIT]
                self._redo.clear()
            self._commit(scenario, label)
        return EditOutcome(True)

    def _commit(self, scenario: Scenario, label: str) -> None:
        self._data = scenario.to_json_dict()
        self._scenario = scenario
        self.version += 1
        for fn in list(self._listeners):
            fn(scenario, label)

    def undo(self) -> str | None:
        """Undo the last recorded edit; returns its label (None if there was none)."""
        return self._step(self._undo, self._redo, "undo")

    def redo(self) -> str | None:
        """Redo the last undone edit; returns its label (None if there was none)."""
        return self._step(self._redo, self._undo, "redo")

    def _step(self, take: list[Any], give: list[Any], verb: str) -> str | None:
        """Move one history entry from ``take`` to ``give``, restoring the state it holds."""
        with self._lock:
            if not take:
                return None
            label, data, source = take.pop()
            give.append((label, self._data, self.source))
            self.source = source
            self._commit(parse_scenario(data), f"{verb} {label}")
            return str(label)

    def load(self, scenario: Scenario, source: tuple[str, int, bool] | None) -> EditOutcome:
        """Replace the working copy by a library scenario (undoable)."""
        with self._lock:
            refused = self._refusal(scenario.to_json_dict())
            if refused is not None:
                return refused
            self._undo.append((f"load {scenario.name}", self._data, self.source))
            self._redo.clear()
            self.source, self.origin = source, scenario
            self._commit(scenario.model_copy(deep=True), f"load {scenario.name}")
        return EditOutcome(True)

    # ------------------------------------------------------------------ obstacles
    def _index(self, data: dict[str, Any], obstacle_id: str) -> int:
        for i, o in enumerate(data["obstacles"]):
            if o["id"] == obstacle_id:
                return i
        raise KeyError(f"no obstacle {obstacle_id!r}")

    def set_obstacle(self, obstacle_id: str, **values: Any) -> EditOutcome:
        """Change fields of one obstacle (label, kind, shape, length, width, speed, heading, fuzziness,
        severity (None = the table's value), position, uncertainty (``{"sigma": [along, across],
        "growth": [along, across]}``; None = certain)).  A circle keeps length == width."""
        bad = [k for k in values if k not in EDITABLE_FIELDS]
        if bad:
            return EditOutcome(False, tuple(f"unknown field {k!r}" for k in bad))
        for k, v in values.items():
            if isinstance(v, float) and not math.isfinite(v):
                return EditOutcome(False, (f"obstacle '{obstacle_id}' {k}: must be a finite number",))

        def mutate(d: dict[str, Any]) -> None:
            o = d["obstacles"][self._index(d, obstacle_id)]
            for k, v in values.items():
                o[k] = list(v) if k == "position" else copy.deepcopy(v)
            if o.get("trajectory") is not None and "speed" in values and values["speed"]:
                raise ValueError("this obstacle follows a timed trajectory; its speed comes from it")
            if o["shape"] == "circle":
                if "width" in values and "length" not in values:
                    o["length"] = o["width"]
                else:
                    o["width"] = o["length"]

        changed = ", ".join(values)
        return self.edit(f"{obstacle_id}: {changed}", mutate)

    def set_uncertainty(self, obstacle_id: str, part: str, value: float) -> EditOutcome:
        """One part of an obstacle's position uncertainty (a key of :data:`UNCERTAINTY_FIELDS`:
        ``sigma.0`` along, ``sigma.1`` across [m], ``growth.0``, ``growth.1`` [m/s]), the others as
        they are; all four zero makes the obstacle certain (``uncertainty`` null)."""
        if part not in UNCERTAINTY_FIELDS:
            known = ", ".join(UNCERTAINTY_FIELDS)
            return EditOutcome(False, (f"unknown part of the uncertainty {part!r}; known: {known}",))
        if not math.isfinite(value):
            field = UNCERTAINTY_FIELDS[part]
            return EditOutcome(False, (f"obstacle '{obstacle_id}' {field}: must be a finite number",))
        name, index = part.split(".")

        def mutate(d: dict[str, Any]) -> None:
            o = d["obstacles"][self._index(d, obstacle_id)]
            u = copy.deepcopy(o.get("uncertainty")) or {"sigma": [0.0, 0.0], "growth": [0.0, 0.0]}
            u[name] = list(u.get(name, [0.0, 0.0]))
            u[name][int(index)] = value
            o["uncertainty"] = u if any([*u.get("sigma", ()), *u.get("growth", ())]) else None

        return self.edit(f"{obstacle_id}: {UNCERTAINTY_FIELDS[part]} = {value:g}", mutate)

    def move_obstacle(
        self, obstacle_id: str, dx: float, dy: float, dyaw: float, phase: Literal["start", "update", "end"]
    ) -> EditOutcome:
        """Shift an obstacle (its whole motion) by (dx, dy) [m] and turn it by dyaw [rad] relative to
        its pose when the drag started.  One history entry per drag, recorded at ``phase == "end"``."""
        with self._lock:
            if phase == "start" or self._drag_base is None:
                self._drag_base = copy.deepcopy(self._data)
            base = self._drag_base

            def mutate(d: dict[str, Any]) -> None:
                i = self._index(base, obstacle_id)
                d["obstacles"] = copy.deepcopy(base["obstacles"])
                o = d["obstacles"][i]
                if o.get("trajectory") is not None:
                    o["trajectory"] = [[t, x + dx, y + dy, h + dyaw] for t, x, y, h in o["trajectory"]]
                o["position"] = [o["position"][0] + dx, o["position"][1] + dy]
                o["heading"] = _wrap(o.get("heading", 0.0) + dyaw)

            out = self.edit(f"move {obstacle_id}", mutate, record=False)
            if phase == "end":
                if out.ok and base != self._data:
                    self._undo.append((f"move {obstacle_id}", base, self.source))
                    del self._undo[:-HISTORY_LIMIT]
                    self._redo.clear()
                self._drag_base = None
            return out

    def add_obstacle(
        self, kind: str, position: tuple[float, float], heading: float = 0.0
    ) -> tuple[EditOutcome, str]:
        """Add an obstacle of ``kind`` with that kind's default shape and size; returns its new id."""
        try:
            k = ObstacleKind(kind)
        except ValueError:
            known = ", ".join(x.value for x in ObstacleKind)
            return EditOutcome(False, (f"unknown kind {kind!r}; known: {known}",)), ""
        with self._lock:
            ids = {o["id"] for o in self._data["obstacles"]}
            n = 1
            while f"{k.value}_{n}" in ids:
                n += 1
            oid = f"{k.value}_{n}"
            shape, length, width = KIND_DEFAULTS[k]

            def mutate(d: dict[str, Any]) -> None:
                d["obstacles"].append({
                    "id": oid, "kind": k.value, "shape": shape, "position": [float(position[0]), float(position[1])],
                    "heading": heading, "speed": 0.0, "length": length,
                    "width": length if shape == "circle" else width, "fuzziness": 1.0,
                })

            return self.edit(f"add {oid}", mutate), oid

    def delete_obstacle(self, obstacle_id: str) -> EditOutcome:
        def mutate(d: dict[str, Any]) -> None:
            del d["obstacles"][self._index(d, obstacle_id)]

        return self.edit(f"delete {obstacle_id}", mutate)

    # ------------------------------------------------------------------ severity and settings
    def set_severity(self, kind: str, value: float) -> EditOutcome:
        """C of eq. (6) for one kind (the Table 1 value)."""
        if not math.isfinite(value):
            return EditOutcome(False, (f"severity value of {kind}: must be a finite number",))

        def mutate(d: dict[str, Any]) -> None:
            if kind not in d["severity_table"]:
                raise KeyError(f"unknown kind {kind!r}")
            d["severity_table"][kind] = value

        return self.edit(f"severity {kind} = {value:g}", mutate)

    def apply_preset(self, name: str) -> EditOutcome:
        if name not in SEVERITY_PRESETS:
            return EditOutcome(False, (f"unknown preset {name!r}; known: {', '.join(SEVERITY_PRESETS)}",))

        def mutate(d: dict[str, Any]) -> None:
            d["severity_table"] = dict(SEVERITY_PRESETS[name])

        return self.edit(f"preset {name}", mutate)

    def set_epsilon(self, value: float) -> EditOutcome:
        def mutate(d: dict[str, Any]) -> None:
            d["epsilon"] = value

        return self.edit(f"epsilon = {value:g}", mutate)

    def set_horizon(self, duration: float | None = None, steps: int | None = None) -> EditOutcome:
        def mutate(d: dict[str, Any]) -> None:
            if duration is not None:
                d["horizon"]["duration"] = duration
            if steps is not None:
                d["horizon"]["steps"] = steps

        return self.edit("horizon", mutate)

    def set_principle(self, principle: str) -> EditOutcome:
        """Whose harm counts (``Scenario.principle``): "total" or "worst_off"."""
        def mutate(d: dict[str, Any]) -> None:
            d["principle"] = principle

        return self.edit(f"principle {principle}", mutate)

    def set_footprint(self, mode: str, discs: int | None = None) -> EditOutcome:
        def mutate(d: dict[str, Any]) -> None:
            d["ego"]["footprint"] = mode
            if discs is not None:
                d["ego"]["footprint_discs"] = discs

        return self.edit(f"footprint {mode}", mutate)


def without_weights(data: dict[str, Any]) -> dict[str, Any]:
    """The JSON form of a scenario without what a room's participant weighs: its severity values
    (the table and each obstacle's own C) and whose harm counts (the principle)."""
    out = {k: v for k, v in data.items() if k not in ("severity_table", "principle")}
    out["obstacles"] = [{k: v for k, v in o.items() if k != "severity"} for o in data.get("obstacles", [])]
    return out


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


# ====================================================================== re-planning

PlanStatus = Literal["idle", "busy", "optimal", "acceptable", "best_effort", "failed", "error"]


@dataclass(frozen=True)
class PlanState:
    """What the results panel shows.

    ``result`` always belongs to ``result_generation``; it is the plan of the current working copy
    only when ``current`` is true.  While a newer edit is being solved ``status`` is ``busy``.
    """

    status: PlanStatus
    generation: int
    result_generation: int
    result: PlanResult | None
    message: str = ""
    solve_wall_s: float | None = None
    discarded: int = 0
    edit_time: float | None = None
    """time.perf_counter() of the edit whose result this is (for latency figures)."""
    scenario: Scenario | None = None
    """The scenario ``result`` is the plan of (the working copy may have moved on since)."""

    @property
    def current(self) -> bool:
        return self.result is not None and self.result_generation == self.generation


@dataclass
class _Request:
    generation: int
    scenario: Scenario
    at: float = field(default_factory=time.perf_counter)


class Replanner:
    """Latest-wins re-planning for one session.

    At most one solve per session is in flight.  :meth:`request` supersedes whatever is pending: a
    still-queued future is cancelled, a running one finishes but its result is dropped (its
    generation is no longer the newest), and the newest request is solved next.  ``on_state`` is
    called with every new :class:`PlanState` (from a worker thread).
    """

    def __init__(
        self,
        submit: PlanSubmitter,
        on_state: Callable[[PlanState], None] | None = None,
        retry_delay_s: float = 1.0,
        follow: FollowStep | None = None,
    ) -> None:
        self._submit = submit
        self._follow = follow
        self._follow_pending: _Request | None = None
        self._follow_base: PlanResult | None = None
        self._follow_thread: threading.Thread | None = None
        self._on_state = on_state
        self._retry_delay = retry_delay_s
        self._lock = threading.RLock()  # a cancelled future runs its callback in the cancelling thread
        self._generation = 0
        self._latest: _Request | None = None
        self._inflight: tuple[_Request, Future[PlanResult]] | None = None
        self._last_result: PlanResult | None = None
        self._closed = False
        self._timer: threading.Timer | None = None
        self.state = PlanState("idle", 0, 0, None)
        self._done_event = threading.Condition(self._lock)

    @property
    def generation(self) -> int:
        return self._generation

    @property
    def can_follow(self) -> bool:
        """Whether :meth:`follow` is available (a follow step was given)."""
        return self._follow is not None

    def follow(self, scenario: Scenario) -> int:
        """A drag moved on: one cheap step from the path shown to a plan of ``scenario``.

        Gets a new generation like :meth:`request`, so a full plan still running for an older
        layout is dropped when it ends (a stale full plan never overwrites a newer step); steps run
        on one thread per session, newest first (pointer events that came in meanwhile are
        skipped), and a step is shown only if no newer result is shown already."""
        assert self._follow is not None, "no follow step given"
        with self._lock:
            self._generation += 1
            req = _Request(self._generation, scenario)
            self._latest = None  # a queued full plan of an older layout is not wanted any more
            if self._inflight is not None and self._inflight[1].cancel():
                self._inflight = None
            self._follow_pending = req
            if self._follow_thread is None:
                self._follow_thread = threading.Thread(target=self._follow_loop, name="designer-follow", daemon=True)
                self._follow_thread.start()
            self._done_event.notify_all()
            return req.generation

    def _follow_loop(self) -> None:
        assert self._follow is not None
        while True:
            with self._lock:
                while self._follow_pending is None and not self._closed:
                    self._done_event.wait(0.5)
                if self._closed:
                    return
                req, self._follow_pending = self._follow_pending, None
                base = self._follow_base or self._last_result
            if req is None or base is None:
                continue  # nothing to follow from yet: the drag's full plan will come on release
            try:
                result = self._follow(req.scenario, base)
            except Exception as err:  # a failed step leaves the path shown as it is
                with self._lock:
                    self._set(PlanState(self.state.status, self._generation, self.state.result_generation,
                                        self.state.result, f"follow step failed: {type(err).__name__}: {err}",
                                        discarded=self.state.discarded, scenario=self.state.scenario))
                continue
            with self._lock:
                if req.generation <= self.state.result_generation:  # something newer is shown already
                    self._set(dataclasses.replace(self.state, discarded=self.state.discarded + 1))
                    continue
                self._follow_base = result
                self._set(PlanState(result.status, self._generation, req.generation, result, "following the drag",
                                    time.perf_counter() - req.at, self.state.discarded, req.at, req.scenario))

    def request(self, scenario: Scenario) -> int:
        """Ask for a plan of ``scenario``; returns its generation."""
        with self._lock:
            self._generation += 1
            req = _Request(self._generation, scenario)
            self._latest = req
            self._follow_pending = None  # a follow step of an older layout is not wanted any more
            if self._inflight is not None and self._inflight[1].cancel():
                self._inflight = None
            self._set(PlanState("busy", req.generation, self.state.result_generation, self.state.result,
                                "re-planning…", discarded=self.state.discarded, scenario=self.state.scenario))
            if self._inflight is None:
                self._launch_locked()
            return req.generation

    def _launch_locked(self) -> None:
        req = self._latest
        if req is None or self._closed:
            return
        self._latest = None
        try:
            # warm from the path shown: after a drag that is the newest follow step, planned for a
            # layout next to this one (the plan before the drag may be metres away)
            fut = self._submit(req.scenario, self._follow_base or self._last_result)
        except Exception as err:  # the pool is full (or refuses): retry the newest edit later
            self._latest = req
            self._set(PlanState("busy", self._generation, self.state.result_generation, self.state.result,
                                f"planner busy ({err}); retrying in {self._retry_delay:g} s",
                                discarded=self.state.discarded, scenario=self.state.scenario))
            self._timer = threading.Timer(self._retry_delay, self._retry)
            self._timer.daemon = True
            self._timer.start()
            return
        self._inflight = (req, fut)

        def done(f: Future[PlanResult], r: _Request = req) -> None:
            self._finished(r, f)

        fut.add_done_callback(done)

    def _retry(self) -> None:
        with self._lock:
            if self._inflight is None:
                self._launch_locked()

    def _finished(self, req: _Request, fut: Future[PlanResult]) -> None:
        if fut.cancelled():  # only :meth:`request` and :meth:`close` cancel, and they clean up
            return
        with self._lock:
            if self._inflight is not None and self._inflight[1] is fut:
                self._inflight = None
            if req.generation != self._generation:
                self._set(PlanState(self.state.status, self.state.generation, self.state.result_generation,
                                    self.state.result, self.state.message, self.state.solve_wall_s,
                                    self.state.discarded + 1, self.state.edit_time, self.state.scenario))
            else:
                wall = time.perf_counter() - req.at
                try:
                    result = fut.result()
                except (CancelledError, Exception) as err:
                    self._set(PlanState("error", req.generation, req.generation, None,
                                        f"the planner raised {type(err).__name__}: {err}", wall,
                                        self.state.discarded, req.at))
                else:
                    self._last_result = result
                    self._follow_base = None
                    self._set(PlanState(result.status, req.generation, req.generation, result, result.message,
                                        wall, self.state.discarded, req.at, req.scenario))
            if self._inflight is None and self._latest is not None:
                self._launch_locked()
            self._done_event.notify_all()

    def _set(self, state: PlanState) -> None:
        self.state = state
        if self._on_state is not None:
            self._on_state(state)

    def wait_current(self, timeout: float) -> PlanState:
        """Block until the newest request has its result (for tests and scripts)."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while not (self.state.result_generation == self._generation and self.state.status != "busy"):
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no result for generation {self._generation} within {timeout} s")
                self._done_event.wait(left)
            return self.state

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        """The threads this re-planner started (the follow steps', the retry timer), ended or not."""
        return tuple(t for t in (self._follow_thread, self._timer) if t is not None)

    def close(self) -> None:
        """Stop re-planning: a queued solve is cancelled; a running one (which cannot be) ends
        unseen, since nothing is called back any more, so it keeps only this object alive and not
        the session whose ``on_state`` it was."""
        with self._lock:
            self._closed = True
            self._latest = None
            self._follow_pending = None
            self._on_state = None
            self._done_event.notify_all()  # the follow thread ends
            if self._timer is not None:
                self._timer.cancel()
            if self._inflight is not None:
                self._inflight[1].cancel()


class RateLimiter:
    """True at most once per ``interval_s`` (bounded re-planning during a long drag)."""

    def __init__(self, interval_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.interval = interval_s
        self._clock = clock
        self._last = -math.inf

    def ready(self) -> bool:
        now = self._clock()
        if now - self._last >= self.interval:
            self._last = now
            return True
        return False

    def reset(self) -> None:
        self._last = -math.inf
