"""What the Dask tests share: the worker of a LocalCluster that is running a given kind of task."""

from __future__ import annotations

import threading
import time
from typing import Any


def worker_running(client: Any, key_part: str, timeout_s: float = 300.0) -> str | None:
    """The address of a worker running a task whose key contains ``key_part``, once one does (None
    if none does within ``timeout_s``: the caller asserts, the wait is for the condition)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        busy = [w for w, keys in client.processing().items() if any(key_part in str(k) for k in keys)]
        if busy:
            return str(busy[0])
        threading.Event().wait(0.02)
    return None
