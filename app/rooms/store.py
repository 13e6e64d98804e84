"""The rooms in the database: each write is one transaction, so a kill -9 loses no answered write.

Keys are never stored, only their SHA-256; they are compared in constant time. A room's code is
drawn from :data:`CODE_ALPHABET` (no 0/O, 1/I/L), and codes typed in lower case find the room.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import secrets
import unicodedata
from collections.abc import Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Connection, Engine, Table, func, insert, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.exc import IntegrityError

from app.rooms.heatmap_scale import check_scale_top
from app.rooms.tables import answers as answer_rows
from app.rooms.tables import participants, plans, questionnaires, rooms, submissions
from app.store.db import write_transaction

CODE_ALPHABET = "ABCDEFGHJKMNPQRSTUVWXYZ23456789"
CODE_LENGTH = 6
PHASES = ("lobby", "weigh", "choose", "reveal", "closed")
"""The phases a room can be in: people join (lobby), submit weights (weigh), answer the room's
pairs of paths (choose), see the results (reveal), and the room is read only (closed)."""
RESULTS_HIDDEN = ("lobby", "weigh", "choose")
"""Phases in which only the facilitator sees the current round's results."""
NAME_MAX = 40


class RoomNotFound(KeyError):
    """No room with this code (404)."""

    def __init__(self, code: str) -> None:
        self.message = f"no room {code!r}: check the code"
        super().__init__(self.message)

    def __str__(self) -> str:
        return self.message


class RoomConflict(Exception):
    """The request does not fit the room's state, e.g. its phase (409)."""


class NameTaken(RoomConflict):
    """Another participant of the room has this name (409)."""


def _now() -> datetime:
    return datetime.now(UTC)


def _insert_unless_there(conn: Connection, table: Table, values: dict[str, Any]) -> None:
    """Insert a row unless one with its key is there: another writer may have inserted it since
    the caller's read, and theirs is as good."""
    dialect = conn.dialect.name
    if dialect == "sqlite":
        conn.execute(sqlite.insert(table).values(**values).on_conflict_do_nothing())
    elif dialect == "postgresql":
        conn.execute(postgresql.insert(table).values(**values).on_conflict_do_nothing())
    else:
        conn.execute(insert(table).values(**values))


def _scale_top(top: float | None) -> float | None:
    return None if top is None else check_scale_top(top, "heatmap_scale")


