"""``csplan import FILE.xml`` and ``csplan export RESULT.json --commonroad DIR``.

Registered by both ``csplan`` parsers (planner/cli/main.py, app/cli.py) with :func:`add_commonroad_commands`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

from planner.cli.args import output_folder
from planner.errors import ScenarioError
from planner.model.presets import SEVERITY_PRESETS
from planner.model.scenario import Scenario, load_scenario, read_json_file, save_scenario
from planner.result import Trajectory


def summary(scenario: Scenario) -> str:
    """A few lines saying what an import produced (which problem, obstacles by kind, horizon, notes)."""
    src = scenario.source
    kinds = Counter(o.source_type or o.kind.value for o in scenario.obstacles)
    lines = [
        f"imported  {src.file if src else scenario.name}: benchmark {src.benchmark_id if src else '?'}, "
        f"planning problem {src.planning_problem_id if src else '?'}",
        f"obstacles {len(scenario.obstacles)}" + (f" ({', '.join(f'{n} {k}' for k, n in sorted(kinds.items()))})"
                                                  if kinds else ""),
        f"horizon   {scenario.horizon.duration:g} s in {scenario.horizon.steps} steps; "
        f"map: {len(scenario.map.areas)} areas, {len(scenario.map.markings)} markings, "
        f"{len(scenario.map.road_edges)} road edges",
    ]
    lines += [f"note      {n}" for n in (src.notes if src else [])]
    if scenario.drivable_area != "none":
        area = scenario.drivable_area
        what = repr(area) if isinstance(area, str) else f"{len(area)} polygons"
        lines.append(f"note      drivable area {what}: the planner keeps the ego body on it")
    return "\n".join(lines)


def _cmd_import(args: argparse.Namespace) -> int:
    from planner.io.commonroad import import_commonroad

    if args.out:
        output_folder(Path(args.out).parent)
    sc = import_commonroad(
        args.file, problem_id=args.problem, preset=args.setting, duration=args.duration,
        keep_road_boundaries=args.keep_road_boundaries, keep_phantoms=args.keep_phantoms,
        drivable_area=args.drivable_area,
    )
    if args.out:
        save_scenario(sc, args.out)
        print(f"{summary(sc)}\nwrote     {args.out}", file=sys.stderr)
    else:
        json.dump(sc.to_json_dict(), sys.stdout, indent=2)
        print()
        print(summary(sc), file=sys.stderr)
    return 0


def _load_trajectory(path: Path) -> tuple[Trajectory, float | None]:
    data = read_json_file(path)
    try:
        traj = Trajectory.from_dict(data["level2"]["trajectory"])
    except (ValueError, KeyError, TypeError) as err:
        raise ScenarioError([("level2.trajectory", f"not a csplan result JSON ({type(err).__name__}: {err})")],
                            str(path)) from None
    total = data.get("timing", {}).get("total_s")
    return traj, float(total) if isinstance(total, (int, float)) else None


def _cmd_export(args: argparse.Namespace) -> int:
    from planner.io.commonroad import export_commonroad

    result = Path(args.result)
    scenario_path = Path(args.scenario) if args.scenario else result.with_name("scenario.json")
    scenario = load_scenario(scenario_path)
    traj, seconds = _load_trajectory(result)
    sol, scn = export_commonroad(scenario, traj, args.commonroad, computation_time=seconds)
    if scenario.source is None:
        print("csplan: the scenario was not imported from CommonRoad: benchmark id ZAM_Csplan-1_1_T-1",
              file=sys.stderr)
    print(f"wrote {sol} (solution, KS model) and {scn} (scenario with the planned ego)", file=sys.stderr)
    return 0


def add_commonroad_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``import`` and ``export`` to a ``csplan`` parser's subcommands."""
    p = sub.add_parser("import", help="import a CommonRoad XML file as a scenario (needs csplan[commonroad])")
    p.add_argument("file", help="CommonRoad XML file")
    p.add_argument("--problem", type=int, metavar="ID", help="planning problem id (default: the first)")
    p.add_argument("--out", metavar="scenario.json", help="write the scenario here (default: stdout)")
    p.add_argument("--setting", default="setting_1", choices=sorted(SEVERITY_PRESETS), help="severity preset")
    p.add_argument("--duration", type=float, metavar="S", help="time window [s] (default: to the goal time)")
    p.add_argument("--keep-road-boundaries", action="store_true", help="keep roadBoundary obstacles")
    p.add_argument("--keep-phantoms", action="store_true", help="keep phantom obstacles")
    p.add_argument("--drivable-area", default="none", choices=["none", "road", "road+sidewalk"],
                   help="keep the ego body on the lanelets ('road') or not ('none', the default)")
    p.set_defaults(func=_cmd_import)
    e = sub.add_parser("export", help="export a plan as CommonRoad solution and scenario XML")
    e.add_argument("result", help="result.json of `csplan plan --out DIR`")
    e.add_argument("--commonroad", required=True, metavar="DIR", help="directory for the XML files")
    e.add_argument("--scenario", metavar="scenario.json", help="the planned scenario (default: beside RESULT)")
    e.set_defaults(func=_cmd_export)
