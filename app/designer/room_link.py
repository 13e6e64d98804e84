"""Which room a designer tab asks for, read from its websocket's address, and the links of a room.

The start page (``static/index.html``) opened as ``/?room=CODE`` (a participant) or
``/?room=CODE&key=KEY`` (the facilitator) connects its designer to ``ws://host:port/room/CODE``
(``?key=KEY``). The room is a path segment and the key the only query parameter: viser's client
writes its ``?websocket=`` back into its address bar unescaped, and a second ``&`` parameter of the
websocket's address would then fall off at the next reload.

The links go to the start page, which the service serves on its own port (the API's), on the host
the browser used to reach the designer.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from urllib.parse import parse_qs, quote, unquote, urlsplit

from app.designer.clients import _connection

ROOM_SEGMENT = "room"
MAX_ASKED = 64
"""Longest code or key read from an address (a code has 6 characters, a key 22)."""
_HOST = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]{1,253})(:\d{1,5})?$")


@dataclass(frozen=True)
class RoomAsk:
    """What a tab's address asks for: a room code as typed, and a facilitator key or None."""

    code: str
    key: str | None


def asked_room(path: str) -> RoomAsk | None:
    """The room ``path`` (a websocket request's path and query) asks for; None for a plain designer."""
    parts = urlsplit(path)
    segments = [s for s in parts.path.split("/") if s]
    if not segments or segments[0] != ROOM_SEGMENT:
        return None
    code = unquote(segments[1]) if len(segments) == 2 else ""
    keys = parse_qs(parts.query).get("key")
    key = keys[0] if keys else None
    return RoomAsk(code[:MAX_ASKED], None if key is None else key[:MAX_ASKED])


def request_of(client: object) -> tuple[str, str, str]:
    """The path, ``Host`` and ``Origin`` of ``client``'s websocket request ("" for what is missing)."""
    try:
        request = _connection(client).request
        headers = request.headers
        return str(request.path), str(headers.get("Host", "")), str(headers.get("Origin", ""))
    except AttributeError:
        return "", "", ""


@dataclass(frozen=True)
class RoomLinks:
    """The addresses of a room's pages: ``origin`` is the start page's (``http://host:port``)."""

    origin: str

    @classmethod
    def of(cls, host_header: str, origin_header: str, page_port: int | None, fallback_host: str) -> RoomLinks:
        """The start page's origin as a tab sees it: the host it reached the designer on (its
        ``Host`` header, if it is a host name), the scheme of its page, and the page's port."""
        host = host_header if _HOST.match(host_header) else fallback_host
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        scheme = "https" if origin_header.startswith("https:") else "http"
        return cls(f"{scheme}://{name}" + (f":{int(page_port)}" if page_port else ""))

    def join(self, code: str) -> str:
        return f"{self.origin}/?room={quote(code)}"

    def facilitator(self, code: str, key: str) -> str:
        return f"{self.join(code)}&key={quote(key, safe='')}"

    def report(self, code: str, key: str, ext: str) -> str:
        """``ext``: ``csv`` or ``html``."""
        return f"{self.origin}/api/rooms/{quote(code)}/report.{ext}?key={quote(key, safe='')}"
