"""Fit a store and write Table 2 (md, csv), analysis.json and timing.md; print them.

    python paper/scripts/table2.py --store paper/out/quick/store --out paper/out/quick \
        [--config analysis.json] [--figures paper/out/quick/figures] [--workers 2]

The analysis configuration (every threshold of step selection and fitting) is the one
recorded in the store, or ``granstoch.AnalysisConfig.for_design(design)``; ``--config``
reads one from a JSON file (a dict of AnalysisConfig fields, or an ``analysis.json`` whose
``analysis_config`` entry is used).  With ``--figures`` the figures are drawn from the same
analysis (fitting once instead of twice).  Uses the public granstoch API only.
"""
import argparse
import json
import os
import sys

import granstoch as gs  # public names only (tests/test_pipeline.py checks)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import forked  # noqa: E402 -- sibling script


def load_config(path):
    """An AnalysisConfig from a JSON file (fields, or analysis.json's analysis_config)."""
    with open(path) as fh:
        d = json.load(fh)
    return gs.AnalysisConfig.from_dict(d.get("analysis_config", d))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--config", help="JSON file with the analysis configuration")
    ap.add_argument("--figures", help="also draw the figures into this folder")
    ap.add_argument("--workers", type=forked.positive_int, default=1,
                    help="processes for the fits, one scene each (default 1)")
    args = ap.parse_args(argv)
    config = load_config(args.config) if args.config else None
    an = gs.analyse_store(args.store, config=config, workers=args.workers)
    paths = gs.write_table2(an, args.out)
    with open(paths["md"]) as fh:
        print(fh.read())
    with open(paths["timing"]) as fh:
        print(fh.read())
    if args.figures:
        import figures  # noqa: E402 -- sibling script (its folder is on sys.path)

        figures.main(["--store", args.store, "--out", args.figures,
                      "--workers", str(args.workers)], analysis=an)
    return an


if __name__ == "__main__":
    main()
