"""Questionnaires over REST, against a real ``csplan serve`` (httpx over loopback): the pairs of a
fixed questionnaire and the severity integrals of their paths, answers that accumulate (the last
of a pair wins) and the estimate over all of them, the adaptive ``next``, the error rules
(404/409/422) and that everything is still there after a restart.

Making a questionnaire plans about 20 paths (seconds): the module makes one fixed and one adaptive
questionnaire on scenario 2 with the child apart, with few pairs, and the tests share them.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import sqlite3
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

from planner import load_scenario
from planner.choices.design import Questionnaire, estimate
from planner.choices.groups import fixed_j1, resolve_groups, severity_by_group, unit_severity_integrals
from planner.result import Trajectory
from tests.app.api.conftest import SCENARIOS, Client, make_settings
from tests.app.api.test_questionnaire_store import questionnaire
from tests.app.api.test_server import serve

SCENARIO = SCENARIOS / "scenario2_child.json"
GROUPS = ["pedestrian", "car", "pedestrian_2"]
_ADDRESSES = itertools.count(2)
PATH_FIELDS = {"trajectory", "manoeuvre", "severity_by_group", "fixed_j1"}


@dataclass
class Server:
    """The module's server; :meth:`restart` stops it and starts another on the same database."""

    folder: Path
    db: Path
    base: str = ""
    _stack: contextlib.ExitStack = field(default_factory=contextlib.ExitStack)

    def start(self) -> None:
        self.base = self._stack.enter_context(serve(self.folder, self.db))[0]

    def stop(self) -> None:
        self._stack.close()
        self._stack = contextlib.ExitStack()

    def restart(self) -> None:
        self.stop()
        self.start()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    folder = tmp_path_factory.mktemp("questionnaires")
    s = Server(folder, folder / "questionnaires.sqlite3")
    s.start()
    yield s
    s.stop()


def client_for(base: str) -> httpx.Client:
    """A client on a loopback address no other test uses (the guess limit counts per address)."""
    n = next(_ADDRESSES)
    return httpx.Client(base_url=base, timeout=120,
                        transport=httpx.HTTPTransport(local_address=f"127.0.{n // 250}.{n % 250 + 2}"))


@pytest.fixture
def c(server: Server) -> Iterator[httpx.Client]:
    with client_for(server.base) as client:
        yield client


def create(c: httpx.Client, **body: Any) -> dict[str, Any]:
    r = c.post("/api/questionnaires", json=body)
    assert r.status_code == 201, r.text
    assert r.headers["cache-control"] == "no-store"
    return dict(r.json())


@pytest.fixture(scope="module")
def fixed(server: Server) -> dict[str, Any]:
    with client_for(server.base) as c:
        return create(c, scenario=json.loads(SCENARIO.read_text()), pairs=3, groups=GROUPS)


@pytest.fixture(scope="module")
def adaptive(server: Server) -> dict[str, Any]:
    with client_for(server.base) as c:
        return create(c, scenario_id="builtin-scenario2_child", pairs=2, groups=GROUPS, adaptive=True)


def answer(c: httpx.Client, qid: str, *answers: tuple[str, str]) -> httpx.Response:
    return c.post(f"/api/questionnaires/{qid}/answers",
                  json={"answers": [{"pair_id": p, "choice": ch} for p, ch in answers]})


def stored_state(server: Server, qid: str) -> Questionnaire:
    """The questionnaire as the database holds it (read past the service)."""
    with contextlib.closing(sqlite3.connect(server.db)) as db:
        (state,) = db.execute("SELECT state FROM questionnaires WHERE id = ?", (qid,)).fetchone()
    return Questionnaire.from_dict(json.loads(state))


def flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested dict as ``{"a.b": value}``, strings as their length plus a hash (pytest.approx
    compares flat mappings of numbers only)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v if not isinstance(v, str) else float(int.from_bytes(v.encode()[:6], "big"))
    return out


def detail_paths(r: httpx.Response) -> list[str]:
    assert r.status_code == 422, r.text
    return [item["path"] for item in r.json()["detail"]]


