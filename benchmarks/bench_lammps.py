"""granstoch vs LAMMPS, the same workloads side by side in one run.

Both codes get the very same arrays (the relaxed reference BL packing of _common.py:
N = 8192, bi-dispersed 1:1.4 50:50, mean diameter 1, phi = 0.852, every |F| < 1e-6),
the same contact law, time step, neighbour skin (0.2) and masses (all 1; checked in
LAMMPS).  Runs are interleaved (granstoch, LAMMPS, granstoch, ...) so load on the machine
hits both alike; medians over repeats.  "speedup" = LAMMPS time / granstoch time (> 1:
granstoch faster; target >= 3); "ratio" = granstoch / LAMMPS.

Workloads and the LAMMPS counterparts:

===================  ==========================================  =========================
workload             granstoch                                   LAMMPS (1 rank, 1 thread)
===================  ==========================================  =========================
md_frictionless      run_nve, restitution 1 (pure springs)       harmonic/cut + nve
md_damped            run_nve, mu = 0, restitution 0.3            gran/hooke (no history),
                                                                 mu = 0, nve/sphere disc
md_frictional        run_nve, mu = 0.5 (BN)                      gran/hooke/history mu=0.5
                                                                 + nve/sphere disc
fire_dphi*           Compressor(dphi, FIRE()) to max|F| < 1e-6   min_style fire (FIRE 2.0,
                                                                 eulerimplicit, norm max)
damped_dphi4e-05     Compressor(4e-5, DampedMD()) mu = 0.5       gran/hooke/history +
                                                                 nve/sphere + viscous
                                                                 (+ viscous/sphere) +
                                                                 fix halt, same criterion
===================  ==========================================  =========================

All with ``fix enforce2d``.  MD throughput is in ns per particle-step of the steps: for
granstoch run_nve's own step time (``nve_wall_time``: after the packing is loaded into an
engine and the first forces evaluated), for LAMMPS the timed ``run N`` of atoms already
loaded (its own per-run set-up, list and forces, included).  granstoch's whole call
(loading, spatial order, first list, final packing) is recorded too
(``call_ns_per_particle_step``); it matters where the steps are few (the two-core runs
at N = 131072: 61 steps).  Single-thread CPU time of the calling thread
(time.thread_time, the whole call) as well, which other load on the machine disturbs
less.

Usage::

    python benchmarks/bench_lammps.py           # full, about 2-3 minutes on 2 cores
    python benchmarks/bench_lammps.py --quick   # about 30 s
    python benchmarks/bench_lammps.py --lammps-omp   # also LAMMPS OPENMP, 2 threads

Writes ``benchmarks/out/engine_vs_lammps.json``.  Needs ``pip install .[bench]``
(``lammps`` + ``mpich`` wheels).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no spinning BLAS threads while timing

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

sys.path[:0] = [os.path.dirname(os.path.abspath(__file__)),
                os.path.dirname(os.path.dirname(os.path.abspath(__file__)))]

import numpy as np  # noqa: E402

import _common as C  # noqa: E402
import _lammps_setup as LS  # noqa: E402

SKIN = 0.2          # granstoch's default (0.2 mean diameters), used for LAMMPS too
DPHIS = (4e-6, 4e-5, 4e-4)
TARGET = 3.0


def _cpu_wall(fn, *a, **kw):
    c0 = time.thread_time()
    t0 = time.perf_counter()
    res = fn(*a, **kw)
    res.setdefault("wall", time.perf_counter() - t0)
    res.setdefault("cpu", time.thread_time() - c0)
    return res


def lammps_md(pos, r, box, kind, steps, velocities, threads=1):
    scene = C.gs_scene(kind, len(r))
    model = dict(frictionless="harmonic", damped="hooke", frictional="gran")[kind]
    run = LS.LammpsRun(pos, r, box, model=model, k_n=scene.k_n, k_t=scene.k_t_eff,
                       eta_n=scene.eta_n_eff, eta_t=scene.eta_t_eff, mu=scene.mu,
                       dt=scene.dt_eff, velocities=velocities, skin=SKIN, threads=threads,
                       omegas=None if model == "harmonic" else np.zeros(len(r)))
    try:
        res = run.run_md(steps)
    finally:
        run.close()
    return res


def lammps_fire(pos, r, box, dphi, dt):
    r2 = C.compressed_radii(r, box, dphi)
    with LS.LammpsRun(pos, r2, box, model="harmonic", dt=dt, skin=SKIN,
                      integrate=False) as run:
        c0 = time.thread_time()
        res = run.fire(C.TOL)
        res["cpu"] = time.thread_time() - c0
    res["force_evals"] = res["iterations"] + 1
    return res


def lammps_damped(pos, r, box, dphi, gamma, vtol):
    scene = C.gs_scene("frictional", len(r))
    r2 = C.compressed_radii(r, box, dphi)
    with LS.LammpsRun(pos, r2, box, model="gran", k_n=scene.k_n, k_t=scene.k_t_eff,
                      eta_n=scene.eta_n_eff, eta_t=scene.eta_t_eff, mu=scene.mu,
                      dt=scene.dt_eff, skin=SKIN, omegas=np.zeros(len(r)),
                      background_damping=gamma) as run:
        c0 = time.thread_time()
        res = run.damped_relax(tol=C.TOL, vtol=vtol, max_steps=300_000, check_every=10)
        res["cpu"] = time.thread_time() - c0
    res["iterations"] = res["force_evals"] = res["steps"]
    return res


def _relax_entry(gs, lm):
    """JSON entry of one re-relaxation workload: both codes' summaries and the ratios."""
    keys = ["wall", "cpu", "iterations", "force_evals", "max_force"]
    return dict(granstoch=C.summarize(gs, keys), lammps=C.summarize(lm, keys),
                vs_lammps=_ratio_block(gs, lm, "wall"),
                vs_lammps_cpu=_ratio_block(gs, lm, "cpu"))


