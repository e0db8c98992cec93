"""Threads 1 and 2 side by side, and the auto thread choice against the fixed team.

    python benchmarks/bench_thread_choice.py              # ~2 min on 2 cores
    python benchmarks/bench_thread_choice.py --repeats 3

Workloads (interleaved, medians over repeats, one process): ``run_nve`` for 1000 steps on
a 4 x 4 tiling of the relaxed N = 8192 reference packing (N = 131072) and 2000 steps on
the packing itself, velocities N(0, 1e-3); ``Compressor(4e-5, FIRE(threads), tol=1e-6)``
on the N = 8192 packing.  Each with ``threads=1`` and ``threads=2`` under the policy
"auto" (default: timed chunks, one thread or the team) and under "fixed" (always the
team), so the cost of the automatic choice is measured beside the team's own speed-up; and the
team with its particle ranges moving to where its threads finish together (default,
``set_range_policy("moving")``) against equal ranges ("equal"), interleaved in the same
repeats (one thread does not depend on it and is timed once per repeat and policy).
Writes ``benchmarks/out/thread_choice.json``.

``--fresh K`` instead runs K fresh processes, each timing the first call of every
workload with one thread and then with two under the default policy, as a side-by-side
check in a new interpreter does (the thread choice has measured nothing yet there:
its cold start is what such a check sees); prints each process's ratios and their
median and lowest, and writes ``benchmarks/out/thread_choice_fresh.json``.
"""
import argparse
import json
import os
import statistics
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402
import granstoch as gs  # noqa: E402
from granstoch._core._engine import set_range_policy, set_thread_policy  # noqa: E402


def tiled(pos, r, box, k):
    shifts = np.array([(i, j) for i in range(k) for j in range(k)], float) * box
    p = gs.Packing((pos[None] + shifts[:, None]).reshape(-1, 2), np.tile(r, k * k),
                   box * k, scene=gs.Scene.preset("BL", n=len(r) * k * k))
    return p.replace(velocities=np.random.default_rng(7).normal(0, 1e-3, (p.n, 2)))


def timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _workloads():
    pos, r, box = C.base_arrays(verbose=False)
    big, small = tiled(pos, r, box, 4), tiled(pos, r, box, 1)
    ref = gs.Packing(pos, r, box, scene=gs.Scene.preset("BL", n=len(r)))

    def compress(th):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            gs.Compressor(4e-5, relaxer=gs.FIRE(threads=th), tol=1e-6).compress(ref)

    return {"md_131072": lambda th: gs.run_nve(big, 1000, threads=th),
            "md_8192": lambda th: gs.run_nve(small, 2000, threads=th),
            "compress_8192": compress}


def _first_calls():
    """Inside a fresh process: the first one-thread and two-thread call of each
    workload, printed as one JSON line."""
    from granstoch._core import _engine
    out = {}
    for name, fn in _workloads().items():
        out[name] = dict(t1=timed(lambda: fn(1)), t2=timed(lambda: fn(2)))
        # the process's thread-choice estimates after the call [ns per particle-step]:
        # (one thread, team) for MD and FIRE, per (threads, N.bit_length())
        out[name]["rates_ns"] = {f"{k[0]}x{k[1]}": [round(v[0] * 1e9, 2), round(v[2] * 1e9, 2),
                                                    round(v[1] * 1e9, 2), round(v[3] * 1e9, 2)]
                                 for k, v in _engine._RATES.items()}
    print(json.dumps(out))


def fresh(k):
    import subprocess
    runs = []
    for i in range(k):
        cp = subprocess.run([sys.executable, os.path.abspath(__file__), "--first-calls"],
                            capture_output=True, text=True, check=True)
        runs.append(json.loads(cp.stdout.strip().splitlines()[-1]))
        C.log(f"process {i + 1}/{k}: " + ", ".join(
            f"{n} {v['t1'] / v['t2']:.2f}x" for n, v in runs[-1].items()))
    print(f"# {C.machine().get('cpu', '?')}; {k} fresh processes, first calls, one thread "
          f"over two (default policy)")
    summary = {}
    for name in runs[0]:
        ra = [r_[name]["t1"] / r_[name]["t2"] for r_ in runs]
        summary[name] = dict(median=statistics.median(ra), lowest=min(ra), ratios=ra)
        print(f"{name:14s} median {statistics.median(ra):5.2f}x  lowest {min(ra):5.2f}x  "
              f"({' '.join(f'{x:.2f}' for x in sorted(ra))})")
    os.makedirs(C.OUT, exist_ok=True)
    with open(os.path.join(C.OUT, "thread_choice_fresh.json"), "w") as fh:
        json.dump(dict(machine=C.machine(), processes=k, summary=summary, runs=runs), fh,
                  indent=1, default=str)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fresh", type=int, default=0, metavar="K",
                    help="K fresh processes timing first calls instead")
    ap.add_argument("--first-calls", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be at least 1, got {args.repeats}")
    if args.fresh < 0:
        ap.error(f"--fresh must be at least 0, got {args.fresh}")
    if args.first_calls:
        _first_calls()
        return 0
    if args.fresh:
        fresh(args.fresh)
        return 0
    work = _workloads()
    times = {}
    load0 = os.getloadavg()
    combos = [(p, r) for p in ("auto", "fixed") for r in ("moving", "equal")]
    for _ in range(args.repeats):
        for policy, ranges in combos:
            set_thread_policy(policy)
            set_range_policy(ranges)
            for name, fn in work.items():
                if ranges == "moving":
                    times.setdefault(f"{name} {policy} t1", []).append(timed(lambda: fn(1)))
                times.setdefault(f"{name} {policy} {ranges} t2", []).append(
                    timed(lambda: fn(2)))
    set_thread_policy("auto")
    set_range_policy("moving")
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"# {C.machine().get('cpu', '?')}, load before {load0}, medians of {args.repeats}")
    out = {}
    for name in work:
        for policy, ranges in combos:
            t1, t2 = med[f"{name} {policy} t1"], med[f"{name} {policy} {ranges} t2"]
            out[f"{name} {policy} {ranges}"] = dict(t1=t1, t2=t2, speedup=t1 / t2)
            print(f"{name:14s} {policy:5s} {ranges:6s}  1 thread {t1:8.4f} s  2 threads "
                  f"{t2:8.4f} s  speed-up {t1 / t2:5.2f}x")
    os.makedirs(C.OUT, exist_ok=True)
    with open(os.path.join(C.OUT, "thread_choice.json"), "w") as fh:
        json.dump(dict(machine=C.machine(), load_before=load0, repeats=args.repeats,
                       medians=med, summary=out, samples=times), fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
