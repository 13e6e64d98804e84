"""planner.runtime.memory: a planning process reuses freed memory instead of faulting in fresh pages."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from planner.runtime.memory import keep_freed_memory

ROOT = Path(__file__).resolve().parents[3]

# the global stage's pattern: some 30 MB of arrays alive at once, freed, allocated again
_ROUNDS = """
import json, resource, sys
import numpy as np
from planner.runtime.memory import keep_freed_memory
took = keep_freed_memory() if sys.argv[1] == "1" else None
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
out = []
for _ in range(4):
    f0 = faults()
    arrays = [np.ones(3 << 17) for _ in range(10)]  # 10 x 3 MB
    del arrays
    out.append(faults() - f0)
print(json.dumps({"took": took, "faults": out}))
"""


def _rounds(setting: bool) -> dict[str, object]:
    got = subprocess.run([sys.executable, "-c", _ROUNDS, "1" if setting else "0"], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    return dict(json.loads(got.stdout))


def test_freed_arrays_are_reused_without_page_faults() -> None:
    got = _rounds(True)
    if not got["took"]:
        pytest.skip("the C library is not glibc: the allocator keeps its own settings")
    first, *later = got["faults"]  # type: ignore[misc]
    assert first > 3000  # the first round touches its 30 MB (about 7500 pages)
    assert max(later) < first // 10, got  # the next rounds reuse them


def test_is_idempotent() -> None:
    assert keep_freed_memory() == keep_freed_memory()


_RELEASE = """
import json, sys
import numpy as np
from planner.runtime.memory import keep_freed_memory, release_freed_memory
keep_freed_memory()
def rss_mb():
    return int([l.split()[1] for l in open("/proc/self/status") if l.startswith("VmRSS")][0]) / 1024
arrays = [np.ones(3 << 17) for _ in range(40)]  # 40 x 3 MB, from the heap (below the mmap threshold)
del arrays
kept = rss_mb()
ran = release_freed_memory()
print(json.dumps({"ran": ran, "kept": kept, "released": rss_mb()}))
"""


def test_freed_memory_goes_back_to_the_system_when_asked() -> None:
    """keep_freed_memory keeps the 120 MB a burst freed; release_freed_memory gives it back."""
    if not Path("/proc/self/status").exists():
        pytest.skip("no /proc: cannot read the resident size")
    got = json.loads(subprocess.run([sys.executable, "-c", _RELEASE], capture_output=True, text=True, cwd=ROOT,
                                    check=True).stdout)
    if not got["ran"]:
        pytest.skip("the C library is not glibc")
    assert got["kept"] - got["released"] > 80, got
