"""Fit a store and write Table 2 (md, csv), analysis.json and timing.md; print the checks.

    python paper/scripts/table2.py --store paper/out/quick/store --out paper/out/quick \
        [--figures paper/out/quick/figures]

With ``--figures`` the figures are drawn from the same analysis (fitting once instead of
twice).  Uses the public granstoch API only.
"""
import argparse
import os
import sys

import granstoch as gs  # public names only (tests/test_pipeline.py checks)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--figures", help="also draw the figures into this folder")
    args = ap.parse_args(argv)
    an = gs.analyse_store(args.store)
    paths = gs.write_table2(an, args.out)
    with open(paths["md"]) as fh:
        print(fh.read())
    with open(paths["timing"]) as fh:
        print(fh.read())
    if args.figures:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        import figures  # noqa: E402 -- sibling script

        figures.main(["--store", args.store, "--out", args.figures], analysis=an)
    return an


if __name__ == "__main__":
    main()
