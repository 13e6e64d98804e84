"""The Library tab: load a scenario; save the working copy under a name, as a new scenario of this
tab's own or over one it owns (or, with the facilitator's token, over any); export JSON; import a
CommonRoad file from the participant's machine and export the plan as CommonRoad XML.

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
from app.designer.seams import LibraryConflictError, LibraryItem, LibraryReadOnlyError
from app.designer.text import md_code_block, md_text
from app.imports import ImportsBusy
from app.security import TooManyGuesses
from planner import Scenario, ScenarioError

WriteCheck = Callable[[str, str], bool]
"""``check(token, client)``: whether ``token``, entered in the tab of ``client`` (its address), lets
that tab save over any scenario and import CommonRoad files; raises
:class:`app.security.TooManyGuesses` while that client must wait. No check at all (None): the
library is open."""

NO_EXTRA = "CommonRoad import and export need the extra: pip install 'csplan[commonroad]'"
IMPORT_LOCKED = "importing is locked in this tab: the facilitator's token unlocks it"
SCENARIO_NAME_MAX: int = next(m.max_length for m in Scenario.model_fields["name"].metadata
                             if getattr(m, "max_length", None) is not None)
"""The longest name a scenario takes (:attr:`planner.Scenario.name`)."""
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
    """Every tab saves new scenarios of its own (its :attr:`PanelContext.owner_key`), and saves over
    those alone. With a ``write_check`` (the server sets ``CSPLAN_API_TOKEN``) the facilitator's
    token, entered once in a tab, lets it save over any scenario and import CommonRoad files."""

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
        self._entries: dict[str, str] = {}
        """The dropdown's labels, to the library ids they name."""
        self.library = gui.add_dropdown("Scenario", self._options())
        self.load = gui.add_button("Load (replaces the working copy; undoable)")
        self.refresh = gui.add_button("Refresh list")
        self.name = gui.add_text("Name", self.ctx.session.scenario.name,
                                 hint="Required: a name that says what is special about your version, "
                                      "e.g. 'child at C = 80, Ann'")
        self.save = gui.add_button("Save as a new scenario",
                                   hint="A scenario of your own in the library: only this tab (or the facilitator's "
                                        "token) can save over it")
        self.save_over = gui.add_button("Save over it (a new revision)", disabled=True,
                                        hint="The next revision of the scenario you loaded; the older ones stay")
        self.save_note = gui.add_markdown(" ")
        self.export_scn = gui.add_button("Export scenario JSON")
        self.export_res = gui.add_button("Export result JSON")
        self.msg = gui.add_markdown(" ")
        self._build_commonroad(gui)
        self.token: Any = None
        self._named: tuple[Any, ...] | None = None
        """The source and name the Name field was last filled from."""
        self._owners: dict[str, str] = {}
        """Whose each library id is, as :meth:`_owner` found it."""
        if self.writes_closed is not None:
            self.save.disabled = self.save_over.disabled = self.load.disabled = True
            self.lock_note = gui.add_markdown(f"! {md_text(self.writes_closed)}")
        elif not self.unlocked:
            self.lock_note = gui.add_markdown(
                "You can save versions of your own; saving over somebody else's scenario and importing "
                "need the facilitator's token, entered once in this tab.")
            self.token = gui.add_text("Facilitator token", "")
            self.unlock = gui.add_button("Unlock saving in this tab")
            self.unlock.on_click(lambda _e: self._unlock())
        self.load.on_click(lambda _e: self._load())
        self.refresh.on_click(lambda _e: self._refresh())
        self.save.on_click(lambda _e: self._save())
        self.save_over.on_click(lambda _e: self._save_over())
        self.export_scn.on_click(lambda _e: self._export_scenario())
        self.export_res.on_click(lambda _e: self._export_result())
        self.on_load: list[Any] = []
        """Called with the loaded scenario (the scene re-frames its camera)."""
        subscribe = getattr(self.ctx.library, "subscribe", None)
        if subscribe is not None:  # a save in another tab refreshes this tab's list
            subscribe(self._saved_elsewhere)

    def _build_commonroad(self, gui: Any) -> None:
        self.cr_available = commonroad_available()
        with gui.add_folder("CommonRoad"):
            self.cr_upload = gui.add_upload_button("Import CommonRoad file (.xml)",
                                                   mime_type=".xml,application/xml,text/xml",
                                                   hint="Replaces the working copy (undoable); "
                                                        "'Save as a new scenario' puts it in the library")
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
                            "'Save as a new scenario' keeps it")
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
            self.unlock.visible = False
            self.token.visible = False
            self._apply_lock()
            self.lock_note.content = "✓ Saving over any scenario and importing unlocked in this tab."
            self.ctx.mark("unlocked", "scenario")
        else:
            self.lock_note.content = ("! Wrong token: saving over others' scenarios stays locked (your own "
                                      "saves, editing and planning still work).")

    def _options(self) -> tuple[str, ...]:
        """The library's entries as the dropdown lists them, by name first (the id only where two
        names are alike); remembers which id each label names (one assignment: readers on other
        threads see the old list or the new one, never half of one)."""
        entries = self.ctx.library.list_entries()
        counts: dict[str, int] = {}
        for e in entries:
            counts[e.name] = counts.get(e.name, 0) + 1
        labels: dict[str, str] = {}
        for e in entries:
            label = f"{e.name[:60]} · " + ("built-in" if e.builtin else f"rev {e.revision}")
            if counts[e.name] > 1 or label in labels:
                label += f" · {e.id[:12]}"
            labels[label] = e.id
        self._entries = labels
        return tuple(labels) or ("(empty)",)

    def _refresh(self) -> None:
        """The list anew, the same scenario still selected (its label may name a newer revision)."""
        kept = self._entries.get(str(self.library.value))
        options = self._options()
        if tuple(self.library.options) != options:
            with self.ctx.quiet():
                self.library.options = options
                label = self._label_of(kept)
                if label is not None:
                    self.library.value = label

    def _label_of(self, sid: str | None) -> str | None:
        return next((k for k, v in self._entries.items() if v == sid), None) if sid is not None else None

    def _show_source_in_list(self, src: tuple[str, int, bool] | None) -> None:
        """The dropdown names the scenario the working copy came from (if it is listed)."""
        label = self._label_of(src[0] if src is not None else None)
        if label is not None and self.library.value != label:
            with self.ctx.quiet():
                self.library.value = label

    def _saved_elsewhere(self) -> None:
        self.ctx.mark("library")

    def _load(self) -> None:
        ctx = self.ctx
        if self.writes_closed is not None:
            self.msg.content = f"! {md_text(self.writes_closed)}"
            return
        sid = self._entries.get(str(self.library.value))
        if sid is None:
            self.msg.content = "! pick a scenario from the list first (Refresh list brings the newest)"
            return
        try:
            item = ctx.library.get(sid)
        except KeyError as err:
            self.msg.content = f"! {md_text(err)}"
            return
        if self._adopt(item.scenario, (item.id, item.revision, item.builtin)):
            where = "built-in" if item.builtin else f"revision {item.revision}"
            self.msg.content = f"✓ loaded {md_text(item.scenario.name)} ({where})"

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

    # ------------------------------------------------------------------ saving
    def may_save_over(self, src: tuple[str, int, bool] | None = None) -> tuple[bool, str]:
        """Whether this tab may save the working copy as the next revision of ``src`` (default: the
        scenario it came from), and if not, why. A scenario a tab saved is that tab's: only it, or
        the facilitator's token, saves over it. One saved without an owner (through the REST API)
        needs the token where there is one; on an open server anybody saves over it."""
        src = self.ctx.session.source if src is None else src
        if self.writes_closed is not None:
            return False, self.writes_closed
        if src is None:
            return False, "the working copy is not from the library yet: save it as a new scenario"
        if src[2]:
            return False, "built-in scenarios are read-only: save your version as a new scenario"
        owner = self._owner(src[0])
        if (self.write_check is not None and self.unlocked) or owner == "this tab" or (
                owner == "nobody" and self.write_check is None):
            return True, ""
        token = " (the facilitator's token, entered below, saves over it)" if self.write_check is not None else ""
        whose = "was saved by another tab" if owner == "another tab" else "has no owner"
        return False, f"this scenario {whose}: save your version as a new scenario{token}"

    def _owner(self, sid: str) -> str:
        """Whose scenario ``sid`` is: "this tab", "another tab" or "nobody" (asked of the library
        once per id: an owner never changes)."""
        known = self._owners.get(sid)
        if known is None:
            owns = self.ctx.library.owns(sid, self.ctx.owner_key)
            known = "nobody" if owns is None else ("this tab" if owns else "another tab")
            self._owners[sid] = known
        return known

    def _checked_name(self) -> str | None:
        """The Name field's name, or None and why in the tab when it is unfit."""
        name = " ".join(str(self.name.value).split())
        if not name:
            self.msg.content = "! Not saved: give it a name first (the Name field above)"
            return None
        if len(name) > SCENARIO_NAME_MAX:
            self.msg.content = (f"! Not saved: a name has at most {SCENARIO_NAME_MAX} characters; "
                                f"this one has {len(name)}")
            return None
        return name

    def _renamed(self, name: str) -> bool:
        """The working copy renamed to ``name`` (one undoable edit; the same plan); False and why if refused."""
        ctx = self.ctx
        if name == ctx.session.scenario.name:
            return True
        out = ctx.session.edit(f"name it {name}", lambda d: d.__setitem__("name", name))
        if not out.ok:
            self.msg.content = "! Not saved: " + "; ".join(md_text(e) for e in out.errors)
            return False
        ctx.replanner.request(ctx.session.scenario)
        return True

    def _save(self) -> None:
        """Save the working copy as a new scenario of this tab's own, under the Name field's name."""
        ctx = self.ctx
        if self.writes_closed is not None:
            self.msg.content = f"! {md_text(self.writes_closed)}"
            return
        name = self._checked_name()
        if name is None:
            return
        if any(e.name == name for e in ctx.library.list_entries()):
            self.msg.content = (f"! Not saved: the library has a scenario named {md_text(name)} already. "
                                "Give yours a name of its own (what you changed, your name), "
                                "so that both can be told apart")
            return
        if self._renamed(name):
            self._saved(ctx.library.save_new(ctx.session.scenario, owner_key=ctx.owner_key),
                        f"✓ saved {md_text(name)} as a new scenario of your own")

    def _save_over(self) -> None:
        """Save the working copy as the next revision of the scenario it came from (its owner, or the token)."""
        ctx = self.ctx
        src = ctx.session.source  # read once: a load meanwhile must not redirect the save
        may, why = self.may_save_over(src)
        if not may or src is None:
            self.msg.content = f"! Not saved: {md_text(why)}"
            return
        name = self._checked_name()
        if name is None or not self._renamed(name):
            return
        try:
            item = ctx.library.put(src[0], ctx.session.scenario, base_revision=src[1])
        except LibraryConflictError as err:
            self.msg.content = (f"! Not saved over it: {md_text(err)}. Load the newest revision and make your "
                                "change again, or save yours as a new scenario")
            return
        except LibraryReadOnlyError as err:
            self.msg.content = f"! Not saved: {md_text(err)}"
            return
        self._saved(item, f"✓ saved {md_text(name)} as revision {item.revision}")

    def _saved(self, item: LibraryItem, said: str) -> None:
        self.ctx.session.source = (item.id, item.revision, item.builtin)
        self.msg.content = said
        self._refresh()
        self.ctx.mark("scenario")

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
        if "library" in dirty:
            self._refresh()
        if "scenario" not in dirty:
            return
        scenario = self.ctx.session.scenario
        src = self.ctx.session.source
        if self._named is None or self._named[0] != src:  # a new source (load, save, import, undo)
            self.name.value = scenario.name  # its name to start from
            self._show_source_in_list(src)
        self._named = (src, scenario.name)
        name = f"**{md_text(scenario.name)}**"
        if src is None:
            where = "not in the library yet"
        elif src[2]:
            where = "a built-in scenario (read-only)"
        else:
            where = f"revision {src[1]} in the library"
        self.source.content = f"{name} — {where}"
        may, why = self.may_save_over()
        self.save_over.disabled = not may
        note = " " if may or src is None or self.writes_closed is not None else f"Saving over it: {md_text(why)}."
        if self.save_note.content != note:
            self.save_note.content = note
