"""Plans handed out over HTTP, by ``plan_id``, for warm re-plans (``previous_plan_id``).

A bounded in-memory map: at most ``size`` plans, least recently used dropped first, and each
expires ``ttl_s`` after its last use. Results are shared and never changed (a warm re-plan only
reads its ``previous``), so one stored result may serve any number of later requests.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable

from planner import PlanResult


class UnknownPlan(KeyError):
    """No plan with this id: never issued, expired, or dropped for newer ones."""

    def __init__(self, plan_id: str, ttl_s: float, size: int) -> None:
        self.plan_id = plan_id
        self.message = (f"no plan {plan_id[:40]!r}: plan ids expire {ttl_s:g} s after their last use and at most "
                        f"{size} are kept; plan without previous_plan_id (a cold plan) and use its plan_id")
        super().__init__(self.message)

    def __str__(self) -> str:
        return self.message


class PlanRegistry:
    """``plan_id`` -> :class:`PlanResult`, LRU with a time-to-live."""

    def __init__(self, size: int = 256, ttl_s: float = 600.0, clock: Callable[[], float] = time.monotonic) -> None:
        if size < 1 or ttl_s <= 0:
            raise ValueError("size must be >= 1 and ttl_s > 0")
        self.size = size
        self.ttl_s = ttl_s
        self._clock = clock
        self._lock = threading.Lock()
        self._plans: OrderedDict[str, tuple[float, PlanResult]] = OrderedDict()

    def add(self, result: PlanResult) -> str:
        """Keep ``result`` under a new id (32 hex digits) and return the id."""
        plan_id = uuid.uuid4().hex
        with self._lock:
            self._plans[plan_id] = (self._clock(), result)
            while len(self._plans) > self.size:
                self._plans.popitem(last=False)
        return plan_id

    def get(self, plan_id: str) -> PlanResult:
        """The plan, which counts as a use; :class:`UnknownPlan` if it is unknown or expired."""
        now = self._clock()
        with self._lock:
            item = self._plans.get(plan_id)
            if item is None or now - item[0] > self.ttl_s:
                self._plans.pop(plan_id, None)
                raise UnknownPlan(plan_id, self.ttl_s, self.size)
            self._plans[plan_id] = (now, item[1])
            self._plans.move_to_end(plan_id)
            return item[1]

    def __len__(self) -> int:
        with self._lock:
            return len(self._plans)
