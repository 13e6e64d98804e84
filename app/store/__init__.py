"""The scenario library: built-ins from ``scenarios/`` plus users' scenarios with revisions.

Plain Python, no HTTP::

    store = ScenarioStore.open("sqlite:///data/csplan.sqlite3", builtins_dir=Path("scenarios"))
    saved = store.save(scenario)                    # StoredScenario(id=..., revision=1, ...)
    store.put(saved.id, changed, base_revision=1)   # revision 2, or RevisionConflict
"""

from app.store.library import (
    BuiltinReadOnly,
    NotDeleted,
    NotFound,
    RevisionConflict,
    RevisionInfo,
    ScenarioStore,
    StoreCorrupt,
    StoredScenario,
    StoreError,
)

__all__ = [
    "BuiltinReadOnly",
    "NotDeleted",
    "NotFound",
    "RevisionConflict",
    "RevisionInfo",
    "ScenarioStore",
    "StoreCorrupt",
    "StoreError",
    "StoredScenario",
]
