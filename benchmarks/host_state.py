"""What the host gives two cores right now: one-thread MD on each core alone and on both
at once, to qualify a 2-thread (or 2-rank) figure measured around it.

On the 2-core virtual machines of benchmarks/README.md the speed of a vCPU wandered by
up to 2x within minutes, each vCPU on its own, and at times two processes on the two
vCPUs slowed each other down (13.5 and 22.3 ns per particle-step together against 15.1
and 14.2 alone: the host's placement, invisible from inside).  No team of two threads
can then run faster than ``pair_limit``: the throughput of two independent one-thread
runs on the two cores at once, over the faster core's alone.  A 2-thread speed-up of
1.4x measured while ``pair_limit`` is 1.6 says something different from one measured at
2.0.  Kernels bound by memory traffic (FIRE's passes at N >= 131072, MD at N ~ 10^6)
meet a second limit, the memory bandwidth the host gives one core and two:
``bandwidth`` (numpy ``add`` over two arrays of 32 MB, read + write bytes per second)
alone and together; on the AMD guest 18.3 GB/s for one core against 23.8 for two
(1.3x).

Method: one worker process per core (affinity set with ``os.sched_setaffinity``), each
with frictionless one-thread MD of the N = 8192 reference packing (``_common.py``) set
up once; then ``rounds`` rounds of three phases of ``seconds`` each: core 0 alone, core
1 alone, both started at the same instant (blocks of 20 steps; medians per phase, ns
per particle-step).  The host's state changes within seconds, so each round is
compared within itself and the rounds' medians are reported.  Then the same three
phases once with the bandwidth loop.

Usage::

    python benchmarks/host_state.py            # prints one line and the JSON
    python benchmarks/host_state.py --seconds 1 --rounds 9

Other benchmarks call :func:`measure` at their start and end (``host_state`` entries of
their JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _worker(cpu):
    """Inside a worker process: set up MD on one core, print READY, then for every line
    ``START SECONDS`` on stdin wait until the time START, run blocks of MD for SECONDS
    and print the median ns per particle-step."""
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
    a = np.ones(4_000_000)                # 32 MB: beyond the caches
    b = np.empty_like(a)
    print("READY", flush=True)
    for line in sys.stdin:
        what, start_at, seconds = line.split()
        start_at, seconds = float(start_at), float(seconds)
        while time.time() < start_at:
            time.sleep(0.0005)
        x = []
        t_end = time.perf_counter() + seconds
        while time.perf_counter() < t_end or not x:
            t0 = time.perf_counter()
            if what == "md":
                e.run_md(20, dt, Mode.CONSERVATIVE)
                x.append((time.perf_counter() - t0) * 1e9 / (20 * p.n))
            else:
                np.add(a, 1.0, out=b)
                x.append(2 * a.nbytes / (time.perf_counter() - t0) / 1e9)
        print(repr(float(np.median(x))), flush=True)


def _phase(workers, seconds, what="md"):
    """The workers given run together from the same instant; their medians (ns per
    particle-step of MD, or GB/s of the bandwidth loop)."""
    start_at = time.time() + 0.05
    for w in workers:
        w.stdin.write(f"{what} {start_at!r} {seconds!r}\n")
        w.stdin.flush()
    return [float(w.stdout.readline()) for w in workers]


def measure(seconds=0.5, rounds=5, cpus=(0, 1)):
    """ns per particle-step of one-thread MD on each of two cores alone and together.

    Returns a dict: per round ``alone`` and ``together`` (ns, per core), and the
    medians over the rounds of ``interference`` (throughput together / sum of the
    throughputs alone in the same round: 1 means the cores do not slow each other) and
    of ``pair_limit`` (throughput together / that of the round's faster core alone: the
    most a team of two threads could gain then); ``bandwidth``: GB/s (read + write) of
    each core alone and of each with the other running, and ``bandwidth_limit`` (the
    sum together over the faster alone); ``None`` where this machine has fewer than two
    usable cores or no affinity call."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    usable = sorted(os.sched_getaffinity(0))
    if len(usable) < 2:
        return None
    cpus = [c for c in cpus if c in usable][:2]
    if len(cpus) < 2:
        cpus = usable[:2]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    ws = [subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker", str(c)],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
          for c in cpus]
    try:
        for w in ws:
            if w.stdout.readline().strip() != "READY":
                raise RuntimeError("host_state worker failed to start")
        alone, together, inter, limit = [], [], [], []
        for _ in range(rounds):
            a = [_phase([w], seconds)[0] for w in ws]
            b = _phase(ws, seconds)
            thr = sum(1.0 / x for x in b)
            alone.append(a)
            together.append(b)
            inter.append(thr / sum(1.0 / x for x in a))
            limit.append(thr / max(1.0 / x for x in a))
        bw_alone = [_phase([w], seconds, "bw")[0] for w in ws]
        bw_together = _phase(ws, seconds, "bw")
    finally:
        for w in ws:
            w.stdin.close()
            w.wait(timeout=60)
    return dict(cpus=cpus, seconds=seconds, rounds=rounds, alone=alone, together=together,
                interference=statistics.median(inter), pair_limit=statistics.median(limit),
                interference_range=[min(inter), max(inter)],
                bandwidth=dict(alone=bw_alone, together=bw_together),
                bandwidth_limit=sum(bw_together) / max(bw_alone),
                at=time.strftime("%Y-%m-%d %H:%M:%S"))


def describe(h):
    """One line for a log."""
    if h is None:
        return "host state: not measurable here (fewer than two usable cores)"
    a = [statistics.median(r[c] for r in h["alone"]) for c in (0, 1)]
    b = [statistics.median(r[c] for r in h["together"]) for c in (0, 1)]
    lo, hi = h["interference_range"]
    return (f"host state ({h['rounds']} rounds): alone {a[0]:.1f} / {a[1]:.1f} ns, "
            f"together {b[0]:.1f} / {b[1]:.1f} ns; interference {h['interference']:.2f} "
            f"({lo:.2f}-{hi:.2f}), a team of two could reach {h['pair_limit']:.2f}x; memory "
            f"{max(h['bandwidth']['alone']):.1f} GB/s one core, "
            f"{sum(h['bandwidth']['together']):.1f} both ({h['bandwidth_limit']:.2f}x)")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--worker":
        _worker(int(argv[1]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=0.5,
                    help="seconds of MD per phase (default 0.5)")
    ap.add_argument("--rounds", type=int, default=5, help="rounds of three phases (default 5)")
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        ap.error(f"--seconds must be > 0, got {args.seconds!r}")
    if args.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {args.rounds!r}")
    h = measure(args.seconds, args.rounds)
    print(describe(h))
    print(json.dumps(h, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
