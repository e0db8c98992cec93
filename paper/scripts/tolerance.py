"""How the fitted q_s, V_s, B_s move with the relaxation tolerance, and what each costs.

    python paper/scripts/tolerance.py --mode quick --out paper/out/quick --tols 1e-6,1e-10

Runs (or resumes) the ``--mode`` sweep once per tolerance into ``<out>/store`` (the
tolerance of ``run.py``, 1e-10, shares the main store of that mode) or
``<out>/tol<tol>/store``, fits each, and writes ``<out>/tolerance.md`` (paper/README.md,
"Relaxation tolerance").  Uses the public granstoch API only.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

import granstoch as gs  # public names only (tests/test_pipeline.py checks)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run  # noqa: E402 -- sibling script: the designs of each mode

QUANTITIES = ("q_c", "q_v", "V_c", "V_v", "A_c", "B_c", "B_v", "phi_j")


def measure(an, store):
    """name -> quantities, run times (s summed over tasks) and mean relaxation steps."""
    st = gs.Store(store)
    steps = {}
    for rec in st.records("compress"):
        name = json.loads(rec["_meta"]["task"])["scene"]["name"]
        steps.setdefault(name, []).append(rec.get("relax", {}).get("steps", np.nan))
    out = {}
    for name, sa in an["scenes"].items():
        row = {k: sa.q[k] for k in ("q_c", "q_v")}
        row.update({k + "_ci": sa.q[k + "_ci"] for k in ("q_c", "q_v")})
        row.update({k: sa.scaling[k] for k in ("V_c", "V_v", "A_c", "B_c", "B_v")})
        row.update({k + "_ci": sa.scaling[k + "_ci"] for k in ("V_c", "V_v", "A_c", "B_c",
                                                               "B_v")})
        row["phi_j"], row["phi_j_ci"] = sa.jamming["phi_j"], sa.jamming["phi_j_ci"]
        row["relax_steps"] = float(np.nanmean(steps.get(name, [np.nan])))
        out[name] = row
    wall = {}
    for rec in st.records():
        t = json.loads(rec["_meta"]["task"])
        name = t["scene"]["name"]
        wall[name] = wall.get(name, 0.0) + float(rec["_meta"]["wall_s"])
    for name in out:
        out[name]["task_wall_s"] = wall.get(name, float("nan"))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mode", choices=sorted(run.MODES), default="quick")
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenes", help="comma list, default BL,BN,PL,PN")
    ap.add_argument("--tols", default="1e-6,1e-10")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--executor", default="process")
    args = ap.parse_args(argv)
    tols = [float(t) for t in args.tols.split(",")]
    scenes = args.scenes.split(",") if args.scenes else None
    res, label = {}, None
    for tol in tols:
        d = run.design(args.mode, scenes, tol)
        label = d.label
        store = (os.path.join(args.out, "store") if tol == run.TOL
                 else os.path.join(args.out, f"tol{tol:g}", "store"))
        t0 = time.perf_counter()
        rep = gs.run_design(d, store, workers=args.workers, quiet=True,
                            executor=args.executor)
        print(f"tol={tol:g}: {len(rep.done)} done, {len(rep.skipped)} resumed, "
              f"{len(rep.failed)} failed in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        res[tol] = measure(gs.analyse_store(store), store)
    names = sorted({n for r in res.values() for n in r})
    lines = [f"# Fitted quantities vs relaxation tolerance ({label} run)", "",
             "Relaxation stops when max |a| < tol (k_n sigma_bar / m).  Values: pooled fits; "
             "intervals: 95 % t over independent samples.  Run time: task wall time "
             "summed over all prepare + compress tasks of the scene (2 workers).", "",
             "| scene | tol | " + " | ".join(QUANTITIES) + " | relax steps / step | "
             "run time [s] |", "|---|---|" + "---|" * (len(QUANTITIES) + 2)]
    for n in names:
        for tol in tols:
            r = res[tol].get(n)
            if r is None:
                continue
            cells = []
            for k in QUANTITIES:
                ci = r[k + "_ci"]
                dig = 5 if k == "phi_j" else 3
                c = f"{r[k]:.{dig}f}"
                if np.all(np.isfinite(ci)):
                    c += f" [{ci[0]:.{dig}f}, {ci[1]:.{dig}f}]"
                cells.append(c)
            lines.append(f"| {n} | {tol:g} | " + " | ".join(cells)
                         + f" | {r['relax_steps']:.0f} | {r['task_wall_s']:.1f} |")
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "tolerance.md")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return res


if __name__ == "__main__":
    main()
