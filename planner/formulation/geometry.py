"""An obstacle as every evaluation of eq. (6) sees it: its shape grown by the ego footprint, and its poses.

:mod:`planner.formulation.evaluate`, :mod:`planner.formulation.uncertainty`, the transcriptions
and the global stage all take an obstacle's semi-axes and fuzziness from :func:`obstacle_geometry`
and its poses at sample times from :func:`obstacle_samples`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.model.scenario import Ego, Obstacle
from planner.model.severity import SHAPE_ELLIPSE, SHAPE_RECTANGLE, Footprint

# exp(-(e/d)^4) < 1e-16 once e > d * (ln 1e16)^(1/4): beyond that an obstacle contributes nothing.
NEGLIGIBLE_REACH = float(np.log(1e16) ** 0.25)


def footprint_of(ego: Ego) -> Footprint:
    """The footprint the ego's settings ask for (see :class:`planner.model.severity.Footprint`)."""
    if ego.footprint == "point":
        return Footprint.point()
    return Footprint.discs(ego.length, ego.width, ego.wheelbase, ego.footprint_discs)


def shape_code(obstacle: Obstacle) -> int:
    return SHAPE_RECTANGLE if obstacle.shape == "rectangle" else SHAPE_ELLIPSE


@dataclass(frozen=True)
class Geometry:
    """Semi-axes grown by the footprint radius, and the fuzziness that keeps the band's width.

    Growing (a, b) by r would widen the fuzzy band ``d * b`` too, since d is relative; we use
    ``d_eff = d * min(a, b) / min(a + r, b + r)`` so that the band across the obstacle keeps its
    width in metres, and the severity of a footprint disc matches the paper's point model.
    """

    a: float
    b: float
    d: float

    @property
    def reach(self) -> float:
        """Distance from the centre [m] beyond which the shape value is below 1e-16."""
        return max(self.a, self.b) * (1.0 + NEGLIGIBLE_REACH * self.d)


def obstacle_geometry(obstacle: Obstacle, footprint: Footprint) -> Geometry:
    a, b = obstacle.semi_axes
    r = footprint.radius
    d = obstacle.fuzziness * min(a, b) / min(a + r, b + r)
    return Geometry(a + r, b + r, d)


def obstacle_samples(obstacle: Obstacle, t: np.ndarray) -> np.ndarray:
    """(..., 6) array of x, y, cos(heading), sin(heading), vx, vy at times ``t``."""
    x, y, h, vx, vy = obstacle.states(t)
    return np.stack([x, y, np.cos(h), np.sin(h), vx, vy], axis=-1)
