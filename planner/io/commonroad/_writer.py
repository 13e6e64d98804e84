"""CommonRoad XML out: a plan as a solution file (:func:`solution_xml`), the scenario with the planned ego
as a scenario file (:func:`scenario_xml`), both into a folder (:func:`export_commonroad`).

Needs the optional extra ``csplan[commonroad]``; commonroad-io is imported only when a writer runs.
Conventions: obstacles keep their ids (numeric ones; others are numbered after the largest) and
CommonRoad types (``source_type``, else :data:`KIND_TO_TYPE`); moving ones get a trajectory prediction
on the file's time steps over the horizon; map areas that came from lanelets go back as lanelets.
The ego goes out at its centre (CommonRoad's reference point), ``wheelbase / 2`` ahead of our rear axle.
Errors (a trajectory unfit for export, what commonroad-io refuses to write) raise
:class:`planner.errors.ScenarioError`.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import ScenarioError, require_extra
from planner.io.commonroad._vocabulary import COMMONROAD_IO_VERSION, KIND_TO_TYPE, SOLUTION_VEHICLE_TYPE, quiet
from planner.model.scenario import Scenario
from planner.result import Trajectory

# --------------------------------------------------------------------------- shared


def _cr_ids(scenario: Scenario, reserved: set[int]) -> dict[str, int]:
    """Integer CommonRoad ids: imported (numeric) ids kept, the others numbered after the largest."""
    out: dict[str, int] = {}
    used = set(reserved)
    for o in scenario.obstacles:
        if o.id.isdigit() and int(o.id) not in used:
            out[o.id] = int(o.id)
            used.add(int(o.id))
    nxt = max(used, default=0) + 1
    for o in scenario.obstacles:
        if o.id not in out:
            out[o.id] = nxt
            used.add(nxt)
            nxt += 1
    return out


def _meta(scenario: Scenario) -> tuple[str, int, float, int]:
    """(benchmark id, planning problem id, time step [s], initial time step) of the export."""
    src = scenario.source
    if src is not None:
        return src.benchmark_id, src.planning_problem_id, src.time_step_size, src.initial_time_step
    return "ZAM_Csplan-1_1_T-1", 1, scenario.horizon.dt, 0


def _scenario_id(benchmark: str) -> Any:
    from commonroad.common.common_scenario import ScenarioID

    with quiet():
        return ScenarioID.from_benchmark_id(benchmark, "2020a")


def _wrap(angle: float) -> float:
    """An angle in [-pi, pi] (CommonRoad checks orientations)."""
    return math.remainder(float(angle), 2.0 * math.pi)


def check_trajectory(traj: Trajectory, scenario: Scenario, path: str = "trajectory") -> None:
    """A plan's trajectory fit for export: finite, times from 0 increasing, within the horizon (one step slack)."""
    t, s = traj.t, traj.states
    problem = None
    if t.ndim != 1 or len(t) < 2 or s.shape != (len(t), 5):
        problem = f"needs at least 2 times and one state row per time; got {t.shape} times, {s.shape} states"
    elif not (np.all(np.isfinite(t)) and np.all(np.isfinite(s))):
        problem = "times and states must be finite"
    elif abs(t[0]) > 1e-9 or np.any(np.diff(t) <= 0.0):
        problem = "times must start at 0 and increase"
    elif t[-1] > scenario.horizon.duration + scenario.horizon.dt + 1e-9:
        problem = f"ends at {t[-1]:g} s, after the scenario's horizon of {scenario.horizon.duration:g} s"
    if problem:
        raise ScenarioError([(path, problem)])


