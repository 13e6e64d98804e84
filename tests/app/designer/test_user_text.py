"""Issue 24, finding 1, below the browser: every user string (a scenario's name, an obstacle's id,
an uploaded file's name, an error quoting them) that a panel puts into markdown or HTML is shown
as text; plain-text widgets (dropdown options, notifications, 3D labels) get it as it is.

The panels' markdown is rendered as viser's client renders it (:mod:`.markdown_view`: raw HTML
passes through) and read back: only our own elements, and the user string character for character."""

from __future__ import annotations

import dataclasses
import random
import re
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import viser

from app.designer.panels.base import set_value
from app.designer.panels.compare import OBSTACLE_C, ComparePanel, table_markdown
from app.designer.panels.editor import ObstacleEditorPanel
from app.designer.panels.library import LibraryPanel
from app.designer.panels.results import ResultsPanel
from app.designer.panels.scene import ScenePanel
from app.designer.panels.sweep import SweepPanel
from app.designer.text import html_text, md_code_block, md_problems, md_text
from planner import PlanResult, Scenario, parse_scenario
from planner.result import SeverityProfile
from planner.studies.compare import Row
from tests.planner.studies.test_sweep import tiny

from .conftest import FakePlanner, straight_result
from .markdown_view import assert_shows_as_text, html_view, view
from .test_commonroad_panel import TUTORIAL
from .test_sweep_compare import Harness, inline_runner

ISSUE_NAME = ('Xs <iframe srcdoc="<script>parent.document.title=&quot;XSS-&quot;+parent.location.host;'
              'parent.__xss=1</script>"></iframe>')
HOSTILE_NAME = "$\\frac{a}{b}$ $\\nope$ <b>b</b> _e_ [x](javascript:alert(1)) " + ISSUE_NAME
"""Mathtext first: figure titles keep the name's first 70 characters (``$\\nope$`` does not parse)."""
HOSTILE_TEXTS = [
    ISSUE_NAME,
    '<img src=x onerror="alert(1)">',
    "<script>alert(1)</script>",
    "[x](javascript:alert(1))",
    "![i](https://evil.example/p.png)",
    "[ref]: javascript:alert(1)",
    "<https://evil.example>",
    "*em* **strong** _em_ __strong__ ~~gone~~ `code`",
    "a | b | c",
    "&lt;b&gt; &amp; &#60;script&#62;",
    "back\\slash \\*not em\\*",
    "line one\n\n# heading\n- list\n> quote\n    code\n1. one",
    "[^note] and [link][ref]",
    "$\\frac{a}{b}$ 50% {x} ^y^ =z= +w+",
]
ID_LINK = "www.evil.example"
"""An obstacle id the schema accepts ([A-Za-z0-9_.-]) that GitHub markdown would make a link."""
ID_EMPHASIS = "__x__"
"""An obstacle id the schema accepts that markdown would show as a bold x."""


def hostile_scenario() -> Scenario:
    d = tiny().to_json_dict()
    d["name"] = HOSTILE_NAME
    d["obstacles"][0]["id"], d["obstacles"][1]["id"] = ID_EMPHASIS, ID_LINK
    return parse_scenario(d)



