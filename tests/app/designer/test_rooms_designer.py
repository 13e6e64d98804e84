"""Issue 20 in the designer, over viser's wire: a tab at ``/room/CODE`` is a room's participant
(joins under a name, submits its weights, never writes the library, cannot move the scene), a tab
with the facilitator's key runs the room, a wrong code or key leaves an ordinary designer, and the
reveal reaches every tab of the room, the facilitator's with the names as text.

The rooms are the service's own (:class:`app.rooms.service.RoomService` over SQLite, planning
with the real planner); the tabs' own re-plans use the fake planner."""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from app.designer.room_link import RoomLinks, asked_room
from app.designer.seams import FileLibrary, LibraryReadOnlyError, LocalPlanner
from app.designer.server import DesignerServer
from app.rooms.choose import MakePairs, make_room_questionnaire
from app.rooms.colours import GROUP_COLOUR, class_colour, hex_rgb
from app.rooms.service import RoomService
from app.rooms.store import RoomStore
from app.security import FREE_GUESSES, GuessLimiter
from app.store.library import ScenarioStore
from planner import Scenario, load_scenario, parse_scenario
from planner.choices.design import Questionnaire, make_questionnaire
from tests.app.api.test_rooms import room_scene

from .conftest import SCENARIOS, WAIT_CEILING_S, FakePlanner, wait_for
from .markdown_view import assert_shows_as_text
from .viser_wire import WireParticipant

NEXT_ROUND = "Next round (everyone weighs again)"
HOSTILE = "<img src=x onerror=alert(1)>"
HOSTILE_COMMENT = "[x](javascript:alert(1)) <script>alert(2)</script> **loud**"


@contextlib.contextmanager
def room_server(tmp_path: Path, make_pairs: MakePairs = make_room_questionnaire,
                ) -> Iterator[tuple[DesignerServer, RoomService, int]]:
    """A designer whose tabs can be in the rooms of a :class:`RoomService` (real planner, SQLite;
    ``make_pairs`` makes the pairs of the rooms' ``choose``)."""
    store = ScenarioStore.open(f"sqlite:///{tmp_path / 'rooms.sqlite3'}", SCENARIOS)
    planner = LocalPlanner(workers=2, queue_limit=64, time_budget_s=30.0)
    rooms = RoomService(RoomStore(store.engine), lambda s: planner(s), workers=2, make_pairs=make_pairs)
    designer = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None,
                              rooms=rooms, guesses=GuessLimiter(), page_port=8000)
    port = designer.start()
    try:
        yield designer, rooms, port
    finally:
        designer.stop()
        rooms.close()
        planner.shutdown()
        store.close()


def scenario1() -> Scenario:
    return load_scenario(SCENARIOS / "scenario1.json")


def labelled(p: WireParticipant, label: str) -> str:
    """The uuid of the (first) GUI element labelled ``label``."""
    return next(u for u, e in p.gui.items() if e["props"].get("label") == label)


def has(p: WireParticipant, label: str) -> bool:
    return any(e["props"].get("label") == label for e in p.gui.values())


def shows(p: WireParticipant, text: str) -> bool:
    return any(text in m for m in p.markdown())


def html_shown(p: WireParticipant) -> list[str]:
    return [str(e["props"].get("content", "")) for e in p.gui.values() if e.get("type") == "GuiHtmlMessage"]


def label_of(p: WireParticipant, name: str) -> str:
    node = p.scene.get(name)
    return str(node["props"].get("text", "")) if node else ""


def drawn(p: WireParticipant) -> list[str]:
    """The reveal's paths and labels in a tab's scene (not the empty frames viser makes for their parents)."""
    return [n for n in p.scene if n.startswith(("/reveal/class/", "/reveal/group", "/reveal/you"))]


def reveal_nodes(results: dict[str, Any]) -> set[str]:
    """The meshes of a reveal of ``results``: one per manoeuvre class, and the group's."""
    return {f"/reveal/class/{i}" for i in range(len(results["classes"]))} | {"/reveal/group"}


def enabled(p: WireParticipant, label: str) -> bool:
    return has(p, label) and not p.gui[labelled(p, label)]["props"].get("disabled", False)


async def tab(port: int, path: str, ready: str) -> WireParticipant:
    """A tab connected at ``path`` whose page shows the element labelled ``ready``."""
    p = WireParticipant(f"ws://127.0.0.1:{port}{path}")
    await p.connect()
    await p.wait_for(lambda q: has(q, ready), WAIT_CEILING_S)
    return p


async def join(p: WireParticipant, name: str) -> None:
    """Type ``name`` and press Join (viser handles a connection's messages in order: the name first)."""
    await p.set_value(labelled(p, "Your name"), name)
    await p.set_value(labelled(p, "Join the room"), True)


