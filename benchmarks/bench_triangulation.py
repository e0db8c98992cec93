"""Benchmark of granstoch.geometry.triangulation.Triangulation (one core).

Configurations: N random centres in a periodic square box, bidisperse radii 0.5 and 0.7
(1:1.4, 50:50), box chosen for area fraction phi = 0.85 (a real packing is not needed for
timing; random centres are the harder case, with larger voids and hidden points).

Reports the median over ``--repeat`` runs of the full construction, and of the Qhull call
alone on the same lifted image set, both as wall time and as process CPU time.

    python benchmarks/bench_triangulation.py [--repeat 15] [--sizes 1872 8192]
"""

import argparse
import math
import os
import sys
import time

import numpy as np
from scipy.spatial import ConvexHull

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from granstoch.geometry.triangulation import QHULL_OPTIONS, Triangulation  # noqa: E402


def config(n, phi=0.85, seed=0):
    rng = np.random.default_rng(seed)
    r = np.where(rng.random(n) < 0.5, 0.5, 0.7)
    box = math.sqrt(math.pi * np.sum(r * r) / phi)
    return rng.random((n, 2)) * box, r, box


def timed(fn, repeat):
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1872, 8192])
    args = ap.parse_args(argv)
    print(f"{'N':>6} {'images':>7} {'margin/a':>8} {'full wall':>10} {'full cpu':>9} "
          f"{'qhull wall':>11} {'qhull cpu':>10}  (ms, median of {args.repeat})")
    for n in args.sizes:
        pos, r, box = config(n)
        tri = Triangulation.from_arrays(pos, r, box)  # warm-up, and the image set
        full = timed(lambda: Triangulation.from_arrays(pos, r, box), args.repeat)
        ids, shifts = tri._images(tri.positions, box, tri.margin)
        rel = tri.positions[ids] + shifts * box - 0.5 * box
        lifted = np.column_stack([rel, np.einsum("ij,ij->i", rel, rel) - r[ids] ** 2])
        qh = timed(lambda: ConvexHull(lifted, qhull_options=QHULL_OPTIONS), args.repeat)
        a = box / math.sqrt(n)
        print(f"{n:>6} {tri.n_images:>7} {tri.margin / a:>8.2f} {full[0]:>10.1f} "
              f"{full[1]:>9.1f} {qh[0]:>11.1f} {qh[1]:>10.1f}")


if __name__ == "__main__":
    main()