def _ratio_block(gs_runs, lmp_runs, key):
    """Median speedups LAMMPS/granstoch, from medians and from interleaved pairs."""
    g = statistics.median(x[key] for x in gs_runs)
    lm = statistics.median(x[key] for x in lmp_runs)
    pairs = [b[key] / a[key] for a, b in zip(gs_runs, lmp_runs) if a[key] > 0]
    return dict(speedup=lm / g, ratio=g / lm,
                speedup_paired_median=statistics.median(pairs) if pairs else None)


def run_md(pos, r, box, steps, repeats, gs_threads, lammps_omp, out):
    n = len(r)
    v = C.thermal_velocities(n)
    for kind in ("frictionless", "damped", "frictional"):
        vel = v if kind == "frictionless" else None
        gs = {th: [] for th in gs_threads}
        lm, lm2 = [], []
        C.log(f"md {kind}")
        try:
            for _ in range(repeats):
                for th in gs_threads:
                    res = _cpu_wall(C.gs_md, pos, r, box, kind, steps, th, vel)
                    res["cpu_ns_per_particle_step"] = res["cpu"] / (steps * n) * 1e9
                    gs[th].append(res)
                res = lammps_md(pos, r, box, kind, steps, vel)
                res["cpu_ns_per_particle_step"] = res["cpu"] / (steps * n) * 1e9
                lm.append(res)
                if lammps_omp:
                    lm2.append(lammps_md(pos, r, box, kind, steps, vel, threads=2))
        except Exception as exc:
            out[f"md_{kind}"] = dict(error=f"{type(exc).__name__}: {exc}")
            C.log(f"  FAILED: {exc}")
            continue
        keys = ["ns_per_particle_step", "cpu_ns_per_particle_step"]
        entry = dict(lammps=C.summarize(lm, keys))
        if lm2:
            entry["lammps_omp2"] = C.summarize(lm2, ["ns_per_particle_step"])
        for th in gs_threads:
            entry[f"granstoch_t{th}"] = C.summarize(gs[th], keys + ["call_ns_per_particle_step"])
            entry[f"vs_lammps_t{th}"] = _ratio_block(gs[th], lm, "ns_per_particle_step")
        entry["vs_lammps_t1_cpu"] = _ratio_block(gs[gs_threads[0]], lm,
                                                 "cpu_ns_per_particle_step")
        out[f"md_{kind}"] = entry


