"""Measurements the figures make from packings and point sets (beside the analysis):
the first peak g1 of the radial distribution of scaled distances, and power-law fits."""
import numpy as np
from scipy.spatial import cKDTree

#: bin width of the scaled-distance histogram whose first peak is g1 (the peak height
#: depends on it: contacts sit at r = 1 - x / (R_i + R_j), a sharp peak near jamming)
G1_BIN = 2e-3


def first_peak_g1(p, r_max=1.5, dr=G1_BIN):
    """First peak height g1 of g(r), r = d_ij / (R_i + R_j), of one periodic packing.

    Pair counts in bins of r divided by the ideal-gas expectation
    (2 pi r dr / L^2) sum_{i<j} (R_i + R_j)^2.
    """
    x, R, L = np.asarray(p.positions), np.asarray(p.radii), float(p.box)
    tree = cKDTree(np.mod(x, L), boxsize=L)
    pairs = tree.query_pairs(r_max * 2 * R.max(), output_type="ndarray")
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    d -= L * np.round(d / L)
    r = np.hypot(d[:, 0], d[:, 1]) / (R[pairs[:, 0]] + R[pairs[:, 1]])
    edges = np.arange(0.8, r_max + dr / 2, dr)
    h, _ = np.histogram(r, edges)
    rc = 0.5 * (edges[1:] + edges[:-1])
    s1, s2, n = R.sum(), (R * R).sum(), R.size
    ideal = 2 * np.pi * rc * dr / L ** 2 * (n * s2 + s1 * s1 - 2 * s2)
    g = h / ideal
    k = int(np.argmax(g))
    return float(g[k]), float(rc[k])


def power_fit(x, y):
    """(c, e) of y = c x^e, least squares in log-log."""
    k = np.polyfit(np.log(x), np.log(y), 1)
    return float(np.exp(k[1])), float(k[0])
