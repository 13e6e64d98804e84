"""The designer's colours stay apart for people with colour blindness (app/designer/geometry.py).

Each colour is seen as under normal vision and as simulated for deuteranopia, protanopia and
tritanopia (Machado, Oliveira & Fernandes 2009, severity 1.0); differences are CIEDE2000 in CIELAB (D65).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from app.designer import geometry as geo
from tests.app.designer.colour_vision import VISIONS, contrast_ratio, delta_e2000, seen_difference

KIND_DELTA_E_NORMAL = 20.0
"""Obstacle kinds under normal vision: twice the ΔE2000 of 10 at which two colours read as different
colours rather than shades of one, since a kind is told by its colour alone."""
DELTA_E_SIMULATED = 10.0
"""Any two colours the scene shows at once, as a colour-blind person sees them: read as different colours."""
PATH_DELTA_E = 15.0
"""The chosen path against the road and each kind, under every vision: clearly more than different."""
HEAT_DELTA_E_ROAD_KINDS = 12.0
"""A kind on the road against the heat-map under it, under every vision: more than a different colour."""
HEAT_DELTA_E_OTHER_KINDS = 8.0
"""The kinds that stand beside the road (buildings, trees, stations) against the heat-map: still apart."""
HEAT_LEVELS = (0.1, 0.3, 0.6, 1.0)
"""Shares of the colour scale's top at which the heat-map's colour is checked, as drawn over the road."""
GROUND_DELTA_E = 8.0
"""Every kind and the ego against every kind of ground they stand on (road, sidewalk, crossing,
grass, parking), under every vision: apart, though the 3D light sets them off more."""
EDGE_CONTRAST = 3.0
"""WCAG 2's least contrast ratio for graphics one must make out (success criterion 1.4.11)."""

ROAD = geo.AREA_COLORS["road"]
PATHS = {"chosen path": geo.LEVEL2_COLOR, "least-severity path": geo.LEVEL1_COLOR,
         "first compared path": geo.PATH_PAIR_COLORS[0], "second compared path": geo.PATH_PAIR_COLORS[1]}
SCENE = {**geo.KIND_COLORS, "ego": geo.EGO_COLOR, **PATHS}
"""Every colour that may share the scene with the others."""


def _closest(colours: dict[str, tuple[int, int, int]], vision: str,
             against: dict[str, tuple[int, int, int]] | None = None) -> tuple[float, str, str]:
    """The least ΔE2000 between two of ``colours`` (or between one of them and one of ``against``)."""
    pairs = itertools.combinations(colours, 2) if against is None else itertools.product(colours, against)
    table = {**colours, **(against or {})}
    return min((seen_difference(table[a], table[b], vision), a, b) for a, b in pairs)


def test_the_kinds_are_distinct_colours_under_normal_vision() -> None:
    d, a, b = _closest(geo.KIND_COLORS, "normal")
    assert d >= KIND_DELTA_E_NORMAL, f"{a} and {b}: ΔE2000 {d:.1f}"


@pytest.mark.parametrize("vision", VISIONS)
def test_every_colour_of_the_scene_stays_apart(vision: str) -> None:
    d, a, b = _closest(SCENE, vision)
    assert d >= DELTA_E_SIMULATED, f"{vision}: {a} and {b}: ΔE2000 {d:.1f}"


@pytest.mark.parametrize("vision", VISIONS)
def test_the_chosen_path_stands_apart_from_the_road_and_every_kind(vision: str) -> None:
    d, _, b = _closest({"chosen path": geo.LEVEL2_COLOR}, vision, {"road": ROAD, **geo.KIND_COLORS})
    assert d >= PATH_DELTA_E, f"{vision}: the chosen path and {b}: ΔE2000 {d:.1f}"


def _heat_over_road() -> dict[str, tuple[int, int, int]]:
    """The heat-map's colours at :data:`HEAT_LEVELS`, blended over the road as the scene draws them."""
    from app.designer.heatmap import colorize

    rgba = colorize(np.array([HEAT_LEVELS]), 1.0)[0].astype(float)
    alpha = rgba[:, 3:] / 255.0
    mixed = (alpha * rgba[:, :3] + (1 - alpha) * np.array(ROAD, dtype=float)).round().astype(int)
    return {f"heat-map at {v:.0%}": (int(r), int(g), int(b)) for v, (r, g, b) in zip(HEAT_LEVELS, mixed, strict=True)}


@pytest.mark.parametrize("vision", VISIONS)
def test_the_kinds_stand_out_from_the_heat_map_under_them(vision: str) -> None:
    heat = _heat_over_road()
    on_road = {k: geo.KIND_COLORS[k] for k in geo.ROAD_KINDS}
    beside = {k: c for k, c in geo.KIND_COLORS.items() if k not in geo.ROAD_KINDS}
    d, a, b = _closest(on_road, vision, heat)
    assert d >= HEAT_DELTA_E_ROAD_KINDS, f"{vision}: {a} on {b}: ΔE2000 {d:.1f}"
    d, a, b = _closest(beside, vision, heat)
    assert d >= HEAT_DELTA_E_OTHER_KINDS, f"{vision}: {a} on {b}: ΔE2000 {d:.1f}"


@pytest.mark.parametrize("vision", VISIONS)
def test_the_kinds_and_the_ego_stand_out_from_the_ground(vision: str) -> None:
    d, a, b = _closest({**geo.KIND_COLORS, "ego": geo.EGO_COLOR}, vision, geo.AREA_COLORS)
    assert d >= GROUND_DELTA_E, f"{vision}: {a} on {b}: ΔE2000 {d:.1f}"


def test_the_chosen_paths_edge_stands_out_from_the_road_and_the_path_from_its_edge() -> None:
    assert contrast_ratio(geo.LEVEL2_OUTLINE_COLOR, ROAD) >= EDGE_CONTRAST
    assert contrast_ratio(geo.LEVEL2_COLOR, geo.LEVEL2_OUTLINE_COLOR) >= EDGE_CONTRAST


def test_the_colour_science_matches_published_values() -> None:
    # Sharma, Wu & Dalal (2005), pairs 1 and 17 of their CIEDE2000 test data; black on white is 21:1 (WCAG)
    assert float(delta_e2000(np.array([50, 2.6772, -79.7751]), np.array([50, 0, -82.7485]))) == pytest.approx(
        2.0425, abs=1e-4)
    assert float(delta_e2000(np.array([50, 2.5, 0]), np.array([73, 25, -18]))) == pytest.approx(27.1492, abs=1e-4)
    assert contrast_ratio((0, 0, 0), (255, 255, 255)) == pytest.approx(21.0)
    # a red-green dichromat sees red and green far closer together than normal vision does
    red, green = (255, 0, 0), (0, 255, 0)
    for vision in ("deuteranopia", "protanopia"):
        assert seen_difference(red, green, vision) < seen_difference(red, green, "normal") / 2
