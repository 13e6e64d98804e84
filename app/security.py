"""The optional write token of a workshop server (``CSPLAN_API_TOKEN``), and the limit on guessing it.

Without a token (a laptop on its own) the library is open, as before. With one, every write to the
library (save, new revision, delete, undelete, import) and starting a REST sweep needs
``Authorization: Bearer <token>``: 401 without it, 403 with a wrong one. Plans and severity maps
stay open to everybody.

Wrong guesses (a wrong token here or in the designer's "Unlock saving", a wrong sweep key) are
counted per client address by one :class:`GuessLimiter`: past a few, the client gets 429 with a
``Retry-After`` that doubles with each further wrong guess. ``docs/security.md`` has the threat model.
"""

from __future__ import annotations

import hmac
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from app.settings import Settings

_bearer = HTTPBearer(auto_error=False, scheme_name="write_token",
                     description="CSPLAN_API_TOKEN, needed for library writes when the server sets one")


FREE_GUESSES = 5
"""Wrong guesses a client may make before it is made to wait."""
FIRST_WAIT_S = 1.0
"""The wait after the first wrong guess past the free ones; each further one doubles it."""
LONGEST_WAIT_S = 300.0
FORGET_AFTER_S = 900.0
"""A client's count is forgotten this long after its last wrong guess."""
MAX_CLIENTS = 10_000
"""Clients remembered at once (the longest idle is forgotten first): a flood of addresses cannot fill memory."""


class TooManyGuesses(Exception):
    """A client that guessed wrong too often must wait ``retry_after_s`` before its next try."""

    def __init__(self, retry_after_s: float) -> None:
        self.retry_after_s = max(1, math.ceil(retry_after_s))
        super().__init__(f"too many wrong tokens or keys from this address: try again in {self.retry_after_s} s")


@dataclass
class _Record:
    failures: int = 0
    locked_until: float = 0.0
    last: float = 0.0


class GuessLimiter:
    """Counts wrong guesses per client (an address) and makes a client that keeps guessing wait.

    The first :data:`FREE_GUESSES` wrong guesses cost nothing (a facilitator mistypes); each one
    after them locks the client for :data:`FIRST_WAIT_S` doubled per further guess, up to
    :data:`LONGEST_WAIT_S`. While locked, every try is refused unchecked (:class:`TooManyGuesses`),
    the right token included, so guessing cannot go faster than the waits. A right guess clears
    the client's count. Thread-safe; ``clock`` is for tests.
    """

    def __init__(self, free: int = FREE_GUESSES, first_wait_s: float = FIRST_WAIT_S,
                 longest_wait_s: float = LONGEST_WAIT_S, forget_after_s: float = FORGET_AFTER_S,
                 max_clients: int = MAX_CLIENTS, clock: Callable[[], float] = time.monotonic) -> None:
        self.free, self.first_wait_s, self.longest_wait_s = free, first_wait_s, longest_wait_s
        self.forget_after_s, self.max_clients, self.clock = forget_after_s, max_clients, clock
        self._records: OrderedDict[str, _Record] = OrderedDict()
        self._lock = threading.Lock()

    def check(self, client: str) -> None:
        """Raise :class:`TooManyGuesses` while ``client`` must wait."""
        with self._lock:
            record = self._current(client)
            wait = record.locked_until - self.clock() if record is not None else 0.0
        if wait > 0:
            raise TooManyGuesses(wait)

    def failed(self, client: str) -> float:
        """Count a wrong guess of ``client``; the seconds it must now wait (0 while guesses are free)."""
        now = self.clock()
        with self._lock:
            record = self._current(client) or _Record()
            record.failures += 1
            record.last = now
            over = record.failures - self.free
            wait = min(self.longest_wait_s, self.first_wait_s * 2.0 ** (over - 1)) if over > 0 else 0.0
            record.locked_until = now + wait
            self._records[client] = record
            self._records.move_to_end(client)
            while len(self._records) > self.max_clients:
                self._records.popitem(last=False)
        return wait

    def succeeded(self, client: str) -> None:
        """A right guess: ``client`` starts afresh."""
        with self._lock:
            self._records.pop(client, None)

    def guess(self, client: str, right: bool) -> bool:
        """Check, then count one guess of ``client`` that was ``right`` or not; returns ``right``."""
        self.check(client)
        if right:
            self.succeeded(client)
        else:
            self.failed(client)
        return right

    def _current(self, client: str) -> _Record | None:
        record = self._records.get(client)
        if record is not None and self.clock() - record.last > self.forget_after_s:
            del self._records[client]
            return None
        return record


def client_address(request: Request) -> str:
    """Who a request comes from, for :class:`GuessLimiter` (the peer address: a workshop server has no proxy)."""
    return request.client.host if request.client is not None else "unknown"


def service_limiter(app: Any) -> GuessLimiter:
    """The service's one :class:`GuessLimiter` (``app.state.guesses``, made by ``create_app``)."""
    limiter: GuessLimiter = app.state.guesses
    return limiter


def guess_limiter(request: Request) -> GuessLimiter:
    """:func:`service_limiter` of the request's app."""
    return service_limiter(request.app)


def token_required(settings: Settings) -> bool:
    """Whether the server protects library writes with a token."""
    return settings.api_token is not None and bool(settings.api_token.get_secret_value())


def check_token(settings: Settings, token: str | None) -> bool:
    """Whether ``token`` may write to the library (always True when no token is set).

    Constant-time comparison, so the time taken says nothing about how much of it matched.
    The designer calls this to unlock saving in a tab.
    """
    if not token_required(settings):
        return True
    if token is None:
        return False
    assert settings.api_token is not None
    return hmac.compare_digest(token.encode("utf-8"), settings.api_token.get_secret_value().encode("utf-8"))


def bearer_token(credentials: HTTPAuthorizationCredentials | None) -> str | None:
    """The token of an ``Authorization: Bearer`` header, or None."""
    if credentials is None or credentials.scheme.lower() != "bearer":
        return None
    return credentials.credentials


def token_is_right(request: Request, token: str) -> bool:
    """Whether ``token`` is the server's, counted as one guess of the request's client
    (:class:`TooManyGuesses` while that client must wait)."""
    return guess_limiter(request).guess(client_address(request), check_token(request.app.state.settings, token))


def require_write_token(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Dependency of every library write: 401 without a bearer token, 403 with a wrong one,
    429 after too many wrong ones from one address."""
    settings: Settings = request.app.state.settings
    if not token_required(settings):
        return
    token = bearer_token(credentials)
    if token is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            "library writes need 'Authorization: Bearer <token>' (this server sets CSPLAN_API_TOKEN)",
                            headers={"WWW-Authenticate": 'Bearer realm="csplan library"'})
    if not token_is_right(request, token):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "wrong token for library writes")


BearerDep = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
"""The ``Authorization: Bearer`` credentials of a request, if any (documented as ``write_token``)."""

WriteGuard = Depends(require_write_token)
"""``dependencies=[WriteGuard]`` on a route that writes to the library."""
