"""Saving in a room of many tabs: every save has a name; a tab's saves are its own and nobody
else's tab saves over them; a save in one tab refreshes the lists of the others; the header says
which scene is loaded, with its description."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import viser

from app.designer.library_news import WatchedLibrary
from app.designer.panels.base import set_value
from app.designer.panels.library import LibraryPanel
from app.designer.panels.results import HeaderPanel
from app.designer.seams import FileLibrary
from planner import Scenario

from .conftest import SCENARIOS, FakePlanner
from .markdown_view import view
from .test_sweep_compare import Harness


def _tab(server: viser.ViserServer, library: WatchedLibrary, scenario: Scenario,
         source: tuple[str, int, bool] | None = None) -> tuple[Harness, LibraryPanel]:
    h = Harness(server, FakePlanner(auto=True), scenario)
    h.ctx.library = library
    h.session.source = source
    panel: LibraryPanel = h.add(LibraryPanel(h.ctx))
    h.mark("scenario")
    h.render()
    return h, panel


def _named_save(h: Harness, panel: LibraryPanel, name: str) -> str:
    set_value(panel.name, name)
    panel._save()
    h.render()
    assert "✓" in panel.msg.content, panel.msg.content
    src = h.session.source
    assert src is not None
    return src[0]


def test_participants_save_their_own_copies_and_cannot_save_over_the_facilitators(
        server: viser.ViserServer, scn2: Scenario) -> None:
    library = WatchedLibrary(FileLibrary(SCENARIOS))
    facilitator, fac_lib = _tab(server, library, scn2, ("scenario2", 1, True))
    prepared = _named_save(facilitator, fac_lib, "Workshop: the child at C = 200")
    ann, ann_lib = _tab(server, library, library.get(prepared).scenario, (prepared, 1, False))
    bob, bob_lib = _tab(server, library, library.get(prepared).scenario, (prepared, 1, False))
    try:
        assert fac_lib.may_save_over() == (True, "")
        assert ann_lib.name.value == "Workshop: the child at C = 200"  # prefilled
        assert ann_lib.save_over.disabled and "another tab" in ann_lib.save_note.content
        ann.session.set_severity("pedestrian", 5.0)
        ann_lib._save_over()  # the button is disabled; the panel refuses on its own too
        assert "Not saved" in ann_lib.msg.content and library.get(prepared).revision == 1
        ann_copy = _named_save(ann, ann_lib, "Ann: pedestrians at C = 5")
        assert ann_copy != prepared and library.get(ann_copy).scenario.severity_table["pedestrian"] == 5.0
        assert ann_lib.may_save_over() == (True, "")  # her own copy now
        assert library.get(prepared).scenario.severity_table["pedestrian"] == 40.0  # the facilitator's stays

        # Bob loads the library's newest list: Ann's copy is there under her name, not as a revision
        bob.render()
        assert any(label.startswith("Ann: pedestrians at C = 5 · rev 1") for label in bob_lib.library.options)
        assert any(label.startswith("Workshop: the child at C = 200 · rev 1") for label in bob_lib.library.options)
        set_value(bob_lib.library, next(k for k, v in bob_lib._entries.items() if v == prepared))
        bob_lib._load()
        assert bob.session.scenario.severity_table["pedestrian"] == 40.0  # the facilitator's weights
        assert not bob_lib.may_save_over()[0]
    finally:
        for h in (facilitator, ann, bob):
            h.close()


def test_a_name_is_required_and_must_tell_new_scenarios_apart(server: viser.ViserServer, scn1: Scenario) -> None:
    library = WatchedLibrary(FileLibrary(SCENARIOS))
    h, panel = _tab(server, library, scn1, ("scenario1", 1, True))
    try:
        before = len(library.list_entries())
        panel._save()  # the built-in's own name, as prefilled
        assert "has a scenario named" in panel.msg.content and len(library.list_entries()) == before
        for bad, says in (("", "give it a name"), (" \t ", "give it a name"), ("x" * 201, "at most 200")):
            set_value(panel.name, bad)
            panel._save()
            assert says in panel.msg.content and len(library.list_entries()) == before
        sid = _named_save(h, panel, "  my   version ")
        assert library.get(sid).scenario.name == "my version" == h.session.scenario.name
        assert h.session.undo_label() == "name it my version"  # the rename is an edit: undoable
    finally:
        h.close()


@contextmanager
def _two_tabs_after_a_save(server: viser.ViserServer, scn1: Scenario
                           ) -> Iterator[tuple[LibraryPanel, Harness, LibraryPanel, str]]:
    """Two tabs of one library on scenario 1, the first having saved "A's version" as a new scenario:
    the first's Library panel, the second tab and its panel, the new id; both closed after."""
    library = WatchedLibrary(FileLibrary(SCENARIOS))
    a, a_lib = _tab(server, library, scn1, ("scenario1", 1, True))
    b, b_lib = _tab(server, library, scn1, ("scenario1", 1, True))
    try:
        yield a_lib, b, b_lib, _named_save(a, a_lib, "A's version")
    finally:
        a.close()
        b.close()