def _resample(traj: Trajectory, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The plan's states on the file's time grid: times [s] and rows [x, y, heading, speed, steering]."""
    t_end = float(traj.t[-1])
    n = max(1, int(math.floor(t_end / dt + 1e-6)))
    t = np.arange(n + 1) * dt
    if len(traj.t) == n + 1 and np.allclose(traj.t, t, atol=1e-9):
        return t, traj.states
    cols = [np.interp(t, traj.t, traj.states[:, j]) for j in range(traj.states.shape[1])]
    return t, np.column_stack(cols)


def _writing(what: str, fn: Any, *args: Any) -> str:
    """Run a commonroad-io writer; its asserts and value errors become a ScenarioError naming ``what``."""
    require_extra("commonroad", f"CommonRoad export ({what})")
    try:
        return str(fn(*args))
    except ScenarioError:
        raise
    except (AssertionError, ValueError, TypeError, KeyError, AttributeError) as err:
        raise ScenarioError([("scenario", f"cannot be written as a CommonRoad {what} by commonroad-io "
                                          f"{COMMONROAD_IO_VERSION} ({type(err).__name__}): {str(err)[:300]}")]
                            ) from None



# --------------------------------------------------------------------------- solution file


def solution_xml(scenario: Scenario, trajectory: Trajectory, computation_time: float | None = None) -> str:
    """The plan as a CommonRoad solution file: kinematic single-track model (KS), vehicle type 2,
    cost function SM1, the file's benchmark and planning problem ids (see :func:`_solution_xml`)."""
    return _writing("solution file", _solution_xml, scenario, trajectory, computation_time)


def _solution_xml(scenario: Scenario, trajectory: Trajectory, computation_time: float | None) -> str:
    """The plan as a CommonRoad solution file: kinematic single-track model (KS), vehicle type 2,
    cost function SM1, the file's benchmark and planning problem ids.

    KS states are at the rear axle (CommonRoad's vehicle models), which is our reference point, so
    ``x, y`` go out unchanged; time steps are the file's, from the problem's initial time step.
    """
    from commonroad.common.solution import (
        CommonRoadSolutionWriter,
        CostFunction,
        PlanningProblemSolution,
        Solution,
        VehicleModel,
        VehicleType,
    )
    from commonroad.scenario.state import KSState
    from commonroad.scenario.trajectory import Trajectory as CrTrajectory

    check_trajectory(trajectory, scenario)
    benchmark, pp_id, dt, t0 = _meta(scenario)
    t, s = _resample(trajectory, dt)
    states = [KSState(time_step=t0 + k, position=np.array([s[k, 0], s[k, 1]]), steering_angle=float(s[k, 4]),
                      velocity=float(s[k, 3]), orientation=_wrap(s[k, 2])) for k in range(len(t))]
    pps = PlanningProblemSolution(planning_problem_id=pp_id, vehicle_model=VehicleModel.KS,
                                  vehicle_type=VehicleType[SOLUTION_VEHICLE_TYPE], cost_function=CostFunction.SM1,
                                  trajectory=CrTrajectory(t0, states))
    with quiet():
        sol = Solution(_scenario_id(benchmark), [pps], computation_time=computation_time)
        return str(CommonRoadSolutionWriter(sol).dump(pretty=True))


# --------------------------------------------------------------------------- scenario file


def scenario_xml(scenario: Scenario, trajectory: Trajectory | None = None) -> str:
    """The scenario as CommonRoad 2020a XML, the planned ego (if given) as a dynamic car obstacle
    (see :func:`_scenario_xml`)."""
    return _writing("scenario", _scenario_xml, scenario, trajectory)


def _scenario_xml(scenario: Scenario, trajectory: Trajectory | None) -> str:
    """The scenario as CommonRoad 2020a XML, the planned ego (if given) as a dynamic car obstacle.

    Obstacles keep their ids (numeric ones; others are numbered) and CommonRoad types
    (``source_type``, else :data:`KIND_TO_TYPE`); moving ones get a trajectory prediction on the
    file's time steps over the horizon; map areas that came from lanelets go back as lanelets.
    """
    from commonroad.planning.planning_problem import PlanningProblemSet
    from commonroad.scenario.scenario import Scenario as CrScenario

    if trajectory is not None:
        check_trajectory(trajectory, scenario)
    benchmark, pp_id, dt, t0 = _meta(scenario)
    n = max(1, round(scenario.horizon.duration / dt))
    with quiet():
        cr = CrScenario(dt, _scenario_id(benchmark))
    ids = _cr_ids(scenario, {pp_id})
    next_id = max([*ids.values(), pp_id], default=0) + 1
    _add_obstacles(cr, scenario, ids, np.arange(n + 1) * dt, t0)
    if trajectory is not None:
        _add_planned_ego(cr, scenario, trajectory, next_id, dt, t0)
        next_id += 1
    _add_lanelets(cr, scenario, next_id)
    return _scenario_file(cr, PlanningProblemSet([_planning_problem(scenario, pp_id, t0, n)]), scenario)


def _cr_shape(o_shape: str, length: float, width: float) -> Any:
    from commonroad.geometry.obstacle_shapes.circle_obstacle_shape import CircleObstacleShape
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape

    if o_shape == "circle":
        return CircleObstacleShape(radius=length / 2.0)
    return RectObstacleShape(width=width, length=length)  # an ellipse goes out as its bounding rectangle


def _initial_state(x: float, y: float, h: float, v: float, time_step: int) -> Any:
    """A CommonRoad initial state at the centre ``(x, y)`` [m], heading ``h`` [rad], speed ``v`` [m/s]."""
    from commonroad.scenario.state import InitialState

    return InitialState(time_step=time_step, position=np.array([x, y]), orientation=_wrap(h), velocity=v,
                        acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)


def _prediction(xs: np.ndarray, ys: np.ndarray, hs: np.ndarray, vs: np.ndarray, shape: Any, t0: int) -> Any:
    """A trajectory prediction of the poses after the first (time steps ``t0 + 1``, ...)."""
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.state import CustomState
    from commonroad.scenario.trajectory import Trajectory as CrTrajectory

    states = [CustomState(time_step=t0 + k, position=np.array([xs[k], ys[k]]), orientation=_wrap(hs[k]),
                          velocity=float(vs[k])) for k in range(1, len(xs))]
    return TrajectoryPrediction(CrTrajectory(t0 + 1, states), shape)


def _add_obstacles(cr: Any, scenario: Scenario, ids: dict[str, int], times: np.ndarray, t0: int) -> None:
    """Each obstacle as a dynamic (moving: with its prediction at ``times`` [s]) or a static one."""
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType, StaticObstacle

    types = {t.value for t in ObstacleType}
    for o in scenario.obstacles:
        ctype = o.source_type if o.source_type in types and o.source_type != "phantom" else KIND_TO_TYPE[o.kind]
        shape = _cr_shape(o.shape, o.length, o.width)
        x, y, h, vx, vy = o.states(times)
        v = np.hypot(vx, vy)
        moving = o.trajectory is not None or o.speed > 0.0
        if moving:
            obs: Any = DynamicObstacle(ids[o.id], ObstacleType(ctype), shape,
                                       _initial_state(float(x[0]), float(y[0]), float(h[0]), float(v[0]), t0),
                                       _prediction(x, y, h, v, shape, t0))
        else:
            obs = StaticObstacle(ids[o.id], ObstacleType(ctype), shape,
                                 _initial_state(float(x[0]), float(y[0]), float(h[0]), 0.0, t0))
        cr.add_objects(obs)


def _add_planned_ego(cr: Any, scenario: Scenario, trajectory: Trajectory, obstacle_id: int, dt: float,
                     t0: int) -> None:
    """The planned ego as a dynamic car on the file's time grid, at its centre."""
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType

    ego = scenario.ego
    half = ego.wheelbase / 2.0
    _, s = _resample(trajectory, dt)
    cx = s[:, 0] + half * np.cos(s[:, 2])
    cy = s[:, 1] + half * np.sin(s[:, 2])
    shape = _cr_shape("rectangle", ego.length, ego.width)
    cr.add_objects(DynamicObstacle(obstacle_id, ObstacleType.CAR, shape,
                                   _initial_state(float(cx[0]), float(cy[0]), float(s[0, 2]), float(s[0, 3]), t0),
                                   _prediction(cx, cy, s[:, 2], s[:, 3], shape, t0)))


def _add_lanelets(cr: Any, scenario: Scenario, next_id: int) -> None:
    """Map areas that came from lanelets (left border, then the right one reversed) as lanelets, numbered
    from ``next_id``."""
    from commonroad.scenario.lanelet import Lanelet

    for area in scenario.map.areas:
        pts = np.asarray(area.polygon, dtype=float)
        if area.kind not in ("road", "sidewalk", "crosswalk") or len(pts) % 2 or len(pts) < 4:
            continue
        m = len(pts) // 2
        left, right = pts[:m], pts[m:][::-1]
        cr.add_objects(Lanelet(left, (left + right) / 2.0, right, next_id))
        next_id += 1


def _planning_problem(scenario: Scenario, pp_id: int, t0: int, n: int) -> Any:
    """The ego's start (at its centre) as planning problem ``pp_id``, its goal the horizon's last step."""
    from commonroad.common.util import Interval
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem
    from commonroad.scenario.state import CustomState

    ego = scenario.ego
    half = ego.wheelbase / 2.0
    x0, y0 = ego.position
    cx0, cy0 = x0 + half * math.cos(ego.heading), y0 + half * math.sin(ego.heading)
    goal = GoalRegion([CustomState(time_step=Interval(t0 + n, t0 + n))])
    return PlanningProblem(pp_id, _initial_state(cx0, cy0, ego.heading, ego.speed, t0), goal)


def _scenario_file(cr: Any, problems: Any, scenario: Scenario) -> str:
    """The XML text commonroad-io writes for ``cr`` and ``problems``, with the imported file's author,
    affiliation and source (else csplan's)."""
    from commonroad.common.file_writer import CommonRoadFileWriter
    from commonroad.common.util import FileFormat
    from commonroad.common.writer.file_writer_interface import OverwriteExistingFile

    src = scenario.source
    author, affiliation, origin = "csplan", "", "csplan export"
    if src is not None and src.attribution:
        parts = dict(p.split(": ", 1) for p in src.attribution.split("; ") if ": " in p)
        author = parts.get("author", author)
        affiliation = parts.get("affiliation", affiliation)
        origin = f"{parts.get('source', 'CommonRoad')}; planned with csplan"
    with tempfile.TemporaryDirectory(prefix="csplan-cr-") as tmp, quiet():
        path = Path(tmp) / "scenario.xml"
        writer = CommonRoadFileWriter(cr, problems, author=author, affiliation=affiliation,
                                      source=origin, tags=set(), file_format=FileFormat.XML)
        writer.write_to_file(str(path), OverwriteExistingFile.ALWAYS)
        return path.read_text(encoding="utf-8")


def export_commonroad(scenario: Scenario, trajectory: Trajectory, out_dir: str | Path,
                      computation_time: float | None = None) -> tuple[Path, Path]:
    """Write ``solution_<benchmark>.xml`` and ``<benchmark>_planned.xml`` into ``out_dir``; their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    benchmark = _meta(scenario)[0]
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in benchmark)
    sol = out / f"solution_{safe}.xml"
    sol.write_text(solution_xml(scenario, trajectory, computation_time), encoding="utf-8")
    scn = out / f"{safe}_planned.xml"
    scn.write_text(scenario_xml(scenario, trajectory), encoding="utf-8")
    return sol, scn