async def submit(p: WireParticipant, round_: int) -> None:
    await p.wait_for(lambda q: enabled(q, "Submit my weights"), WAIT_CEILING_S)
    await p.set_value(labelled(p, "Submit my weights"), True)
    await p.wait_for(lambda q: shows(q, f"submitted (round {round_})"), WAIT_CEILING_S)


def run(body: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(body())


def session_of(designer: DesignerServer, n: int) -> Any:
    wait_for(lambda: len(designer.clients) >= n)
    return list(designer.clients.values())[n - 1]


# ---------------------------------------------------------------------------- the address
@pytest.mark.parametrize(("path", "want"), [
    ("/", None), ("", None), ("/room/ABC234", ("ABC234", None)), ("/room/abc234?key=k-_1", ("abc234", "k-_1")),
    ("/room/", ("", None)), ("/room/A/B", ("", None)), ("/other/ABC234", None),
    ("/room/%3Cb%3E?key=a&key=b", ("<b>", "a")),
])
def test_the_room_is_read_from_the_websockets_path(path: str, want: tuple[str, str | None] | None) -> None:
    ask = asked_room(path)
    assert (None if ask is None else (ask.code, ask.key)) == want


def test_links_go_to_the_start_page_on_the_host_the_tab_used() -> None:
    links = RoomLinks.of("10.0.0.5:8001", "http://10.0.0.5:8001", 8000, "127.0.0.1")
    assert links.join("ABC234") == "http://10.0.0.5:8000/?room=ABC234"
    assert links.facilitator("ABC234", "k_-1") == "http://10.0.0.5:8000/?room=ABC234&key=k_-1"
    assert links.report("ABC234", "k", "csv") == "http://10.0.0.5:8000/api/rooms/ABC234/report.csv?key=k"
    bad = RoomLinks.of('evil"><script>', "", 8000, "127.0.0.1")
    assert bad.origin == "http://127.0.0.1:8000"


# ---------------------------------------------------------------------------- a participant
def test_a_participant_joins_and_submits_the_tabs_weights(tmp_path: Path) -> None:
    with room_server(tmp_path) as (designer, rooms, port):
        code, _key = rooms.create(scenario1(), "Crossing <b>street</b>", "test")

        async def body() -> None:
            p = await tab(port, f"/room/{code.lower()}", "Your name")  # a code typed in lower case finds it
            cd = session_of(designer, 1)
            assert cd.room is not None and not cd.room.facilitator
            await p.wait_for(lambda q: shows(q, "phase **lobby**"), WAIT_CEILING_S)
            line = next(m for m in p.markdown() if m.startswith(f"**Room {code}**"))
            assert_shows_as_text(line, "Crossing <b>street</b>")
            assert not enabled(p, "Submit my weights")  # lobby: submitting is not open yet
            await join(p, "Ann")
            await p.wait_for(lambda q: shows(q, "You are **Ann**"), WAIT_CEILING_S)

            other = await tab(port, f"/room/{code}", "Your name")
            await join(other, " ann ")  # the same name, another case and spaces: the service's message
            await other.wait_for(lambda q: shows(q, "is called") and shows(q, "what you submitted there is kept"),
                                 WAIT_CEILING_S)

            rooms.set_phase(code, "weigh")
            await p.wait_for(lambda q: enabled(q, "Submit my weights"), WAIT_CEILING_S)
            assert cd.session.set_severity("pedestrian", 150.0).ok  # what the C pedestrian field does
            assert cd.ctx.session.set_obstacle("pedestrian_2", severity=300.0).ok  # the editor's own C
            await p.set_value(labelled(p, "Why? (optional)"), "children <first>")
            await submit(p, 1)
            await other.close()
            await p.close()
            assert designer.room_hub is not None
            await asyncio.to_thread(wait_for, lambda: designer.room_hub.watched == ())  # the last tab left

        run(body)
        (sub,) = rooms.store.submissions(code, 1)
        assert (sub.name, sub.comment) == ("Ann", "children <first>")
        assert sub.severity_table["pedestrian"] == 150.0 and sub.severity == {"pedestrian_2": 300.0}
        assert set(sub.severity_table) == {o.kind.value for o in scenario1().obstacles}  # the scene's kinds
        assert sub.plan["manoeuvre"] and sub.plan["status"] in ("optimal", "acceptable")
        assert rooms.room(code).participants == 1  # closing the tab removed nothing


def test_a_participants_tab_cannot_write_the_library_nor_move_the_scene(tmp_path: Path) -> None:
    with room_server(tmp_path) as (designer, rooms, port):
        code, _key = rooms.create(scenario1(), "", "test")
        before = [e.id for e in designer.library.list_entries()]

        async def body() -> None:
            p = await tab(port, f"/room/{code}", "Save as a new scenario")
            cd = session_of(designer, 1)
            save = labelled(p, "Save as a new scenario")
            await p.wait_for(lambda q: not enabled(q, "Save as a new scenario") and not enabled(
                q, "Save over it (a new revision)") and not enabled(
                q, "Load (replaces the working copy; undoable)") and has(q, "Import CommonRoad file (.xml)")
                and not enabled(q, "Import CommonRoad file (.xml)"), WAIT_CEILING_S)
            await p.set_value(save, True)  # a click the browser cannot send: dropped
            cd.library_panel._save()  # the panel itself refuses too
            with pytest.raises(LibraryReadOnlyError):
                cd.ctx.library.save_new(cd.session.scenario)  # and the tab's library is read-only
            x0 = cd.session.scenario.obstacle("bus").position
            await p.wait_for(lambda q: "/obs/bus" in q.scene, WAIT_CEILING_S)
            await p.drag("/obs/bus", [(x0[0] + 3.0, x0[1], 0.0), (x0[0] + 6.0, x0[1], 0.0)], (1.0, 0, 0, 0))
            await p.wait_for(lambda q: shows(q, "Move refused"), WAIT_CEILING_S)
            assert cd.session.scenario.obstacle("bus").position == x0
            assert not cd.session.set_horizon(duration=2.0).ok  # the room plans with its own horizon
            assert cd.session.set_severity("bus", 99.0).ok  # weights are what a participant changes
            await p.close()

        run(body)
        assert [e.id for e in designer.library.list_entries()] == before


def test_a_wrong_code_or_key_leaves_an_ordinary_designer_and_counts_as_a_guess(tmp_path: Path) -> None:
    with room_server(tmp_path) as (designer, rooms, port):
        code, _key = rooms.create(scenario1(), "", "test")

        async def body() -> None:
            unknown = await tab(port, "/room/ZZZZZZ", "Save as a new scenario")
            await unknown.wait_for(lambda q: shows(q, "There is no room"), WAIT_CEILING_S)
            wrong = await tab(port, f"/room/{code}?key=not-the-key", "Save as a new scenario")
            await wrong.wait_for(lambda q: shows(q, "not the facilitator key"), WAIT_CEILING_S)
            assert not any(has(t, "Your name") or has(t, NEXT_ROUND) for t in (unknown, wrong))
            assert all(cd.room is None for cd in designer.clients.values())
            for t in (unknown, wrong):
                await t.close()

        run(body)
        assert designer.guesses is not None
        for _ in range(FREE_GUESSES - 2):
            designer.guesses.failed("127.0.0.1")
        assert designer.guesses.failed("127.0.0.1") > 0  # the two tabs' guesses were counted


# ---------------------------------------------------------------------------- the reveal
def test_the_reveal_after_a_rest_phase_change_reaches_every_tab_with_names_as_text(tmp_path: Path) -> None:
    """Through the service: REST makes the room and moves its phases; the designer runs in the
    service's lifespan. Each participant sees only their own path before the reveal; at the reveal
    every tab gets every path in its class's colour and the group's, and the facilitator's Room
    tab lists the hostile name as text. The next round clears the drawing."""
    from app.designer.store_adapter import designer_lifespan
    from app.main import create_app
    from app.settings import Settings

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'svc.sqlite3'}", viser_port=0, workers=2, port=0)
    app = create_app(settings, extra_lifespans=[designer_lifespan])

    async def body() -> None:
        async with app.router.lifespan_context(app):
            api = httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://csplan")
            port = app.state.designer_port
            made = (await api.post("/api/rooms", json={"scenario_id": "builtin-scenario1"})).json()
            code, key = made["code"], made["facilitator_key"]
            head = {"X-Facilitator-Key": key}
            fac = await tab(port, f"/room/{code}?key={key}", NEXT_ROUND)
            tabs = [await tab(port, f"/room/{code}", "Your name") for _ in range(2)]
            for t, name in zip(tabs, ["Ann", HOSTILE], strict=True):
                await join(t, name)
                await t.wait_for(lambda q: shows(q, "You are **"), WAIT_CEILING_S)
            assert (await api.put(f"/api/rooms/{code}/phase", json={"phase": "weigh"},
                                  headers=head)).status_code == 200
            await _weigh_and_submit(app, tabs)
            for t in (*tabs, fac):
                assert not drawn(t) and "/plan/level2" in t.scene  # only each one's own path
            assert (await api.put(f"/api/rooms/{code}/phase", json={"phase": "reveal"},
                                  headers=head)).status_code == 200
            results = (await api.get(f"/api/rooms/{code}/results")).json()
            assert len(results["classes"]) == 2  # the two weigh pedestrians far apart
            for t in (*tabs, fac):
                await t.wait_for(lambda q: reveal_nodes(results) <= set(q.scene), WAIT_CEILING_S)
                _check_paths(t, results)
            assert "/reveal/you" in tabs[0].scene and "/reveal/you" not in fac.scene
            await fac.wait_for(lambda q: any("Who chose what" in h for h in html_shown(q)), WAIT_CEILING_S)
            summary = next(h for h in html_shown(fac) if "Who chose what" in h)
            assert_shows_as_text(summary, HOSTILE, HOSTILE_COMMENT, html=True)
            assert not any("Who chose what" in h for t in tabs for h in html_shown(t))  # names: the facilitator's
            assert any("yours" in h for h in html_shown(tabs[0]))
            assert (await api.post(f"/api/rooms/{code}/rounds", headers=head)).status_code == 200
            for t in (*tabs, fac):
                await t.wait_for(lambda q: not drawn(q), WAIT_CEILING_S)
            for t in (*tabs, fac):
                await t.close()
            await api.aclose()

    run(body)


