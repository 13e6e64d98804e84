"""Severity constants C per kind of object: Table 1 of Wang & Gerdts, completed for other kinds.

Table 1 rates pedestrians, buses, cars, bus stations and buildings.  The kinds it lacks get
values by analogy, documented here and in ``scenarios/README.md``:

* bicycle: a vulnerable road user like a pedestrian, so the pedestrian value of each setting;
* truck: a heavy vehicle like a bus (30);
* tree: a rigid roadside object like a building (10);
* unknown: the car value (20), the middle of the scale, until perception says more.
"""

from __future__ import annotations

from enum import StrEnum


class ObstacleKind(StrEnum):
    """Kinds of object, named as in CommonRoad's ``ObstacleType`` where it has them."""

    PEDESTRIAN = "pedestrian"
    BICYCLE = "bicycle"
    CAR = "car"
    BUS = "bus"
    TRUCK = "truck"
    BUS_STATION = "bus_station"
    BUILDING = "building"
    TREE = "tree"
    UNKNOWN = "unknown"


_SETTING_1 = {
    ObstacleKind.PEDESTRIAN: 40.0,
    ObstacleKind.BICYCLE: 40.0,
    ObstacleKind.CAR: 20.0,
    ObstacleKind.BUS: 30.0,
    ObstacleKind.TRUCK: 30.0,
    ObstacleKind.BUS_STATION: 10.0,
    ObstacleKind.BUILDING: 10.0,
    ObstacleKind.TREE: 10.0,
    ObstacleKind.UNKNOWN: 20.0,
}
_SETTING_2 = {
    **_SETTING_1,
    ObstacleKind.PEDESTRIAN: 200.0,
    ObstacleKind.BICYCLE: 200.0,
}

SEVERITY_PRESETS: dict[str, dict[str, float]] = {
    "setting_1": {k.value: v for k, v in _SETTING_1.items()},
    "setting_2": {k.value: v for k, v in _SETTING_2.items()},
}
"""Preset name -> full mapping kind -> C.  Copy before changing."""

PRESET_DESCRIPTIONS = {
    "setting_1": "Table 1, setting 1: pedestrians 40, buses 30, cars 20, bus stations and buildings 10.",
    "setting_2": "Table 1, setting 2: as setting 1 but pedestrians 200.",
}


def preset(name: str) -> dict[str, float]:
    """A fresh copy of the named preset; KeyError names the known presets."""
    try:
        return dict(SEVERITY_PRESETS[name])
    except KeyError:
        raise KeyError(f"unknown severity preset {name!r}; known: {', '.join(SEVERITY_PRESETS)}") from None
