"""The designer's viser server: one :class:`ClientDesigner` per browser connection.

Built by the service's lifespan (``DesignerServer(submit, library, port=settings.viser_port).start()``,
``stop()`` on shutdown) or stand-alone by ``python -m app.designer``.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

import viser

from app.designer.panels.base import PanelFactory
from app.designer.panels.library import WriteCheck
from app.designer.seams import FollowStep, LibraryItem, PlanSubmitter, ScenarioLibrary, SharedPlans, follow_step
from app.designer.view import ClientDesigner


class DesignerServer:
    """A viser server whose every connection gets its own working copy of ``default_scenario``."""

    def __init__(
        self,
        submit: PlanSubmitter,
        library: ScenarioLibrary,
        *,
        host: str = "127.0.0.1",
        port: int = 8001,
        default_scenario: str = "scenario1",
        heatmap_budget_s: float = 0.05,
        drag_replan_interval_s: float = 0.5,
        follow: FollowStep | None = follow_step,
        panels: Sequence[PanelFactory] = (),
        write_check: WriteCheck | None = None,
        limits: Any = None,
    ) -> None:
        """``follow``: the cheap step run per pointer event while an obstacle is dragged (None: a
        full plan at most every ``drag_replan_interval_s`` instead); ``panels``: extra panels
        (Sweep, Compare, …) each participant gets, built from its :class:`PanelContext`."""
        self.follow = follow
        self.extra_panels = tuple(panels)
        self.write_check = write_check
        """None: the library is open; else ``check(token)`` (the service's ``CSPLAN_API_TOKEN``)."""
        self.limits = limits
        """The service's ``Limits`` (a CommonRoad import is capped by them), or None: the defaults."""
        self.plans = SharedPlans(submit)
        """Every participant plans through this: first plans of one scenario are one solve."""
        self.submit: PlanSubmitter = self.plans
        self.library = library
        self.host = host
        self.port = port
        self.default_scenario = default_scenario
        self.heatmap_budget_s = heatmap_budget_s
        self.drag_replan_interval_s = drag_replan_interval_s
        self.server: viser.ViserServer | None = None
        self.clients: dict[int, ClientDesigner] = {}
        self._lock = threading.Lock()

    def start(self) -> int:
        """Start serving; returns the port actually bound (viser moves on if the port is busy)."""
        server = viser.ViserServer(host=self.host, port=self.port, label="csplan designer", verbose=False)
        server.gui.configure_theme(show_share_button=False, show_logo=False)
        server.scene.set_up_direction("+z")
        server.scene.world_axes.visible = False
        self.server = server
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        self.port = server.get_port()
        return self.port

    def _initial(self) -> LibraryItem:
        try:
            return self.library.get(self.default_scenario)
        except KeyError:
            entries = self.library.list_entries()
            if not entries:
                raise RuntimeError("the scenario library is empty: the designer has nothing to show") from None
            return self.library.get(entries[0].id)

    def _connect(self, client: viser.ClientHandle) -> None:
        cd = ClientDesigner(client, self.submit, self.library, self._initial(),
                            heatmap_budget_s=self.heatmap_budget_s, drag_replan_interval_s=self.drag_replan_interval_s,
                            follow=self.follow, panels=self.extra_panels, write_check=self.write_check,
                            limits=self.limits)
        with self._lock:
            self.clients[client.client_id] = cd

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            cd = self.clients.pop(client.client_id, None)
        if cd is not None:
            cd.close()

    def stop(self) -> None:
        with self._lock:
            clients, self.clients = list(self.clients.values()), {}
        for cd in clients:
            cd.close()
        if self.server is not None:
            self.server.stop()
            self.server = None
