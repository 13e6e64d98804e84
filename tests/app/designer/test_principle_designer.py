"""Issue 22 in the designer, over viser 1.1.1's own wire protocol with the real planner: the Severity
tab's principle selector, both measures in the Results tab, an obstacle's position uncertainty in
the editor and as rings in the scene, and the Compare tab's "total vs worst-off" pair.

The scene is one of tests/planner/principle_scenes.py, where the two principles choose differently."""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Awaitable, Callable, Iterator
from concurrent.futures import Future
from typing import Any

import numpy as np
import pytest

from app.designer import geometry as geo
from app.designer.panels.compare import PAIR_BUTTON, ComparePanel
from app.designer.panels.severity import PRINCIPLE_LINES, PRINCIPLE_WORDS
from app.designer.seams import FileLibrary, LocalPlanner
from app.designer.server import DesignerServer
from app.designer.view import ClientDesigner
from planner import Obstacle, PlanResult, Scenario
from planner.model.scenario import PRINCIPLES, Uncertainty
from planner.result import principle_measures
from tests.planner.principle_scenes import scene

from .conftest import WAIT_CEILING_S
from .markdown_view import html_view, shown, view
from .viser_wire import WireParticipant

SCENE = "one_or_two"


class CountingPlanner:
    """The real planner, recording the principle of every scenario it is given."""

    def __init__(self) -> None:
        self.inner = LocalPlanner(workers=1, queue_limit=32, time_budget_s=300.0)
        self.principles: list[str] = []
        self.lock = threading.Lock()

    def __call__(self, scenario: Scenario, previous: PlanResult | None = None) -> Future[PlanResult]:
        with self.lock:
            self.principles.append(scenario.principle)
        return self.inner(scenario, previous)


@pytest.fixture(scope="module")
def designer(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[DesignerServer, CountingPlanner, str]]:
    lib = tmp_path_factory.mktemp("library")
    (lib / f"{SCENE}.json").write_text(json.dumps(scene(SCENE).to_json_dict()))
    planner = CountingPlanner()
    ds = DesignerServer(planner, FileLibrary(lib), port=0, default_scenario=SCENE, follow=None,
                        panels=[ComparePanel])
    port = ds.start()
    yield ds, planner, f"ws://127.0.0.1:{port}"
    ds.stop()
    planner.inner.shutdown()


Body = Callable[[WireParticipant, ClientDesigner], Awaitable[None]]


def with_participant(designer: tuple[DesignerServer, CountingPlanner, str], body: Body) -> None:
    """``await body(p, cd)`` for a new participant ``p`` (its session ``cd``) once its first plan is drawn."""
    ds, _planner, url = designer

    async def run() -> None:
        known = set(ds.clients)
        p = WireParticipant(url)
        await p.connect()
        await p.wait_for(lambda q: "/plan/level2" in q.scene and any(
            m["props"].get("label") == PAIR_BUTTON for m in q.gui.values()), WAIT_CEILING_S)
        cd = next(c for cid, c in list(ds.clients.items()) if cid not in known)
        await asyncio.to_thread(cd.replanner.wait_current, WAIT_CEILING_S)
        try:
            await body(p, cd)
        finally:
            await p.close()

    asyncio.run(run())


def gui_uuid(p: WireParticipant, label: str, nth: int = 0) -> str:
    found = [u for u, m in p.gui.items() if m["props"].get("label") == label]
    assert len(found) > nth, (label, sorted({str(m["props"].get("label")) for m in p.gui.values()}))
    return found[nth]


def field_value(p: WireParticipant, uuid: str) -> Any:
    """What an input shows: its newest value update, else the value it was created with."""
    m = p.gui[uuid]
    return m["props"].get("value", m.get("value"))


def markdown_with(p: WireParticipant, text: str) -> str | None:
    """The first markdown element whose shown text holds ``text``."""
    return next((m for m in p.markdown() if text in shown(m)), None)


async def until(cond: Callable[[], object]) -> None:
    async def poll() -> None:
        while not cond():
            await asyncio.sleep(0.01)

    await asyncio.wait_for(poll(), WAIT_CEILING_S)


