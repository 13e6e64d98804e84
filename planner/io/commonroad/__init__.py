"""CommonRoad import and export (optional extra ``csplan[commonroad]``): CommonRoad XML in and out.

* :func:`import_commonroad` (``path_or_bytes, problem_id=...) -> Scenario``) and :func:`read_commonroad`:
  :mod:`planner.io.commonroad._reader` (the planning problem, horizon and ego), with the obstacles'
  shapes and predictions in :mod:`planner.io.commonroad._obstacles`;
* :func:`solution_xml`, :func:`scenario_xml`, :func:`export_commonroad` and :func:`check_trajectory`:
  :mod:`planner.io.commonroad._writer`;
* :data:`KIND_TO_TYPE`, :data:`TYPE_TO_KIND`, :data:`DEFAULT_VEHICLE`: :mod:`planner.io.commonroad._vocabulary`.

commonroad-io itself is imported only when one of the functions runs.
"""

from planner.io.commonroad._reader import ROAD_BEHIND, import_commonroad, read_commonroad
from planner.io.commonroad._vocabulary import COMMONROAD_IO_VERSION, DEFAULT_VEHICLE, KIND_TO_TYPE, TYPE_TO_KIND
from planner.io.commonroad._writer import check_trajectory, export_commonroad, scenario_xml, solution_xml

__all__ = [
    "COMMONROAD_IO_VERSION",
    "DEFAULT_VEHICLE",
    "KIND_TO_TYPE",
    "ROAD_BEHIND",
    "TYPE_TO_KIND",
    "check_trajectory",
    "export_commonroad",
    "import_commonroad",
    "read_commonroad",
    "scenario_xml",
    "solution_xml",
]
