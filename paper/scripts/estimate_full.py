"""Estimate the run time of ``make -C paper table2`` (FULL) from measured per-task times.

    python paper/scripts/estimate_full.py --out paper/out [--scenes BL,BN,PL,PN]

Runs (or resumes) *one* sample path of the FULL design per scene (sample 0: its
from-scratch prepare, the prepare-by-compression rungs and every compression step, at the
FULL N and tolerance) into ``<out>/full_probe/store``, and extrapolates each scene's
summed task wall time to the FULL number of samples, divided by the workers.  Writes
``<out>/full_estimate.md``.  It does not run the full sweep.  Uses the public granstoch
API only.
"""
import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

import granstoch as gs  # public names only (tests/test_pipeline.py checks)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run  # noqa: E402 -- sibling script: the designs of each mode


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenes", default="BL,BN,PL,PN")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    full = run.design("full", args.scenes.split(","))
    probe = dataclasses.replace(full, samples=1, label="FULL-PROBE")
    store = os.path.join(args.out, "full_probe", "store")
    t0 = time.perf_counter()
    rep = gs.run_design(probe, store, workers=args.workers, quiet=True)
    wall = time.perf_counter() - t0
    print(f"probe sweep: {len(rep.done)} done, {len(rep.skipped)} resumed, "
          f"{len(rep.failed)} failed in {wall:.0f} s", file=sys.stderr)
    per = {}
    st = gs.Store(store)
    for rec in st.records():
        t = json.loads(rec["_meta"]["task"])
        name = t["scene"]["name"]
        kind = t["kind"]
        if kind == "prepare" and not t["requires"]:
            kind = "scratch"
        elif kind == "prepare" and t["params"].get("source") == "frictionless":
            kind = "shared"
        d = per.setdefault(name, {"scratch": 0.0, "prepare": 0.0, "compress": 0.0,
                                  "shared": 0.0, "n": 0, "steps": []})
        d[kind] += float(rec["_meta"]["wall_s"])
        d["n"] += 1
        if t["kind"] == "compress":
            d["steps"].append(rec.get("relax", {}).get("steps", np.nan))
    lines = ["# Estimated run time of `make -C paper table2` (FULL)", "",
             f"Measured on this machine ({os.cpu_count()} CPUs, load average "
             f"{os.getloadavg()[0]:.1f} at the end, other jobs running) by running one "
             f"complete sample path per scene at the FULL N and tol "
             f"{full.scenes[0].tol:g} ({args.workers} workers; probe sweep wall time "
             f"{wall:.0f} s this call); each scene's summed task wall time x "
             f"{full.samples} samples / {args.workers} workers.", "",
             "| scene | N | tasks | from-scratch prepare [s] | prepare rungs [s] | "
             "shared from the frictionless twin [s] | compress steps [s] | mean relax steps "
             "| per sample [s] | scene total (est.) [h] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    tot = 0.0
    for sc in full.scenes:
        d = per.get(sc.name)
        if d is None:
            continue
        ps = d["scratch"] + d["prepare"] + d["shared"] + d["compress"]
        est = full.samples * ps / args.workers
        tot += est
        lines.append(f"| {sc.name} | {sc.n} | {d['n']} | {d['scratch']:.1f} | "
                     f"{d['prepare']:.1f} | {d['shared']:.1f} | {d['compress']:.1f} | "
                     f"{np.nanmean(d['steps']):.0f} | {ps:.0f} | {est / 3600:.2f} |")
    lines += ["", f"Estimated total: {tot / 3600:.2f} h of wall time ({args.workers} workers) "
              f"for the sweep, plus the fits and figures (minutes).  Samples differ (the "
              f"QUICK per-sample task times vary by up to x2.2 between samples of one "
              f"scene), so read this as +-50 %."]
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "full_estimate.md")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
