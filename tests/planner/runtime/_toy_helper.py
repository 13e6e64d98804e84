"""A helper of a toy problem for tests of planner.runtime.parallel: a problem is a number (its
``value``; a negative one cannot be built), and the tasks answer with it."""

import sys
from dataclasses import dataclass
from typing import Any

from planner.runtime.parallel import serve


@dataclass(frozen=True)
class Toy:
    """A toy problem: ``token`` names it, ``value`` is what a helper builds of it."""

    token: int
    value: int


def build(spec: Toy) -> int:
    if spec.value < 0:
        raise ValueError(f"problem {spec.value} cannot be built")
    return spec.value


TASKS: dict[str, Any] = {"nothing": lambda run, item: None, "value": lambda run, item: (run, item)}

if __name__ == "__main__":
    serve(int(sys.argv[1]), TASKS, build)
