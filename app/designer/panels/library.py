"""The Library tab: load a scenario, save the working copy as a new revision, export JSON."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from app.designer.panels.base import Panel, PanelContext
from app.designer.seams import LibraryConflictError, LibraryReadOnlyError

WriteCheck = Callable[[str | None], bool]
"""``check(token)``: whether ``token`` may write to the library (``check(None)``: no token needed)."""


class LibraryPanel(Panel):
    """With a ``write_check`` that refuses ``None`` (the server sets ``CSPLAN_API_TOKEN``), saving
    is locked in each tab until the facilitator's token is entered once; everybody can still
    load, edit, plan and export their own copy."""

    tab = "Library"

    def __init__(self, ctx: PanelContext, write_check: WriteCheck | None = None) -> None:
        super().__init__(ctx)
        self.write_check = write_check
        self.unlocked = write_check is None or write_check(None)

    def build(self, gui: Any) -> None:
        self.source = gui.add_markdown("")
        self.library = gui.add_dropdown("Scenario", self._options())
        self.load = gui.add_button("Load (replaces the working copy; undoable)")
        self.refresh = gui.add_button("Refresh list")
        self.save = gui.add_button("Save as new revision")
        self.export_scn = gui.add_button("Export scenario JSON")
        self.export_res = gui.add_button("Export result JSON")
        self.msg = gui.add_markdown(" ")
        self.token: Any = None
        if not self.unlocked:
            self.save.disabled = True
            self.lock_note = gui.add_markdown(
                "Saving to the shared library is locked on this server: ask the facilitator to enter the "
                "token once in this tab. You can still edit, plan and export your own copy.")
            self.token = gui.add_text("Facilitator token", "")
            self.unlock = gui.add_button("Unlock saving in this tab")
            self.unlock.on_click(lambda _e: self._unlock())
        self.load.on_click(lambda _e: self._load())
        self.refresh.on_click(lambda _e: setattr(self.library, "options", self._options()))
        self.save.on_click(lambda _e: self._save())
        self.export_scn.on_click(lambda _e: self._export_scenario())
        self.export_res.on_click(lambda _e: self._export_result())
        self.on_load: list[Any] = []
        """Called with the loaded scenario (the scene re-frames its camera)."""

    def _unlock(self) -> None:
        token = str(self.token.value)
        self.token.value = ""  # not left readable on the screen
        if self.write_check is not None and self.write_check(token or None):
            self.unlocked = True
            self.save.disabled = False
            self.unlock.visible = False
            self.token.visible = False
            self.lock_note.content = "✓ Saving unlocked in this tab."
        else:
            self.lock_note.content = "! Wrong token: saving stays locked (editing and planning still work)."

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
        if not self.unlocked:
            self.msg.content = "! saving is locked in this tab: the facilitator's token unlocks it"
            return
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
