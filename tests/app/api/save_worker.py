"""A process that saves revisions of one scenario in a loop, printing each commit.

``python -m tests.app.api.save_worker URL SCENARIO_ID``: used by the kill -9 test, which kills it at
a random moment, most likely inside a transaction. Revision n has the name ``rev n`` and
``n % 40 + 1`` obstacles, so a reader can tell a whole revision from a mixed one.
"""

from __future__ import annotations

import sys
from typing import Any

from app.store import ScenarioStore
from planner import parse_scenario


def revision_body(n: int) -> dict[str, Any]:
    return {
        "name": f"rev {n}",
        "description": f"revision {n} " * 1500,
        "horizon": {"duration": 1.5, "steps": 10},
        "ego": {"position": [0.0, 0.0], "heading": 0.0, "speed": 8.0},
        "severity_table": "setting_1",
        "obstacles": [{"id": f"t{i}", "kind": "tree", "position": [5.0 + i, 8.0 + n % 7]} for i in range(n % 40 + 1)],
    }


def main(url: str, scenario_id: str) -> None:
    store = ScenarioStore.open(url)
    base = store.get(scenario_id).head_revision
    while True:
        n = base + 1
        store.put(scenario_id, parse_scenario(revision_body(n)), base_revision=base)
        print(f"committed {n}", flush=True)
        base = n


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
