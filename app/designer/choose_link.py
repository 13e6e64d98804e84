"""Which questionnaire a designer tab asks for, read from its websocket's address.

The start page (``static/index.html``) opened as ``/?choose=NAME`` connects its designer to
``ws://host:port/choose/NAME``; ``&groups=pedestrian,car,pedestrian_2`` adds the groups as a
second path segment (``/choose/NAME/pedestrian,car,pedestrian_2``) and ``&pairs=N`` becomes the
websocket's one query parameter (``?pairs=N``).  As for a room (:mod:`app.designer.room_link`), the
name and the groups are path segments and only one query parameter is used: viser's client writes
its ``?websocket=`` back into its address bar unescaped, where a second ``&`` parameter would fall
off at the next reload.

``NAME`` is a scenario of the library (a built-in such as ``scenario2``, or a saved one's id), as
the Library tab loads it.
"""

from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import parse_qs, unquote, urlsplit

CHOOSE_SEGMENT = "choose"
DEFAULT_PAIRS = 12
"""Pairs a questionnaire asks when the address names no count."""
MAX_ASKED_PAIRS = 30
"""The most pairs an address may ask for (each adaptive pair plans two more paths)."""
MAX_NAME = 128
"""Longest scenario name or group list read from an address."""


@dataclass(frozen=True)
class ChooseAsk:
    """What a tab's address asks for: a scenario of the library, the groups (None: the default
    groups of that scenario) and how many pairs; ``problem`` says what of the address was ignored."""

    scenario: str
    groups: tuple[str, ...] | None
    pairs: int
    problem: str = ""


def _pairs(query: str) -> tuple[int, str]:
    asked = parse_qs(query).get("pairs")
    if not asked:
        return DEFAULT_PAIRS, ""
    text = asked[0][:8]
    if not text.isdigit() or not 1 <= int(text) <= MAX_ASKED_PAIRS:
        return DEFAULT_PAIRS, (f"pairs={text!r} is not a whole number from 1 to {MAX_ASKED_PAIRS}: "
                               f"asking {DEFAULT_PAIRS} pairs")
    return int(text), ""


def asked_choice(path: str) -> ChooseAsk | None:
    """The questionnaire ``path`` (a websocket request's path and query) asks for; None when it asks
    for none (a plain designer, or a room)."""
    parts = urlsplit(path)
    segments = [s for s in parts.path.split("/") if s]
    if not segments or segments[0] != CHOOSE_SEGMENT:
        return None
    name = unquote(segments[1])[:MAX_NAME] if len(segments) >= 2 else ""
    groups: tuple[str, ...] | None = None
    if len(segments) >= 3:
        listed = tuple(g.strip() for g in unquote(segments[2])[:MAX_NAME].split(",") if g.strip())
        groups = listed or None
    pairs, problem = _pairs(parts.query)
    return ChooseAsk(name, groups, pairs, problem)
