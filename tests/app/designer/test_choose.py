"""Issue 21 in the designer, over viser's wire: a tab at ``/choose/NAME`` gets a Choose tab whose
pairs of planned paths (the real planner, :mod:`planner.choices`) are drawn in the scene as A and
B; answering A, B or Either brings the next pair, and after the last one the tab shows the
estimated severity values with their intervals beside the Severity tab's."""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
import pytest

from app.designer.choose_link import DEFAULT_PAIRS, MAX_ASKED_PAIRS, asked_choice
from app.designer.choose_words import HURT_SHARE, hurt, hurt_html
from app.designer.choosing import ChoicesClosed, LocalChoices, default_groups
from app.designer.panels.choose import CHOOSE_FIXED, PLANNING
from app.designer.seams import FileLibrary
from app.designer.server import DesignerServer
from planner import load_scenario
from planner.choices.groups import resolve_groups

from .conftest import SCENARIOS, WAIT_CEILING_S, FakePlanner, wait_for
from .viser_wire import WireParticipant

PAIRS = 3
"""Pairs the wire test answers (each adaptive pair plans two more paths)."""
PATH = f"/choose/scenario2/pedestrian,car?pairs={PAIRS}"


class SeeingParticipant(WireParticipant):
    """A :class:`WireParticipant` that also keeps each scene node's visibility."""

    def __init__(self, url: str) -> None:
        super().__init__(url)
        self.visible: dict[str, bool] = {}

    def _apply(self, m: dict[str, Any], now: float) -> None:
        if m.get("type") == "SetSceneNodeVisibilityMessage":
            self.visible[m["name"]] = bool(m["visible"])
        elif m.get("type") == "RemoveSceneNodeMessage":
            self.visible.pop(m["name"], None)
        super()._apply(m, now)

    def shown(self, name: str) -> bool:
        return name in self.scene and self.visible.get(name, True)


def labelled(p: WireParticipant, label: str) -> str:
    return next(u for u, e in p.gui.items() if e["props"].get("label") == label)


def has(p: WireParticipant, label: str) -> bool:
    return any(e["props"].get("label") == label for e in p.gui.values())


def enabled(p: WireParticipant, label: str) -> bool:
    return has(p, label) and not p.gui[labelled(p, label)]["props"].get("disabled", False)


def shows(p: WireParticipant, text: str) -> bool:
    return any(text in m for m in p.markdown())


def html(p: WireParticipant) -> str:
    """The Choose tab's words about the pair shown."""
    shown = [str(e["props"].get("content", "")) for e in p.gui.values() if e.get("type") == "GuiHtmlMessage"]
    return " ".join(c for c in shown if "Path A</b>" in c)


def test_the_address_names_scenario_groups_and_pairs() -> None:
    assert asked_choice("/choose/scenario2") == asked_choice("/choose/scenario2/")
    plain = asked_choice("/choose/scenario2")
    assert plain is not None and (plain.scenario, plain.groups, plain.pairs) == ("scenario2", None, DEFAULT_PAIRS)
    full = asked_choice("/choose/my%20id/pedestrian,car,pedestrian_2?pairs=5")
    assert full is not None and (full.scenario, full.groups, full.pairs) == (
        "my id", ("pedestrian", "car", "pedestrian_2"), 5)
    wrong = asked_choice(f"/choose/scenario2?pairs={MAX_ASKED_PAIRS + 1}")
    assert wrong is not None and wrong.pairs == DEFAULT_PAIRS and "pairs" in wrong.problem
    assert asked_choice("/room/ABC123") is None and asked_choice("/") is None


def test_default_groups_weigh_an_obstacle_with_its_own_value_apart() -> None:
    child = load_scenario(SCENARIOS / "scenario2_child.json")
    assert default_groups(child) == ["pedestrian", "car", "bus", "building", "pedestrian_2"]
    assert default_groups(load_scenario(SCENARIOS / "scenario2.json")) == ["pedestrian", "car", "bus", "building"]


def test_words_name_whom_a_path_hurts_without_numbers() -> None:
    scenario = load_scenario(SCENARIOS / "scenario2.json")
    grouping = resolve_groups(scenario, ["pedestrian", "car", "pedestrian_2"])
    per = {o.id: 0.0 for o in scenario.obstacles} | {"pedestrian_2": 4.0, "pedestrian_3": 1.0, "bus": 2.0,
                                                       "pedestrian_1": HURT_SHARE * 4.0 * 0.5}
    ids = hurt(per, 4.0)
    assert ids == ["bus", "pedestrian_2", "pedestrian_3"]  # pedestrian_1 is brushed, not hurt
    words = hurt_html(scenario, grouping, ids)
    assert "<b>pedestrian_3</b> (a pedestrian)" in words
    assert "<b>pedestrian_2</b> (a pedestrian, weighed on its own)" in words and "<b>bus</b> (a bus)" in words
    assert not any(c.isdigit() for c in words.replace("pedestrian_2", "").replace("pedestrian_3", ""))
    assert hurt_html(scenario, grouping, []) == "hurts no one: it keeps clear of everybody"


def test_planning_stops_once_the_tab_has_closed() -> None:
    told: list[int] = []
    source = LocalChoices(load_scenario(SCENARIOS / "scenario2.json"), PAIRS, ["pedestrian", "car"],
                          closed=lambda: len(told) >= 2)
    with pytest.raises(ChoicesClosed):
        source.first_pair(lambda done, _total: told.append(done))
    assert told == [1, 2]  # planning stops at its first report after the tab closed


