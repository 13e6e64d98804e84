"""An import worker process (``python -m app.imports.worker FD MEMORY_MB``): reads untrusted CommonRoad
files with :func:`import_here` for :class:`app.imports.ImportWorkers`, one at a time, on the socket ``FD``.

After its start-up (commonroad-io imported, one file read), the worker caps its address space at
its footprint then plus ``MEMORY_MB`` (``RLIMIT_AS``; a file that needs more gets
:class:`MemoryError`, answered as such, and the worker ends) and lowers its priority, so that an
import does not take memory or cores from the plans.  Only JSON crosses the socket, both ways:
``{"name", "options"}`` and the file's bytes in; one answer out, ``{"scenario": ...}``,
``{"problems": [[path, msg], ...]}``, ``{"memory": true}`` or ``{"error": "..."}``.

Nothing of the web service is imported here: only the planner's reader.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
from multiprocessing.connection import Connection
from typing import Any

from planner import Scenario, ScenarioError
from planner.model.scenario import validation_problems

log = logging.getLogger(__name__)
NICE = 10
"""How much lower than the service's the worker's CPU priority is."""
WARM_UP = b"""<?xml version="1.0"?><commonRoad commonRoadVersion="2020a" benchmarkID="ZAM_Warm-1_1_T-1"
 timeStepSize="0.1"><planningProblem id="1"><initialState><position><point><x>0</x><y>0</y></point></position>
 <velocity><exact>1</exact></velocity><orientation><exact>0</exact></orientation><yawRate><exact>0</exact></yawRate>
 <slipAngle><exact>0</exact></slipAngle><time><exact>0</exact></time></initialState><goalState><time>
 <intervalStart>10</intervalStart><intervalEnd>20</intervalEnd></time></goalState></planningProblem></commonRoad>"""
"""A minimal CommonRoad file read once at start-up, so the memory cap counts from a warm reader."""


def import_here(data: bytes, name: str, **options: Any) -> Scenario:
    """:func:`planner.io.commonroad.import_commonroad` in this process, for an untrusted file: every way
    it can be unreadable is a :class:`ScenarioError` naming the file in each item (not a traceback)."""
    from pydantic import ValidationError

    from planner.io.commonroad import import_commonroad

    try:
        return import_commonroad(data, name=name, **options)
    except ScenarioError as err:
        raise ScenarioError([(p, f"{name}: {m}") for p, m in err.problems], name) from None
    except ValidationError as err:
        raise ScenarioError([(p, f"{name}: {m}") for p, m in validation_problems(err)], name) from None
    except (ArithmeticError, ValueError, TypeError, KeyError, IndexError, AttributeError) as err:
        # the mapping did not foresee this content: the file's fault, logged as a bug
        log.exception("CommonRoad import of %s raised", name)
        raise ScenarioError([("commonRoad", f"{name}: cannot be imported ({type(err).__name__}: {err})"[:500])],
                            name) from None


def answer(data: bytes, name: str, options: dict[str, Any]) -> dict[str, Any]:
    """The worker's answer to one file (see the module docstring)."""
    try:
        return {"scenario": import_here(data, name, **options).to_json_dict()}
    except ScenarioError as err:
        return {"problems": [list(p) for p in err.problems]}
    except MemoryError:
        return {"memory": True}
    except Exception as err:  # noqa: BLE001 - said to the service, which logs it
        return {"error": f"{type(err).__name__}: {err}"[:500]}


def _vm_size() -> int:
    """This process's address space now [bytes] (0 where /proc is not there)."""
    with contextlib.suppress(OSError, ValueError), open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def cap_memory(memory_mb: int) -> None:
    """Cap the address space at what it is now plus ``memory_mb``; no core files; a lower priority."""
    import resource

    base = _vm_size()
    if base:
        limit = base + memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    with contextlib.suppress(OSError):
        os.nice(NICE)


def serve(conn: Connection, memory_mb: int) -> None:
    """Warm up, cap the memory, say ready, then answer files until the connection closes (or a file
    ran it out of memory)."""
    from planner.runtime.parallel import disable

    disable()  # an import plans nothing: no helper processes
    answer(WARM_UP, "warm-up.xml", {})
    cap_memory(memory_mb)
    conn.send_bytes(b'{"ready": true}')
    while True:
        try:
            head = json.loads(conn.recv_bytes())
            data = conn.recv_bytes()
        except (EOFError, OSError, KeyboardInterrupt):
            return
        reply = answer(data, str(head["name"]), dict(head["options"]))
        del data
        try:
            conn.send_bytes(json.dumps(reply, allow_nan=False).encode())
        except (OSError, ValueError):
            return
        if reply.get("memory"):
            return  # a fresh worker takes the next file


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        serve(Connection(int(sys.argv[1])), int(sys.argv[2]))