def test_a_save_in_one_tab_refreshes_the_list_of_every_other(server: viser.ViserServer, scn1: Scenario) -> None:
    with _two_tabs_after_a_save(server, scn1) as (a_lib, b, b_lib, sid):
        assert "library" in b.dirty  # marked by the save, drawn by b's own render thread
        b.render()
        assert b_lib._entries.get("A's version · rev 1") == sid
        a_lib._save_over()
        b.render()
        assert b_lib._entries.get("A's version · rev 2") == sid and "A's version · rev 1" not in b_lib._entries


def test_alike_names_are_told_apart_by_id(server: viser.ViserServer, scn1: Scenario) -> None:
    inner = FileLibrary(SCENARIOS)
    first = inner.save_new(scn1.model_copy(update={"name": "same"}))
    second = inner.save_new(scn1.model_copy(update={"name": "same"}))  # through the API, say
    h, panel = _tab(server, WatchedLibrary(inner), scn1)
    try:
        ids = {v: k for k, v in panel._entries.items()}
        assert ids[first.id] != ids[second.id] and first.id in ids[first.id] and second.id in ids[second.id]
        assert len(set(panel.library.options)) == len(panel.library.options)
    finally:
        h.close()


def test_the_header_names_the_scene_and_shows_its_description(server: viser.ViserServer, scn2: Scenario) -> None:
    h = Harness(server, FakePlanner(auto=True), scn2)
    header: HeaderPanel = h.add(HeaderPanel(h.ctx))
    try:
        h.mark("scenario")
        h.render()
        shown = view(header.scene_title.content)
        assert shown.text.startswith(f"Scene: {scn2.name} {' '.join(scn2.description.split()[:8])}")
        assert shown.text.endswith("…") and len(shown.text) < len(scn2.name) + 420  # a long description is cut
        h.session.edit("rename", lambda d: d.update(name="Workshop <b>1</b>", description=""))
        h.render()
        assert view(header.scene_title.content).text == "Scene: Workshop <b>1</b>"
    finally:
        h.close()


def test_the_list_names_the_scenario_the_working_copy_came_from(server: viser.ViserServer, scn1: Scenario) -> None:
    library = WatchedLibrary(FileLibrary(SCENARIOS))
    h, panel = _tab(server, library, scn1, ("scenario1", 1, True))
    try:
        assert panel._entries[str(panel.library.value)] == "scenario1"
        sid = _named_save(h, panel, "mine")
        assert panel._entries[str(panel.library.value)] == sid  # the new entry, not the first of the list
    finally:
        h.close()


def test_on_an_open_server_a_scenario_without_owner_is_anybodys_and_an_owned_one_its_owners(
        server: viser.ViserServer, scn1: Scenario) -> None:
    inner = FileLibrary(SCENARIOS)
    api = inner.save_new(scn1.model_copy(update={"name": "through the API"}))  # no owner
    theirs = inner.save_new(scn1.model_copy(update={"name": "another tab's"}), owner_key="their key")
    library = WatchedLibrary(inner)
    h, panel = _tab(server, library, api.scenario, (api.id, 1, False))
    try:
        assert panel.may_save_over() == (True, "")
        ok, why = panel.may_save_over((theirs.id, 1, False))
        assert not ok and "another tab" in why and "token" not in why  # no token on this server
    finally:
        h.close()


def test_a_save_elsewhere_keeps_this_tabs_choice_in_the_list(server: viser.ViserServer, scn1: Scenario) -> None:
    with _two_tabs_after_a_save(server, scn1) as (a_lib, b, b_lib, sid):
        b.render()
        set_value(b_lib.library, next(k for k, v in b_lib._entries.items() if v == sid))  # chosen, not loaded
        a_lib._save_over()  # its label now says rev 2
        b.render()
        assert b_lib._entries[str(b_lib.library.value)] == sid and str(b_lib.library.value).endswith("rev 2")
