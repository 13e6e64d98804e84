"""``api_router``: every router of the REST API, in the order the schema lists them (mounted at ``/api``)."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.routes import commonroad, meta, plan, questionnaires, rooms, scenarios, severity, sweeps

api_router = APIRouter()
for _area in (plan, severity, commonroad, scenarios, sweeps, rooms, questionnaires, meta):
    api_router.include_router(_area.router)
