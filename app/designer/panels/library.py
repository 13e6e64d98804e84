"""The Library tab: load a scenario, save the working copy as a new revision, export JSON."""

from __future__ import annotations

import json
from typing import Any

from app.designer.panels.base import Panel
from app.designer.seams import LibraryConflictError, LibraryReadOnlyError


class LibraryPanel(Panel):
    tab = "Library"

    def build(self, gui: Any) -> None:
        self.source = gui.add_markdown("")
        self.library = gui.add_dropdown("Scenario", self._options())
        self.load = gui.add_button("Load (replaces the working copy; undoable)")
        self.refresh = gui.add_button("Refresh list")
        self.save = gui.add_button("Save as new revision")
        self.export_scn = gui.add_button("Export scenario JSON")
        self.export_res = gui.add_button("Export result JSON")
        self.msg = gui.add_markdown(" ")
        self.load.on_click(lambda _e: self._load())
        self.refresh.on_click(lambda _e: setattr(self.library, "options", self._options()))
        self.save.on_click(lambda _e: self._save())
        self.export_scn.on_click(lambda _e: self._export_scenario())
        self.export_res.on_click(lambda _e: self._export_result())
        self.on_load: list[Any] = []
        """Called with the loaded scenario (the scene re-frames its camera)."""

    def _options(self) -> tuple[str, ...]:
        entries = self.ctx.library.list_entries()
        return tuple(f"{e.id} · rev {e.revision} · {e.name}"[:80] for e in entries) or ("(empty)",)

    def _load(self) -> None:
        ctx = self.ctx
        sid = str(self.library.value).split(" · ")[0]
        try:
            item = ctx.library.get(sid)
        except KeyError as err:
            self.msg.content = f"! {err}"
            return
        ctx.session.load(item.scenario, (item.id, item.revision, item.builtin))
        ctx.t = 0.0
        for fn in self.on_load:
            fn(item.scenario)
        self.msg.content = f"✓ loaded {item.id} rev {item.revision}"
        ctx.replanner.request(ctx.session.scenario)

    def _save(self) -> None:
        ctx = self.ctx
        src = ctx.session.source
        scenario = ctx.session.scenario
        try:
            if src is not None and not src[2]:
                item = ctx.library.put(src[0], scenario, base_revision=src[1])
            else:
                item = ctx.library.save_new(scenario)
        except LibraryConflictError as err:
            item = ctx.library.save_new(scenario)
            self.msg.content = f"! {err}. Saved as a new scenario {item.id} instead."
        except LibraryReadOnlyError:
            item = ctx.library.save_new(scenario)
            self.msg.content = f"✓ saved as {item.id} revision {item.revision}"
        else:
            self.msg.content = f"✓ saved as {item.id} revision {item.revision}"
        ctx.session.source = (item.id, item.revision, item.builtin)
        self.library.options = self._options()
        ctx.mark("scenario")

    def _export_scenario(self) -> None:
        data = json.dumps(self.ctx.session.scenario.to_json_dict(), indent=2).encode()
        self.ctx.client.send_file_download("scenario.json", data, save_immediately=True)

    def _export_result(self) -> None:
        st = self.ctx.replanner.state
        if st.result is None or not st.current:
            self.msg.content = "! no result for the current working copy yet"
            return
        body = {"scenario": self.ctx.session.scenario.to_json_dict(), "result": st.result.to_dict()}
        self.ctx.client.send_file_download("result.json", json.dumps(body).encode(), save_immediately=True)

    def render(self, dirty: set[str]) -> None:
        if "scenario" not in dirty:
            return
        scenario = self.ctx.session.scenario
        src = self.ctx.session.source
        self.source.content = (f"**{scenario.name}** — from library `{src[0]}` rev {src[1]}"
                               + (" (built-in)" if src[2] else "") if src else f"**{scenario.name}**")
