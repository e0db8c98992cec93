"""Shared pieces of the benchmarks: the relaxed BL packing, granstoch workloads, stats.

The reference packing is N = 8192 bi-dispersed disks (1:1.4, 50:50, mean diameter 1) at
phi = 0.852 in a periodic square box, placed uniformly at random (seeded) and relaxed by
granstoch's FIRE to every |F| < 1e-6.  It is cached in ``benchmarks/out/`` (npz:
positions, radii, box), so every script and both codes use the very same configuration.
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
import warnings

import numpy as np

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "out")

N_DEFAULT = 8192
PHI_DEFAULT = 0.852
TOL = 1e-6
#: Standard deviation of the Gaussian velocities (per component) given to the relaxed
#: packing for the throughput runs, so that particles move and the neighbour list is
#: rebuilt now and then (a packing at rest would never rebuild).  Small enough to keep
#: the contact network (contact oscillation amplitude ~ 7e-4 < mean overlap ~ 3e-3).
V_THERMAL = 1e-3


def bl_radii(n, seed):
    """Radii of n bi-dispersed disks 1:1.4, 50:50, mean diameter exactly 1 (shuffled)."""
    rng = np.random.default_rng(seed)
    ds = 2.0 / 2.4
    d = np.where(np.arange(n) < n // 2, ds, 1.4 * ds)
    d = d / d.mean()
    return rng.permutation(d) / 2.0


def base_arrays(n=N_DEFAULT, phi=PHI_DEFAULT, seed=0, verbose=True):
    """(positions, radii, box) of the relaxed reference packing (built once, cached)."""
    os.makedirs(OUT, exist_ok=True)
    path = os.path.join(OUT, f"bl_relaxed_n{n}_phi{phi}_s{seed}.npz")
    if os.path.exists(path):
        with np.load(path) as z:
            return z["positions"].copy(), z["radii"].copy(), float(z["box"])
    from granstoch.engine.packing import Packing
    from granstoch.engine.minimize import FIRE
    from granstoch.engine.scene import Scene

    r = bl_radii(n, seed)
    box = math.sqrt(np.pi * np.sum(r ** 2) / phi)
    pos = np.random.default_rng(seed + 1).uniform(0.0, box, size=(n, 2))
    scene = Scene.preset("BL", n=n, seed=seed)
    t0 = time.perf_counter()
    p, res = FIRE().relax(Packing(pos, r, box, scene=scene), tol=TOL, max_steps=5_000_000)
    if verbose:
        print(f"# reference packing: FIRE from random, {res.steps} iterations, "
              f"{time.perf_counter() - t0:.1f} s, max|F| = {res.max_acceleration:.2e}, "
              f"Z = {p.coordination:.3f}")
    tmp = path + ".tmp.npz"
    np.savez(tmp, positions=p.positions, radii=p.radii, box=p.box)
    os.replace(tmp, path)
    return np.array(p.positions), np.array(p.radii), float(p.box)


def thermal_velocities(n, seed=7, scale=V_THERMAL):
    v = np.random.default_rng(seed).normal(0.0, scale, size=(n, 2))
    return v - v.mean(axis=0)


def compressed_radii(radii, box, dphi):
    """R' = R sqrt(1 + dphi / phi) (granstoch's Compressor rule)."""
    phi = np.pi * np.sum(radii ** 2) / box ** 2
    return radii * math.sqrt(1.0 + dphi / phi)


# ------------------------------------------------------------ granstoch workloads
def gs_scene(kind, n):
    """'frictionless' (restitution 1: pure springs, as LAMMPS harmonic/cut),
    'damped' (mu = 0, restitution 0.3) or 'frictional' (BN: mu = 0.5)."""
    from granstoch.engine.scene import Scene
    if kind == "frictionless":
        return Scene.preset("BL", n=n, restitution=1.0)
    if kind == "damped":
        return Scene.preset("BL", n=n)
    if kind == "frictional":
        return Scene.preset("BN", n=n)
    raise ValueError(f"kind must be frictionless, damped or frictional, got {kind!r}")


def gs_md(pos, r, box, kind, n_steps, threads, velocities, warmup=100):
    """ns per particle-step of granstoch.engine.md.run_nve: of its steps
    (``ns_per_particle_step``, run_nve's own ``nve_wall_time``, as LAMMPS' timed ``run``
    of atoms already loaded) and of the whole call (``call_ns_per_particle_step``:
    plus loading the packing into an engine, the first list and forces, and the final
    packing; ``setup_s`` the difference)."""
    from granstoch.engine.packing import Packing
    from granstoch.engine.md import run_nve
    scene = gs_scene(kind, len(r))
    om = np.zeros(len(r)) if scene.frictional else None
    p = Packing(pos, r, box, scene=scene, velocities=velocities, omegas=om)
    if warmup:
        run_nve(p, warmup, threads=threads, sample_every=warmup)
    c0 = time.thread_time()
    q0 = time.process_time()
    t0 = time.perf_counter()
    out, _ = run_nve(p, n_steps, threads=threads, sample_every=n_steps)
    wall = time.perf_counter() - t0
    steps_wall = out.metadata["nve_wall_time"]
    per = 1e9 / (n_steps * len(r))
    # process_cpu: every thread's CPU time (a team's spinning barriers included), so
    # process_cpu / wall is about the number of threads that ran: 1 where the timed
    # thread choice kept one thread
    return dict(wall=wall, cpu=time.thread_time() - c0,
                process_cpu=time.process_time() - q0, steps=n_steps,
                ns_per_particle_step=steps_wall * per, call_ns_per_particle_step=wall * per,
                setup_s=wall - steps_wall,
                neighbour_builds=out.metadata.get("neighbour_builds"))


def gs_compress(pos, r, box, dphi, kind, threads=1, tol=TOL, max_steps=300_000):
    """Compressor(dphi, relaxer).compress on the reference packing; timed around the call."""
    from granstoch.engine.compress import Compressor
    from granstoch.engine.packing import Packing
    from granstoch.engine.minimize import FIRE, DampedMD
    scene = gs_scene("damped" if kind == "fire" else "frictional", len(r))
    om = None if kind == "fire" else np.zeros(len(r))
    p = Packing(pos, r, box, scene=scene, omegas=om)
    relaxer = FIRE(threads=threads) if kind == "fire" else DampedMD(threads=threads)
    c0 = time.thread_time()
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        # the side-by-side runs use LAMMPS' absolute tolerance on purpose, also where it
        # is close to the imbalance of a small step (Compressor warns about that)
        warnings.simplefilter("ignore", UserWarning)
        new, res = Compressor(dphi, relaxer=relaxer, tol=tol, max_steps=max_steps,
                              raise_on_failure=False).compress(p)
    wall = time.perf_counter() - t0
    cpu = time.thread_time() - c0
    rr = res.relax
    return dict(wall=wall, cpu=cpu, iterations=res.steps, force_evals=res.force_evals,
                max_force=res.max_acceleration, max_velocity=res.max_velocity,
                converged=res.converged, relax_wall=rr.wall_time,
                params={k: v for k, v in rr.params.items()
                        if isinstance(v, (int, float, str))})


# ------------------------------------------------------------------------ utils
_T0 = time.perf_counter()


def log(msg):
    """Progress line on stderr (elapsed seconds since import)."""
    print(f"[{time.perf_counter() - _T0:7.1f} s] {msg}", file=sys.stderr, flush=True)


def median_of(runs, key):
    return statistics.median(r[key] for r in runs)


def summarize(runs, keys):
    """Median (and min, max) of ``keys`` over repeated runs, plus the raw runs."""
    out = {}
    for k in keys:
        vals = [r[k] for r in runs]
        out[k] = statistics.median(vals)
        out[k + "_min"] = min(vals)
        out[k + "_max"] = max(vals)
    out["repeats"] = len(runs)
    out["runs"] = [{k: v for k, v in r.items() if k != "params"} for r in runs]
    if runs and "params" in runs[0]:
        out["params"] = runs[0]["params"]
    return out


def machine():
    """The machine a figure was measured on: platform, Python, CPU count, the CPU's name,
    vendor, family and model (the name alone, "AMD EPYC", said nothing of which Zen),
    its x86 vector extensions, and which compiled loops the engine chose on it."""
    info = dict(platform=platform.platform(), python=platform.python_version(),
                cpus=os.cpu_count())
    keys = {"model name": "cpu", "vendor_id": "cpu_vendor", "cpu family": "cpu_family",
            "model": "cpu_model", "flags": "flags"}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in keys and keys[key] not in info:
                    info[keys[key]] = value.strip()
                if line.strip() == "":
                    break       # the first CPU only
    except OSError:
        pass
    flags = set(info.pop("flags", "").split())
    info["isa"] = sorted(f for f in flags if f in ("avx", "avx2", "fma", "avx512f"))
    name = info.get("cpu")
    if name and "cpu_family" in info and "cpu_model" in info:
        info["cpu"] = (f"{name} (family {info['cpu_family']} model {info['cpu_model']}, "
                       f"{'AVX-512' if 'avx512f' in flags else 'no AVX-512'})")
    try:
        from granstoch._core._engine import avx2_loops, simd_scan
        info["engine_loops"] = dict(pair_loops="avx2" if avx2_loops() else "compiler",
                                    list_scan=simd_scan())
    except ImportError:
        pass
    try:
        info["loadavg_at_start"] = os.getloadavg()
    except OSError:
        pass
    return info


def write_json(name, data):
    os.makedirs(OUT, exist_ok=True)
    path = os.path.join(OUT, name)
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(data, fh, indent=1, default=float)
    os.replace(tmp, path)
    return path


def git_rev():
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=os.path.dirname(OUT)).stdout.strip()
    except OSError:
        return ""
