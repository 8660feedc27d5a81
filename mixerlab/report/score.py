"""`python -m mixerlab.report.score BLADE.h5 [DISC.h5] [--json]`: a mixer's runs against the paper's
observables (report/targets.py), a row a target and one score."""
from __future__ import annotations

import argparse
import json
import math
import sys

from mixerlab.report.measures import analyze_run
from mixerlab.report.targets import measure_targets, score


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mixerlab.report.score", description="a mixer's runs against the paper's observables")
    p.add_argument("runs", nargs="+", help="run files of a blade and/or a disc run")
    p.add_argument("--json", action="store_true", help="print the rows and the score as JSON")
    args = p.parse_args(argv)
    analyses = {}
    for path in args.runs:
        analysis = analyze_run(path)
        analyses[analysis.impeller] = analysis
    rows = measure_targets(analyses)
    total = score(rows)
    if args.json:
        json.dump({"targets": rows, "score": total}, sys.stdout, indent=1)
        print()
        return 0
    print("| target | paper | measured | distance | source |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['target']} | {r['paper']:g} ± {r['tolerance']:g} | {r['value']:.3g} | {r['distance']:+.2f} | "
              f"{r['source']} |")
    print(f"\nscore (rms distance over {sum(math.isfinite(r['distance']) for r in rows)} targets): {total:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
