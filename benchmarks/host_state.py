"""What the host gives two cores right now: one-thread MD on each core alone and on both
at once, to qualify a 2-thread (or 2-rank) figure measured around it.

On the 2-core virtual machines of benchmarks/README.md the speed of a vCPU wandered by
up to 2x within minutes, each vCPU on its own, and at times two processes on the two
vCPUs slowed each other down (13.5 and 22.3 ns per particle-step together against 15.1
and 14.2 alone: the host's placement, invisible from inside).  No team of two threads
can then run faster than ``pair_limit``: the throughput of two independent one-thread
runs on the two cores at once, over the faster core's alone.  A 2-thread speed-up of
1.4x measured while ``pair_limit`` is 1.6 says something different from one measured at
2.0.

Method: a worker process per core (affinity set with ``os.sched_setaffinity``), each
running frictionless one-thread MD of the N = 8192 reference packing (``_common.py``) in
blocks of 50 steps for ``seconds``; first core 0 alone, then core 1 alone, then both
started at the same instant.  Medians of the blocks, ns per particle-step.

Usage::

    python benchmarks/host_state.py            # prints one line and the JSON
    python benchmarks/host_state.py --seconds 2

Other benchmarks call :func:`measure` at their start and end (``host_state`` entries of
their JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _worker(cpu, start_at, seconds):
    """Inside the worker process: MD blocks on one core; prints the median ns."""
    sys.path[:0] = [HERE, ROOT]
    import numpy as np
    import _common as C
    from granstoch.engine.core import Engine, Mode, time_step
    from granstoch.engine.packing import Packing
    os.sched_setaffinity(0, {cpu})
    pos, r, box = C.base_arrays(verbose=False)
    p = Packing(pos, r, box, scene=C.gs_scene("frictionless", len(r)),
                velocities=C.thermal_velocities(len(r)))
    dt = time_step(p.scene)
    e = Engine(p, 1)
    e.compute_forces(Mode.CONSERVATIVE)
    e.run_md(50, dt, Mode.CONSERVATIVE)
    while time.time() < start_at:
        time.sleep(0.001)
    ns = []
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t0 = time.perf_counter()
        e.run_md(50, dt, Mode.CONSERVATIVE)
        ns.append((time.perf_counter() - t0) * 1e9 / (50 * p.n))
    print(json.dumps(dict(cpu=cpu, ns=float(np.median(ns)), blocks=len(ns))), flush=True)


def _run(cpus, seconds):
    """Medians of workers started together on ``cpus``, in that order."""
    start_at = time.time() + 3.0          # after the workers' imports and set-up
    procs = [subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker",
                               str(c), repr(start_at), repr(seconds)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=dict(os.environ, OMP_NUM_THREADS="1",
                                       OPENBLAS_NUM_THREADS="1"))
             for c in cpus]
    out = []
    for pr in procs:
        so, se = pr.communicate(timeout=120)
        if pr.returncode != 0:
            raise RuntimeError(f"host_state worker failed: {se.strip()[-300:]}")
        out.append(json.loads(so.strip().splitlines()[-1])["ns"])
    return out


def measure(seconds=1.0, cpus=(0, 1)):
    """ns per particle-step of one-thread MD on each of two cores alone and together.

    Returns a dict: ``alone`` and ``together`` (ns, per core), ``interference``
    (throughput together / sum of the throughputs alone: 1 means the cores do not slow
    each other) and ``pair_limit`` (throughput together / that of the faster core
    alone: the most a team of two threads could gain now); ``None`` where this machine
    has fewer than two usable cores or no affinity call."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    usable = sorted(os.sched_getaffinity(0))
    if len(usable) < 2:
        return None
    cpus = [c for c in cpus if c in usable][:2] or usable[:2]
    if len(cpus) < 2:
        cpus = usable[:2]
    alone = [_run([c], seconds)[0] for c in cpus]
    together = _run(cpus, seconds)
    thr_alone = [1.0 / a for a in alone]
    thr_tog = sum(1.0 / b for b in together)
    return dict(cpus=cpus, alone=alone, together=together, seconds=seconds,
                interference=thr_tog / sum(thr_alone), pair_limit=thr_tog / max(thr_alone),
                at=time.strftime("%Y-%m-%d %H:%M:%S"))


def describe(h):
    """One line for a log."""
    if h is None:
        return "host state: not measurable here (fewer than two usable cores)"
    return (f"host state: alone {h['alone'][0]:.1f} / {h['alone'][1]:.1f} ns, together "
            f"{h['together'][0]:.1f} / {h['together'][1]:.1f} ns (interference "
            f"{h['interference']:.2f}, a team of two can reach {h['pair_limit']:.2f}x)")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--worker":
        _worker(int(argv[1]), float(argv[2]), float(argv[3]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=1.0,
                    help="seconds of MD per worker and phase (default 1)")
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        ap.error(f"--seconds must be > 0, got {args.seconds!r}")
    h = measure(args.seconds)
    print(describe(h))
    print(json.dumps(h, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