# ------------------------------------------------------------------ making one


def test_a_fixed_questionnaire_gives_pairs_with_the_severity_integrals_of_their_paths(fixed: dict[str, Any]) -> None:
    assert (fixed["reference"], fixed["groups"], fixed["adaptive"]) == ("pedestrian", GROUPS, False)
    assert len(fixed["id"]) == 22
    assert 1 <= fixed["size"] == len(fixed["pairs"]) <= 3
    assert [p["pair_id"] for p in fixed["pairs"]] == [f"p{i + 1}" for i in range(fixed["size"])]
    scenario = load_scenario(SCENARIO)
    grouping = resolve_groups(scenario, GROUPS)
    for pair in fixed["pairs"]:
        assert set(pair["a"]) == set(pair["b"]) == PATH_FIELDS
        assert pair["a"]["trajectory"] != pair["b"]["trajectory"]
        for side in ("a", "b"):
            path = Trajectory.from_dict(pair[side]["trajectory"])
            per_obstacle = unit_severity_integrals(scenario, path)
            want = severity_by_group(grouping, per_obstacle)
            assert pair[side]["severity_by_group"] == pytest.approx(want, rel=1e-9, abs=1e-12)
            assert pair[side]["fixed_j1"] == pytest.approx(fixed_j1(grouping, per_obstacle), rel=1e-9, abs=1e-12)
        # a trade, not dominated: each path is worse for some group, or for the obstacles outside the groups
        # (the bus and buildings here, at their scenario C)
        sa = [*(pair["a"]["severity_by_group"][g] for g in GROUPS), pair["a"]["fixed_j1"]]
        sb = [*(pair["b"]["severity_by_group"][g] for g in GROUPS), pair["b"]["fixed_j1"]]
        assert any(x > y for x, y in zip(sa, sb, strict=True)) and any(x < y for x, y in zip(sa, sb, strict=True))


def test_what_making_a_questionnaire_refuses(c: httpx.Client) -> None:
    body = json.loads(SCENARIO.read_text())
    url = "/api/questionnaires"
    assert detail_paths(c.post(url, json={"scenario": body, "groups": ["pedestrian", "car", "dragon"]})) == [
        "groups.2"]
    assert detail_paths(c.post(url, json={"scenario": body, "groups": ["car", "car"]})) == ["groups.1"]
    assert detail_paths(c.post(url, json={"scenario_id": "builtin-scenario2_child", "groups": ["pedestrian"]})) == [
        "groups"]
    for pairs in (0, 61, "3", 2.5, True):
        assert detail_paths(c.post(url, json={"scenario": body, "pairs": pairs})) == ["pairs"], pairs
    assert detail_paths(c.post(url, json={"scenario": body, "adaptive": "yes"})) == ["adaptive"]
    both = c.post(url, json={"scenario": body, "scenario_id": "builtin-scenario2_child"})
    assert both.status_code == 422 and "either scenario or scenario_id" in both.text
    assert c.post(url, json={"pairs": 3}).status_code == 422
    assert c.post(url, json={"scenario_id": "no-such-scenario"}).status_code == 404


# ------------------------------------------------------------------ answers


