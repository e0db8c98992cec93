"""granstoch with 1 and 2 (or more) threads, from N = 8192 to N = 1,048,576.

Packings: the relaxed bi-disperse reference packing of _common.py (N = 8192, phi =
0.852, every |F| < 1e-6) and, for sizes that are not 8192 times a square, the same
recipe at N = 16384 or 4096; big N by tiling one of them k x k (a periodic relaxed
packing tiled is relaxed).  Workloads, each at every thread count, interleaved (1, 2,
1, 2, ...), medians over repeats:

* ``md``: frictionless MD throughput, ``run_nve(packing, steps, threads=T)`` with
  Gaussian velocities (std 1e-3), ns per particle-step of the steps (run_nve's
  ``nve_wall_time``), and of the whole call (set-up included: at large N and few
  steps the set-up is a large part of the call, so the per-step cost is the steps');
* ``compress``: ``Compressor(4e-5, relaxer=FIRE(threads=T), tol=1e-6).compress`` wall
  time and FIRE iterations;
* ``prepare``: ``prepare(Scene.preset("BL", n=N), x_target=1e-3, threads=T)`` wall time
  (N <= --prepare-max only: it grows faster than N); with ``--paired-prepare`` one
  prepare per N whose every FIRE relaxation runs with each thread count in turn (the
  packings checked to be the same bits), each count's time the sum of its
  relaxations' plus the shared rest, and the median ratio per relaxation;
* ``fresh``: FIRE iterations of the same re-relaxation on independent packings relaxed
  from random (N <= --fresh-max), since a tiled packing needs as many iterations as
  its tile.

``--policy fixed`` runs the team on every block (the raw multi-thread speed); the
default ``auto`` is what users get (timed chunks with one thread or the team).

Usage::

    python benchmarks/bench_threads.py --quick          # N <= 131072, ~1-2 min
    python benchmarks/bench_threads.py                  # N up to 1,048,576, ~10 min idle

Writes ``benchmarks/out/threads.json`` and ``benchmarks/out/threads.png``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no spinning BLAS threads while timing

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

sys.path[:0] = [os.path.dirname(os.path.abspath(__file__)),
                os.path.dirname(os.path.dirname(os.path.abspath(__file__)))]

import numpy as np  # noqa: E402

import _common as C  # noqa: E402
import host_state as HS  # noqa: E402

SIZES = (8192, 32768, 131072, 524288, 1048576)
QUICK = (8192, 32768, 131072)
DPHI = 4e-5


def tile(pos, r, box, k):
    """A k x k tiling of a periodic packing: (positions, radii, box)."""
    off = np.array([(a, b) for b in range(k) for a in range(k)], dtype=float) * box
    return (pos[None, :, :] + off[:, None, :]).reshape(-1, 2), np.tile(r, k * k), box * k


def base_for(n):
    """(base N, k) with base * k^2 == n, base in 8192, 16384, 4096."""
    for b in (8192, 16384, 4096):
        k = math.isqrt(n // b) if n % b == 0 else 0
        if k and b * k * k == n:
            return b, k
    raise ValueError(f"N = {n} is not 8192, 16384 or 4096 times a square")


def packing_of(n, kind="damped"):
    from granstoch.engine.packing import Packing
    b, k = base_for(n)
    pos, r, box = tile(*C.base_arrays(n=b, verbose=True), k)
    vel = C.thermal_velocities(n) if kind == "frictionless" else None
    return Packing(pos, r, box, scene=C.gs_scene(kind, n), velocities=vel)


def md_steps(n, quick):
    return max(20, int((1e7 if quick else 4e7) / n))


def time_md(p, steps, threads):
    """(ns per particle-step of the steps alone, of the whole call): one block, no
    energy samples in between.  The steps alone are run_nve's own ``nve_wall_time``
    (after the engine is built and the first forces are evaluated); the call adds that
    set-up (spatial order, list build, buffers) and the final packing, which at N =
    2^20 with 40 steps is a third of the call."""
    from granstoch.engine.md import run_nve
    t0 = time.perf_counter()
    out = run_nve(p, steps, threads=threads, sample_every=steps)
    call = time.perf_counter() - t0
    per = 1e9 / (steps * p.n)
    return out.packing.metadata["nve_wall_time"] * per, call * per


def time_compress(p, threads):
    from granstoch.engine.compress import Compressor
    from granstoch.engine.minimize import FIRE
    t0 = time.perf_counter()
    res = Compressor(DPHI, relaxer=FIRE(threads=threads), tol=C.TOL).compress(p)
    wall = time.perf_counter() - t0
    info = res.relax if hasattr(res, "relax") else res[1]
    return wall, int(getattr(info, "steps", -1))


def time_prepare(n, threads):
    from granstoch.engine.prepare import prepare
    from granstoch.engine.scene import Scene
    t0 = time.perf_counter()
    prepare(Scene.preset("BL", n=n), x_target=1e-3, threads=threads)
    return time.perf_counter() - t0


def paired_fire(counts):
    """A FIRE relaxer that runs every relaxation once with each thread count of
    ``counts`` (the order reversed from one relaxation to the next), checks that the
    packings are the same bits, keeps each count's seconds in ``.seconds`` and returns
    the last count's result: one ``prepare`` then times every thread count on the same
    relaxations, side by side, so that a slow spell of the host (this guest's last
    seconds to minutes) weighs on every count alike instead of on one whole run."""
    from granstoch.engine.minimize import FIRE

    class PairedFIRE(FIRE):
        def __init__(self):
            super().__init__()
            self.counts = tuple(counts)
            self.seconds = {t: [] for t in self.counts}

        def relax(self, packing, *a, **kw):
            k = len(self.seconds[self.counts[0]])
            out = {}
            for t in (self.counts if k % 2 == 0 else self.counts[::-1]):
                self.threads = t
                t0 = time.perf_counter()
                out[t] = super().relax(packing, *a, **kw)
                self.seconds[t].append(time.perf_counter() - t0)
            ref = out[self.counts[0]].packing
            for t in self.counts[1:]:
                got = out[t].packing
                if not (np.array_equal(got.positions, ref.positions)
                        and out[t].steps == out[self.counts[0]].steps):
                    raise AssertionError(f"FIRE with {t} threads did not give the bits of "
                                         f"{self.counts[0]} thread(s)")
            return out[self.counts[-1]]

    return PairedFIRE()


def time_prepare_paired(n, threads):
    """{t: dict(wall, relax_s, relaxations, ratio_median)}: one prepare, every
    relaxation run with each count (paired_fire); a count's wall time is its
    relaxations' seconds plus the time outside them (shared, counted for each)."""
    from granstoch.engine.prepare import prepare
    from granstoch.engine.scene import Scene
    fire = paired_fire(threads)
    t0 = time.perf_counter()
    prepare(Scene.preset("BL", n=n), x_target=1e-3, relaxer=fire)
    total = time.perf_counter() - t0
    outside = total - sum(sum(v) for v in fire.seconds.values())
    t1 = threads[0]
    out = {}
    for t in threads:
        ratios = [a / b for a, b in zip(fire.seconds[t1], fire.seconds[t])]
        out[t] = dict(wall=sum(fire.seconds[t]) + outside, relax_s=fire.seconds[t],
                      relaxations=len(fire.seconds[t]), outside_s=outside,
                      ratio_median=statistics.median(ratios), paired=True)
    return out


