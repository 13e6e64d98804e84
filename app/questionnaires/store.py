"""The questionnaires in the database: each write is one transaction (a kill -9 loses no answered write).

A questionnaire row holds the planner's :class:`~planner.choices.design.Questionnaire` as JSON and a
``revision`` that grows with every state written; a new pair is written only on the revision it was
planned from (:meth:`QuestionnaireStore.put_state`), so two servers issuing at once cannot give
two different pairs the same id. Answers are rows of their own, one per questionnaire and pair:
answering a pair again replaces its answer.
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Connection, Engine, insert, select, update

from app.questionnaires.tables import answers, questionnaires
from app.store.db import write_transaction
from planner.choices.design import Questionnaire
from planner.choices.model import CHOICE_WEIGHT

ID_BYTES = 16
"""A questionnaire's id is ``secrets.token_urlsafe(ID_BYTES)``: 22 characters, 128 random bits."""


class QuestionnaireNotFound(KeyError):
    """No questionnaire with this id (404)."""

    def __init__(self, questionnaire_id: str) -> None:
        self.message = f"no questionnaire {questionnaire_id[:40]!r}: check the id POST /api/questionnaires answered"
        super().__init__(self.message)

    def __str__(self) -> str:
        return self.message


class AnswersRejected(ValueError):
    """Answers to pairs the questionnaire never issued, or an unknown choice (422); ``problems``
    are ``(field_path, rule)`` pairs like ScenarioError's."""

    def __init__(self, problems: list[tuple[str, str]]) -> None:
        self.problems = problems
        super().__init__("; ".join(f"{p}: {m}" for p, m in problems))


@dataclass(frozen=True)
class Answer:
    pair_id: str
    choice: str
    answered_at: datetime


@dataclass(frozen=True)
class StoredQuestionnaire:
    """A questionnaire as stored: its state, its answers (in the order its pairs were issued), where
    its scenario came from, and the revision of its state."""

    id: str
    questionnaire: Questionnaire
    answers: tuple[Answer, ...]
    scenario_source: str
    created_at: datetime
    updated_at: datetime
    revision: int

    def choices(self) -> dict[str, str]:
        """pair id -> the last answer given."""
        return {a.pair_id: a.choice for a in self.answers}


def _now() -> datetime:
    return datetime.now(UTC)


def _utc(stamp: datetime) -> datetime:
    return stamp if stamp.tzinfo is not None else stamp.replace(tzinfo=UTC)


def new_id() -> str:
    return secrets.token_urlsafe(ID_BYTES)


def answer_problems(questionnaire_id: str, issued: Sequence[str],
                    given: Sequence[tuple[str, str]]) -> list[tuple[str, str]]:
    """What is wrong with ``given`` (pair id, choice) answers to a questionnaire that issued ``issued``."""
    known = set(issued)
    out: list[tuple[str, str]] = []
    for i, (pair_id, choice) in enumerate(given):
        if pair_id not in known:
            span = f"it issued {issued[0]} .. {issued[-1]}" if issued else "it issued none yet"
            out.append((f"answers.{i}.pair_id", f"{pair_id[:40]!r} is not a pair questionnaire {questionnaire_id} "
                                                f"issued ({span}; GET .../next issues the next)"))
        if choice not in CHOICE_WEIGHT:
            out.append((f"answers.{i}.choice", f"{choice[:40]!r} is not one of 'a', 'b', 'either'"))
    return out


class QuestionnaireStore:
    """Questionnaires and their answers, over one engine."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def create(self, questionnaire: Questionnaire, source: str) -> str:
        """Keep a new questionnaire; its id."""
        state = json.dumps(questionnaire.to_dict(), allow_nan=False, separators=(",", ":"))
        qid, now = new_id(), _now()
        with write_transaction(self.engine) as conn:
            conn.execute(insert(questionnaires).values(id=qid, created_at=now, updated_at=now,
                                                       scenario_source=source[:200], state=state, revision=1))
        return qid

    def _row(self, conn: Connection, questionnaire_id: str, lock: bool = False) -> Any:
        q = select(questionnaires).where(questionnaires.c.id == questionnaire_id)
        row = conn.execute(q.with_for_update() if lock else q).first()
        if row is None:
            raise QuestionnaireNotFound(questionnaire_id)
        return row

    def _read(self, conn: Connection, row: Any) -> StoredQuestionnaire:
        q = Questionnaire.from_dict(json.loads(row.state))
        got = {r.pair_id: Answer(r.pair_id, r.choice, _utc(r.answered_at)) for r in conn.execute(
            select(answers).where(answers.c.questionnaire_id == row.id))}
        ordered = tuple(got[p.pair_id] for p in q.issued if p.pair_id in got)
        return StoredQuestionnaire(row.id, q, ordered, row.scenario_source, _utc(row.created_at),
                                   _utc(row.updated_at), int(row.revision))

    def get(self, questionnaire_id: str) -> StoredQuestionnaire:
        with self.engine.connect() as conn:
            return self._read(conn, self._row(conn, questionnaire_id))

    def answer(self, questionnaire_id: str, given: Sequence[tuple[str, str]]) -> StoredQuestionnaire:
        """Store ``given`` (pair id, choice) answers in one transaction, the last of a pair winning,
        and return the questionnaire with all its answers. :class:`AnswersRejected` (nothing is
        stored) when one names a pair that was never issued or a choice that is not a, b or either."""
        with write_transaction(self.engine) as conn:
            row = self._row(conn, questionnaire_id, lock=True)
            issued = [str(p[0]) for p in json.loads(row.state)["issued"]]
            problems = answer_problems(questionnaire_id, issued, given)
            if problems:
                raise AnswersRejected(problems)
            now = _now()
            last: Mapping[str, str] = dict(given)
            for pair_id, choice in last.items():
                done = conn.execute(update(answers).where(
                    answers.c.questionnaire_id == questionnaire_id, answers.c.pair_id == pair_id).values(
                    choice=choice, answered_at=now))
                if not done.rowcount:
                    conn.execute(insert(answers).values(questionnaire_id=questionnaire_id, pair_id=pair_id,
                                                        choice=choice, answered_at=now))
            if last:
                conn.execute(update(questionnaires).where(questionnaires.c.id == questionnaire_id).values(
                    updated_at=now))
            return self._read(conn, self._row(conn, questionnaire_id))

    def put_state(self, questionnaire_id: str, questionnaire: Questionnaire, base_revision: int) -> bool:
        """Write a new state (a new pair issued) if the stored one is still at ``base_revision``;
        whether it was written (False: another writer issued first; read again)."""
        state = json.dumps(questionnaire.to_dict(), allow_nan=False, separators=(",", ":"))
        with write_transaction(self.engine) as conn:
            self._row(conn, questionnaire_id, lock=True)
            done = conn.execute(update(questionnaires).where(
                questionnaires.c.id == questionnaire_id, questionnaires.c.revision == base_revision).values(
                state=state, revision=base_revision + 1, updated_at=_now()))
            return bool(done.rowcount)