def test_answers_accumulate_and_the_same_pair_twice_keeps_the_last(c: httpx.Client, server: Server,
                                                                    fixed: dict[str, Any]) -> None:
    qid = fixed["id"]
    first = c.get(f"/api/questionnaires/{qid}/next")
    assert first.status_code == 200, first.text
    assert (first.json()["pair_id"], first.json()["answered"], first.json()["remaining"]) == ("p1", 0, fixed["size"])
    assert first.json()["a"] == fixed["pairs"][0]["a"] and first.json()["b"] == fixed["pairs"][0]["b"]
    one = answer(c, qid, ("p1", "a"))
    assert one.status_code == 200, one.text
    assert (one.json()["n"], one.json()["reference"], set(one.json()["estimate"])) == (1, "pedestrian", set(GROUPS))
    last = fixed["pairs"][-1]["pair_id"]
    both = answer(c, qid, (last, "either"), ("p1", "b"), (last, "b"))  # p1 again, and the last pair twice
    assert both.status_code == 200, both.text
    got = c.get(f"/api/questionnaires/{qid}").json()
    assert {a["pair_id"]: a["choice"] for a in got["answers"]} == {"p1": "b", last: "b"}
    want = estimate(stored_state(server, qid), {"p1": "b", last: "b"})[0].to_dict()
    assert flat(both.json()) == pytest.approx(flat(want), rel=1e-9)  # the estimate over every stored answer
    assert flat(got["estimate"]) == pytest.approx(flat(want), rel=1e-9) and both.json()["n"] == got["answered"] == 2
    assert got["estimate"]["estimate"]["pedestrian"]["ratio"] == 1.0
    every = [(p["pair_id"], "a") for p in fixed["pairs"]]
    assert answer(c, qid, *every).json()["n"] == fixed["size"]
    done = c.get(f"/api/questionnaires/{qid}/next")
    assert done.status_code == 409, done.text
    assert f"all {fixed['size']} pairs" in done.json()["detail"] and f"/{qid}/answers" in done.json()["detail"]
    assert answer(c, qid).json()["n"] == fixed["size"]  # no answers: the estimate as it stands


def test_an_answer_to_a_pair_never_issued_is_refused_naming_it(c: httpx.Client, fixed: dict[str, Any]) -> None:
    qid = fixed["id"]
    before = c.get(f"/api/questionnaires/{qid}").json()["answers"]
    r = answer(c, qid, ("p1", "a"), ("p99", "b"))
    assert detail_paths(r) == ["answers.1.pair_id"] and "p99" in r.json()["detail"][0]["msg"]
    assert c.get(f"/api/questionnaires/{qid}").json()["answers"] == before  # nothing of it was stored
    assert detail_paths(answer(c, qid, ("p1", "maybe"))) == ["answers.0.choice"]
    assert detail_paths(c.post(f"/api/questionnaires/{qid}/answers", json={"answers": [{"choice": "a"}]})) == [
        "answers.0.pair_id"]
    assert detail_paths(c.post(f"/api/questionnaires/{qid}/answers", json={})) == ["answers"]


def test_an_unknown_questionnaire_is_a_404(c: httpx.Client) -> None:
    for r in (c.get("/api/questionnaires/no-such-id"), c.get("/api/questionnaires/no-such-id/next"),
              answer(c, "no-such-id", ("p1", "a"))):
        assert r.status_code == 404 and "no questionnaire 'no-such-id'" in r.json()["detail"], r.text


# ------------------------------------------------------------------ adaptive


def _next(c: httpx.Client, qid: str) -> dict[str, Any]:
    r = c.get(f"/api/questionnaires/{qid}/next")
    assert r.status_code == 200, r.text
    return dict(r.json())


