"""Which compiled loops are faster on this CPU: the engine's choices side by side.

    python benchmarks/bench_loops.py               # ~1-2 min on 2 cores
    python benchmarks/bench_loops.py --rounds 9 --threads 1 2

Every choice gives the same bits, so the engine picks by CPU: the pair loops (and the
MD step's fused second kick and drift, the frictional half-step passes) in their
hand-written AVX2 forms (``avx2``; ``avx2-x8`` with the frictionless pair loop eight
pairs at a time where the CPU has AVX-512, ``x8_pair_loop``) or as the compiler's
clones (AVX-512 where the CPU has it: ``GRANSTOCH_PAIR_LOOPS`` or
``granstoch._core._engine.avx2_loops``), and the list
build's candidate scan scalar, AVX2 or AVX-512 (``simd_scan``).  On a CPU where a
default was never measured (an Intel CPU with AVX-512 for the pair loops, see
``docs/guide/performance.rst``), this says which to take.

Workloads on the relaxed N = 8192 reference packing (``_common.py``), each with each
choice in turn within one round, the order reversed from round to round, all in one
process (the host's speed wanders within seconds, so choices are compared round by
round): MD frictionless, damped and frictional (``run_nve``, ns per particle-step),
re-relaxations after dphi = 4e-5 with FIRE (mu = 0) and DampedMD (mu = 0.5) (wall
seconds), and standalone list builds at N = 8192 and a 4 x 4 tiling (N = 131072)
(milliseconds).  Reported: each choice's median and the median over rounds of the
per-round ratio to the default choice, with the quartiles.  Writes
``benchmarks/out/loops.json``.
"""
import argparse
import os
import statistics
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402
from granstoch._core._engine import Engine as CoreEngine  # noqa: E402
from granstoch._core._engine import avx2_loops, simd_scan, x8_pair_loop  # noqa: E402
from granstoch.engine.core import spatial_order  # noqa: E402


def _loop_name():
    if not avx2_loops():
        return "compiler"
    return "avx2-x8" if x8_pair_loop() else "avx2"


def _loop_choices():
    """The pair-loop choices this CPU can run, the default first: the compiler's
    loops, the AVX2 ones, and the AVX2 ones with the frictionless pair loop eight
    pairs at a time (AVX-512)."""
    had, had8 = avx2_loops(), x8_pair_loop()
    out = [_loop_name()]
    for name in ("avx2-x8", "avx2", "compiler"):
        if name not in out and _set_loops(name):
            out.append(name)
    avx2_loops(had)
    x8_pair_loop(had8)
    return out


def _scan_choices():
    """The list-scan choices this CPU can run, the default (widest) first."""
    default = simd_scan()
    out = [default] + [k for k in ("avx512", "avx2", "scalar") if k != default]
    ok = []
    for k in out:
        if simd_scan(k) == k:
            ok.append(k)
    simd_scan(default)
    return ok


def _set_loops(name):
    """Switch to the named choice; whether this CPU can run it."""
    ok = avx2_loops(name != "compiler") == (name != "compiler")
    if name != "compiler":
        ok = ok and x8_pair_loop(name == "avx2-x8") == (name == "avx2-x8")
    return ok


def _quartiles(x):
    q = np.quantile(x, [0.25, 0.75])
    return float(q[0]), float(q[1])


def _core_engine(pos, r, box, k, threads):
    """A core engine on a k x k tiling, particles in the engine's spatial order (a team
    needs it; the Python Engine sorts the same way)."""
    sh = np.array([(i, j) for i in range(k) for j in range(k)], float) * box
    p = (pos[None] + sh[:, None]).reshape(-1, 2)
    rr = np.tile(r, k * k)
    o = spatial_order(p, box * k)
    p, rr = np.ascontiguousarray(p[o]), np.ascontiguousarray(rr[o])
    n = len(rr)
    return CoreEngine(p, np.zeros((n, 2)), rr, np.ones(n), box * k, 1.0, 0.0, 0.0, 0.0,
                      0.0, False, 0.2, threads)


