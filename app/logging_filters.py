"""Logs never hold a key: the facilitator's report links (``?key=...``) and the designer's
facilitator page carry keys in the query, and uvicorn's access log writes every request's query.

:class:`RedactKeys` replaces the value of every query parameter whose name ends in ``key`` or
``token`` (after percent-decoding, any case) with ``[redacted]``; :func:`uvicorn_log_config` is
uvicorn's own logging set-up with that filter on each of its handlers.
"""

from __future__ import annotations

import copy
import logging
import re
from typing import Any
from urllib.parse import unquote_plus

REDACTED = "[redacted]"
SECRET_NAMES = ("key", "token")
_QUERY_PAIR = re.compile(r"([?&;])([^=&#;?\s\"']*)=([^&#;\s\"']*)")


def _redact_pair(m: re.Match[str]) -> str:
    sep, name, _ = m.groups()
    if unquote_plus(name).strip().lower().endswith(SECRET_NAMES):
        return f"{sep}{name}={REDACTED}"
    return m.group(0)


def redact(text: str) -> str:
    """``text`` with the values of key and token query parameters replaced by ``[redacted]``."""
    return _QUERY_PAIR.sub(_redact_pair, text) if "=" in text else text


def _redact_value(value: Any) -> Any:
    return redact(value) if isinstance(value, str) else value


class RedactKeys(logging.Filter):
    """Redacts keys in a record's message and its arguments (the access log passes the request
    line as an argument, and its formatter reads the arguments, so they keep their shape)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(_redact_value(a) for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: _redact_value(v) for k, v in record.args.items()}
        return True


def uvicorn_log_config() -> dict[str, Any]:
    """uvicorn's default logging configuration with :class:`RedactKeys` on every handler."""
    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact_keys"] = {"()": f"{__name__}.RedactKeys"}
    for handler in config["handlers"].values():
        handler["filters"] = [*handler.get("filters", []), "redact_keys"]
    return config
