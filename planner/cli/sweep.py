"""``csplan sweep`` and ``csplan compare`` (registered by :func:`add_sweep_commands`).

``csplan sweep FILE --axis PATH=START:STOP:COUNT [--axis ...] --out DIR [--scheduler tcp://...]``
plans every cell and writes the table, the paths and the maps; a progress line shows cells done,
the rate and the time left; Ctrl-C cancels and writes what is done.
``csplan compare A.json B.json --out DIR`` (B may also be a preset name: ``setting_2``) plans
both and writes the side-by-side table and paired figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from planner.cli.args import add_principle_option, budget, measures_line, output_folder, with_principle, workers
from planner.errors import ScenarioError
from planner.model.presets import SEVERITY_PRESETS
from planner.model.scenario import PRINCIPLES, load_scenario
from planner.options import PlannerOptions
from planner.runtime.pipeline import plan


def _fmt_s(s: float | None) -> str:
    if s is None:
        return "?"
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def _cmd_sweep(args: argparse.Namespace) -> int:
    from planner.io.sweep_figures import write_sweep
    from planner.studies.executor import CancelToken, executor_from
    from planner.studies.sweep import Progress, run_sweep
    from planner.studies.sweep_spec import Axis, SweepSpec, validate_sweep

    scenario = load_scenario(args.file)
    if not args.axis:
        raise ScenarioError([("axis", "give at least one --axis PATH=START:STOP:COUNT (or PATH=v1,v2,...)")])
    spec = validate_sweep(scenario, SweepSpec(axes=[Axis.parse(a) for a in args.axis], warm_start=args.warm))
    out = output_folder(args.out)
    executor = executor_from(args.scheduler, args.workers)
    cancel = CancelToken()
    shape = " x ".join(str(n) for n in spec.shape)
    print(f"csplan sweep: {spec.n_cells} cells ({shape}) of {scenario.name!r} on {executor.name} "
          f"({executor.workers} workers)", file=sys.stderr, flush=True)
    last = [0.0]

    def progress(p: Progress, rec: object) -> None:
        now = time.monotonic()
        if args.quiet or (now - last[0] < 0.2 and p.done < p.total):
            return
        last[0] = now
        width = 30
        filled = int(width * p.done / max(p.total, 1))
        retry = f", {p.retried_blocks} blocks retried" if p.retried_blocks else ""
        print(f"\r[{'#' * filled}{'.' * (width - filled)}] {p.done}/{p.total} cells, {p.rate:.2f} cells/s, "
              f"{_fmt_s(p.eta_s)} left{retry}   ", end="", file=sys.stderr, flush=True)

    options = PlannerOptions(time_budget_s=args.budget)
    try:
        result = run_sweep(scenario, spec, executor, options, progress, cancel)
    except KeyboardInterrupt:
        cancel.set()
        print("\ncsplan sweep: cancelled", file=sys.stderr)
        executor.close()
        return 130
    finally:
        executor.close()
    if not args.quiet:
        print(file=sys.stderr)
    written = write_sweep(result, out)
    s = result.summary()
    print(f"cells      {s['planned']}/{s['cells']} planned in {s['wall_s']:.1f} s "
          f"({s['cells_per_s'] or 0:.2f} cells/s on {s['executor']})")
    print("status     " + ", ".join(f"{k} {v}" for k, v in sorted(s["status"].items())))
    print(f"checks     {s['planned'] - s['failed_checks']} of {s['planned']} cells pass the consistency checks")
    if s["warm_median_s"] is not None and s["cold_median_s"] is not None:
        print(f"warm start median {s['warm_median_s']:.2f} s per cell ({s['warm_cells']} cells), "
              f"cold {s['cold_median_s']:.2f} s ({s['cold_cells']} cells)")
    print("manoeuvres:")
    for k, v in sorted(s["manoeuvres"].items(), key=lambda kv: -kv[1]):
        print(f"  {v:4d}  {k}")
    print(f"wrote      {', '.join(str(p) for p in written)}")
    return 0 if result.complete and not s["failed_checks"] else 1


def _cmd_compare(args: argparse.Namespace) -> int:
    from planner.io.sweep_figures import compare_figures
    from planner.studies.compare import comparison_table, format_table, variant

    a = with_principle(load_scenario(args.a), args.principle)
    if args.b in SEVERITY_PRESETS:
        b, name_b = variant(a, severity_table=args.b), f"{Path(args.a).stem} with {args.b}"
    elif args.b in PRINCIPLES:
        b, name_b = with_principle(a, args.b), f"{Path(args.a).stem} under {args.b}"
    else:
        b, name_b = with_principle(load_scenario(args.b), args.principle), Path(args.b).stem
    name_a = Path(args.a).stem
    out = output_folder(args.out) if args.out else None
    options = PlannerOptions(time_budget_s=args.budget)
    ra, rb = plan(a, options=options), plan(b, options=options)
    rows = comparison_table(a, ra, b, rb)
    print(format_table(rows, name_a, name_b))
    for name, res in ((name_a, ra), (name_b, rb)):
        print(f"{name} ({res.principle}): {measures_line(res)}")
    if out is not None:
        files = compare_figures((name_a, a, ra), (name_b, b, rb), out)
        (out / "comparison.json").write_text(json.dumps({"a": name_a, "b": name_b,
                                                         "rows": [r.to_dict() for r in rows]}, indent=1) + "\n",
                                             encoding="utf-8")
        print(f"wrote {out / 'comparison.json'}, {', '.join(p.name for p in files)}", file=sys.stderr)
    return 0 if "failed" not in (ra.status, rb.status) else 1


def add_sweep_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``sweep`` and ``compare`` to the ``csplan`` subcommands."""
    p = sub.add_parser("sweep", help="plan a grid of severity values / positions / epsilon and map the decisions")
    p.add_argument("file", help="scenario JSON file")
    p.add_argument("--axis", action="append", metavar="PATH=START:STOP:COUNT",
                   help="severity_table.<kind>, obstacles.<id>.severity, obstacles.<id>.position.x|y, "
                        "obstacles.<id>.uncertainty.sigma[.0|.1], epsilon or ego.speed: START:STOP:COUNT[:log] or "
                        "v1,v2,...; principle=total,worst_off (words); once or twice")
    p.add_argument("--out", metavar="DIR", required=True, help="write cells.parquet, cells.csv, paths.json, PNGs")
    p.add_argument("--scheduler", metavar="tcp://HOST:8786",
                   help="run on a Dask cluster (default: CSPLAN_DASK_SCHEDULER, else a local process pool)")
    p.add_argument("--workers", type=workers, help="local worker processes (default: the number of cores)")
    p.add_argument("--budget", type=budget, default=PlannerOptions().time_budget_s,
                   help="wall-time budget per cell [s]")
    p.add_argument("--warm", choices=["warm", "seed", "none"], default="warm",
                   help="warm: restart the neighbour's minima and add the global stage's better classes (default); "
                        "seed: the neighbour's paths only join the global stage; none: every cell from scratch")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)
    c = sub.add_parser("compare", help="plan two scenarios (or one under a preset) and compare them side by side")
    c.add_argument("a", help="scenario JSON file A")
    c.add_argument("b", help=f"scenario JSON file B, a preset applied to A ({', '.join(SEVERITY_PRESETS)}), "
                             f"or A under another principle ({', '.join(PRINCIPLES)})")
    c.add_argument("--out", metavar="DIR", help="write comparison.json and paired figures")
    add_principle_option(c)
    c.add_argument("--budget", type=budget, default=PlannerOptions().time_budget_s, help="wall-time budget [s]")
    c.set_defaults(func=_cmd_compare)
