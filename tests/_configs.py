"""Configurations shared by the geometry tests."""
import math

import numpy as np


def packing_like(seed, n=120, ratio=1.4, phi=0.4, inflate=1.02):
    """Non-overlapping disks by random sequential addition, then radii inflated slightly:
    small overlaps, as in a real packing."""
    rng = np.random.default_rng(seed)
    r = 0.5 * np.where(rng.random(n) < 0.5, 1.0, ratio)
    box = math.sqrt(math.pi * np.sum(r * r) / phi)
    pos = np.empty((n, 2))
    k = 0
    while k < n:
        p = rng.random(2) * box
        d = pos[:k] - p
        d -= np.rint(d / box) * box
        if np.all(np.hypot(d[:, 0], d[:, 1]) >= r[:k] + r[k]):
            pos[k] = p
            k += 1
    return pos, r * inflate, box
