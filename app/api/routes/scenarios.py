"""The scenario library: ``/api/scenarios`` with revisions, soft delete and undo."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Path, Query, Response, status

from app.api.deps import SettingsDep, StoreDep
from app.schemas import (
    BODY_ERRORS,
    MAX_DB_INT,
    QUERY_ERRORS,
    WRITE_ERRORS,
    ConflictOut,
    ErrorOut,
    PutBody,
    RevisionList,
    RevisionOut,
    SaveBody,
    ScenarioList,
    ScenarioRecord,
    ScenarioSummary,
    WrappedScenario,
)
from app.security import WriteGuard
from app.service import check_scenario
from app.store import StoredScenario

router = APIRouter(prefix="/scenarios", tags=["scenarios"])

IdPath = Path(description="scenario id (generated; built-ins are builtin-<file name>)", max_length=80)
Responses = dict[int | str, dict[str, Any]]
NOT_FOUND: Responses = {404: {"model": ErrorOut, "description": "unknown or deleted id"}}
DB_DOWN: Responses = {503: {"model": ErrorOut, "description": "the database is unavailable (see Retry-After)"}}
READS: Responses = {**QUERY_ERRORS, **DB_DOWN}
WRITES: Responses = {**WRITE_ERRORS, **DB_DOWN}


def _summary(s: StoredScenario) -> ScenarioSummary:
    return ScenarioSummary(id=s.id, name=s.name, revision=s.head_revision, builtin=s.builtin,
                           created_at=s.created_at, updated_at=s.updated_at, deleted=s.deleted,
                           deleted_at=s.deleted_at)


def _record(s: StoredScenario) -> ScenarioRecord:
    assert s.scenario is not None
    return ScenarioRecord(
        id=s.id, name=s.name, revision=s.revision, head_revision=s.head_revision, builtin=s.builtin,
        created_at=s.created_at, updated_at=s.updated_at, deleted=s.deleted, deleted_at=s.deleted_at,
        scenario=s.scenario.to_json_dict(),
    )


@router.get("", operation_id="list_scenarios", summary="List the library", response_model=ScenarioList,
            responses={**READS})
def list_scenarios(
    store: StoreDep,
    deleted: bool = Query(False, description="true: list only the deleted scenarios (to undo a delete)"),
    limit: int = Query(100, ge=1, le=1000),
    offset: int = Query(0, ge=0, le=MAX_DB_INT),
) -> ScenarioList:
    """Built-ins (read-only, from ``scenarios/``) first, then saved scenarios, newest first."""
    items = store.list(deleted=deleted, limit=limit, offset=offset)
    return ScenarioList(items=[_summary(s) for s in items], total=store.count(deleted=deleted),
                        limit=limit, offset=offset)


@router.post("", operation_id="create_scenario", summary="Save a new scenario (revision 1)",
             status_code=status.HTTP_201_CREATED, response_model=ScenarioRecord, dependencies=[WriteGuard],
             responses={**BODY_ERRORS, **WRITES})
def create_scenario(body: Annotated[SaveBody, Body()], response: Response, store: StoreDep,
                    settings: SettingsDep) -> ScenarioRecord:
    """Body: a scenario, or ``{"scenario": ...}``. The id is generated (never taken from the name)."""
    sc = body.scenario if isinstance(body, WrappedScenario) else body
    check_scenario(sc, settings.limits)
    saved = store.save(sc)
    response.headers["Location"] = f"/api/scenarios/{saved.id}"
    return _record(saved)


@router.get("/{scenario_id}", operation_id="get_scenario", summary="One scenario, at its head or a given revision",
            response_model=ScenarioRecord, responses={**NOT_FOUND, **READS})
def get_scenario(store: StoreDep, scenario_id: str = IdPath,
                 revision: int | None = Query(None, ge=1, le=MAX_DB_INT, description="default: the head revision"),
                 include_deleted: bool = Query(False, description="true: a deleted one too (look before undo)"),
                 ) -> ScenarioRecord:
    return _record(store.get(scenario_id, revision, include_deleted=include_deleted))


@router.put("/{scenario_id}", operation_id="update_scenario", summary="Save a new revision",
            response_model=ScenarioRecord, dependencies=[WriteGuard],
            responses={**NOT_FOUND, **BODY_ERRORS, **WRITES,
                       409: {"model": ConflictOut, "description": "base_revision is not the head any more"}})
def put_scenario(body: PutBody, store: StoreDep, settings: SettingsDep,
                 scenario_id: str = IdPath) -> ScenarioRecord:
    """Body ``{"scenario": ..., "base_revision": N}``: stored as revision N + 1 if N is still the
    head, else 409 with the current ``head_revision``. Nothing is overwritten."""
    check_scenario(body.scenario, settings.limits, "scenario.")
    return _record(store.put(scenario_id, body.scenario, body.base_revision))


@router.delete("/{scenario_id}", operation_id="delete_scenario", summary="Soft-delete (undo with POST .../undelete)",
               response_model=ScenarioRecord, dependencies=[WriteGuard],
               responses={**NOT_FOUND, **QUERY_ERRORS, **WRITES})
def delete_scenario(store: StoreDep, scenario_id: str = IdPath) -> ScenarioRecord:
    """The scenario leaves the list but keeps every revision; ``GET /api/scenarios?deleted=true``
    lists deleted ones."""
    return _record(store.delete(scenario_id))


@router.post("/{scenario_id}/undelete", operation_id="undelete_scenario", summary="Undo a delete",
             response_model=ScenarioRecord, dependencies=[WriteGuard],
             responses={**NOT_FOUND, **QUERY_ERRORS, **WRITES,
                        409: {"model": ErrorOut, "description": "the scenario is not deleted (nothing changes)"}})
def undelete_scenario(store: StoreDep, scenario_id: str = IdPath) -> ScenarioRecord:
    return _record(store.undelete(scenario_id))


@router.get("/{scenario_id}/revisions", operation_id="list_revisions", summary="Every revision, newest first",
            response_model=RevisionList, responses={**NOT_FOUND, **READS})
def list_revisions(store: StoreDep, scenario_id: str = IdPath) -> RevisionList:
    revs = store.revisions(scenario_id)
    return RevisionList(id=scenario_id, items=[RevisionOut(revision=r.revision, created_at=r.created_at,
                                                           name=r.name, sha256=r.sha256) for r in revs])
