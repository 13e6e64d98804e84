"""The ``csplan`` command line: ``csplan plan FILE [--out DIR] [--json] [--setting NAME]``."""

from __future__ import annotations

import argparse
import json
import sys

from planner.cli.args import add_principle_option, budget, measures_line, output_folder, with_principle
from planner.cli.commonroad import add_commonroad_commands
from planner.cli.sweep import add_sweep_commands
from planner.errors import PlannerError, ScenarioError
from planner.model.presets import SEVERITY_PRESETS
from planner.model.scenario import Scenario, load_scenario
from planner.options import PlannerOptions
from planner.result import PlanResult
from planner.runtime.memory import keep_freed_memory
from planner.runtime.pipeline import plan

PRINCIPLE_WORDS = {
    "total": "level 1 minimised the sum of every obstacle's severity J1 (eq. 12)",
    "worst_off": "level 1 minimised the largest single obstacle's term J1_i (the total breaks ties)",
}


def _summary(scenario: Scenario, result: PlanResult) -> str:
    t = result.timing
    lines = [
        f"scenario  {scenario.name}",
        f"status    {result.status}: {result.message}",
        f"principle {result.principle}: {PRINCIPLE_WORDS[result.principle]}",
        f"J1*       {result.J1_level1:.6g}   (level 1's path: its total squared severity, eq. 12)",
        f"J2        {result.J2_level2:.6g} rad²s  (level 2: steering effort, eq. 15; its J1 = {result.J1_level2:.6g})",
        f"final     {measures_line(result)}",
        "top severity contributors (peak cs = C·V_r·f, share of J1):",
    ]
    top = result.top_contributors(5)
    if not top:
        lines.append("  none: the plan stays clear of every obstacle")
    for oid, peak, share in top:
        o = scenario.obstacle(oid)
        c_val = scenario.severity_value(o)
        lines.append(f"  {oid:<22} {o.kind.value:<12} C={c_val:<6g} peak {peak:9.3f}  {100 * share:5.1f} %")
    first = "least J1 first" if result.principle == "total" else "least largest term first"
    lines.append(f"local minima found (one per start, {first}):")
    for c in sorted(result.candidates, key=lambda c: c.objective):
        note = f" ({c.message})" if c.status == "best_effort" else ""
        lines.append(f"  {c.seed:<32} J1={c.J1:<12.6g} {c.status}{note}")
    lines.append(
        f"timing    total {t['total_s'] * 1000:.0f} ms (level 1 {t['level1_s'] * 1000:.0f} ms, "
        f"level 2 {t['level2_s'] * 1000:.0f} ms; one-time build {t['build_s'] * 1000:.0f} ms)"
    )
    return "\n".join(lines)


def _cmd_plan(args: argparse.Namespace) -> int:
    scenario = with_principle(load_scenario(args.file), args.principle)
    if args.setting:
        scenario = scenario.model_copy(update={"severity_table": scenario.model_validate(
            {**scenario.to_json_dict(), "severity_table": args.setting}).severity_table})
    out = output_folder(args.out) if args.out else None
    progress = None if args.quiet else (lambda msg: print(f"\r{msg}", end="", file=sys.stderr, flush=True))
    result = plan(scenario, options=PlannerOptions(time_budget_s=args.budget), progress=progress)
    if progress:
        print(file=sys.stderr)
    if out is not None:
        from planner.io.figures import write_figures

        (out / "result.json").write_text(json.dumps(result.to_dict()) + "\n", encoding="utf-8")
        (out / "scenario.json").write_text(json.dumps(scenario.to_json_dict(), indent=2) + "\n", encoding="utf-8")
        written = write_figures(scenario, result, out)
        if not args.json:
            print(f"wrote {out / 'result.json'} and {', '.join(p.name for p in written)}", file=sys.stderr)
    if args.json:
        json.dump(result.to_dict(), sys.stdout)
        print()
    else:
        print(_summary(scenario, result))
    return 0 if result.status != "failed" else 1


def add_plan_command(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:  # type: ignore[type-arg]
    """Add the ``plan`` subcommand to ``sub`` (the service's ``csplan`` adds ``serve`` beside it)."""
    p: argparse.ArgumentParser = sub.add_parser("plan", help="plan a scenario file and print a summary")
    p.add_argument("file", help="scenario JSON file")
    p.add_argument("--out", metavar="DIR", help="write result.json and PNG figures into DIR")
    p.add_argument("--json", action="store_true", help="print the result JSON on stdout")
    p.add_argument("--setting", choices=sorted(SEVERITY_PRESETS), help="replace the severity table by a Table 1 preset")
    add_principle_option(p)
    p.add_argument("--budget", type=budget, default=PlannerOptions().time_budget_s, help="wall-time budget [s]")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=_cmd_plan)
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="csplan", description="Minimum-collision-severity path planner.")
    sub = parser.add_subparsers(dest="command", required=True)
    add_plan_command(sub)
    add_commonroad_commands(sub)  # csplan import / export (planner/cli/commonroad.py)
    add_sweep_commands(sub)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run a parsed command; planner errors become a message on stderr and exit code 2."""
    try:
        return int(args.func(args))
    except ScenarioError as err:
        print(f"csplan: invalid scenario: {err}", file=sys.stderr)
        return 2
    except PlannerError as err:
        print(f"csplan: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # an output file that cannot be written
        where = f" {err.filename!r}" if err.filename else ""
        print(f"csplan: cannot write{where}: {err.strerror or err}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    keep_freed_memory()
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
