"""Speed against error (issue 7): the sweep of mixerlab.accuracy as a table and a Pareto plot.

    python benchmarks/accuracy.py [--factors "dt/t_c" precision ...] [--revolutions 2] [--out docs/accuracy]

Same as `mixerlab bench accuracy`.
"""
import sys

from mixerlab.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "accuracy", *sys.argv[1:]]))
