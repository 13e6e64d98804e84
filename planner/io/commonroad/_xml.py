"""The first look at an untrusted CommonRoad file: a pass of the XML parser itself (expat, which
decodes every encoding it reads: UTF-8, UTF-16 with or without a byte-order mark, Latin-1, ...)
that refuses the file at the first DTD or entity declaration, before anything is declared or expanded.

CommonRoad files have no DTD.  Refused, a DTD cannot expand entities (the "billion laughs": a
1 MB file that makes the parser hold gigabytes) nor pull in local files or URLs (XXE).  Without
a DTD, only the five predefined entities and character references exist, and the readers that
come after this pass (ElementTree here, commonroad-io's own ElementTree) see the same bytes.
"""

from __future__ import annotations

from xml.parsers import expat

from planner.errors import ScenarioError


class _Declared(Exception):
    """A DTD or entity declaration, and the line it starts on."""

    def __init__(self, what: str, line: int) -> None:
        super().__init__(what)
        self.what, self.line = what, line


def refuse_declarations(data: bytes, label: str) -> None:
    """Raise :class:`ScenarioError` naming ``label`` when ``data`` declares a DTD or an entity
    (whatever its encoding), and when it is not well-formed XML; :class:`MemoryError` when the
    parser runs out of memory."""
    parser = expat.ParserCreate()
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)  # no external DTD is ever read

    def doctype(name: str, *_ids: object) -> None:
        raise _Declared(f"<!DOCTYPE {name[:40]} ...>", parser.CurrentLineNumber)

    def entity(name: str, *_rest: object) -> None:
        raise _Declared(f"<!ENTITY {name[:40]} ...>", parser.CurrentLineNumber)

    def external(*_args: object) -> int:
        raise _Declared("an external entity", parser.CurrentLineNumber)

    parser.StartDoctypeDeclHandler = doctype
    parser.EntityDeclHandler = entity
    parser.UnparsedEntityDeclHandler = entity
    parser.ExternalEntityRefHandler = external
    try:
        parser.Parse(data, True)
    except _Declared as found:
        raise ScenarioError([("", f"a CommonRoad file may not declare a DTD or entities ({found.what} found "
                                  f"at line {found.line})")], label) from None
    except expat.ExpatError as err:
        if err.code == expat.errors.codes[expat.errors.XML_ERROR_NO_MEMORY]:
            raise MemoryError("the XML parser ran out of memory") from None
        raise ScenarioError([("", f"not XML: {err}")], label) from None