def run_relax(pos, r, box, repeats, quick, out):
    for dphi in DPHIS:
        reps = 1 if (quick and dphi >= 4e-4) else repeats
        C.log(f"fire dphi={dphi:g}")
        gs, lm = [], []
        try:
            for _ in range(reps):
                g = _cpu_wall(C.gs_compress, pos, r, box, dphi, "fire", 1)
                gs.append(g)
                lm.append(lammps_fire(pos, r, box, dphi, g["params"]["dt"]))
        except Exception as exc:
            out[f"fire_dphi{dphi:g}"] = dict(error=f"{type(exc).__name__}: {exc}")
            C.log(f"  FAILED: {exc}")
            continue
        out[f"fire_dphi{dphi:g}"] = _relax_entry(gs, lm)
    dphi = 4e-5
    C.log(f"damped mu=0.5 dphi={dphi:g}")
    gs, lm = [], []
    try:
        for _ in range(1 if quick else max(1, repeats - 2)):
            g = _cpu_wall(C.gs_compress, pos, r, box, dphi, "damped", 1)
            gs.append(g)
            if not g["converged"]:
                raise RuntimeError(f"granstoch DampedMD did not converge: {g}")
            lm.append(lammps_damped(pos, r, box, dphi, g["params"]["background_damping"],
                                    g["params"]["velocity_tol"]))
    except Exception as exc:
        out[f"damped_dphi{dphi:g}"] = dict(error=f"{type(exc).__name__}: {exc}")
        C.log(f"  FAILED: {exc}")
        return
    out[f"damped_dphi{dphi:g}"] = _relax_entry(gs, lm)


def print_table(res, gs_threads):
    w = res["workloads"]
    print("\n## MD throughput, ns per particle-step (median wall; cpu = 1-thread CPU time)")
    hdr = f"{'workload':<18}{'LAMMPS':>9}{'(cpu)':>8}"
    for th in gs_threads:
        hdr += f"{'gs t%d' % th:>9}"
    hdr += f"{'(cpu t1)':>9}"
    for th in gs_threads:
        hdr += f"{'ratio t%d' % th:>10}{'speedup':>9}"
    hdr += f"{'speedup cpu':>12}"
    print(hdr)
    for k in ("md_frictionless", "md_damped", "md_frictional"):
        e = w.get(k)
        if e is None:
            continue
        if "error" in e:
            print(f"{k:<18}FAILED: {e['error'][:100]}")
            continue
        row = (f"{k:<18}{e['lammps']['ns_per_particle_step']:>9.1f}"
               f"{e['lammps']['cpu_ns_per_particle_step']:>8.1f}")
        for th in gs_threads:
            row += f"{e[f'granstoch_t{th}']['ns_per_particle_step']:>9.1f}"
        row += f"{e[f'granstoch_t{gs_threads[0]}']['cpu_ns_per_particle_step']:>9.1f}"
        for th in gs_threads:
            b = e[f"vs_lammps_t{th}"]
            row += f"{b['ratio']:>10.2f}{b['speedup']:>9.2f}"
        row += f"{e['vs_lammps_t1_cpu']['speedup']:>12.2f}"
        print(row)
        if "lammps_omp2" in e:
            print(f"{'':<18}LAMMPS OPENMP 2 threads: "
                  f"{e['lammps_omp2']['ns_per_particle_step']:.1f} ns")
    print("\n## Re-relaxation after affine compression to max|F| < 1e-6 (median; 1 thread)")
    print(f"{'workload':<18}{'LAMMPS s':>10}{'iter':>7}{'gs s':>9}{'iter':>7}"
          f"{'ratio':>8}{'speedup':>9}{'spd cpu':>9}{'max|F| L / gs':>18}")
    for k, e in w.items():
        if not (k.startswith("fire") or k.startswith("damped")):
            continue
        if "error" in e:
            print(f"{k:<18}FAILED: {e['error'][:100]}")
            continue
        L, G = e["lammps"], e["granstoch"]
        print(f"{k:<18}{L['wall']:>10.3f}{L['iterations']:>7.0f}{G['wall']:>9.3f}"
              f"{G['iterations']:>7.0f}{e['vs_lammps']['ratio']:>8.2f}"
              f"{e['vs_lammps']['speedup']:>9.2f}{e['vs_lammps_cpu']['speedup']:>9.2f}"
              f"{'%.1e / %.1e' % (L['max_force'], G['max_force']):>18}")
    print(f"\ntargets: speedup >= {TARGET:g} (throughput, 1 thread vs LAMMPS 1 thread; "
          f"relaxation wall time)")