async def _weigh_and_submit(app: Any, tabs: list[WireParticipant]) -> None:
    """Each tab weighs pedestrians differently (through its C pedestrian field) and submits; the
    second one with a hostile comment."""
    await tabs[1].set_value(labelled(tabs[1], "Why? (optional)"), HOSTILE_COMMENT)
    for t, c in zip(tabs, (10.0, 400.0), strict=True):
        await t.set_value(labelled(t, "C pedestrian"), c)
        await t.wait_for(lambda q, v=c: label_of(q, "/obs/pedestrian_1/label").endswith(f"C = {v:g}"),
                         WAIT_CEILING_S)  # the tab has taken the value (its scene says so)
        await submit(t, 1)


def _check_paths(p: WireParticipant, results: dict[str, Any]) -> None:
    """Each class's mesh holds the ribbons of every path of that class, in the class's colour; the group's is black."""
    from app.designer.reveal import PATH_WIDTH, paths_by_class, ribbons

    for rank, paths in paths_by_class(results).items():
        node = p.scene[f"/reveal/class/{rank}"]
        assert tuple(node["props"]["color"]) == hex_rgb(class_colour(rank))
        want, _faces = ribbons(paths, PATH_WIDTH, 0.0)
        got = p.vertices(f"/reveal/class/{rank}")
        assert got is not None and np.allclose(got[:, :2], want[:, :2], atol=1e-4)
    assert sum(len(v) for v in paths_by_class(results).values()) == len(results["submissions"])
    assert tuple(p.scene["/reveal/group"]["props"]["color"]) == hex_rgb(GROUP_COLOUR)