def test_adaptive_next_gives_the_unanswered_pair_until_it_is_answered_then_a_new_one(
        c: httpx.Client, server: Server, adaptive: dict[str, Any]) -> None:
    qid = adaptive["id"]
    assert (adaptive["adaptive"], adaptive["size"], [p["pair_id"] for p in adaptive["pairs"]]) == (True, 2, ["p1"])
    first = _next(c, qid)
    assert first == {**adaptive["pairs"][0], "answered": 0, "remaining": 2}
    assert _next(c, qid) == first  # still unanswered: the same pair, nothing new planned
    answer(c, qid, ("p1", "a"))
    second = _next(c, qid)
    assert (second["pair_id"], second["answered"], second["remaining"]) == ("p2", 1, 1)
    as_set = [{json.dumps(p["a"], sort_keys=True), json.dumps(p["b"], sort_keys=True)} for p in (first, second)]
    assert as_set[0] != as_set[1]  # another pair of paths
    assert _next(c, qid) == second
    answer(c, qid, ("p2", "b"))
    # past the size a participant may go on; two calls at once get the same new pair
    got: list[dict[str, Any]] = []
    threads = [threading.Thread(target=lambda: got.append(_next(client_for(server.base), qid))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 2 and got[0] == got[1]
    assert (got[0]["pair_id"], got[0]["answered"], got[0]["remaining"]) == ("p3", 2, 0)
    state = c.get(f"/api/questionnaires/{qid}").json()
    assert [p["pair_id"] for p in state["pairs"]] == ["p1", "p2", "p3"]
    assert [p.pair_id for p in stored_state(server, qid).issued] == ["p1", "p2", "p3"]
    assert state["pairs"][2] == {k: got[0][k] for k in ("pair_id", "a", "b")}
    assert (state["answered"], state["remaining"], state["estimate"]["n"]) == (2, 0, 2)


# ------------------------------------------------------------------ stored


def test_questionnaires_and_their_answers_survive_a_restart(server: Server, fixed: dict[str, Any],
                                                            adaptive: dict[str, Any]) -> None:
    with client_for(server.base) as c:
        before = {q["id"]: c.get(f"/api/questionnaires/{q['id']}").json() for q in (fixed, adaptive)}
    server.restart()
    with client_for(server.base) as c:
        for qid, state in before.items():
            assert c.get(f"/api/questionnaires/{qid}").json() == state
        state = before[adaptive["id"]]
        waiting = [p["pair_id"] for p in state["pairs"] if p["pair_id"] not in {a["pair_id"] for a in state["answers"]}]
        assert _next(c, adaptive["id"])["pair_id"] == (waiting[0] if waiting else f"p{len(state['pairs']) + 1}")


# ------------------------------------------------------------------ the solve pool


@pytest.mark.anyio
async def test_making_a_questionnaire_waits_its_turn_in_the_solve_pool_and_is_a_503_past_its_queue(
        tmp_path: Path) -> None:
    """One worker and no queue: while a task holds the worker, a creation (and an adaptive next
    that must plan) is refused with Retry-After instead of queueing without bound."""
    service = Client(make_settings(tmp_path, workers=1, queue_limit=0))
    async with service as client:
        app = service.app
        release = threading.Event()
        held = app.state.pool.submit_call(lambda _options: release.wait(60))
        try:
            r = await client.post("/api/questionnaires", json={"scenario_id": "builtin-scenario2_child",
                                                              "groups": GROUPS, "pairs": 1})
            assert r.status_code == 503, r.text
            assert "queue is full" in r.json()["detail"] and int(r.headers["retry-after"]) >= 1
        finally:
            release.set()
            held.result(60)
        assert app.state.pool.stats().running == 0


@pytest.mark.anyio
async def test_making_one_needs_the_token_where_the_server_sets_one_and_answering_needs_only_the_id(
        tmp_path: Path) -> None:
    service = Client(make_settings(tmp_path, api_token="workshop-token-7"))
    async with service as client:
        body = {"scenario_id": "builtin-scenario2_child", "groups": ["pedestrian", "dragon"]}
        r = await client.post("/api/questionnaires", json=body)
        assert r.status_code == 401 and "Bearer" in r.headers["www-authenticate"]
        wrong = await client.post("/api/questionnaires", json=body, headers={"Authorization": "Bearer guess"})
        assert wrong.status_code == 403
        right = await client.post("/api/questionnaires", json=body,
                                  headers={"Authorization": "Bearer workshop-token-7"})
        assert right.status_code == 422 and right.json()["detail"][0]["path"] == "groups.1"  # past the guard
        qid = service.app.state.questionnaires.store.create(questionnaire(), "body")
        nxt = await client.get(f"/api/questionnaires/{qid}/next")
        assert nxt.status_code == 200 and nxt.json()["pair_id"] == "p1"
        answered = await client.post(f"/api/questionnaires/{qid}/answers",
                                     json={"answers": [{"pair_id": "p1", "choice": "a"}]})
        assert answered.status_code == 200 and answered.json()["n"] == 1
        schema = (await client.get("/api/openapi.json")).json()
        assert "401" in schema["paths"]["/api/questionnaires"]["post"]["responses"]
        assert "401" not in schema["paths"]["/api/questionnaires/{questionnaire_id}/answers"]["post"]["responses"]