def expected_rows(r: PlanResult) -> list[list[str]]:
    """The Results tab's rows of both measures for ``r``, from the plan's own report."""
    out = []
    for name, level in (("least-severity (level 1)", "level1"), ("chosen (level 2)", "level2")):
        m = r.to_dict()[level]
        out.append([name, f"{m['J1_total']:.4g}", f"{m['J1_worst']:.4g}", m["worst_obstacle"] or "nobody"])
    return out


# ---------------------------------------------------------------------------------- Severity and Results
def test_the_principle_selector_replans_and_results_show_both_measures(designer: Any) -> None:
    async def body(p: WireParticipant, cd: ClientDesigner) -> None:
        assert set(PRINCIPLE_WORDS) == set(PRINCIPLE_LINES) == set(PRINCIPLES)  # words for each principle
        assert cd.session.scenario.principle == "total"
        first = cd.replanner.state.result
        assert first is not None and first.principle == "total"
        await p.wait_for(lambda q: markdown_with(q, "This plan minimised the total J1") is not None, WAIT_CEILING_S)
        table = view(markdown_with(p, "This plan minimised") or "").rows
        assert table[0] == ["path", "total J1 [C²m²/s] (minimised)", "worst-off term J1_i [C²m²/s]", "hurt most"]
        assert table[1:] == expected_rows(first)
        assert markdown_with(p, shown(PRINCIPLE_LINES["total"])) is not None

        gen = cd.replanner.generation
        await p.set_value(gui_uuid(p, "Whose harm counts"), PRINCIPLE_WORDS["worst_off"])
        await until(lambda: cd.session.scenario.principle == "worst_off" and cd.replanner.generation > gen)
        state = await asyncio.to_thread(cd.replanner.wait_current, WAIT_CEILING_S)
        assert cd.replanner.generation == gen + 1  # one edit, one re-plan
        r = state.result
        assert r is not None and r.principle == "worst_off" and cd.session.can_undo

        def worst_off_shown(q: WireParticipant) -> bool:
            md = markdown_with(q, "This plan minimised the worst-off term")
            return md is not None and view(md).rows[1:] == expected_rows(r)

        await p.wait_for(worst_off_shown, WAIT_CEILING_S)
        table = view(markdown_with(p, "This plan minimised") or "").rows
        assert table[0][1:3] == ["total J1 [C²m²/s]", "worst-off term J1_i [C²m²/s] (minimised)"]
        assert r.to_dict()["level2"]["worst_obstacle"] in {o.id for o in cd.session.scenario.obstacles}
        await p.wait_for(lambda q: markdown_with(q, shown(PRINCIPLE_LINES["worst_off"])) is not None, WAIT_CEILING_S)
        assert markdown_with(p, shown(PRINCIPLE_LINES["total"])) is None  # one line: the chosen principle's

    with_participant(designer, body)


# ---------------------------------------------------------------------------------- editor and rings
UNCERTAIN = {"sigma along [m]": 0.4, "sigma across [m]": 0.2, "growth along [m/s]": 0.5, "growth across [m/s]": 0.25}


def ring_points(p: WireParticipant, oid: str) -> np.ndarray | None:
    node = p.scene.get(f"/uncertainty/{oid}")
    return None if node is None else np.asarray(node["props"]["points"], dtype=np.float32).reshape(-1, 2, 3)


def rings_drawn(p: WireParticipant, o: Obstacle, duration: float) -> bool:
    """Whether ``p``'s scene shows ``o``'s rings as they are now (none for a certain obstacle)."""
    segs, _ks = geo.uncertainty_rings(o, duration)
    pts = ring_points(p, o.id)
    if len(segs) == 0:
        return pts is None
    return pts is not None and pts.shape == (len(segs), 2, 3) and np.allclose(pts[..., :2], segs, atol=1e-5)