class TabClient:
    """A participant's client handle as the panels use it: its gui and scene, notifications, downloads."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.gui, self.scene, self.client_id, self.camera = server.gui, server.scene, 0, None
        self.notes: list[tuple[str, str]] = []

    def add_notification(self, title: str, body: str, **_kw: Any) -> Any:
        self.notes.append((title, body))
        return None

    def send_file_download(self, *_a: Any, **_kw: Any) -> None:
        pass


def harness(server: viser.ViserServer, scenario: Scenario, submit: Any = None) -> tuple[Harness, TabClient]:
    h = Harness(server, submit or FakePlanner(auto=True), scenario)
    client = TabClient(server)
    h.ctx.client = client  # type: ignore[assignment]
    return h, client


# ---------------------------------------------------------------------------------------- the helpers


@pytest.mark.parametrize("text", HOSTILE_TEXTS)
def test_md_text_is_shown_character_for_character(text: str) -> None:
    md = f"! **{md_text(text)}** — said"
    v = view(md)
    assert v.tags == ["p", "strong"], md
    assert v.text == " ".join(f"! {text} — said".split())


def test_md_text_of_random_strings_is_shown_as_they_are() -> None:
    rng = random.Random(24)
    alphabet = "!\"#$%&'()*+,-./:;<=>?@[\\]^_`{|}~ ab1\n\t"
    for _ in range(3000):
        text = "".join(rng.choice(alphabet) for _ in range(rng.randint(1, 24)))
        v = view(f"x {md_text(text)} y")
        assert v.tags == ["p"], (text, md_text(text))
        assert v.text == " ".join(f"x {text} y".split()), (text, md_text(text))


@pytest.mark.parametrize("text", [ID_LINK, "http://evil.example/x", "https://evil.example", "mail@evil.example"])
def test_md_text_leaves_nothing_for_an_autolink(text: str) -> None:
    """GitHub markdown links bare www., http(s):// and e-mail addresses (markdown-it-py does not):
    each ., : and @ is escaped, so none of them is found."""
    assert re.search(r"(?<!\\)[.:@]", md_text(text)) is None


def test_md_text_is_one_line() -> None:
    assert "\n" not in md_text("a\r\nb\nc\rd\u2028e") and "\r" not in md_text("a\r\nb")


def test_md_problems_shows_fields_and_messages_as_text() -> None:
    md = "! " + md_problems([("obstacles.0.id", ISSUE_NAME), ("name", "[x](javascript:1)")])
    assert_shows_as_text(md, f"obstacles.0.id: {ISSUE_NAME}; name: [x](javascript:1)")


def test_a_code_block_cannot_be_closed_from_inside() -> None:
    text = "imported  x.xml\n```\n<img src=x onerror=alert(1)>\n````\n~~~\nend"
    v = view(md_code_block(text))
    assert v.tags == ["pre", "code"] and v.text == " ".join(text.split())


def test_html_text_is_text_in_content_and_attributes() -> None:
    for text in HOSTILE_TEXTS:
        v = html_view(f'<span title="{html_text(text)}">{html_text(text)}</span>')
        assert v.tags == ["span"] and v.attributes == ["title"] and v.text == " ".join(text.split())


# ---------------------------------------------------------------------------------------- the panels


def test_library_tab_shows_the_loaded_name_as_text(server: viser.ViserServer) -> None:
    sc = hostile_scenario()
    h, _client = harness(server, tiny())
    panel: LibraryPanel = h.add(LibraryPanel(h.ctx))
    try:
        item = h.ctx.library.save_new(sc)
        panel._refresh()  # as "Refresh list" does
        set_value(panel.library, next(o for o in panel.library.options if panel._entries[o] == item.id))
        panel._load()
        h.render()
        assert_shows_as_text(panel.source.content, HOSTILE_NAME, "revision 1 in the library")
        assert_shows_as_text(panel.msg.content, f"loaded {HOSTILE_NAME} (revision 1)")
        assert h.session.scenario.name == HOSTILE_NAME
        # a dropdown option is text in the browser: the name goes there as it is
        assert any(o.startswith(f"{HOSTILE_NAME[:30]}") and o.endswith(" · rev 1") for o in panel.library.options)
    finally:
        h.close()


def test_library_tab_shows_an_uploaded_file_name_as_text(server: viser.ViserServer) -> None:
    h, client = harness(server, tiny())
    panel: LibraryPanel = h.add(LibraryPanel(h.ctx))
    name = '<img src=x onerror="alert(1)">[x](javascript:alert(2)).xml'
    try:
        assert panel.import_file(name, b"just some text, no XML") is None
        assert_shows_as_text(panel.msg.content, name)
        assert client.notes and name in client.notes[-1][0]  # a notification is text: the name as it is
    finally:
        h.close()


def test_an_imported_file_summary_stays_a_code_block(server: viser.ViserServer) -> None:
    h, _client = harness(server, tiny())
    panel: LibraryPanel = h.add(LibraryPanel(h.ctx))
    name = "t.xml\n```\n<img src=x onerror=alert(1)>\n"
    try:
        sc = panel.import_file(name, TUTORIAL.read_bytes())
        if sc is not None:  # the name reached the summary: it must stay inside the code block
            v = view(panel.cr_summary.content)
            assert set(v.tags) == {"pre", "code"} and "<img src=x onerror=alert(1)>" in v.text
            assert_shows_as_text(panel.msg.content, " ".join(name.split()))
        else:
            assert_shows_as_text(panel.msg.content, " ".join(name.split()))
    finally:
        h.close()


def test_editor_and_edit_messages_show_obstacle_ids_as_text(server: viser.ViserServer) -> None:
    h, _client = harness(server, hostile_scenario())
    editor: ObstacleEditorPanel = h.add(ObstacleEditorPanel(h.ctx))
    try:
        h.ctx.select(ID_EMPHASIS)
        h.mark("scenario")
        h.render()
        assert_shows_as_text(editor.hint.content, f"Selected {ID_EMPHASIS}")
        assert tuple(editor.select.options) == (ID_EMPHASIS, ID_LINK)  # dropdown options: as they are
        h.ctx.after_edit(h.session.set_obstacle(ID_LINK, length=-1.0), f"{ID_LINK}: length")
        assert_shows_as_text(h.messages[-1], "Not applied")
        h.ctx.after_edit(h.session.delete_obstacle(ID_EMPHASIS), f"deleted {ID_EMPHASIS}")
        assert_shows_as_text(h.messages[-1], f"✓ deleted {ID_EMPHASIS}")
        assert "strong" not in view(h.messages[-1]).tags
    finally:
        h.close()


def test_undo_message_shows_the_loaded_name_as_text(server: viser.ViserServer) -> None:
    h, _client = harness(server, tiny())
    scene: ScenePanel = h.add(ScenePanel(h.ctx))
    try:
        h.session.load(hostile_scenario(), None)
        h.session.load(tiny(), None)
        scene._history(h.session.undo, "undid")
        assert_shows_as_text(h.messages[-1], "✓ undid load sweep test street")
        scene._history(h.session.undo, "undid")
        assert_shows_as_text(h.messages[-1], f"✓ undid load {HOSTILE_NAME}")
    finally:
        h.close()


def hostile_result(scenario: Scenario, *_previous: Any) -> Any:
    """A plan whose message quotes a user string and whose severity comes from the two obstacles."""
    from concurrent.futures import Future

    res = straight_result(scenario)
    t = res.severity.t
    sev = SeverityProfile(t, {o.id: np.full_like(t, 1.0 + i) for i, o in enumerate(scenario.obstacles)})
    fut: Future[PlanResult] = Future()
    fut.set_result(dataclasses.replace(res, status="best_effort", message=f"stopped near {ISSUE_NAME}",
                                       severity=sev))
    return fut


def test_results_tab_shows_ids_and_the_plan_message_as_text(server: viser.ViserServer) -> None:
    sc = hostile_scenario()
    h, _client = harness(server, sc, hostile_result)
    results: ResultsPanel = h.add(ResultsPanel(h.ctx))
    try:
        h.show_plan()
        assert_shows_as_text(results.status.content, f"stopped near {ISSUE_NAME}", f"{ID_EMPHASIS}:", f"{ID_LINK}:")
        results.show_candidate(0, SimpleNamespace(seed=ID_EMPHASIS, J1=1.0, status="ok", iterations=3,
                                                  message=ISSUE_NAME))
        assert_shows_as_text(results.candidate_info.content, f"start {ID_EMPHASIS}", ISSUE_NAME)
    finally:
        h.close()


def test_compare_tab_shows_ids_and_names_as_text(server: viser.ViserServer) -> None:
    md = table_markdown([Row(f"{ID_EMPHASIS}: C", "", 10.0, 200.0, 190.0, ID_EMPHASIS),
                         Row(f"{ID_LINK}: C", "", 10.0, 10.0, 0.0, ID_LINK),
                         Row(f"{ID_LINK}: minimum clearance", "m", 30.0, 30.0, 0.0, ID_LINK)])
    v = view(md)
    assert [f"{ID_EMPHASIS}: C", "10", "200", "190"] in v.rows
    assert_shows_as_text(md, f"more than 2 m away in both plans: {ID_LINK}")

    sc = hostile_scenario()
    h, _client = harness(server, sc)
    panel: ComparePanel = h.add(ComparePanel(h.ctx))
    try:
        set_value(panel.obstacle, ID_EMPHASIS)
        assert panel.compare(OBSTACLE_C)
        assert_shows_as_text(panel.table.content, f"Planning B ({ID_EMPHASIS} C = 200)")
        h.until(lambda: panel.done.is_set() and panel.rows is not None)
        assert_shows_as_text(panel.legend.content, f"B: {ID_EMPHASIS} C = 200 (optimal)", html=True)
        assert panel._label.text == f"B: {ID_EMPHASIS} C = 200"  # a 3D label is text: as it is
    finally:
        h.close()


def test_sweep_tab_shows_the_name_and_cells_as_text_and_draws_its_map(server: viser.ViserServer) -> None:
    """The map's figure has the name in its title: mathtext in it must not stop the drawing."""
    sc = hostile_scenario()
    h, _client = harness(server, sc)
    panel: SweepPanel = h.add(SweepPanel(h.ctx, inline_runner()))
    try:
        assert [panel.axis_path(i) for i in range(2)] == ["severity_table.pedestrian",
                                                         f"obstacles.{ID_EMPHASIS}.severity"]
        for c in panel.count:
            set_value(c, 1)
        job = panel.start_sweep()
        assert job is not None
        assert_shows_as_text(panel.status.content, f"Sweep started: 1 cells of {HOSTILE_NAME}")
        def failed() -> list[str]:
            return [m for m in h.messages if "sweep map failed" in m]

        h.until(lambda: not job.running and (panel.map_cells == 1 or failed()))
        assert not failed() and panel.image.visible
        label = next(iter(panel.cell.options))
        assert f"{ID_EMPHASIS} C" in label  # dropdown option: as it is
        assert panel.load_cell(label)
        assert_shows_as_text(panel.pick_note.content, f"Loaded {label}")
    finally:
        h.close()


# ---------------------------------------------------------------------------------------- the service's figure


def test_the_severity_map_png_draws_the_name_as_typed(monkeypatch: pytest.MonkeyPatch) -> None:
    """``POST /api/severity-map?format=png`` (:func:`app.service.severity_png`): the name in its title."""
    from matplotlib.figure import Figure

    from app.schemas import SeverityMapRequest
    from app.service import severity_grid, severity_png
    from app.settings import Limits

    drawn: list[Figure] = []
    save = Figure.savefig
    monkeypatch.setattr(Figure, "savefig", lambda fig, *a, **kw: (save(fig, *a, **kw), drawn.append(fig))[0])
    req = SeverityMapRequest.model_validate({"scenario": hostile_scenario().to_json_dict(), "t": 0.5,
                                             "grid": {"x": [0.0, 20.0], "y": [-5.0, 5.0], "resolution": 1.0}})
    png, _vmax = severity_png(req, severity_grid(req, Limits()))
    assert png[:4] == b"\x89PNG"
    title = drawn[0].axes[0].title
    assert title.get_text().startswith(HOSTILE_NAME[:60] + ": severity map")
    assert title.get_parse_math() is False and title.get_usetex() is False
