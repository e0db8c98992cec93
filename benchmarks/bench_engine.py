"""granstoch engine benchmarks (no LAMMPS): MD throughput and re-relaxation.

Workloads, on the relaxed reference BL packing (N = 8192, phi = 0.852, see _common.py):

1. throughput of ``granstoch.engine.md.run_nve`` in ns per particle-step, for
   frictionless (restitution 1: pure springs), damped (mu = 0, restitution 0.3) and
   frictional (mu = 0.5) contact laws, at 1 and 2 threads; velocities: Gaussian,
   std 1e-3 per component (frictionless only; the damped runs start at rest);
2. re-relaxation after an affine compression ``Compressor(dphi).compress``:
   FIRE 2.0 for dphi = 4e-6, 4e-5, 4e-4 (mu = 0) and DampedMD for dphi = 4e-5 (mu = 0.5),
   to every |F/m| < 1e-6: wall time, iterations, force evaluations.

Medians over repeats.  Single-thread runs also report CPU time of the calling thread (``time.thread_time``),
which is far less sensitive to other load on the machine than wall time.

Usage::

    python benchmarks/bench_engine.py            # full (~1-3 min on 2 cores)
    python benchmarks/bench_engine.py --quick    # fewer steps and repeats (~20 s)

Writes ``benchmarks/out/engine.json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no spinning BLAS threads while timing

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

sys.path[:0] = [os.path.dirname(os.path.abspath(__file__)),
                os.path.dirname(os.path.dirname(os.path.abspath(__file__)))]


import _common as C  # noqa: E402

DPHIS = (4e-6, 4e-5, 4e-4)


def timed(fn, *a, **kw):
    c0 = time.thread_time()
    res = fn(*a, **kw)
    res.setdefault("cpu", time.thread_time() - c0)
    return res


def throughput(pos, r, box, steps, repeats, threads_list):
    n = len(r)
    v = C.thermal_velocities(n)
    out = {}
    for kind in ("frictionless", "damped", "frictional"):
        for th in threads_list:
            C.log(f"throughput {kind} threads={th}")
            try:
                runs = []
                for _ in range(repeats):
                    res = timed(C.gs_md, pos, r, box, kind, steps, th,
                                v if kind == "frictionless" else None)
                    res["cpu_ns_per_particle_step"] = res["cpu"] / (steps * n) * 1e9
                    runs.append(res)
                out[f"{kind}_t{th}"] = C.summarize(
                    runs, ["ns_per_particle_step", "cpu_ns_per_particle_step"])
            except Exception as exc:  # a broken workload must not hide the others
                out[f"{kind}_t{th}"] = dict(error=f"{type(exc).__name__}: {exc}")
    return out


def relaxation(pos, r, box, repeats, threads_list, quick):
    out = {}
    cases = [("fire", d) for d in DPHIS] + [("damped", 4e-5)]
    for kind, dphi in cases:
        for th in threads_list:
            reps = repeats if (dphi < 4e-4 or not quick) else 1
            C.log(f"relaxation {kind} dphi={dphi:g} threads={th}")
            try:
                runs = [timed(C.gs_compress, pos, r, box, dphi, kind, th)
                        for _ in range(reps)]
                out[f"{kind}_dphi{dphi:g}_t{th}"] = C.summarize(
                    runs, ["wall", "cpu", "iterations", "force_evals", "max_force"])
            except Exception as exc:
                out[f"{kind}_dphi{dphi:g}_t{th}"] = dict(error=f"{type(exc).__name__}: {exc}")
    return out


def print_table(res):
    print("\n## MD throughput, granstoch run_nve (ns per particle-step; median, [min-max])")
    print(f"{'workload':<22}{'wall':>10}{'range':>18}{'cpu (1 thread)':>16}")
    for k, s in res["throughput"].items():
        if "error" in s:
            print(f"{k:<22}FAILED: {s['error'][:90]}")
            continue
        cpu = f"{s['cpu_ns_per_particle_step']:.1f}" if k.endswith("_t1") else "-"
        print(f"{k:<22}{s['ns_per_particle_step']:>10.1f}"
              f"{'[%.1f-%.1f]' % (s['ns_per_particle_step_min'], s['ns_per_particle_step_max']):>18}"
              f"{cpu:>16}")
    print("\n## Re-relaxation after affine compression (to max|F| < 1e-6; median)")
    print(f"{'workload':<24}{'wall [s]':>10}{'cpu [s]':>10}{'iterations':>12}{'force evals':>13}"
          f"{'max|F|':>10}")
    for k, s in res["relaxation"].items():
        if "error" in s:
            print(f"{k:<24}FAILED: {s['error'][:90]}")
            continue
        print(f"{k:<24}{s['wall']:>10.3f}{s['cpu']:>10.3f}{s['iterations']:>12.0f}"
              f"{s['force_evals']:>13.0f}{s['max_force']:>10.1e}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    ap.add_argument("--n", type=int, default=C.N_DEFAULT)
    ap.add_argument("--steps", type=int, default=None, help="MD steps per timed run")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args(argv)
    steps = args.steps or (300 if args.quick else 1000)
    repeats = args.repeats or (1 if args.quick else 3)
    t0 = time.perf_counter()
    pos, r, box = C.base_arrays(args.n)
    res = dict(machine=C.machine(), git=C.git_rev(), n=len(r), phi=C.PHI_DEFAULT,
               steps=steps, repeats=repeats, tol=C.TOL, v_thermal=C.V_THERMAL)
    res["throughput"] = throughput(pos, r, box, steps, repeats, args.threads)
    res["relaxation"] = relaxation(pos, r, box, repeats, args.threads, args.quick)
    res["loadavg_at_end"] = os.getloadavg()
    res["total_wall"] = time.perf_counter() - t0
    print_table(res)
    print(f"\nwrote {C.write_json('engine.json', res)} ({res['total_wall']:.0f} s; "
          f"load average {res['machine'].get('loadavg_at_start')} -> {res['loadavg_at_end']})")
    return res


if __name__ == "__main__":
    main()
