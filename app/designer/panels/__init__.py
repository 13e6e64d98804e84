"""The designer's panels: one class per part of the page, each owning its widgets and scene nodes."""

from app.designer.panels.base import Panel, PanelContext, PanelFactory, Quiet

__all__ = ["Panel", "PanelContext", "PanelFactory", "Quiet"]