# ---------------------------------------------------------------------------- the facilitator
def test_the_facilitators_tab_runs_the_room_and_follows_it_live(tmp_path: Path) -> None:
    with room_server(tmp_path) as (designer, rooms, port):
        code, key = rooms.create(scenario1(), "", "test")

        async def body() -> None:
            fac = await tab(port, f"/room/{code}?key={key}", NEXT_ROUND)
            await fac.wait_for(lambda q: shows(q, "**0** joined"), WAIT_CEILING_S)
            links = next(h for h in html_shown(fac) if "Participants open" in h)
            assert f"http://127.0.0.1:8000/?room={code}" in links
            assert f"http://127.0.0.1:8000/api/rooms/{code}/report.csv?key={key}" in links
            assert f"/report.html?key={key}" in links and f"/?room={code}&amp;key={key}" in links
            pid, _pkey = rooms.join(code, "Ann")  # someone joins over REST: the count follows
            await fac.wait_for(lambda q: shows(q, "**1** joined"), WAIT_CEILING_S)
            await fac.set_value(labelled(fac, "Phase → weigh (people submit)"), True)
            await asyncio.to_thread(wait_for, lambda: rooms.room(code).phase == "weigh")
            await asyncio.to_thread(rooms.submit, code, pid, {"pedestrian": 50.0}, {})
            await fac.wait_for(lambda q: shows(q, "**1** of them submitted in round 1"), WAIT_CEILING_S)
            close = labelled(fac, "Phase → closed (final)")
            await fac.set_value(labelled(fac, "Phase → reveal (everyone sees the results)"), True)
            await fac.wait_for(lambda q: "/reveal/group" in q.scene, WAIT_CEILING_S)
            await fac.set_value(labelled(fac, NEXT_ROUND), True)
            await fac.wait_for(lambda q: not drawn(q), WAIT_CEILING_S)
            assert (rooms.room(code).phase, rooms.room(code).round) == ("weigh", 2)
            await fac.set_value(close, True)  # the first click only asks again
            await fac.wait_for(lambda q: q.gui[close]["props"]["label"].startswith("Click again"), WAIT_CEILING_S)
            assert rooms.room(code).phase == "weigh"
            await fac.set_value(close, True)
            await asyncio.to_thread(wait_for, lambda: rooms.room(code).phase == "closed")
            await fac.wait_for(lambda q: not enabled(q, NEXT_ROUND), WAIT_CEILING_S)
            await fac.close()

        run(body)


