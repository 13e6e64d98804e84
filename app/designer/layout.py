"""Where a tab's control panel stands, by the width of its window: floating over the scene on a
wide window; docked beside the scene on a narrow one, so that it never covers the street.

viser reports the width of a tab's 3D canvas with every camera message; a docked panel takes its
width from the canvas, so the window's width is the canvas's plus the docked panel's.
"""

from __future__ import annotations

import threading
from typing import Any

NARROW_WINDOW_PX = 1000
"""Below this window width the panel is docked beside the scene."""
WIDE_AGAIN_PX = 1060
"""A docked panel floats again only above this width (no flapping around one width)."""
DOCKED_PANEL_PX = 330
"""The docked panel's width: the scene keeps the rest."""
FLOATING_PANEL_PX = 384
"""The floating panel's width (viser's "medium" width, as drawn at 1400 px): given back on floating again."""
UNMOVED_PX = 2
"""A docked tab's canvas within this of its width before docking has not been resized yet."""


class PanelPlacement:
    """Docks or floats one tab's main panel as its window's width changes (:meth:`follow`)."""

    def __init__(self, gui: Any) -> None:
        self.gui = gui
        self.docked = False
        self._canvas_when_docked = 0
        self._lock = threading.Lock()
        """Camera messages are handled side by side on viser's pool: one placement at a time."""

    def window_width(self, canvas_px: int) -> int:
        """The window's width from the canvas's: a docked panel's width beside it once the canvas has
        shrunk for it (camera messages sent before the browser moved the panel still carry the old width)."""
        if self.docked and abs(canvas_px - self._canvas_when_docked) > UNMOVED_PX:
            return canvas_px + DOCKED_PANEL_PX
        return canvas_px

    def follow(self, canvas_px: int) -> None:
        """Place the panel for a canvas ``canvas_px`` wide (0: not known yet, nothing changes)."""
        if canvas_px <= 0:
            return
        with self._lock:
            width = self.window_width(canvas_px)
            if not self.docked and width < NARROW_WINDOW_PX:
                self.gui.main_panel.dock_right()
                self.gui.main_panel.set_width(DOCKED_PANEL_PX)
                self.docked, self._canvas_when_docked = True, canvas_px
            elif self.docked and width > WIDE_AGAIN_PX:
                self.gui.main_panel.float(width=FLOATING_PANEL_PX)
                self.docked = False
