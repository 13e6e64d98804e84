"""The entry point of a helper process of :mod:`planner.runtime.parallel` (``python -m planner.runtime._helper FD``)."""

import sys

from planner.runtime.parallel import helper_main

if __name__ == "__main__":
    helper_main(int(sys.argv[1]))