def test_the_library_tab_starts_a_room_once_the_token_unlocks_it(tmp_path: Path) -> None:
    with room_server(tmp_path) as (designer, rooms, port):
        designer.write_check = lambda token, _client: token == "s3cret"
        start = "Start a room from this scenario"

        async def body() -> None:
            p = await tab(port, "/", start)
            await p.wait_for(lambda q: not enabled(q, start) and has(q, "Facilitator token"), WAIT_CEILING_S)
            await p.set_value(labelled(p, "Room title"), "Monday <b>group</b>")
            await p.set_value(labelled(p, start), True)  # locked: the click is dropped
            await p.set_value(labelled(p, "Facilitator token"), "s3cret")
            await p.set_value(labelled(p, "Unlock saving in this tab"), True)
            await p.wait_for(lambda q: enabled(q, start), WAIT_CEILING_S)
            await p.set_value(labelled(p, start), True)
            await p.wait_for(lambda q: any("is in the lobby" in h for h in html_shown(q)), WAIT_CEILING_S)
            made = next(h for h in html_shown(p) if "is in the lobby" in h)
            code = made.split("Room <b>")[1].split("</b>")[0]
            room = rooms.room(code)
            assert (room.title, room.phase) == ("Monday <b>group</b>", "lobby")
            assert room.scenario == session_of(designer, 1).session.scenario.to_json_dict()
            assert f"/?room={code}&amp;key=" in made and "holds the room" in made
            await p.close()

        run(body)


def test_a_late_joiner_lands_in_the_current_phase(tmp_path: Path) -> None:
    """A tab that opens the room at the reveal gets the reveal at once, and cannot submit; Ben
    weighed one pedestrian apart (a child), so the reveal quotes rule 9."""
    with room_server(tmp_path) as (designer, rooms, port):
        code, _key = rooms.create(scenario1(), "", "test")
        rooms.set_phase(code, "weigh")
        for name, c, own in (("Ann", 10.0, {}), ("Ben", 400.0, {"pedestrian_2": 800.0})):
            pid, _pkey = rooms.join(code, name)
            rooms.submit(code, pid, {"pedestrian": c}, own)
        rooms.set_phase(code, "reveal")

        async def body() -> None:
            late = await tab(port, f"/room/{code}", "Your name")
            results = await asyncio.to_thread(rooms.results, code)
            await late.wait_for(lambda q: reveal_nodes(results) <= set(q.scene), WAIT_CEILING_S)
            await join(late, "Cleo")
            await late.wait_for(lambda q: shows(q, "You are **Cleo**"), WAIT_CEILING_S)
            await late.wait_for(lambda q: shows(q, "submitting opens again in the next round"), WAIT_CEILING_S)
            assert not enabled(late, "Submit my weights")
            summary = next(h for h in html_shown(late) if "what the room" in h)
            assert "Rule 9 of the German Ethics Commission" in summary and "#fff3b0" in summary  # highlighted
            assert "Who chose what" not in summary  # names are the facilitator's
            await late.close()

        run(body)


def test_without_the_service_a_room_address_gets_a_plain_designer_that_says_why() -> None:
    designer = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None)
    port = designer.start()
    try:
        async def body() -> None:
            p = await tab(port, "/room/ABC234?key=whatever", "Save as a new scenario")
            await p.wait_for(lambda q: shows(q, "workshop rooms need"), WAIT_CEILING_S)
            assert not has(p, "Your name") and not has(p, "Start a room from this scenario")
            await p.close()

        run(body)
    finally:
        designer.stop()


# ---------------------------------------------------------------------------- the choose phase
CHOOSE = "Phase → choose (people choose between paths)"
REVEAL = "Phase → reveal (everyone sees the results)"
ROOM_PAIRS = 4
"""Pairs of the choose tests' rooms (a room's own are 12; fewer answers keep the tests short)."""
TYPED = {"pedestrian": 100.0, "bicycle": 50.0, "car": 20.0}


@pytest.fixture(scope="module")
def street_pairs() -> Questionnaire:
    """The fixed pairs of the rooms test street, planned once for the module (a few seconds)."""
    return make_questionnaire(parse_scenario(room_scene()), pairs=ROOM_PAIRS, adaptive=False)