def key_hash(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def new_key() -> str:
    """A 128-bit random key (22 URL-safe characters)."""
    return secrets.token_urlsafe(16)


def normal_code(code: str) -> str:
    """``code`` as stored (upper case, no spaces)."""
    return code.strip().upper()


def valid_code(code: str) -> bool:
    return len(code) == CODE_LENGTH and all(c in CODE_ALPHABET for c in code)


def name_key(name: str) -> str:
    """What makes two names the same: Unicode-normalised, case-folded, inner spaces collapsed."""
    return " ".join(unicodedata.normalize("NFKC", name).casefold().split())


@dataclass(frozen=True)
class Room:
    code: str
    title: str
    phase: str
    round: int
    scenario: dict[str, Any]
    scenario_source: str
    participants: int
    submitted: int
    created_at: datetime
    updated_at: datetime
    answered: int = 0
    """How many participants answered at least one of the current round's pairs."""
    pairs_ready: bool = False
    """Whether the current round's pairs are made (the facilitator opened ``choose``)."""
    heatmap_scale: float | None = None
    """The top of every tab's heat-map colour scale [C·m/s] the facilitator set; None: the severity preset's."""


@dataclass(frozen=True)
class Submission:
    participant_id: str
    name: str
    round: int
    severity_table: dict[str, float]
    severity: dict[str, float]
    comment: str
    weights_hash: str
    plan: dict[str, Any]
    submitted_at: datetime
    principle: str = "total"
    """Whose harm counts in the submission's plan: ``total`` or ``worst_off``."""


class RoomStore:
    """Rooms, participants, submissions and the plans of their weights, over one engine."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def _tx(self) -> AbstractContextManager[Connection]:
        return write_transaction(self.engine)

    # ---------------------------------------------------------------- rooms

    def create(self, scenario: dict[str, Any], title: str, source: str,
               heatmap_scale: float | None = None) -> tuple[str, str]:
        """A new room in the lobby at round 1 (``heatmap_scale``: as :meth:`set_heatmap_scale`); its
        code and the facilitator's key."""
        heatmap_scale = _scale_top(heatmap_scale)
        key = new_key()
        for _ in range(20):
            code = "".join(secrets.choice(CODE_ALPHABET) for _ in range(CODE_LENGTH))
            now = _now()
            try:
                with self._tx() as conn:
                    conn.execute(insert(rooms).values(
                        code=code, title=title, phase="lobby", round=1, scenario=json.dumps(scenario),
                        scenario_source=source[:200], facilitator_key_hash=key_hash(key),
                        heatmap_scale=heatmap_scale, created_at=now, updated_at=now))
                return code, key
            except IntegrityError:
                continue  # that code is taken: draw again
        raise RuntimeError("no free room code after 20 draws")

    def _row(self, conn: Connection, code: str, lock: bool = False) -> Any:
        q = select(rooms).where(rooms.c.code == code)
        row = conn.execute(q.with_for_update() if lock else q).first()
        if row is None:
            raise RoomNotFound(code)
        return row

    def get(self, code: str) -> Room:
        with self.engine.connect() as conn:
            r = self._row(conn, code)
            joined = conn.execute(select(func.count()).select_from(participants)
                                  .where(participants.c.room_code == code)).scalar_one()
            done = conn.execute(select(func.count()).select_from(submissions).where(
                submissions.c.room_code == code, submissions.c.round == r.round)).scalar_one()
            answered = conn.execute(select(func.count(func.distinct(answer_rows.c.participant_id))).where(
                answer_rows.c.room_code == code, answer_rows.c.round == r.round)).scalar_one()
            ready = conn.execute(select(questionnaires.c.round).where(
                questionnaires.c.room_code == code, questionnaires.c.round == r.round)).first() is not None
        return Room(r.code, r.title, r.phase, r.round, json.loads(r.scenario), r.scenario_source, int(joined),
                    int(done), r.created_at, r.updated_at, int(answered), ready, r.heatmap_scale)

    def exists(self, code: str) -> bool:
        with self.engine.connect() as conn:
            return conn.execute(select(rooms.c.code).where(rooms.c.code == code)).first() is not None

    def facilitator_is(self, code: str, key: str) -> bool:
        """Whether ``key`` is the room's facilitator key (constant time); :class:`RoomNotFound` if no room."""
        with self.engine.connect() as conn:
            stored = self._row(conn, code).facilitator_key_hash
        return hmac.compare_digest(key_hash(key), str(stored))

    def set_phase(self, code: str, phase: str) -> Room:
        with self._tx() as conn:
            r = self._row(conn, code, lock=True)
            if r.phase == "closed" and phase != "closed":
                raise RoomConflict(f"room {code} is closed: it takes no more changes")
            conn.execute(update(rooms).where(rooms.c.code == code).values(phase=phase, updated_at=_now()))
        return self.get(code)

    def set_heatmap_scale(self, code: str, top: float | None) -> Room:
        """Set the top of every tab's heat-map colour scale [C·m/s] (None: the severity preset's), in
        any phase but ``closed``: it changes how the room's scene looks, never what was weighed.
        ValueError names a top that is not a positive, finite number."""
        top = _scale_top(top)
        with self._tx() as conn:
            if self._row(conn, code, lock=True).phase == "closed":
                raise RoomConflict(f"room {code} is closed: it takes no more changes")
            conn.execute(update(rooms).where(rooms.c.code == code).values(heatmap_scale=top, updated_at=_now()))
        return self.get(code)

    def next_round(self, code: str) -> Room:
        with self._tx() as conn:
            r = self._row(conn, code, lock=True)
            if r.phase == "closed":
                raise RoomConflict(f"room {code} is closed: it takes no more rounds")
            conn.execute(update(rooms).where(rooms.c.code == code).values(
                phase="weigh", round=r.round + 1, updated_at=_now()))
        return self.get(code)

    # ---------------------------------------------------------------- participants

    def join(self, code: str, name: str) -> tuple[str, str]:
        """A new participant; their id and key. :class:`NameTaken` if the name is in use."""
        pid, key = secrets.token_hex(8), new_key()
        try:
            with self._tx() as conn:
                r = self._row(conn, code, lock=True)
                if r.phase == "closed":
                    raise RoomConflict(f"room {code} is closed: nobody can join it any more")
                conn.execute(insert(participants).values(
                    id=pid, room_code=code, name=name, name_key=name_key(name), key_hash=key_hash(key),
                    joined_at=_now()))
        except IntegrityError:
            raise NameTaken(f"someone in room {code} is called {name!r} already: choose another name") from None
        return pid, key

    def participant_is(self, code: str, participant_id: str, key: str) -> bool | None:
        """Whether ``key`` is the participant's key (constant time); None: no such participant here."""
        with self.engine.connect() as conn:
            stored = conn.execute(select(participants.c.key_hash).where(
                participants.c.id == participant_id, participants.c.room_code == code)).scalar_one_or_none()
        if stored is None:
            return None
        return hmac.compare_digest(key_hash(key), str(stored))

    def participant_names(self, code: str) -> list[tuple[str, str]]:
        """(id, name) of the room's participants in the order they joined."""
        with self.engine.connect() as conn:
            rows = conn.execute(select(participants.c.id, participants.c.name).where(
                participants.c.room_code == code).order_by(participants.c.joined_at, participants.c.id))
            return [(str(i), str(n)) for i, n in rows]

    # ---------------------------------------------------------------- plans and submissions

    def plan(self, code: str, weights_hash: str) -> dict[str, Any] | None:
        with self.engine.connect() as conn:
            body = conn.execute(select(plans.c.plan).where(
                plans.c.room_code == code, plans.c.weights_hash == weights_hash)).scalar_one_or_none()
        return None if body is None else dict(json.loads(body))

    def _put_plan(self, conn: Connection, code: str, weights_hash: str, plan: dict[str, Any]) -> None:
        values = {"room_code": code, "weights_hash": weights_hash, "plan": json.dumps(plan, allow_nan=False),
                  "created_at": _now()}
        stored = conn.execute(select(plans.c.plan).where(
            plans.c.room_code == code, plans.c.weights_hash == weights_hash)).scalar_one_or_none()
        if stored is None:
            _insert_unless_there(conn, plans, values)
        elif json.loads(stored).get("status") == "failed" and plan.get("status") != "failed":
            conn.execute(update(plans).where(plans.c.room_code == code, plans.c.weights_hash == weights_hash)
                         .values(plan=values["plan"], created_at=values["created_at"]))

    def put_plan(self, code: str, weights_hash: str, plan: dict[str, Any]) -> None:
        """Keep the plan of a weight table as soon as it is solved (a submission's or the group's).
        A stored plan stays, unless it failed and this one did not."""
        with self._tx() as conn:
            self._put_plan(conn, code, weights_hash, plan)

    def submit(self, code: str, participant_id: str, table: dict[str, float], severity: dict[str, float],
               comment: str, weights_hash: str, plan: dict[str, Any], principle: str = "total") -> int:
        """Store (or replace) the participant's submission of the current round (its weights and
        principle) with its plan, in one transaction; the round. :class:`RoomConflict` outside ``weigh``."""
        with self._tx() as conn:
            r = self._row(conn, code, lock=True)
            if r.phase != "weigh":
                raise RoomConflict(f"room {code} is in phase {r.phase!r}: submissions are taken only while "
                                   "it is in 'weigh'")
            self._put_plan(conn, code, weights_hash, plan)
            values = {"room_code": code, "severity_table": json.dumps(table), "severity": json.dumps(severity),
                      "comment": comment, "principle": principle, "weights_hash": weights_hash,
                      "submitted_at": _now()}
            done = conn.execute(update(submissions).where(
                submissions.c.participant_id == participant_id, submissions.c.round == r.round).values(**values))
            if not done.rowcount:
                conn.execute(insert(submissions).values(participant_id=participant_id, round=r.round, **values))
            return int(r.round)

    def submissions(self, code: str, round_: int | None = None) -> list[Submission]:
        """The submissions of one round (default: every round), in the order people joined."""
        q = (select(submissions, participants.c.name, plans.c.plan)
             .join(participants, participants.c.id == submissions.c.participant_id)
             .join(plans, (plans.c.room_code == submissions.c.room_code)
                   & (plans.c.weights_hash == submissions.c.weights_hash))
             .where(submissions.c.room_code == code)
             .order_by(submissions.c.round, participants.c.joined_at, participants.c.id))
        if round_ is not None:
            q = q.where(submissions.c.round == round_)
        with self.engine.connect() as conn:
            rows = conn.execute(q).all()
        return [Submission(r.participant_id, r.name, int(r.round), json.loads(r.severity_table),
                           json.loads(r.severity), r.comment, r.weights_hash, json.loads(r.plan), r.submitted_at,
                           str(r.principle))
                for r in rows]

    # ---------------------------------------------------------------- pairs and answers

    def questionnaire(self, code: str, round_: int) -> dict[str, Any] | None:
        """The round's questionnaire (``Questionnaire.to_dict()``), or None before it is made."""
        with self.engine.connect() as conn:
            body = conn.execute(select(questionnaires.c.questionnaire).where(
                questionnaires.c.room_code == code, questionnaires.c.round == round_)).scalar_one_or_none()
        return None if body is None else dict(json.loads(body))

    def latest_questionnaire(self, code: str, before: int) -> dict[str, Any] | None:
        """The questionnaire of the newest round before ``before`` that has one."""
        with self.engine.connect() as conn:
            body = conn.execute(select(questionnaires.c.questionnaire).where(
                questionnaires.c.room_code == code, questionnaires.c.round < before)
                .order_by(questionnaires.c.round.desc()).limit(1)).scalar_one_or_none()
        return None if body is None else dict(json.loads(body))

    def put_questionnaire(self, code: str, round_: int, questionnaire: dict[str, Any]) -> None:
        """Keep the round's questionnaire; one stored already stays (everyone answers the same pairs)."""
        with self._tx() as conn:
            _insert_unless_there(conn, questionnaires, {
                "room_code": code, "round": round_, "questionnaire": json.dumps(questionnaire, allow_nan=False),
                "created_at": _now()})

    def answer(self, code: str, participant_id: str, choices: Sequence[tuple[str, str]]) -> int:
        """Store the participant's answers ``(pair_id, choice)`` of the current round in one
        transaction, each replacing an earlier answer to its pair; the round. :class:`RoomConflict`
        outside ``choose``."""
        with self._tx() as conn:
            r = self._row(conn, code, lock=True)
            if r.phase != "choose":
                raise RoomConflict(f"room {code} is in phase {r.phase!r}: answers are taken only while it is "
                                   "in 'choose'")
            now = _now()
            for pair_id, choice in dict(choices).items():  # the same pair twice in one request: the last
                key = ((answer_rows.c.room_code == code) & (answer_rows.c.round == r.round)
                       & (answer_rows.c.participant_id == participant_id) & (answer_rows.c.pair_id == pair_id))
                done = conn.execute(update(answer_rows).where(key).values(choice=choice, answered_at=now))
                if not done.rowcount:
                    conn.execute(insert(answer_rows).values(room_code=code, round=r.round,
                                                            participant_id=participant_id, pair_id=pair_id,
                                                            choice=choice, answered_at=now))
            return int(r.round)

    def answers(self, code: str, round_: int) -> dict[str, dict[str, str]]:
        """Participant id -> {pair_id: choice} of one round."""
        out: dict[str, dict[str, str]] = {}
        with self.engine.connect() as conn:
            rows = conn.execute(select(answer_rows.c.participant_id, answer_rows.c.pair_id, answer_rows.c.choice).where(
                answer_rows.c.room_code == code, answer_rows.c.round == round_))
            for pid, pair_id, choice in rows:
                out.setdefault(str(pid), {})[str(pair_id)] = str(choice)
        return out