def run(rounds, threads):
    pos, r, box = C.base_arrays(verbose=False)
    v = C.thermal_velocities(len(r))
    loops = _loop_choices()
    scans = _scan_choices()
    work = {}
    for th in threads:
        work[f"md_frictionless t{th}"] = ("loops", lambda th=th: C.gs_md(
            pos, r, box, "frictionless", 2000, th, v, warmup=50)["ns_per_particle_step"])
        work[f"md_damped t{th}"] = ("loops", lambda th=th: C.gs_md(
            pos, r, box, "damped", 2000, th, None, warmup=50)["ns_per_particle_step"])
        work[f"md_frictional t{th}"] = ("loops", lambda th=th: C.gs_md(
            pos, r, box, "frictional", 1000, th, None, warmup=50)["ns_per_particle_step"])
        work[f"fire_4e-5 t{th}"] = ("loops", lambda th=th: C.gs_compress(
            pos, r, box, 4e-5, "fire", th)["wall"])
        work[f"dampedmd_4e-5 t{th}"] = ("loops", lambda th=th: C.gs_compress(
            pos, r, box, 4e-5, "frictional", th)["wall"])
        for k in (1, 4):
            eng = _core_engine(pos, r, box, k, th)

            def build(eng=eng, reps=10):
                eng.build_now()
                t = time.perf_counter()
                for _ in range(reps):
                    eng.build_now()
                return (time.perf_counter() - t) / reps * 1e3
            work[f"build_{len(r) * k * k} t{th}"] = ("scans", build)
    samples = {name: {c: [] for c in (loops if kind == "loops" else scans)}
               for name, (kind, _) in work.items()}
    had_loops, had_x8, had_scan = avx2_loops(), x8_pair_loop(), simd_scan()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            for rd in range(rounds):
                for name, (kind, fn) in work.items():
                    choices = list(samples[name])
                    for c in (choices if rd % 2 == 0 else choices[::-1]):
                        if kind == "loops":
                            _set_loops(c)
                        else:
                            simd_scan(c)
                        samples[name][c].append(fn())
                C.log(f"round {rd + 1}/{rounds}")
    finally:
        avx2_loops(had_loops)
        x8_pair_loop(had_x8)
        simd_scan(had_scan)
    summary = {}
    for name, by in samples.items():
        base = list(by)[0]
        entry = {"default": base, "median": {c: statistics.median(x) for c, x in by.items()}}
        for c, x in by.items():
            if c != base:
                ra = [a / b for a, b in zip(x, by[base])]
                entry[f"{c}/{base}"] = dict(median=statistics.median(ra),
                                            quartiles=_quartiles(ra))
        summary[name] = entry
    return dict(machine=C.machine(), git=C.git_rev(), rounds=rounds, threads=threads,
                pair_loops=loops, scans=scans, summary=summary, samples=samples)


def print_table(res):
    print(f"# {res['machine'].get('cpu', '?')}; {res['rounds']} rounds; defaults: pair loops "
          f"{res['pair_loops'][0]}, list scan {res['scans'][0]}")
    print("# time of each choice over the default's, per round: median (quartiles); "
          "> 1 means the default is faster")
    for name, e in res["summary"].items():
        unit = "ns" if name.startswith("md") else ("ms" if name.startswith("build") else "s")
        med = "  ".join(f"{c} {m:.4g} {unit}" for c, m in e["median"].items())
        rat = "  ".join(f"{k} {v['median']:.3f} ({v['quartiles'][0]:.2f}-"
                        f"{v['quartiles'][1]:.2f})" for k, v in e.items() if "/" in k)
        print(f"{name:22s} {med}   {rat}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1])
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds must be at least 1, got {args.rounds}")
    if any(t < 1 for t in args.threads):
        ap.error(f"--threads must be at least 1, got {args.threads}")
    res = run(args.rounds, args.threads)
    print_table(res)
    path = C.write_json("loops.json", res)
    print(f"# wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