class HeldPairs:
    """A room's pair maker that answers ``pairs`` once let (:attr:`go`), so that a test sees the
    pairs being prepared first."""

    def __init__(self, pairs: Questionnaire, fail: str | None = None) -> None:
        self.pairs, self.fail = pairs, fail
        self.go = threading.Event()
        self.calls = 0

    def __call__(self, scenario: Scenario) -> Questionnaire:
        """The pairs, once let; the first call raises ``fail`` instead, when one is given."""
        self.calls += 1
        assert self.go.wait(WAIT_CEILING_S)
        if self.fail is not None and self.calls == 1:
            raise ValueError(self.fail)
        return self.pairs


def pair_html(p: WireParticipant) -> str:
    return " ".join(h for h in html_shown(p) if "Path A</b>" in h)


def ribbon_xy(option: Any) -> np.ndarray:
    from app.designer import geometry as geo

    states = option.trajectory.states
    v, _f = geo.ribbon(states[:, 0], states[:, 1], 0.6, 0.0)
    return np.asarray(v)[:, :2]


async def answer_pair(p: WireParticipant, label: str, then: str) -> None:
    await p.wait_for(lambda q: enabled(q, label), WAIT_CEILING_S)
    await p.set_value(labelled(p, label), True)
    await p.wait_for(lambda q: shows(q, then), WAIT_CEILING_S)


def test_a_participant_chooses_between_the_rooms_pairs_and_the_reveal_sets_stated_beside_revealed(
        tmp_path: Path, street_pairs: Questionnaire) -> None:
    """The facilitator opens choose: the participant's Choose tab waits while the pairs are made,
    then draws pair 1 of 4 as A and B; each answer reaches the room (the facilitator's count
    follows) and the last one brings the estimate beside the typed table. At the reveal both tabs
    give each group's median stated and revealed ratio, as the room's results have them."""
    from .test_choose import SeeingParticipant

    maker = HeldPairs(street_pairs)
    with room_server(tmp_path, maker) as (designer, rooms, port):
        code, key = rooms.create(parse_scenario(room_scene()), "", "test")

        async def body() -> None:
            fac = await tab(port, f"/room/{code}?key={key}", CHOOSE)
            p = SeeingParticipant(f"ws://127.0.0.1:{port}/room/{code}")
            await p.connect()
            await p.wait_for(lambda q: has(q, "Your name") and shows(q, "Choosing opens when the facilitator"),
                             WAIT_CEILING_S)
            assert not enabled(p, "A") and not pair_html(p)
            await join(p, "Ann")
            await p.wait_for(lambda q: shows(q, "You are **Ann**"), WAIT_CEILING_S)
            pid = session_of(designer, 2).room.participant_id
            rooms.set_phase(code, "weigh")
            await asyncio.to_thread(rooms.submit, code, pid, TYPED, {})  # what Ann typed, for the reveal

            await fac.set_value(labelled(fac, CHOOSE), True)
            await p.wait_for(lambda q: shows(q, "pairs are being prepared"), WAIT_CEILING_S)
            await fac.wait_for(lambda q: shows(q, "The pairs are being prepared"), WAIT_CEILING_S)
            maker.go.set()  # the pairs are made: the "pairs" event reaches both tabs
            await p.wait_for(lambda q: shows(q, f"Pair 1 of {ROOM_PAIRS}") and q.shown("/choose/b/path"),
                             WAIT_CEILING_S)
            await fac.wait_for(lambda q: shows(q, f"Nobody has answered yet ({ROOM_PAIRS} pairs each)"),
                               WAIT_CEILING_S)
            first = street_pairs.issued[0]
            for side, index in (("a", first.a), ("b", first.b)):
                got = p.vertices(f"/choose/{side}/path")
                assert got is not None and np.allclose(got[:, :2], ribbon_xy(street_pairs.pool[index]), atol=1e-4)
            assert "Path A</b> hurts" in pair_html(p) and "Path B</b>" in pair_html(p)
            await p.wait_for(lambda q: not q.shown("/plan/level2"), WAIT_CEILING_S)  # own path steps aside

            await answer_pair(p, "A", f"Pair 2 of {ROOM_PAIRS}")
            await fac.wait_for(lambda q: shows(q, f"**1** answered 1 of {ROOM_PAIRS} pairs"), WAIT_CEILING_S)
            assert rooms.store.answers(code, 1) == {pid: {first.pair_id: "a"}}
            for label, then in (("B", "Pair 3 of"), ("Either", "Pair 4 of"), ("A", f"What your {ROOM_PAIRS} choices")):
                await answer_pair(p, label, then)
            result = next(m for m in p.markdown() if "choices say" in m)
            assert "your table says 0.5 ×" in result and "| bicycles |" in result  # bicycle ÷ pedestrian typed
            await fac.wait_for(lambda q: shows(q, f"**1** answered all {ROOM_PAIRS} of {ROOM_PAIRS} pairs"),
                               WAIT_CEILING_S)
            est = await asyncio.to_thread(rooms.estimate, code, pid)
            assert est is not None and est.n == ROOM_PAIRS
            assert [c for _, c in sorted(rooms.store.answers(code, 1)[pid].items(),
                                         key=lambda kv: [q.pair_id for q in street_pairs.issued].index(kv[0]))] \
                == ["a", "b", "either", "a"]

            await fac.set_value(labelled(fac, REVEAL), True)
            results = await asyncio.to_thread(rooms.results, code)
            dist = results["revealed"]["distribution"]
            for t in (fac, p):
                await t.wait_for(lambda q: any("Stated vs revealed" in h for h in html_shown(q)), WAIT_CEILING_S)
                summary = next(h for h in html_shown(t) if "Stated vs revealed" in h)
                for g in ("bicycle", "car"):
                    stated, revealed = dist[g]["stated_ratio"]["median"], dist[g]["revealed_ratio"]["median"]
                    assert f"<td>{g}</td><td style='text-align:right'>{stated:.2g} ×</td>" \
                           f"<td style='text-align:right'>{revealed:.2g} ×</td>" in summary
            assert dist["bicycle"]["stated_ratio"]["median"] == 0.5
            await p.wait_for(lambda q: shows(q, "Choosing has ended in this round"), WAIT_CEILING_S)
            await p.close()
            await fac.close()

        run(body)