# ---------------------------------------------------- two cores: 2 threads vs 2 ranks
def mpi_worker(kind, n, steps):
    """Run inside ``mpiexec -n R``: LAMMPS MD on every rank; rank 0 prints JSON."""
    import json
    import bench_threads as BT
    b, k = BT.base_for(n)
    pos, r, box = BT.tile(*C.base_arrays(n=b, verbose=False), k)
    vel = C.thermal_velocities(n) if kind == "frictionless" else None
    scene = C.gs_scene(kind, n)
    model = dict(frictionless="harmonic", damped="hooke", frictional="gran")[kind]
    run = LS.LammpsRun(pos, r, box, model=model, k_n=scene.k_n, k_t=scene.k_t_eff,
                       eta_n=scene.eta_n_eff, eta_t=scene.eta_t_eff, mu=scene.mu,
                       dt=scene.dt_eff, velocities=vel, skin=SKIN,
                       omegas=None if kind == "frictionless" else np.zeros(n))
    res = run.run_md(steps, warmup=min(100, steps))
    ranks = run.lmp.extract_setting("world_size")
    if run.lmp.extract_setting("world_rank") == 0:
        print("RESULT " + json.dumps(dict(res, ranks=ranks)), flush=True)
    run.close()


def lammps_mpi_md(kind, n, steps, ranks):
    """ns per particle-step of LAMMPS with ``ranks`` MPI ranks (the mpich wheel's
    mpiexec), in a subprocess."""
    import json
    import subprocess
    exe = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    cmd = [exe, "-n", str(ranks), sys.executable, os.path.abspath(__file__),
           "--mpi-worker", kind, str(n), str(steps)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
    for line in out.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"mpiexec failed ({out.returncode}): {out.stderr[-400:]}")


