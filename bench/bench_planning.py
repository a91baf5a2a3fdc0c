"""Planner benchmark: `python bench/bench_planning.py [--repeat R] [--out BENCH.json]`.

The same measurement as `avc-lander bench` (planning/benchmark.py), printed beside the paper's figures.
"""

import sys

from companion.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