def fresh_iterations(n):
    """FIRE iterations of the re-relaxation on an independent packing (relaxed from
    random, cached as the reference packing is)."""
    from granstoch.engine.packing import Packing
    pos, r, box = C.base_arrays(n=n, verbose=True)
    p = Packing(pos, r, box, scene=C.gs_scene("damped", n))
    return time_compress(p, 1)[1]


def measure(n, threads, repeats, args):
    out = dict(n=n, md={}, compress={}, prepare={})
    pm = packing_of(n, "frictionless")
    pc = packing_of(n, "damped")
    steps = md_steps(n, args.quick)
    runs = {t: dict(md=[], mdc=[], cw=[], it=[], pw=[]) for t in threads}
    for rep in range(repeats):
        for t in threads:
            if not args.skip_md:
                st, call = time_md(pm, steps, t)
                runs[t]["md"].append(st)
                runs[t]["mdc"].append(call)
            if not args.skip_compress:
                w, it = time_compress(pc, t)
                runs[t]["cw"].append(w)
                runs[t]["it"].append(it)
            if n <= args.prepare_max and rep == 0 and not args.paired_prepare:
                runs[t]["pw"].append(time_prepare(n, t))
    for t in threads:
        m = runs[t]
        if m["md"]:
            call = statistics.median(m["mdc"])
            out["md"][t] = dict(ns_per_particle_step=statistics.median(m["md"]),
                                runs=m["md"], steps=steps,
                                call_ns_per_particle_step=call, call_runs=m["mdc"],
                                setup_s=(call - statistics.median(m["md"])) * steps * n
                                * 1e-9)
        if m["cw"]:
            out["compress"][t] = dict(wall=statistics.median(m["cw"]), runs=m["cw"],
                                      fire_iterations=m["it"][0])
        if m["pw"]:
            out["prepare"][t] = dict(wall=m["pw"][0])
    if n <= args.prepare_max and args.paired_prepare:
        out["prepare"] = time_prepare_paired(n, threads)
    if n <= args.fresh_max:
        out["fresh_fire_iterations"] = fresh_iterations(n)
    return out


