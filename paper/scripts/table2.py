"""Fit a store and write Table 2 (md, csv), analysis.json and timing.md; print the checks.

    python paper/scripts/table2.py --store paper/out/quick/store --out paper/out/quick
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gsapi import gs  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    an = gs.analyse_store(args.store)
    paths = gs.write_table2(an, args.out)
    with open(paths["md"]) as fh:
        print(fh.read())
    with open(paths["timing"]) as fh:
        print(fh.read())
    return an


if __name__ == "__main__":
    main()
