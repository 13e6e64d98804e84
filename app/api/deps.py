"""``Annotated`` dependency aliases: the settings, store and pool the lifespan put on ``app.state``."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from app.pool import SolvePool
from app.settings import Settings
from app.store import ScenarioStore


def get_settings(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


def get_store(request: Request) -> ScenarioStore:
    return request.app.state.store  # type: ignore[no-any-return]


def get_pool(request: Request) -> SolvePool:
    return request.app.state.pool  # type: ignore[no-any-return]


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[ScenarioStore, Depends(get_store)]
PoolDep = Annotated[SolvePool, Depends(get_pool)]
