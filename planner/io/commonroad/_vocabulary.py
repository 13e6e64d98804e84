"""The vocabulary the CommonRoad reader and writer share: ObstacleType <-> kind tables, the default
vehicle, the limits of the mapping, and a context that keeps commonroad-io quiet."""

from __future__ import annotations

import contextlib
import logging
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

from planner.model.presets import ObstacleKind

COMMONROAD_IO_VERSION = "2026.1"

TYPE_TO_KIND: dict[str, ObstacleKind] = {
    "car": ObstacleKind.CAR,
    "taxi": ObstacleKind.CAR,
    "priorityVehicle": ObstacleKind.CAR,
    "parkedVehicle": ObstacleKind.CAR,
    "truck": ObstacleKind.TRUCK,
    "train": ObstacleKind.TRUCK,
    "bus": ObstacleKind.BUS,
    "bicycle": ObstacleKind.BICYCLE,
    "motorcycle": ObstacleKind.BICYCLE,
    "pedestrian": ObstacleKind.PEDESTRIAN,
    "building": ObstacleKind.BUILDING,
    "constructionZone": ObstacleKind.BUILDING,
    "median_strip": ObstacleKind.BUILDING,
    "roadBoundary": ObstacleKind.BUILDING,
    "pillar": ObstacleKind.TREE,
    "unknown": ObstacleKind.UNKNOWN,
    "phantom": ObstacleKind.UNKNOWN,
}
"""CommonRoad ``ObstacleType`` value -> our kind (whose severity C the preset gives).

A parked vehicle is a car (C of a car, standing still); a motorcycle is a two-wheeler with an
unprotected rider like a bicycle; taxis and priority vehicles are cars; trains are heavy like
trucks; a pillar is a rigid post like a tree; buildings, construction zones, median strips and
road boundaries are rigid like buildings; phantoms (occluded, maybe nothing) are unknown.  The
CommonRoad type itself is kept in ``Obstacle.source_type`` for the export."""

KIND_TO_TYPE: dict[ObstacleKind, str] = {
    ObstacleKind.CAR: "car",
    ObstacleKind.TRUCK: "truck",
    ObstacleKind.BUS: "bus",
    ObstacleKind.BICYCLE: "bicycle",
    ObstacleKind.PEDESTRIAN: "pedestrian",
    ObstacleKind.BUILDING: "building",
    ObstacleKind.BUS_STATION: "building",
    ObstacleKind.TREE: "pillar",
    ObstacleKind.UNKNOWN: "unknown",
}
"""Our kind -> CommonRoad type, for obstacles that were not imported (no ``source_type``)."""


@dataclass(frozen=True)
class Vehicle:
    """A vehicle's size [m]: length, width and wheelbase."""

    length: float
    width: float
    wheelbase: float


DEFAULT_VEHICLE = Vehicle(4.508, 1.610, 2.578)
"""CommonRoad vehicle type 2 (BMW 320i, ``vehiclemodels.parameters_vehicle2``): l, w, a + b [m]."""
SOLUTION_VEHICLE_TYPE = "BMW_320i"
EGO_COPY_DISTANCE = 0.5
EGO_COPY_HEADING = 0.35
"""An obstacle within this distance [m] and heading difference [rad] of the ego's start at t = 0 is
the ego's own copy (or one with the planning problem's id)."""
MIN_SIZE = 0.05
"""Smallest side [m] given to a degenerate (flat) shape."""
MAX_ORIENTATION = 100.0
"""Largest |orientation| [rad] let through to commonroad-io: it normalises an angle by subtracting
2 pi in a loop, which never ends for infinity or 1e300 (a request that never answers, a core spinning)."""


@contextlib.contextmanager
def quiet() -> Iterator[list[str]]:
    """Collect commonroad-io's warnings and log lines instead of printing them."""
    notes: list[str] = []
    logger = logging.getLogger("commonroad")
    handler = logging.Handler(logging.WARNING)
    handler.emit = lambda record: notes.append(record.getMessage())  # type: ignore[method-assign]
    old_level, old_prop = logger.level, logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield notes
        notes.extend(str(w.message) for w in caught)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)
        logger.propagate = old_prop
