"""The ``csplan`` command: ``csplan plan ...`` (from :mod:`planner.cli.main`), ``csplan serve`` and
``csplan warmup``."""

from __future__ import annotations

import argparse
import sys

from planner.cli.commonroad import add_commonroad_commands
from planner.cli.main import add_plan_command, run
from planner.cli.sweep import add_sweep_commands
from planner.runtime.memory import keep_freed_memory


def _cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from app.designer.store_adapter import designer_lifespan
    from app.logging_filters import uvicorn_log_config
    from app.main import create_app
    from app.settings import Settings, designer_port
    from app.warmup import warmup_lifespan

    overrides = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
    settings = Settings(**overrides)
    app = create_app(settings, extra_lifespans=[designer_lifespan, warmup_lifespan])
    port = designer_port(settings)
    designer = "designer off" if port is None else f"3D designer at http://{settings.host}:{settings.port}/"
    print(f"csplan: serving on http://{settings.host}:{settings.port} ({designer}; API docs at /docs), "
          f"database {settings.database_url}", file=sys.stderr, flush=True)
    # proxy_headers=False: the service is reached directly, so X-Forwarded-For is a client's claim,
    # not its address (the guess limit counts by address); the log redacts keys in query strings
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=settings.log_level, proxy_headers=False,
                log_config=uvicorn_log_config())
    return 0


def _cmd_warmup(args: argparse.Namespace) -> int:
    from app.pool import options_from_settings
    from app.settings import Settings
    from planner import load_scenario
    from planner.runtime.warmup import default_scenarios, warm_up

    settings = Settings()
    scenarios = ([(path, load_scenario(path)) for path in args.scenarios] if args.scenarios
                 else default_scenarios(settings.scenarios_dir))
    options = options_from_settings(settings)
    for done in warm_up(scenarios, options, on_done=lambda d: print(f"{d.name}: {d.status} in {d.seconds:.1f} s",
                                                                      flush=True)):
        if done.status == "failed":
            return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="csplan", description="Minimum-collision-severity path planner.")
    sub = parser.add_subparsers(dest="command", required=True)
    add_plan_command(sub)
    add_commonroad_commands(sub)  # csplan import / export (planner/cli/commonroad.py)
    add_sweep_commands(sub)
    s = sub.add_parser("serve", help="start the REST service and the 3D designer (settings from CSPLAN_* variables)")
    s.add_argument("--host", help="address to bind (default CSPLAN_HOST or 127.0.0.1)")
    s.add_argument("--port", type=int, help="port (default CSPLAN_PORT or 8000)")
    s.set_defaults(func=_cmd_serve)
    w = sub.add_parser("warmup", help="compile the kernels of the built-in scenarios (or of the given files) ahead "
                                      "of the first plan: for a Docker build step or a workshop laptop")
    w.add_argument("scenarios", nargs="*",
                   help="scenario files (default: the built-in scenarios, CSPLAN_SCENARIOS_DIR)")
    w.set_defaults(func=_cmd_warmup)
    return parser


def main(argv: list[str] | None = None) -> int:
    keep_freed_memory()
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
