"""The Library tab: load a scenario, save the working copy as a new revision, export JSON;
import a CommonRoad file from the participant's machine and export the plan as CommonRoad XML.

The CommonRoad parts need the optional extra ``csplan[commonroad]`` (commonroad-io); without it
the tab says so and the rest works as before.
"""

from __future__ import annotations

import importlib.util
import json
from collections.abc import Callable
from typing import Any

from app.designer.clients import peer_address
from app.designer.panels.base import Panel, PanelContext
from app.designer.seams import LibraryConflictError, LibraryReadOnlyError
from app.designer.text import md_code_block, md_text
from app.imports import ImportsBusy
from app.security import TooManyGuesses
from planner import Scenario, ScenarioError

WriteCheck = Callable[[str, str], bool]
"""``check(token, client)``: whether ``token``, entered in the tab of ``client`` (its address), may
write to the library; raises :class:`app.security.TooManyGuesses` while that client must wait.
No check at all (None): the library is open."""

NO_EXTRA = "CommonRoad import and export need the extra: pip install 'csplan[commonroad]'"
IMPORT_LOCKED = "importing is locked in this tab: the facilitator's token unlocks it"
DEFAULT_MAX_DURATION_S = 15.0
DEFAULT_MAX_STEPS = 400
DEFAULT_MAX_UPLOAD_BYTES = 1_000_000
"""Limits of an import when the context carries no service limits (``ctx.limits``): those of
:func:`planner.io.commonroad.import_commonroad` and the service's default body size."""


def commonroad_available() -> bool:
    """Whether commonroad-io (the ``csplan[commonroad]`` extra) is installed."""
    return importlib.util.find_spec("commonroad") is not None


def _safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)[:120] or "commonroad.xml"


