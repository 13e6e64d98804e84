"""CommonRoad import and export (optional extra ``csplan[commonroad]``); see :mod:`planner.io.commonroad._mapping`.

``import_commonroad(path_or_bytes, problem_id=...) -> Scenario``, ``solution_xml(scenario, trajectory)``,
``scenario_xml(scenario, trajectory)``, ``export_commonroad(scenario, trajectory, out_dir)``.
commonroad-io itself is imported only when one of them runs.
"""

from planner.io.commonroad._mapping import (
    COMMONROAD_IO_VERSION,
    DEFAULT_VEHICLE,
    KIND_TO_TYPE,
    TYPE_TO_KIND,
    export_commonroad,
    import_commonroad,
    read_commonroad,
    scenario_xml,
    solution_xml,
)

__all__ = [
    "COMMONROAD_IO_VERSION",
    "DEFAULT_VEHICLE",
    "KIND_TO_TYPE",
    "TYPE_TO_KIND",
    "export_commonroad",
    "import_commonroad",
    "read_commonroad",
    "scenario_xml",
    "solution_xml",
]
