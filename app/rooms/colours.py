"""The colours of manoeuvre classes in a room (scene and report alike): Okabe and Ito's palette,
which stays apart under deuteranopia and protanopia. The group's path is drawn in black, bold."""

from __future__ import annotations

CLASS_COLOURS = ("#E69F00", "#56B4E9", "#009E73", "#D55E00", "#CC79A7", "#0072B2", "#F0E442", "#999999")
GROUP_COLOUR = "#000000"


def class_colour(rank: int) -> str:
    """The colour of the class at ``rank`` in the room's list (most chosen first); repeats after eight."""
    return CLASS_COLOURS[rank % len(CLASS_COLOURS)]


def hex_rgb(colour: str) -> tuple[int, int, int]:
    """``"#E69F00"`` -> ``(230, 159, 0)``."""
    c = colour.lstrip("#")
    return int(c[0:2], 16), int(c[2:4], 16), int(c[4:6], 16)