def test_a_room_source_skips_the_pairs_answered_already(tmp_path: Path, street_pairs: Questionnaire) -> None:
    """The room's pairs through :class:`RoomChoices` as a tab sees them: a pair its participant
    answered already (in a tab they reloaded, or over HTTP) is skipped, the numbers stay the room's."""
    from app.designer.room_choices import RoomChoices
    from app.designer.room_hub import RoomHub
    from app.designer.room_seat import RoomSeat

    maker = HeldPairs(street_pairs)
    maker.go.set()
    with room_server(tmp_path, maker) as (_designer, rooms, _port):
        scenario = parse_scenario(room_scene())
        code, _key = rooms.create(scenario, "", "test")
        pid, _pkey = rooms.join(code, "Ann")
        rooms.set_phase(code, "choose")
        said: list[str] = []
        hub = RoomHub(rooms)
        seat = RoomSeat(rooms, hub, code, scenario, RoomLinks.of("", "", 8000, "127.0.0.1"))
        seat.participant_id = pid
        sources: list[RoomChoices] = []
        seat.follow(lambda: [s.wake() for s in sources])  # what the Choose tab does on each view of the room
        sources.append(RoomChoices(seat, lambda: False, said.append))
        pair = sources[0].first_pair()  # waits (and says so) until the room's view and its pairs are there
        assert pair is not None and (pair.number, pair.total) == (1, ROOM_PAIRS)
        first, second, third = street_pairs.issued[:3]
        rooms.answer(code, pid, [(first.pair_id, "b"), (second.pair_id, "a")])
        again = RoomChoices(seat, lambda: False, said.append)
        pair = again.first_pair()
        assert pair is not None and (pair.pair_id, pair.number) == (third.pair_id, 3)
        assert again.answered_before == 2
        nxt = again.answer(third.pair_id, "either")
        assert nxt is not None and nxt.number == 4
        assert again.estimate().n == 3
        seat.leave()
        hub.close()


def test_pairs_that_could_not_be_made_are_said_and_choose_pressed_again_makes_them(
        tmp_path: Path, street_pairs: Questionnaire) -> None:
    """The maker fails once: the facilitator's tab says why and enables *choose* again, the
    participant's tab says so too; pressing *choose* again makes the pairs and brings pair 1."""
    maker = HeldPairs(street_pairs, fail="the planner gave up")
    maker.go.set()
    with room_server(tmp_path, maker) as (designer, rooms, port):
        code, key = rooms.create(parse_scenario(room_scene()), "", "test")

        async def body() -> None:
            fac = await tab(port, f"/room/{code}?key={key}", CHOOSE)
            p = await tab(port, f"/room/{code}", "Your name")
            await join(p, "Ann")
            await p.wait_for(lambda q: shows(q, "You are **Ann**"), WAIT_CEILING_S)
            await fac.set_value(labelled(fac, CHOOSE), True)
            await fac.wait_for(lambda q: shows(q, "could not be made") and shows(q, "the planner gave up")
                               and enabled(q, CHOOSE), WAIT_CEILING_S)
            await p.wait_for(lambda q: shows(q, "could not be made"), WAIT_CEILING_S)
            await fac.set_value(labelled(fac, CHOOSE), True)  # try again
            await p.wait_for(lambda q: shows(q, f"Pair 1 of {ROOM_PAIRS}"), WAIT_CEILING_S)
            await fac.wait_for(lambda q: shows(q, "Nobody has answered yet") and not enabled(q, CHOOSE),
                               WAIT_CEILING_S)
            assert maker.calls == 2
            await p.close()
            await fac.close()

        run(body)