async def _answer(p: SeeingParticipant, label: str, then: str) -> None:
    await p.wait_for(lambda q: enabled(q, label), WAIT_CEILING_S)
    await p.set_value(labelled(p, label), True)
    await p.wait_for(lambda q: shows(q, then), WAIT_CEILING_S)


def test_a_tab_at_choose_answers_every_pair_and_sees_its_estimate() -> None:
    designer = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None)
    port = designer.start()

    async def body() -> None:
        p = SeeingParticipant(f"ws://127.0.0.1:{port}{PATH}")
        await p.connect()
        await p.wait_for(lambda q: has(q, "Either") and has(q, "Time t [s]"), WAIT_CEILING_S)
        await asyncio.to_thread(wait_for, lambda: len(designer.clients) == 1)
        cd = next(iter(designer.clients.values()))
        assert cd.session.fixed == CHOOSE_FIXED and cd.session.scenario.name.startswith("Scenario 2")
        await p.wait_for(lambda q: shows(q, "Pair 1 of 3") and q.shown("/choose/b/path"), WAIT_CEILING_S)
        assert not any(PLANNING in m for m in p.markdown())
        first = {s: p.vertices(f"/choose/{s}/path") for s in "ab"}
        assert first["a"] is not None and first["b"] is not None and first["a"].shape != (0, 3)
        assert not np.array_equal(first["a"], first["b"])
        assert p.shown("/choose/a/label") and p.scene["/choose/a/label"]["props"]["text"] == "A"
        assert "Path A</b> hurts" in html(p) and "Path B</b> hurts" in html(p) and "%" not in html(p)
        # the designer's own path, ego and heat-map step aside while A and B are shown
        await p.wait_for(lambda q: not q.shown("/plan/level2") and not q.shown("/ego"), WAIT_CEILING_S)
        assert not p.shown("/heatmap")

        await p.set_value(labelled(p, "Show numbers"), True)
        await p.wait_for(lambda q: "Its harm under the scenario" in html(q) and "%" in html(q), WAIT_CEILING_S)
        await p.set_value(labelled(p, "Play"), "play B")
        await p.wait_for(lambda q: not q.shown("/choose/a/ego") and q.shown("/choose/b/ego"), WAIT_CEILING_S)
        await p.set_value(labelled(p, "Play"), "pause")
        await asyncio.to_thread(wait_for, lambda: not cd.playing)

        # switched off, the scene shows the designer's own path again; switched on, A and B
        await p.set_value(labelled(p, "Show A and B in the scene"), False)
        await p.wait_for(lambda q: q.shown("/plan/level2") and q.shown("/ego") and not q.shown("/choose/a/path"),
                         WAIT_CEILING_S)
        await p.set_value(labelled(p, "Show A and B in the scene"), True)
        await p.wait_for(lambda q: not q.shown("/plan/level2") and q.shown("/choose/a/path"), WAIT_CEILING_S)

        await _answer(p, "A", "Pair 2 of 3")
        second = {s: p.vertices(f"/choose/{s}/path") for s in "ab"}
        assert any(not np.array_equal(first[s], second[s]) for s in "ab")  # a new pair is drawn
        await _answer(p, "B", "Pair 3 of 3")
        await _answer(p, "Either", "What your 3 choices say")
        result = next(m for m in p.markdown() if "What your 3 choices say" in m)
        assert "Your choices weigh a car **" in result and "your table says 0.5 ×" in result
        assert "| cars |" in result and "80 % interval" in result and "of your answers are what" in result
        # every pair answered: the designer's own path (of the Severity tab's values) is back
        await p.wait_for(lambda q: q.shown("/plan/level2") and not q.shown("/choose/a/path"), WAIT_CEILING_S)
        assert not p.gui[labelled(p, "Either")]["props"].get("visible", True)
        await p.close()

    try:
        asyncio.run(body())
    finally:
        designer.stop()


@pytest.mark.parametrize("path", ["/choose/no-such-scenario", "/"])
def test_no_choose_tab_without_a_scenario_of_that_name(path: str) -> None:
    designer = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None)
    port = designer.start()

    async def body() -> None:
        p = WireParticipant(f"ws://127.0.0.1:{port}{path}")
        await p.connect()
        await p.wait_for(lambda q: has(q, "Time t [s]"), WAIT_CEILING_S)
        await asyncio.to_thread(wait_for, lambda: len(designer.clients) == 1)
        cd = next(iter(designer.clients.values()))
        assert cd.choose is None and cd.session.fixed is None and not has(p, "Either")
        if path != "/":
            await p.wait_for(lambda q: shows(q, "no scenario"), WAIT_CEILING_S)
        await p.close()

    try:
        asyncio.run(body())
    finally:
        designer.stop()


def test_a_group_the_scenario_lacks_is_named_in_the_choose_tab() -> None:
    designer = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None)
    port = designer.start()

    async def body() -> None:
        p = WireParticipant(f"ws://127.0.0.1:{port}/choose/scenario2/pedestrian,dragon")
        await p.connect()
        await p.wait_for(lambda q: shows(q, "cannot be made"), WAIT_CEILING_S)
        problem = next(m for m in p.markdown() if "cannot be made" in m)
        assert "groups" in problem and "dragon" in problem
        assert has(p, "Either") and not enabled(p, "Either")
        await p.close()

    try:
        asyncio.run(body())
    finally:
        designer.stop()
