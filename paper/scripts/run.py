"""Run (or resume) the paper's sweep: ``--mode quick`` (reduced, labelled QUICK), ``full``,
or the paper's own protocol (``paper-quick``, ``paper``: see
:meth:`granstoch.SaitohDesign.paper_protocol`).

    python paper/scripts/run.py --mode quick --store paper/out/quick/store

Rerunning the same command resumes: finished tasks are skipped (the store survives any
interruption, SIGKILL included).  Uses the public granstoch API only.
"""
import argparse
import sys
import time

import granstoch as gs  # public names only (tests/test_pipeline.py checks)

#: Relaxation tolerance of granstoch's runs: far below the paper's 1e-6 (an unconverged
#: 1e-6 relaxation misses the slow non-affine part: paper/README.md, "Relaxation
#: tolerance"); ``make tolerance`` compares with 1e-6.
TOL = 1e-10
#: The paper's protocol at two scales (its tolerance is part of the protocol: 1e-6).
PAPER_MODES = {"paper": "full", "paper-quick": "quick"}

MODES = {
    # N and samples reduced so that the whole chain finishes in minutes on 2 cores
    "quick": dict(n_bi=512, n_poly=468, samples=4, label="QUICK",
                  compress_kw={"max_steps": 200_000}),
    # the paper's N (8192 bi-dispersed, 1872 poly-dispersed)
    "full": dict(n_bi=8192, n_poly=1872, samples=8, label="FULL"),
    # an end-to-end smoke test of the pipeline (seconds; used by tests/test_pipeline.py)
    "tiny": dict(n_bi=96, n_poly=96, samples=2, label="TINY", scenes=("PL",),
                 deltas=(4e-2, 1.2e-2, 4e-3), dphis=(4e-5, 4e-6)),
}


def design(mode, scenes=None, tol=TOL):
    if mode in PAPER_MODES:
        kw = {"scenes": tuple(scenes)} if scenes else {}
        return gs.SaitohDesign.paper_protocol(PAPER_MODES[mode], **kw)
    m = dict(MODES[mode])
    names = scenes or m.pop("scenes", ("BL", "BN", "PL", "PN"))
    m.pop("scenes", None)
    sc = tuple(gs.Scene.preset(n, n=m["n_bi"] if n.startswith("B") else m["n_poly"], tol=tol)
               for n in names)
    kw = {k: m[k] for k in ("deltas", "dphis", "compress_kw") if k in m}
    return gs.SaitohDesign(scenes=sc, samples=m["samples"], label=m["label"], **kw)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mode", choices=sorted(MODES) + sorted(PAPER_MODES), default="quick")
    ap.add_argument("--store", required=True)
    ap.add_argument("--scenes", help="comma list, default BL,BN,PL,PN")
    ap.add_argument("--tol", type=float, default=TOL,
                    help="relaxation tolerance (not used by the paper's protocol: 1e-6)")
    ap.add_argument("--frictionless-preparation", choices=("scratch", "all"),
                    default=None, help="which packings of BN / PN are the frictionless "
                    "ones of BL / PL with friction switched on (see SaitohDesign; default "
                    "'scratch': the from-scratch packing of each path)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--executor", default="process")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    d = design(args.mode, args.scenes.split(",") if args.scenes else None, args.tol)
    if args.frictionless_preparation:
        d = d.replace(frictionless_preparation=args.frictionless_preparation)
    t0 = time.perf_counter()
    rep = gs.run_design(d, args.store, executor=args.executor, workers=args.workers,
                        quiet=args.quiet)
    print(f"[{d.label}] sweep: {len(rep.done)} done, {len(rep.skipped)} resumed, "
          f"{len(rep.failed)} failed, {len(rep.blocked)} blocked, "
          f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    for k, err in list(rep.failed.items())[:3]:
        print(f"FAILED {k}: {err.strip().splitlines()[-1]}", file=sys.stderr)
    # failures are reported (and their scenes show 'not measured'), not fatal: the table
    # and figures of the scenes that worked are still produced


if __name__ == "__main__":
    main()
