"""The questionnaires' store on SQLite and on PostgreSQL: a state read back as written, answers
that accumulate with the last of a pair winning, answers to pairs never issued refused whole,
concurrent answers all kept, and a new state written only on the revision it was planned from."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from app.questionnaires.store import AnswersRejected, QuestionnaireNotFound, QuestionnaireStore
from app.store.db import make_engine, migrate
from planner.choices.design import Pair, PathOption, Questionnaire
from planner.choices.groups import Grouping
from planner.result import Trajectory


def _path(offset: float, s_ped: float, s_car: float) -> PathOption:
    t = np.linspace(0.0, 1.0, 5)
    states = np.column_stack([8.0 * t, np.full(5, offset), np.zeros(5), np.full(5, 8.0), np.zeros(5)])
    return PathOption(Trajectory(t, states, np.zeros((4, 2))), f"path at y = {offset}",
                      {"pedestrian": s_ped, "car": s_car}, 0.0)


def questionnaire(issued: int = 8) -> Questionnaire:
    """A questionnaire of ``issued`` pairs on a pool of paths that trade a pedestrian against a car."""
    pool = tuple(_path(float(i), 1.0 + i, 9.0 - i) for i in range(9))
    grouping = Grouping(("pedestrian", "car"), {"pedestrian": ("ped",), "car": ("car",)},
                        {"pedestrian": 40.0, "car": 20.0}, {})
    pairs = tuple(Pair(f"p{k + 1}", k, k + 1) for k in range(issued))
    return Questionnaire(grouping, pool, tuple((k, k + 1) for k in range(8)), pairs, issued, False, 10.0,
                         {"name": "store test"})


@pytest.fixture
def store(db_url: str) -> Iterator[QuestionnaireStore]:
    engine = make_engine(db_url)
    migrate(engine)
    yield QuestionnaireStore(engine)
    engine.dispose()


def test_a_questionnaire_reads_back_as_written(store: QuestionnaireStore) -> None:
    q = questionnaire()
    qid = store.create(q, "builtin-scenario2@1")
    assert len(qid) == 22 and qid != store.create(q, "body")
    got = store.get(qid)
    assert got.questionnaire.to_dict() == q.to_dict()
    assert (got.scenario_source, got.revision, got.answers) == ("builtin-scenario2@1", 1, ())
    with pytest.raises(QuestionnaireNotFound, match="no questionnaire 'nope'"):
        store.get("nope")


def test_answers_accumulate_and_the_last_of_a_pair_wins(store: QuestionnaireStore) -> None:
    qid = store.create(questionnaire(), "body")
    assert store.answer(qid, [("p3", "a")]).choices() == {"p3": "a"}
    got = store.answer(qid, [("p1", "b"), ("p3", "either"), ("p1", "a")])  # p1 twice in one request
    assert got.choices() == {"p1": "a", "p3": "either"}
    assert [a.pair_id for a in got.answers] == ["p1", "p3"]  # in issue order
    assert store.answer(qid, []).choices() == {"p1": "a", "p3": "either"}
    assert store.get(qid).choices() == {"p1": "a", "p3": "either"}


def test_an_answer_to_a_pair_never_issued_refuses_the_whole_request(store: QuestionnaireStore) -> None:
    qid = store.create(questionnaire(), "body")
    store.answer(qid, [("p1", "a")])
    with pytest.raises(AnswersRejected) as err:
        store.answer(qid, [("p2", "b"), ("p9", "a"), ("p1", "maybe")])
    assert [p for p, _ in err.value.problems] == ["answers.1.pair_id", "answers.2.choice"]
    assert "p9" in err.value.problems[0][1] and "p1 .. p8" in err.value.problems[0][1]
    assert store.get(qid).choices() == {"p1": "a"}
    with pytest.raises(QuestionnaireNotFound):
        store.answer("nope", [("p1", "a")])


def _at_once(calls: list[Callable[[], object]]) -> list[object]:
    out: list[object] = [None] * len(calls)
    barrier = threading.Barrier(len(calls))

    def run(i: int) -> None:
        barrier.wait()
        try:
            out[i] = calls[i]()
        except BaseException as err:  # noqa: BLE001 - the test reports it
            out[i] = err

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(calls))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return out


def test_answers_sent_at_once_are_all_kept(store: QuestionnaireStore) -> None:
    qid = store.create(questionnaire(), "body")
    results = _at_once([lambda k=k: store.answer(qid, [(f"p{k + 1}", "ab"[k % 2])]) for k in range(8)])
    assert not [r for r in results if isinstance(r, BaseException)], results
    assert store.get(qid).choices() == {f"p{k + 1}": "ab"[k % 2] for k in range(8)}


def test_a_new_state_is_written_only_on_the_revision_it_was_planned_from(store: QuestionnaireStore) -> None:
    qid = store.create(questionnaire(issued=2), "body")
    one, other = questionnaire(issued=3), questionnaire(issued=4)
    results = _at_once([lambda: store.put_state(qid, one, 1), lambda: store.put_state(qid, other, 1)])
    assert sorted(results) == [False, True]  # type: ignore[type-var]
    got = store.get(qid)
    assert got.revision == 2 and len(got.questionnaire.issued) in (3, 4)
    assert store.put_state(qid, questionnaire(issued=5), 2) and store.get(qid).revision == 3
    assert not store.put_state(qid, questionnaire(issued=6), 2)
    assert len(store.get(qid).questionnaire.issued) == 5