async def type_into(p: WireParticipant, cd: ClientDesigner, label: str, value: float) -> None:
    """Type ``value`` into the editor's field ``label`` and wait until the edit is in the working
    copy and drawn (the next field is typed after the panel has shown this one's outcome, as a
    participant would)."""
    version = cd.session.version
    await p.set_value(gui_uuid(p, label), value)
    await until(lambda: cd.session.version > version)
    sc = cd.session.scenario
    await p.wait_for(lambda q: rings_drawn(q, sc.obstacle("p"), sc.horizon.duration), WAIT_CEILING_S)


def test_the_editor_sets_an_uncertainty_drawn_as_rings_and_refuses_a_negative_sigma(designer: Any) -> None:
    async def body(p: WireParticipant, cd: ClientDesigner) -> None:
        assert not any(n.startswith("/uncertainty/") for n in p.scene)  # every obstacle is certain
        await p.set_value(gui_uuid(p, "Obstacle"), "p")  # the editor's (the Compare tab's comes later)
        await until(lambda: cd.ctx.selected == "p")
        for label, value in UNCERTAIN.items():
            await type_into(p, cd, label, value)
        u = cd.session.scenario.obstacle("p").uncertainty
        assert u is not None and u.sigma == (0.4, 0.2) and u.growth == (0.5, 0.25)
        others = [o.id for o in cd.session.scenario.obstacles if o.id != "p"]
        assert others and not [n for n in p.scene if n.startswith("/uncertainty/")
                               and not n.startswith("/uncertainty/p")]  # none for a certain obstacle
        # 1 and 2 sigma at 4 times; the largest is 2 sigma at the horizon's end, in p's frame (heading 0)
        pts = ring_points(p, "p")
        assert pts is not None and len(pts) == geo.UNCERTAINTY_TIMES * (40 + 20)  # 1 sigma solid, 2 sigma dashed
        assert "/uncertainty/p/casing" in p.scene  # under a wider dark line
        x, y = cd.session.scenario.obstacle("p").position
        T = cd.session.scenario.horizon.duration
        assert np.abs(pts[..., 0] - x).max() == pytest.approx(2 * (0.4 + 0.5 * T), abs=1e-4)
        assert np.abs(pts[..., 1] - y).max() == pytest.approx(2 * (0.2 + 0.25 * T), abs=1e-4)
        assert 0.05 < pts[..., 2].min() <= pts[..., 2].max() < 0.09  # above the heat-map, under the paths

        # a negative sigma: refused with the field's name, nothing lost, no re-plan
        await asyncio.to_thread(cd.replanner.wait_current, WAIT_CEILING_S)
        gen, before = cd.replanner.generation, cd.session.scenario
        field = gui_uuid(p, "sigma along [m]")
        await p.set_value(field, -0.5)
        await p.wait_for(lambda q: markdown_with(q, "Not applied") is not None, WAIT_CEILING_S)
        msg = shown(markdown_with(p, "Not applied") or "")
        assert "obstacle 'p' sigma along [m]" in msg and "greater than or equal to 0" in msg, msg
        assert cd.session.scenario == before and cd.replanner.generation == gen
        await p.wait_for(lambda q: field_value(q, field) == 0.4, WAIT_CEILING_S)  # the field shows 0.4 again
        assert ring_points(p, "p") is not None

        # all four back to 0: certain again, and its rings go
        for label in UNCERTAIN:
            await type_into(p, cd, label, 0.0)
        await until(lambda: cd.session.scenario.obstacle("p").uncertainty is None)
        await p.wait_for(lambda q: not [n for n in q.scene if n.startswith("/uncertainty/")], WAIT_CEILING_S)

    with_participant(designer, body)


