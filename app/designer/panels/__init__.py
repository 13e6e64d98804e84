"""The designer's panels: one class per part of the page, each owning its widgets and scene nodes.

:func:`sweep_panels` is the factory of the panels a tab gets beside the built-in ones.
"""

from __future__ import annotations

from app.designer.panels.base import Panel, PanelContext, PanelFactory, Quiet
from app.designer.panels.caution import CautionPanel
from app.designer.panels.compare import ComparePanel
from app.designer.panels.sweep import SweepPanel
from app.designer.sweeping import SweepRunner

__all__ = ["Panel", "PanelContext", "PanelFactory", "Quiet", "sweep_panels"]


def sweep_panels(runner: SweepRunner | None = None) -> list[PanelFactory]:
    """The Sweep and Compare panels and the price-of-caution plot, sharing ``runner``."""
    r = runner or SweepRunner()
    return [lambda ctx: CautionPanel(ctx, r), lambda ctx: SweepPanel(ctx, r), ComparePanel]
