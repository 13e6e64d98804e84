"""The optional write token of a workshop server (``CSPLAN_API_TOKEN``).

Without a token (a laptop on its own) the library is open, as before. With one, every write to the
library (save, new revision, delete, undelete, import) needs ``Authorization: Bearer <token>``:
401 without it, 403 with a wrong one. Plans and severity maps stay open to everybody.
"""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from app.settings import Settings

_bearer = HTTPBearer(auto_error=False, scheme_name="write_token",
                     description="CSPLAN_API_TOKEN, needed for library writes when the server sets one")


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


def require_write_token(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Dependency of every library write: 401 without a bearer token, 403 with a wrong one."""
    settings: Settings = request.app.state.settings
    if not token_required(settings):
        return
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            "library writes need 'Authorization: Bearer <token>' (this server sets CSPLAN_API_TOKEN)",
                            headers={"WWW-Authenticate": 'Bearer realm="csplan library"'})
    if not check_token(settings, credentials.credentials):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "wrong token for library writes")


WriteGuard = Depends(require_write_token)
"""``dependencies=[WriteGuard]`` on a route that writes to the library."""
