"""The entry point of a helper process of :mod:`planner.runtime.parallel` (``python -m planner.runtime._helper FD``):
it serves the plan's task table (:data:`planner.runtime.tasks.TASKS`) on its copy of each plan's run.

The pool starts it with ``OMP_NUM_THREADS=1`` (a helper is one core's worth of work)."""

import sys

from planner.runtime.memory import keep_freed_memory
from planner.runtime.parallel import serve
from planner.runtime.run import rebuild_run
from planner.runtime.tasks import TASKS

if __name__ == "__main__":
    keep_freed_memory()
    serve(int(sys.argv[1]), TASKS, rebuild_run)