class LibraryPanel(Panel):
    """With a ``write_check`` that refuses ``None`` (the server sets ``CSPLAN_API_TOKEN``), saving
    is locked in each tab until the facilitator's token is entered once; everybody can still
    load, edit, plan and export their own copy."""

    tab = "Library"

    def __init__(self, ctx: PanelContext, write_check: WriteCheck | None = None,
                 writes_closed: str | None = None) -> None:
        """``writes_closed``: why this tab never writes the library (a room's participant), or None."""
        super().__init__(ctx)
        self.write_check = write_check
        self.writes_closed = writes_closed
        self.unlocked = write_check is None and writes_closed is None

    def build(self, gui: Any) -> None:
        self.source = gui.add_markdown("")
        self.library = gui.add_dropdown("Scenario", self._options())
        self.load = gui.add_button("Load (replaces the working copy; undoable)")
        self.refresh = gui.add_button("Refresh list")
        self.save = gui.add_button("Save as new revision")
        self.export_scn = gui.add_button("Export scenario JSON")
        self.export_res = gui.add_button("Export result JSON")
        self.msg = gui.add_markdown(" ")
        self._build_commonroad(gui)
        self.token: Any = None
        if self.writes_closed is not None:
            self.save.disabled = self.load.disabled = True
            self.lock_note = gui.add_markdown(f"! {md_text(self.writes_closed)}")
        elif not self.unlocked:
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

    def _build_commonroad(self, gui: Any) -> None:
        self.cr_available = commonroad_available()
        with gui.add_folder("CommonRoad"):
            self.cr_upload = gui.add_upload_button("Import CommonRoad file (.xml)",
                                                   mime_type=".xml,application/xml,text/xml",
                                                   hint="Replaces the working copy (undoable); "
                                                        "'Save as new revision' puts it in the library")
            self.cr_solution = gui.add_button("Export plan as CommonRoad solution",
                                              hint="CommonRoadSolution XML: KS model, the file's benchmark id")
            self.cr_scenario = gui.add_button("Export scenario + plan as CommonRoad XML",
                                              hint="The scenario with the planned ego as a dynamic obstacle")
            self.cr_note = gui.add_markdown("")
            self.cr_summary = gui.add_markdown("")
        self.cr_upload.on_upload(lambda e: self.import_file(e.target.value.name, e.target.value.content))
        self.cr_solution.on_click(lambda _e: self.export_commonroad("solution"))
        self.cr_scenario.on_click(lambda _e: self.export_commonroad("scenario"))
        if not self.cr_available:
            self.cr_note.content = f"! {NO_EXTRA}."
        self._apply_lock()
        self._update_cr_buttons()

    def _apply_lock(self) -> None:
        """The upload button follows the tab's lock: an import needs the token wherever saving does
        (the REST import is a library write), so it is enabled once ``self.unlocked`` (and the extra is there)."""
        enabled = self.cr_available and self.unlocked
        if self.cr_upload.disabled == enabled:  # only what changed goes to the browser
            self.cr_upload.disabled = not enabled

    # ------------------------------------------------------------------ CommonRoad
    def _limit(self, name: str, default: Any) -> Any:
        return getattr(self.ctx.limits, name, default) if getattr(self.ctx, "limits", None) is not None else default

    def _notify(self, title: str, body: str, error: bool = False, handle: Any = None) -> None:
        """A notification in this tab's browser (or ``handle``, a loading one, turned into it)."""
        try:
            if handle is None:
                self.ctx.client.add_notification(title, body, auto_close_seconds=None if error else 8.0,
                                                 color="red" if error else None)
                return
            handle.title, handle.body, handle.loading, handle.with_close_button = title, body, False, True
            handle.color = "red" if error else None
            handle.auto_close_seconds = None if error else 8.0
        except Exception:  # the connection may be gone; the tab's message line still says it
            pass

    def _progress(self, title: str, body: str) -> Any:
        try:
            return self.ctx.client.add_notification(title, body, loading=True, with_close_button=False)
        except Exception:
            return None

    def import_file(self, name: str, data: bytes) -> Scenario | None:
        """Import an uploaded CommonRoad file as the working copy (undoable; not yet in the library).

        A bad file leaves the working copy unchanged and says why (file and element)."""
        name = name or "<upload>"
        if not self.unlocked:  # (the button is disabled too; a client can still send the upload)
            self._fail(f"Cannot import {name}", IMPORT_LOCKED)
            return None
        note = self._progress(f"Importing {name}", f"{len(data)} bytes: reading the CommonRoad file")
        try:
            scenario = self._import(name, data)
        except ScenarioError as err:
            said = [(p, m.removeprefix(f"{name}: ")) for p, m in err.problems]
            text = f"{name}: " + "; ".join(f"{p}: {m}" if p else m for p, m in said)
            self._fail(f"Cannot import {name}", text, note)
            return None
        except ImportsBusy as err:
            self._fail(f"Cannot import {name}", f"{name}: {err}", note)
            return None
        except Exception as err:  # never a crash of the callback: say what happened
            self._fail(f"Cannot import {name}", f"{name}: import failed ({type(err).__name__}: {str(err)[:300]})",
                       note)
            return None
        from planner.cli.commonroad import summary

        text = summary(scenario)
        if not self._adopt(scenario, None):
            self._notify(f"Cannot import {name}", str(self.ctx.session.fixed), error=True, handle=note)
            return None
        self.cr_summary.content = md_code_block(text)
        self.msg.content = (f"✓ imported {md_text(name)} as the working copy: not in the library yet; "
                            "'Save as new revision' saves it")
        self._notify(f"Imported {name}", text.splitlines()[0], handle=note)
        return scenario

    def _import(self, name: str, data: bytes) -> Scenario:
        if not self.cr_available:
            raise ScenarioError([("", NO_EXTRA)], name)
        max_bytes = int(self._limit("max_body_bytes", DEFAULT_MAX_UPLOAD_BYTES))
        if len(data) > max_bytes:
            raise ScenarioError([("", f"the file has {len(data)} bytes; at most {max_bytes} (service limit)")], name)
        if not data:
            raise ScenarioError([("", "the file is empty")], name)
        from app.service import import_file  # in an import worker process, like the API's import

        scenario = import_file(data, name, max_duration=float(self._limit("max_duration_s", DEFAULT_MAX_DURATION_S)),
                               max_steps=int(self._limit("max_steps", DEFAULT_MAX_STEPS)))
        max_obstacles = self._limit("max_obstacles", None)
        if max_obstacles is not None and len(scenario.obstacles) > int(max_obstacles):
            raise ScenarioError([("obstacles", f"at most {max_obstacles} obstacles (service limit); "
                                               f"the file gives {len(scenario.obstacles)}")], name)
        return scenario

    def _fail(self, title: str, text: str, note: Any = None) -> None:
        """Say ``text`` (plain text) in the tab and in a notification (notifications are text)."""
        self.msg.content = f"! {md_text(text)}"
        self._notify(title, text, error=True, handle=note)

    def _plan(self) -> Any:
        st = self.ctx.replanner.state
        return st.result if st.result is not None and st.current else None

    def _update_cr_buttons(self) -> None:
        ready = self.cr_available and self._plan() is not None
        for b in (self.cr_solution, self.cr_scenario):
            if b.disabled == ready:  # only what changed goes to the browser
                b.disabled = not ready
        if self.cr_available:
            note = "" if ready else "CommonRoad export: waits for the plan of the current working copy."
            if self.cr_note.content != note:
                self.cr_note.content = note

    def export_commonroad(self, what: str) -> bytes | None:
        """Send the current plan to the browser as a CommonRoad ``solution`` or ``scenario`` file."""
        if not self.cr_available:
            self._fail("CommonRoad export", NO_EXTRA)
            return None
        result = self._plan()
        if result is None:
            self.msg.content = "! no plan for the current working copy yet: CommonRoad export waits for it"
            return None
        scenario = self.ctx.session.scenario
        from planner.io.commonroad import scenario_xml, solution_xml

        try:
            if what == "solution":
                seconds = result.timing.get("total_s") if isinstance(result.timing, dict) else None
                xml = solution_xml(scenario, result.trajectory,
                                   float(seconds) if isinstance(seconds, int | float) else None)
            else:
                xml = scenario_xml(scenario, result.trajectory)
        except ScenarioError as err:
            self._fail("CommonRoad export", str(err))
            return None
        except Exception as err:
            self._fail("CommonRoad export", f"export failed ({type(err).__name__}: {str(err)[:300]})")
            return None
        bench = scenario.source.benchmark_id if scenario.source else "ZAM_Csplan-1_1_T-1"
        fname = _safe_name(f"solution_{bench}.xml" if what == "solution" else f"{bench}_planned.xml")
        data = xml.encode()
        self.ctx.client.send_file_download(fname, data, save_immediately=True)
        self.msg.content = f"✓ exported {md_text(fname)}" + ("" if scenario.source else
                                                             " (not imported from CommonRoad: a made-up benchmark id)")
        return data

    # ------------------------------------------------------------------ library
    def _unlock(self) -> None:
        token = str(self.token.value)
        self.token.value = ""  # not left readable on the screen
        if self.write_check is None or self.writes_closed is not None:
            return
        if not token:
            self.lock_note.content = "! Enter the facilitator's token first: saving stays locked."
            return
        try:
            right = self.write_check(token, peer_address(self.ctx.client))
        except TooManyGuesses as err:
            self.lock_note.content = f"! {err}. Saving stays locked (editing and planning still work)."
            return
        if right:
            self.unlocked = True
            self.save.disabled = False
            self.unlock.visible = False
            self.token.visible = False
            self._apply_lock()
            self.lock_note.content = "✓ Saving and importing unlocked in this tab."
            self.ctx.mark("unlocked")
        else:
            self.lock_note.content = "! Wrong token: saving stays locked (editing and planning still work)."

    def _options(self) -> tuple[str, ...]:
        entries = self.ctx.library.list_entries()
        return tuple(f"{e.id} · rev {e.revision} · {e.name}"[:80] for e in entries) or ("(empty)",)

    def _load(self) -> None:
        ctx = self.ctx
        if self.writes_closed is not None:
            self.msg.content = f"! {md_text(self.writes_closed)}"
            return
        sid = str(self.library.value).split(" · ")[0]
        try:
            item = ctx.library.get(sid)
        except KeyError as err:
            self.msg.content = f"! {md_text(err)}"
            return
        if self._adopt(item.scenario, (item.id, item.revision, item.builtin)):
            self.msg.content = f"✓ loaded {md_text(item.id)} rev {item.revision}"

    def _adopt(self, scenario: Scenario, source: tuple[str, int, bool] | None) -> bool:
        """Make ``scenario`` the working copy (undoable) and plan it, as loading from the library
        does; False (and why, in the tab) when the working copy is fixed (a room's scenario)."""
        ctx = self.ctx
        out = ctx.session.load(scenario, source)
        if not out.ok:
            self.msg.content = "! " + "; ".join(md_text(e) for e in out.errors)
            return False
        ctx.t = 0.0
        for fn in self.on_load:
            fn(scenario)
        ctx.replanner.request(ctx.session.scenario)
        return True

    def _save(self) -> None:
        ctx = self.ctx
        if self.writes_closed is not None:
            self.msg.content = f"! {md_text(self.writes_closed)}"
            return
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
            self.msg.content = f"! {md_text(err)}. Saved as a new scenario {md_text(item.id)} instead."
        except LibraryReadOnlyError:
            item = ctx.library.save_new(scenario)
            self.msg.content = f"✓ saved as {md_text(item.id)} revision {item.revision}"
        else:
            self.msg.content = f"✓ saved as {md_text(item.id)} revision {item.revision}"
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
        if dirty & {"plan", "scenario"}:
            self._update_cr_buttons()
        if "scenario" not in dirty:
            return
        scenario = self.ctx.session.scenario
        src = self.ctx.session.source
        name = f"**{md_text(scenario.name)}**"
        self.source.content = (f"{name} — from library {md_text(src[0])} rev {src[1]}"
                               + (" (built-in)" if src[2] else "") if src else name)
