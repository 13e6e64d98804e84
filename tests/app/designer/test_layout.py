"""The control panel docks beside the scene in a narrow window and floats again in a wide one."""

from __future__ import annotations

from typing import Any

from app.designer.layout import DOCKED_PANEL_PX, FLOATING_PANEL_PX, PanelPlacement


class Panel:
    def __init__(self) -> None:
        self.calls: list[tuple[str, Any]] = []

    def dock_right(self) -> None:
        self.calls.append(("dock_right", None))

    def set_width(self, px: float) -> None:
        self.calls.append(("set_width", px))

    def float(self, width: float | None = None) -> None:
        self.calls.append(("float", width))


class Gui:
    def __init__(self) -> None:
        self.main_panel = Panel()


def test_a_narrow_window_docks_the_panel_once_and_a_wide_one_floats_it_again() -> None:
    gui = Gui()
    p = PanelPlacement(gui)
    p.follow(0)  # no camera message yet
    p.follow(1400)
    assert gui.main_panel.calls == [] and not p.docked
    p.follow(900)
    assert gui.main_panel.calls == [("dock_right", None), ("set_width", DOCKED_PANEL_PX)] and p.docked
    p.follow(900)  # a camera message sent before the browser moved the panel
    p.follow(900 - DOCKED_PANEL_PX)  # the canvas beside the docked panel
    p.follow(1000 - DOCKED_PANEL_PX)  # the window widened a little: still narrow
    assert len(gui.main_panel.calls) == 2 and p.docked
    p.follow(1200 - DOCKED_PANEL_PX)  # a wide window again
    assert gui.main_panel.calls[-1] == ("float", FLOATING_PANEL_PX) and not p.docked  # its own width again
    p.follow(1200)
    assert len(gui.main_panel.calls) == 3


def test_a_phone_sized_window_docks_too() -> None:
    gui = Gui()
    p = PanelPlacement(gui)
    p.follow(600)
    p.follow(600 - DOCKED_PANEL_PX)
    assert p.docked and len(gui.main_panel.calls) == 2