def run_two_cores(sizes, repeats, quick, out, ranks=2):
    """granstoch with ``ranks`` threads vs LAMMPS with ``ranks`` MPI ranks, MD; the
    host's two-core state (host_state.py) before and after, returned."""
    import bench_threads as BT
    import host_state as HS
    host = [HS.measure()]
    C.log(HS.describe(host[-1]))
    for n in sizes:
        b, k = BT.base_for(n)
        pos, r, box = BT.tile(*C.base_arrays(n=b), k)
        # 3.2e7 particle-steps (about 0.25 s of granstoch at 2 threads, 0.6-0.8 s of
        # LAMMPS): on the AMD guest the cores' speeds change every few tenths of a
        # second, so runs of 8e6 (0.06 s) measured whichever speed a core had then
        steps = max(20, int((2e6 if quick else 3.2e7) / n))
        for kind in ("frictionless", "damped", "frictional"):
            vel = C.thermal_velocities(n) if kind == "frictionless" else None
            gs, lm = [], []
            C.log(f"two cores: md {kind}, N = {n}, {steps} steps")
            try:
                for _ in range(repeats):
                    gs.append(C.gs_md(pos, r, box, kind, steps, ranks, vel))
                    lm.append(lammps_mpi_md(kind, n, steps, ranks))
            except Exception as exc:
                out[f"md{ranks}_{kind}_n{n}"] = dict(error=f"{type(exc).__name__}: {exc}")
                C.log(f"  FAILED: {exc}")
                continue
            key = "ns_per_particle_step"
            out[f"md{ranks}_{kind}_n{n}"] = dict(
                n=n, steps=steps, granstoch_threads=ranks, lammps_ranks=ranks,
                granstoch=C.summarize(gs, [key, "call_ns_per_particle_step"]),
                lammps=C.summarize(lm, [key]),
                speedup=_ratio_block(gs, lm, key))
            e = out[f"md{ranks}_{kind}_n{n}"]
            # CPU seconds of all granstoch threads per wall second: about ``ranks`` for
            # the team, 1 where the timed choice ran one thread
            e["granstoch_cores_busy"] = statistics.median(
                g["process_cpu"] / g["wall"] for g in gs)
            C.log(f"  granstoch {e['granstoch'][key]:.1f} ns (whole call "
                  f"{e['granstoch']['call_ns_per_particle_step']:.1f}; cores busy "
                  f"{e['granstoch_cores_busy']:.2f}), LAMMPS {e['lammps'][key]:.1f} ns")
    host.append(HS.measure())
    C.log(HS.describe(host[-1]))
    return host


def main(argv=None):
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--mpi-worker":
        mpi_worker(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--n", type=int, default=C.N_DEFAULT)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                    help="granstoch thread counts (first one is compared on CPU time)")
    ap.add_argument("--lammps-omp", action="store_true",
                    help="also time LAMMPS with the OPENMP package, 2 threads")
    ap.add_argument("--skip-md", action="store_true")
    ap.add_argument("--skip-relax", action="store_true")
    ap.add_argument("--two-cores", type=int, nargs="*", default=None, metavar="N",
                    help="also granstoch with 2 threads vs LAMMPS with 2 MPI ranks (MD) at "
                         "these N (default 8192 131072)")
    args = ap.parse_args(argv)
    try:
        LS.import_lammps()
    except ImportError as exc:
        print(f"cannot run: {exc} (pip install .[bench])", file=sys.stderr)
        return 2
    steps = args.steps or (300 if args.quick else 1000)
    repeats = args.repeats or (1 if args.quick else 5)
    t0 = time.perf_counter()
    pos, r, box = C.base_arrays(args.n)
    lmp_version = LS.import_lammps().lammps(
        cmdargs=["-nocite", "-log", "none", "-screen", "none"])
    version = lmp_version.version()
    lmp_version.close()
    res = dict(machine=C.machine(), git=C.git_rev(), lammps_version=version, n=len(r),
               phi=float(np.pi * np.sum(r ** 2) / box ** 2), steps=steps, repeats=repeats,
               tol=C.TOL, skin=SKIN, v_thermal=C.V_THERMAL, target_speedup=TARGET,
               workloads={})
    if not args.skip_md:
        run_md(pos, r, box, steps, repeats, args.threads, args.lammps_omp, res["workloads"])
    if not args.skip_relax:
        run_relax(pos, r, box, repeats, args.quick, res["workloads"])
    if args.two_cores is not None:
        res["host_state"] = run_two_cores(args.two_cores or [8192, 131072],
                                          max(1, min(repeats, 3)), args.quick,
                                          res["workloads"])
    res["loadavg_at_end"] = os.getloadavg()
    res["total_wall"] = time.perf_counter() - t0
    print_table(res, args.threads)
    path = C.write_json("engine_vs_lammps.json", res)
    print(f"\nwrote {path} ({res['total_wall']:.0f} s; load average "
          f"{res['machine'].get('loadavg_at_start')} -> {res['loadavg_at_end']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
