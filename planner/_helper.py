"""The entry point of a helper process of :mod:`planner.parallel` (``python -m planner._helper FD``)."""

import sys

from planner.parallel import helper_main

if __name__ == "__main__":
    helper_main(int(sys.argv[1]))