def test_rings_follow_a_moving_obstacle_in_its_own_frame() -> None:
    o = Obstacle.model_validate({"id": "bike", "kind": "bicycle", "position": [0.0, 0.0], "heading": np.pi / 2,
                                 "speed": 5.0, "uncertainty": {"sigma": [1.0, 0.5], "growth": [0.0, 0.0]}})
    segs, ks = geo.uncertainty_rings(o, 2.0, times=3, sigmas=(1.0, 2.0), corners=8)
    assert segs.shape == (3 * (8 + 4), 2, 2) and list(ks) == [*[1.0] * 8, *[2.0] * 4] * 3  # 2 sigma dashed
    segs = segs[ks == 1.0]
    for i, t in enumerate((0.0, 1.0, 2.0)):  # centred where the bike is at t; along = its heading (+y)
        ring = segs[i * 8:(i + 1) * 8, 0]
        assert ring.mean(axis=0) == pytest.approx((0.0, 5.0 * t), abs=1e-9)
        assert np.abs(ring[:, 1] - 5.0 * t).max() == pytest.approx(1.0)
        assert np.abs(ring[:, 0]).max() == pytest.approx(0.5)
    certain = o.model_copy(update={"uncertainty": None})
    assert len(geo.uncertainty_rings(certain, 2.0)[0]) == 0
    zero = o.model_copy(update={"uncertainty": Uncertainty()})  # 0 = certain
    assert zero.uncertainty is not None and len(geo.uncertainty_rings(zero, 2.0)[0]) == 0


# ---------------------------------------------------------------------------------- Compare
def test_the_total_vs_worst_off_pair_shows_both_principles(designer: Any) -> None:
    _ds, planner, _url = designer

    async def body(p: WireParticipant, cd: ClientDesigner) -> None:
        panel = next(x for x in cd.panels if isinstance(x, ComparePanel))
        shown_plan = cd.replanner.state.result
        assert shown_plan is not None and cd.session.scenario.principle == "total"
        submitted = len(planner.principles)
        await p.set_value(gui_uuid(p, PAIR_BUTTON), True)
        await until(lambda: panel.shown is not None and panel.done.is_set())
        pair = panel.shown
        assert pair is not None and pair.pair
        assert pair.ra is shown_plan  # the plan shown stands for its own principle ...
        assert planner.principles[submitted:] == ["worst_off"]  # ... and only the other one is planned
        assert (pair.ra.principle, pair.rb.principle) == ("total", "worst_off")

        def drawn(q: WireParticipant) -> bool:
            return all(n in q.scene for n in ("/compare/a", "/compare/level2", "/compare/a_end", "/compare/end"))

        await p.wait_for(drawn, WAIT_CEILING_S)
        assert p.scene["/compare/a_end"]["props"]["text"] == "total"
        assert p.scene["/compare/end"]["props"]["text"] == "worst-off"
        va, vb = p.vertices("/compare/a"), p.vertices("/compare/level2")
        assert va is not None and vb is not None and not np.allclose(va, vb, atol=0.05)  # two different paths
        l2 = pair.rb.level2.states
        assert vb[:, :2].mean(axis=0) == pytest.approx(l2[:, :2].mean(axis=0), abs=0.05)

        await p.wait_for(lambda q: markdown_with(q, "principle (whose harm counts)") is not None, WAIT_CEILING_S)
        rows = {r[0]: r[1:] for r in view(markdown_with(p, "principle (whose harm counts)") or "").rows}
        assert rows[""] == ["total", "worst-off", "worst-off − total"]
        assert rows["principle (whose harm counts)"][:2] == ["total", "worst_off"]
        ma, mb = (principle_measures(r.J1_level2, r.terms_level2) for r in (pair.ra, pair.rb))
        worst_row = rows["J1_worst of the chosen path (the worst-off obstacle's term) [C²m²/s]"]
        assert worst_row[:2] == [f"{ma['J1_worst']:.4g}", f"{mb['J1_worst']:.4g}"]
        assert rows["worst-off obstacle of the chosen path"][:2] == [ma["worst_obstacle"], mb["worst_obstacle"]]
        assert rows["J1 of the chosen path (level 2) [C²m²/s]"][:2] == [f"{pair.ra.J1_level2:.4g}",
                                                                        f"{pair.rb.J1_level2:.4g}"]
        legend = next(html_view(m["props"]["content"]).text for m in p.gui.values() if "spare the one hurt most" in
                      str(m["props"].get("content", "")))
        assert "total (everyone's harm counts) (optimal)" in legend and "worst-off (spare the one hurt most)" in legend

    with_participant(designer, body)