def test_a_participant_chooses_whose_harm_counts_beside_the_weights(tmp_path: Path) -> None:
    """The Submit folder's selector sets the working copy's principle (re-planned under it, an
    undoable edit of a fixed scenario); the submission carries it and its plan is planned under it."""
    from app.designer.panels.room import PRINCIPLE_CHOICES
    from tests.planner.principle_scenes import scene

    spare, everyone = "Spare the one hurt most (worst-off)", "Everyone's harm counts (total)"
    assert PRINCIPLE_CHOICES == {everyone: "total", spare: "worst_off"}
    with room_server(tmp_path) as (designer, rooms, port):
        code, _key = rooms.create(scene("three_pedestrians"), "Whose harm", "test")

        async def body() -> None:
            p = await tab(port, f"/room/{code}", "Whose harm counts")
            await p.wait_for(lambda q: has(q, "Your name"), WAIT_CEILING_S)
            cd = session_of(designer, 1)
            selector = labelled(p, "Whose harm counts")

            def shown_value(q: WireParticipant) -> Any:  # sent with the element, then in its updates
                element = q.gui[selector]
                return element["props"].get("value", element.get("value"))

            assert shown_value(p) == everyone and p.gui[selector]["props"]["options"] == [everyone, spare]
            await join(p, "Ann")
            rooms.set_phase(code, "weigh")
            await p.set_value(selector, spare)
            await asyncio.to_thread(wait_for, lambda: cd.session.scenario.principle == "worst_off")
            assert cd.session.can_undo and cd.session.scenario.obstacles == scene("three_pedestrians").obstacles
            await submit(p, 1)
            await p.wait_for(lambda q: shows(q, "· Spare the one hurt most"), WAIT_CEILING_S)  # (escaped markdown)
            cd.session.undo()  # back to total: the selector follows the working copy
            await p.wait_for(lambda q: shown_value(q) == everyone, WAIT_CEILING_S)
            await p.wait_for(lambda q: shows(q, "whose harm counts changed since that submission"), WAIT_CEILING_S)
            await p.close()

        run(body)
        (sub,) = rooms.store.submissions(code, 1)
        assert sub.principle == "worst_off" and sub.plan["principle"] == "worst_off"
        total = rooms.plan_of(code, rooms.weigh(rooms.room(code), sub.severity_table, {})).result()
        assert sub.plan["J1_worst"] < 0.95 * total["J1_worst"]


def legend(p: WireParticipant) -> str:
    """The heat-map's legend in a tab ("" before the first heat-map)."""
    return next((h for h in html_shown(p) if "<b>Heat-map:</b>" in h), "")


def test_the_facilitators_heatmap_scale_reaches_every_tab_of_the_room(tmp_path: Path) -> None:
    with room_server(tmp_path) as (designer, rooms, port):
        code, key = rooms.create(scenario1(), "", "test")
        top = "Room's heat-map top [C·m/s]"

        async def body() -> None:
            fac = await tab(port, f"/room/{code}?key={key}", NEXT_ROUND)
            p = await tab(port, f"/room/{code}", "Your name")
            await p.wait_for(lambda q: "fixed by the room (facilitator) to the severity preset" in legend(q),
                             WAIT_CEILING_S)
            selector = p.gui[labelled(p, "Heat-map scale")]["props"]
            assert selector["disabled"] and selector["value"] == "fixed by the room (facilitator)"
            await fac.set_value(labelled(fac, top), "0")
            await fac.set_value(labelled(fac, "Set the room's heat-map scale"), True)
            await fac.wait_for(lambda q: shows(q, "must be above 0"), WAIT_CEILING_S)
            assert rooms.room(code).heatmap_scale is None  # refused: nothing changed
            await fac.set_value(labelled(fac, top), "2000")
            await fac.set_value(labelled(fac, "Set the room's heat-map scale"), True)
            for q in (p, fac):  # every tab of the room, the facilitator's too
                await q.wait_for(lambda q: "fixed by the room (facilitator) at 2000 C·m/s" in legend(q)
                                 and ">≥2000<" in legend(q), WAIT_CEILING_S)
            await fac.wait_for(lambda q: shows(q, "top **2000 C·m/s**, set by you"), WAIT_CEILING_S)
            assert rooms.room(code).heatmap_scale == 2000.0
            await asyncio.to_thread(rooms.set_heatmap_scale, code, None)  # over REST: back to the preset's
            await p.wait_for(lambda q: "fixed by the room (facilitator) to the severity preset" in legend(q),
                             WAIT_CEILING_S)
            await p.close()
            await fac.close()

        run(body)
