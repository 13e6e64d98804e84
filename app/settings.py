"""The service's one settings class: every knob is a ``CSPLAN_*`` environment variable.

Numerical defaults of the planner stay in :class:`planner.PlannerOptions`; only what an operator
tunes (where to listen, where the database lives, how many solves run at once) lives here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from planner.model.scenario import MIN_DURATION

REPO_ROOT = Path(__file__).resolve().parents[1]


class Limits(BaseModel):
    """Input limits checked before any solve (``CSPLAN_LIMITS__MAX_OBSTACLES=50`` etc.)."""

    max_obstacles: int = Field(default=100, ge=1, le=128, description="obstacles per scenario")
    max_steps: int = Field(default=400, ge=2, le=400, description="horizon.steps")
    max_duration_s: float = Field(default=15.0, ge=MIN_DURATION, le=15.0, description="horizon.duration [s]")
    max_grid_cells: int = Field(default=250_000, ge=1, description="cells of one severity map")
    max_body_bytes: int = Field(default=1_000_000, ge=1024, description="request body size [bytes]")


class Settings(BaseSettings):
    """Service settings, read from ``CSPLAN_*`` variables (and an optional ``.env`` file)."""

    model_config = SettingsConfigDict(env_prefix="CSPLAN_", env_nested_delimiter="__", env_file=".env",
                                      extra="ignore")

    host: str = Field(default="127.0.0.1", description="address uvicorn binds to (0.0.0.0 inside a container)")
    port: int = Field(default=8000, ge=0, le=65535, description="HTTP port (0: any free port)")
    database_url: str = Field(
        default="sqlite:///data/csplan.sqlite3",
        description="SQLAlchemy URL: sqlite:///PATH (embedded, WAL) or postgresql+psycopg://user@host/db",
    )
    scenarios_dir: Path = Field(default=REPO_ROOT / "scenarios", description="built-in, read-only scenario files")
    warmup: bool = Field(default=True, description="csplan serve plans the built-in scenarios in the background at "
                                                   "start, so that the first plan finds its kernels compiled")
    workers: int = Field(default=2, ge=1, le=64, description="plans solved at the same time (solve pool threads)")
    queue_limit: int = Field(default=16, ge=0, le=10_000, description="plans waiting for a worker; past it: 503")
    planner_workers: int = Field(
        default=0, ge=0, le=64,
        description="processes of one plan's level-1 search (its thread and the planner's helper processes); "
                    "0 = share the cores among the running plans")
    plan_budget_s: float = Field(default=10.0, gt=0.0, le=600.0, description="wall-time budget of one plan [s]")
    plan_cache_ttl_s: float = Field(default=30.0, ge=0.0, description="identical plans within it are cached [s]")
    plan_cache_size: int = Field(default=64, ge=0, description="results kept in the plan cache")
    plan_ids_size: int = Field(default=256, ge=1, le=100_000,
                               description="plans kept for warm re-plans by plan_id (least recently used dropped)")
    plan_ids_ttl_s: float = Field(default=600.0, gt=0.0,
                                  description="a plan_id expires this long after its last use [s]")
    api_token: SecretStr | None = Field(
        default=None, description="when set, library writes need 'Authorization: Bearer <token>' (401/403)")
    db_connect_timeout_s: int = Field(default=5, ge=1, le=120,
                                      description="connecting to a database server gives up after it [s] (503)")
    retry_after_s: int = Field(default=2, ge=1, description="Retry-After of a 503 when the queue is full [s]")
    limits: Limits = Field(default_factory=Limits)
    designer: bool = Field(default=True, description="start the 3D designer (app.designer) beside the API")
    designer_max_tabs: int = Field(default=120, ge=1, le=10_000,
                                   description="designer tabs with a session on the server; past it a tab gets a note")
    designer_tabs_per_address: int = Field(
        default=8, ge=1, le=10_000, description="designer tabs with a session from one machine (the laptop's own: any)")
    viser_port: int | None = Field(default=None, ge=0, le=65535,
                                   description="3D designer port; default: the API port + 1 (0: any free port)")
    static_dir: Path = Field(default=REPO_ROOT / "static", description="the designer's page (index.html)")
    cors_origins: list[str] = Field(default_factory=list,
                                    description='browser origins allowed to call the API, e.g. ["http://localhost:5173"]')
    kernel: Literal["auto", "sx"] = Field(
        default="auto", description="severity kernels: 'auto' compiles C when a compiler works, 'sx' never")
    cache_dir: Path | None = Field(default=None, description="compiled kernels go here (default ~/.cache/csplan)")
    log_level: str = "info"
    sweep_max_jobs: int = Field(default=1, ge=1, le=64, description="sweeps running at once; past it: 503")
    sweep_max_cells: int = Field(default=625, ge=1, le=40_000, description="cells of one sweep (e.g. 25 x 25)")
    sweep_workers: int = Field(default=2, ge=1, le=256, description="local worker processes of one sweep")
    dask_scheduler: str | None = Field(
        default=None, description="tcp://host:8786: run plans, room submissions and sweeps on a Dask cluster "
                                  "(plans run in this process once it cannot be reached, until a restart)")
    import_workers: int = Field(default=1, ge=1, le=16,
                                description="CommonRoad files read at once, each in its own worker process")
    import_queue_limit: int = Field(default=4, ge=0, le=256,
                                    description="CommonRoad imports waiting for a worker; past it: 503")
    import_memory_mb: int = Field(default=256, ge=32, le=65_536,
                                  description="memory one CommonRoad import may use in its worker, beyond the "
                                              "worker's own [MB]; past it: 422")
    import_time_s: float = Field(default=30.0, gt=0.0, le=600.0,
                                 description="wall time one CommonRoad import may take [s]; past it: 422")


def designer_port(settings: Settings) -> int | None:
    """The port the designer should listen on, or None when it is switched off."""
    if not settings.designer:
        return None
    if settings.viser_port is not None:
        return settings.viser_port
    return settings.port + 1 if settings.port else 0