def print_row(r, threads):
    t1 = threads[0]
    cells = [f"N = {r['n']:8d}"]
    for key, name, unit in (("md", "ns_per_particle_step", "ns"),
                            ("compress", "wall", "s"), ("prepare", "wall", "s")):
        d = r[key]
        if not d:
            continue
        vals = " / ".join(f"{d[t][name]:.4g}" for t in threads if t in d)
        sp = " / ".join(f"{d[t1][name] / d[t][name]:.2f}x" for t in threads[1:] if t in d)
        if key == "prepare" and d[t1].get("paired"):
            key = "prepare (paired)"
            sp += " per relaxation " + " / ".join(f"{d[t]['ratio_median']:.2f}x"
                                                  for t in threads[1:] if t in d)
        cells.append(f"{key} {vals} {unit} ({sp})")
        if key == "md":
            calls = " / ".join(f"{d[t]['call_ns_per_particle_step']:.4g}" for t in threads
                               if t in d)
            cells.append(f"(call {calls} ns)")
    if r["compress"]:
        cells.append(f"FIRE it. {r['compress'][t1]['fire_iterations']}")
    if "fresh_fire_iterations" in r:
        cells.append(f"fresh {r['fresh_fire_iterations']}")
    print("  ".join(cells), flush=True)


def plot(results, threads, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    ns = [r["n"] for r in results]
    for t in threads:
        md = [(r["n"], r["md"][t]["ns_per_particle_step"]) for r in results if t in r["md"]]
        if md:
            ax[0].plot(*zip(*md), "o-", label=f"{t} thread{'s' if t > 1 else ''}, steps")
        mc = [(r["n"], r["md"][t]["call_ns_per_particle_step"]) for r in results
              if t in r["md"]]
        if mc:
            ax[0].plot(*zip(*mc), "x:", label=f"{t} thr., whole call")
        cw = [(r["n"], r["compress"][t]["wall"]) for r in results if t in r["compress"]]
        if cw:
            ax[1].plot(*zip(*cw), "o-", label=f"compress, {t} thr.")
        pw = [(r["n"], r["prepare"][t]["wall"]) for r in results if t in r["prepare"]]
        if pw:
            ax[1].plot(*zip(*pw), "s--", label=f"prepare, {t} thr.")
    it = [(r["n"], r["compress"][threads[0]]["fire_iterations"]) for r in results
          if threads[0] in r["compress"]]
    if it:
        ax[2].plot(*zip(*it), "o-", label="tiled packings")
    fr = [(r["n"], r["fresh_fire_iterations"]) for r in results
          if "fresh_fire_iterations" in r]
    if fr:
        ax[2].plot(*zip(*fr), "s-", label="independent packings")
    ax[0].set_ylabel("MD, ns per particle-step")
    ax[1].set_ylabel("wall time [s]")
    ax[1].set_yscale("log")
    ax[2].set_ylabel(f"FIRE iterations, dphi = {DPHI:g} to max|F| < {C.TOL:g}")
    for a in ax:
        a.set_xscale("log", base=2)
        a.set_xlabel("N")
        a.set_xticks(ns)
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    ax[0].set_ylim(bottom=0)
    fig.suptitle(f"granstoch, bi-disperse phi = 0.852 ({machine_line()})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"# wrote {path}")


def machine_line():
    m = C.machine()
    return f"{m.get('cpu', '?')}, {m['cpus']} cpus"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N <= 131072, shorter runs")
    ap.add_argument("--sizes", type=int, nargs="+", default=None)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--policy", choices=("auto", "fixed"), default="auto")
    ap.add_argument("--prepare-max", type=int, default=32768)
    ap.add_argument("--fresh-max", type=int, default=32768)
    ap.add_argument("--paired-prepare", action="store_true",
                    help="one prepare per N that runs each relaxation with every thread "
                         "count in turn (same bits checked), instead of one whole "
                         "prepare per count")
    ap.add_argument("--skip-md", action="store_true")
    ap.add_argument("--skip-compress", action="store_true")
    ap.add_argument("--no-host-state", action="store_true",
                    help="skip host_state.py's two-core probe at the start and the end")
    args = ap.parse_args(argv)
    from granstoch._core._engine import set_thread_policy
    set_thread_policy(args.policy)
    sizes = args.sizes or (QUICK if args.quick else SIZES)
    repeats = args.repeats or (2 if args.quick else 3)
    print(f"# {machine_line()}; policy {args.policy}; load {os.getloadavg()}")
    print(f"# columns: threads {' / '.join(map(str, args.threads))} (speed-up vs "
          f"{args.threads[0]})")
    t0 = time.perf_counter()
    host = []
    if not args.no_host_state:
        host.append(HS.measure())
        print(f"# {HS.describe(host[-1])}")
    results = []
    for n in sizes:
        results.append(measure(n, args.threads, repeats, args))
        print_row(results[-1], args.threads)
    if not args.no_host_state:
        host.append(HS.measure())
        print(f"# {HS.describe(host[-1])}")
    os.makedirs(C.OUT, exist_ok=True)
    doc = dict(machine=C.machine(), load_before=os.getloadavg(), policy=args.policy,
               threads=args.threads, repeats=repeats, dphi=DPHI, tol=C.TOL,
               results=results, host_state=host, seconds=time.perf_counter() - t0)
    with open(os.path.join(C.OUT, "threads.json"), "w") as fh:
        json.dump(doc, fh, indent=1, default=str)
    plot(results, args.threads, os.path.join(C.OUT, "threads.png"))
    print(f"# {time.perf_counter() - t0:.0f} s; load {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
