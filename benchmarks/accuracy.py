"""Speed against error over seed ensembles: the factor sweeps of mixerlab.studies.accuracy on Dask, a table and a Pareto plot.

    python benchmarks/accuracy.py [--factors dt precision ...] [--seeds 5] [--workers N | --scheduler ADDRESS]
                                  [--out docs/accuracy] [--runs sweeps/accuracy] [--quick]

Same as `mixerlab bench accuracy` (docs/ACCURACY.md).
"""
import sys

from mixerlab.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "accuracy", *sys.argv[1:]]))
