"""Bin grids for overlap PDFs and the transfer of bin masses through one kernel step.

A PDF lives on ``grid``, an array of M+1 strictly increasing bin edges (0 should be an edge
so that the c/v branches and the gap at xi = 0 are resolved, see :func:`uniform_grid`), as
its **bin masses** ``P`` (M,) (probability per bin, not density; :func:`to_density`
converts), read as a density that is uniform inside each bin.

Transfer of one step (Eq. 9 of the paper by Saitoh, Magnanimo and Luding)
-------------------------------------------------------------------------
Within a branch the kernel maps ``x -> s x + b + w Z`` (:class:`~granstoch.model.kernel.
Branch`).  Mass spread uniformly over source bin i ends in target bin j with probability
``W[j, i] = (1/h_i) int_{bin i} [F(e_{j+1}|x) - F(e_j|x)] dx``, which has a closed form
through the integrated t cdf (:func:`~granstoch.model.qgaussian.std_int_cdf0`): no
quadrature and no smearing.  Two implementations give the same numbers:

* :func:`dense_transfer` -- the matrix W (M, M), any grid, O(M^2) memory and time;
* :func:`fft_transfer` -- uniform grids, O(M log M).  The target cdf is
  ``C(e_j) = sum_i P_i Lam(e_j - z_i)`` with ``z_i = s e_i + b`` the pushed lower edges and
  ``Lam`` the cdf of a uniform piece of width s h convolved with w Z.  Write
  ``Lam = ramp + R``: the ramp (w = 0) is the exact deterministic push-forward, a cumulative
  sum (O(M)); the fluctuation residual R is split by a smooth window ``chi`` around each
  pushed piece into a near part ``R chi``, summed exactly over the ~20 source bins next to
  each target edge, and a far part ``R (1 - chi)``, smooth on the scale of a bin, summed by
  one FFT convolution (scipy.signal.fftconvolve) on a lattice 16 times finer than the
  pushed bins and interpolated to the target edges (6-point Lagrange).  Kernels wider than
  ``_WIDE`` pushed bins need no split (Lam itself is smooth; lattice 8 times finer).
  Against the dense matrix: L1 <= ~3e-9 in the worst case tested (all mass in one bin, q up
  to 2.5, gamma from 0 to 1), ~1e-12 for smooth PDFs; at w = 0 it is exact.

Both conserve mass exactly by construction (bin masses are differences of one monotone cdf;
what falls below grid[0] / above grid[-1] is returned as ``lost_low`` / ``lost_high``).
"""
from __future__ import annotations

import math
from typing import Tuple

import numpy as np
from scipy import signal

from .qgaussian import std_int_cdf0

__all__ = ["check_grid", "check_masses", "is_uniform", "uniform_grid", "to_density",
           "histogram_masses", "mass_above", "positive_moment", "dense_transfer",
           "fft_transfer"]

#: the window chi is 1 within _FLAT pushed bins of the piece and falls to 0 over _EDGE bins
_FLAT, _EDGE = 1.0, 8.0
#: widths w above _WIDE pushed bins need no near part: Lam itself is smooth on the lattice
_WIDE = 4.0
#: fine-lattice points per pushed bin of the far-field FFT (wide kernels; narrower ones)
_WIDE_L, _NARROW_L = 8, 16


def check_grid(grid) -> np.ndarray:
    """Read-only float copy of bin edges (M+1,), finite and strictly increasing."""
    e = np.array(grid, dtype=float)
    if e.ndim != 1 or e.size < 2:
        raise ValueError(f"grid must be a 1-d array of at least 2 bin edges, got shape {e.shape}")
    bad = ~np.isfinite(e)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ValueError(f"grid edges must be finite, got {float(e[k])!r} at index {k}")
    d = np.diff(e)
    if not np.all(d > 0):
        k = int(np.argmax(~(d > 0)))
        raise ValueError(f"grid edges must be strictly increasing, got grid[{k}]="
                         f"{float(e[k])!r} >= grid[{k + 1}]={float(e[k + 1])!r}")
    e.setflags(write=False)
    return e


def is_uniform(grid: np.ndarray, rtol: float = 1e-9) -> bool:
    """Whether all bins of ``grid`` have the same width to ``rtol``."""
    d = np.diff(grid)
    return bool(np.all(np.abs(d - d.mean()) <= rtol * d.mean()))


def check_masses(P, m: int, name: str = "P", ndim=(1, 2)) -> np.ndarray:
    """A float copy of bin masses (m,) or (m, k), finite and >= 0 (errors name the index)."""
    P = np.array(P, dtype=float)
    if P.ndim not in ndim or P.shape[0] != m:
        shapes = " or ".join([f"({m},)", f"({m}, k)"][: len(ndim)])
        raise ValueError(f"{name} must be bin masses of shape {shapes}, got shape {P.shape}")
    bad = ~np.isfinite(P) | (P < 0)
    if np.any(bad):
        k = tuple(int(v) for v in np.argwhere(bad)[0])
        idx = k[0] if len(k) == 1 else k
        raise ValueError(f"{name} must be finite and non-negative (bin masses), got "
                         f"{float(P[k])!r} at index {idx}")
    return P


def uniform_grid(lo: float, hi: float, n_bins: int) -> np.ndarray:
    """Uniform bin edges covering [lo, hi] with ``n_bins`` bins and 0 as an edge.

    The bin width is h = (hi - lo) / n_bins; when lo < 0 < hi, lo and hi are moved outwards
    by less than one bin so that 0 falls on an edge (the grid then has n_bins or
    n_bins + 1 bins).

    Returns
    -------
    (M+1,) ndarray
        Bin edges (units of xi).
    """
    lo, hi, n_bins = float(lo), float(hi), int(n_bins)
    if not hi > lo:
        raise ValueError(f"hi must be > lo, got lo={lo!r}, hi={hi!r}")
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    h = (hi - lo) / n_bins
    if lo < 0 < hi:
        k_lo, k_hi = math.floor(lo / h + 1e-9), math.ceil(hi / h - 1e-9)
        return h * np.arange(k_lo, k_hi + 1, dtype=float)
    return np.linspace(lo, hi, n_bins + 1)


def to_density(P, grid) -> np.ndarray:
    """Bin masses (M,) or (M, k) -> piecewise-constant density values (mass / bin width)."""
    return np.asarray(P, dtype=float) / np.diff(np.asarray(grid, dtype=float)).reshape(
        (-1,) + (1,) * (np.ndim(P) - 1))


def histogram_masses(samples, grid) -> Tuple[np.ndarray, float, float]:
    """Bin masses of samples on ``grid``.

    Returns
    -------
    P : (M,) ndarray
    lost_low, lost_high : float
        Fractions of the samples below grid[0] / above grid[-1].
    """
    x = np.asarray(samples, dtype=float).ravel()
    e = np.asarray(grid, dtype=float)
    if x.size == 0:
        raise ValueError("samples must not be empty")
    counts = np.histogram(x, e)[0].astype(float)
    n = float(x.size)
    return counts / n, float(np.sum(x < e[0])) / n, float(np.sum(x > e[-1])) / n


def mass_above(P, grid, x: float = 0.0) -> np.ndarray:
    """Mass of the piecewise-uniform PDF above x (a bin straddling x is split pro rata)."""
    e = np.asarray(grid, dtype=float)
    frac = np.clip((e[1:] - x) / np.diff(e), 0.0, 1.0)
    return np.tensordot(frac, np.asarray(P, dtype=float), axes=(0, 0))


def positive_moment(P, grid) -> np.ndarray:
    """E[xi^+] = int_0^inf xi p(xi) dxi of the piecewise-uniform PDF (exact)."""
    e = np.asarray(grid, dtype=float)
    a, b = np.clip(e[:-1], 0, None), np.clip(e[1:], 0, None)
    w = (b * b - a * a) / (2.0 * np.diff(e))       # int over the positive part of the bin of x / h
    return np.tensordot(w, np.asarray(P, dtype=float), axes=(0, 0))


# --------------------------------------------------------------------------------------
def _is_deterministic(br, length: float) -> bool:
    return br.w <= 1e-13 * br.s * length


def _column_cdfs(edges, br_c, br_v, cols: slice) -> np.ndarray:
    """C (M+1, n): the cdf at every edge of the mass of each source bin in ``cols``."""
    hb = np.diff(edges)
    x0, x1 = edges[:-1][cols], edges[1:][cols]
    C = np.zeros((edges.size, x0.size))
    e = edges[:, None]
    for br, a, b in ((br_v, x0, np.minimum(x1, 0.0)), (br_c, np.maximum(x0, 0.0), x1)):
        ln = b - a
        has = ln > 0
        if not np.any(has):
            continue
        idx = np.nonzero(has)[0]
        a, b, ln = a[has], b[has], ln[has]
        if _is_deterministic(br, ln.min()):
            # deterministic map x -> s x + b: fraction of the piece mapped below e
            piece = np.clip((e - br.b) / br.s, a, b) - a
        else:
            ua = (e - br.s * a - br.b) / br.w
            ub = (e - br.s * b - br.b) / br.w
            piece = (br.w / br.s) * (std_int_cdf0(ua, br.nu) - std_int_cdf0(ub, br.nu))
            piece = np.clip(piece, 0.0, ln)
        C[:, idx] += piece / hb[cols][has]
    # cdf of each column must be monotone and within [0, 1]; enforce against rounding
    np.maximum.accumulate(C, axis=0, out=C)
    np.clip(C, 0.0, 1.0, out=C)
    return C


def dense_transfer(edges: np.ndarray, br_c, br_v, chunk_elems: int = 4_000_000):
    """Dense transfer matrix of one step (the reference implementation).

    Parameters
    ----------
    edges : (M+1,) ndarray
        Bin edges (any strictly increasing grid).
    br_c, br_v : Branch
        Branch parameters (``s``, ``b``, ``w``, ``nu``); a source x > 0 uses ``br_c``.
    chunk_elems : int
        Work-array size (columns are processed in chunks).

    Returns
    -------
    W : (M, M) ndarray
        ``W[j, i]``: probability that the mass of source bin i ends in target bin j.
    lost_low, lost_high : (M,) ndarray
        Probability that it leaves the grid below / above.
    """
    M = edges.size - 1
    W = np.empty((M, M))
    lost_lo = np.empty(M)
    lost_hi = np.empty(M)
    chunk = max(1, chunk_elems // (M + 1))
    for start in range(0, M, chunk):
        sl = slice(start, min(M, start + chunk))
        C = _column_cdfs(edges, br_c, br_v, sl)
        W[:, sl] = np.diff(C, axis=0)
        lost_lo[sl] = C[0]
        lost_hi[sl] = 1.0 - C[-1]
    return W, lost_lo, lost_hi


# --------------------------------------------------------------------------------------
def _smoothstep(x):
    """C-infinity step: 0 for x <= 0, 1 for x >= 1."""
    x = np.clip(x, 0.0, 1.0)
    with np.errstate(divide="ignore", over="ignore"):
        f0 = np.where(x > 0, np.exp(-1.0 / np.where(x > 0, x, 1.0)), 0.0)
        f1 = np.where(x < 1, np.exp(-1.0 / np.where(x < 1, 1.0 - x, 1.0)), 0.0)
    return f0 / (f0 + f1)


def _window(u):
    """chi(u): 1 within _FLAT pushed bins of the piece [0, 1], 0 beyond _FLAT + _EDGE."""
    dist = np.maximum(np.maximum(-u, u - 1.0), 0.0)
    return _smoothstep((_FLAT + _EDGE - dist) / _EDGE)


def _lagrange(values, p, lo, order=6):
    """Interpolate lattice values (index 0 at lattice point ``lo``) at positions p."""
    half = order // 2
    base = np.floor(p).astype(np.int64) - (half - 1)
    t = p - base                                 # position inside the stencil, in [half-1, half)
    out = 0.0
    for k in range(order):
        wk = np.ones_like(t)
        for m in range(order):
            if m != k:
                wk = wk * (t - m) / (k - m)
        idx = base + k - lo
        out = out + (wk[:, None] if values.ndim == 2 else wk) * values[idx]
    return out


def _branch_cdf(Pb, e0, h, edges, br):
    """cdf at every edge of the mass Pb (n, K) of consecutive source bins from e0 (one branch).

    Returns C (M+1, K): the exact deterministic push-forward, plus the fluctuation residual
    summed exactly near each piece and by FFT away from it (module docstring).
    """
    n = Pb.shape[0]
    sh = br.s * h
    wide = br.w >= _WIDE * sh
    L = _WIDE_L if wide else _NARROW_L
    u = (edges - (br.s * e0 + br.b)) / sh            # (M+1,) target edges in pushed bins
    # deterministic part: exact cumulative mass of the pushed piecewise-uniform density
    k = np.floor(u).astype(np.int64)
    cum = np.vstack([np.zeros((1, Pb.shape[1])), np.cumsum(Pb, axis=0)])
    kc = np.clip(k, 0, n - 1)
    C = np.where((k >= n)[:, None], cum[-1], cum[kc] + np.clip(u - kc, 0, 1)[:, None] * Pb[kc])
    C = np.where((k < 0)[:, None], 0.0, C)
    if _is_deterministic(br, h):
        return C
    if wide:            # Lam smooth on the lattice scale: all of it in the far part
        C[:] = 0.0
    # near part: R chi summed over the pieces within _FLAT + _EDGE bins of each edge;
    # piece k + m sits at u - k - m = f - m, so I0 at (f - m) a serves offsets m and m - 1
    reach = int(math.ceil(_FLAT + _EDGE)) + 1
    f = u - k
    a = sh / br.w
    if not wide:
        i0 = [std_int_cdf0((f - m) * a, br.nu) for m in range(-reach, reach + 2)]
        for j, m in enumerate(range(-reach, reach + 1)):
            i = k + m
            ok = (i >= 0) & (i < n)
            um = f - m
            lam = np.clip((i0[j] - i0[j + 1]) / a, 0.0, 1.0)
            val = np.where(ok, (lam - np.clip(um, 0.0, 1.0)) * _window(um), 0.0)
            C = C + val[:, None] * Pb[np.clip(i, 0, n - 1)]
    # far part: R (1 - chi) on a lattice L times finer than the pushed bins, one FFT
    p = u * L
    p_lo, p_hi = int(math.floor(p.min())) - 3, int(math.floor(p.max())) + 4
    r = np.arange(p_lo - L * (n - 1) - L, p_hi + 1)
    i0 = std_int_cdf0(r * (sh / (L * br.w)), br.nu)        # I0 on the lattice, reused shifted
    ur = r[L:] / L
    lam = np.clip((i0[L:] - i0[:-L]) * (br.w / sh), 0.0, 1.0)
    if not wide:
        lam = (lam - np.clip(ur, 0.0, 1.0)) * (1.0 - _window(ur))
    U = np.zeros((L * (n - 1) + 1, Pb.shape[1]))
    U[::L] = Pb
    far = signal.fftconvolve(U, lam[:, None], mode="valid", axes=0)   # lattice p_lo..p_hi
    return C + _lagrange(far, p, p_lo)


def fft_transfer(edges: np.ndarray, br_c, br_v, P: np.ndarray):
    """One step of bin masses on a uniform grid in O(M log M) (module docstring).

    Parameters
    ----------
    edges : (M+1,) ndarray
        Uniform bin edges (see :func:`is_uniform`).
    br_c, br_v : Branch
        Branch parameters; a source x > 0 uses ``br_c``.
    P : (M,) or (M, K) ndarray
        Non-negative bin masses.

    Returns
    -------
    P_new : like P
    lost_low, lost_high : float or (K,) ndarray
    """
    squeeze = P.ndim == 1
    Pm = P.reshape(P.shape[0], -1)
    M = edges.size - 1
    h = (edges[-1] - edges[0]) / M
    C = np.zeros((M + 1, Pm.shape[1]))
    k0 = int(np.searchsorted(edges, 0.0, side="left"))       # first edge >= 0
    on_edge = k0 <= M and edges[k0] == 0.0
    nv = k0 if (on_edge or k0 == 0) else k0 - 1                # bins entirely <= 0
    nc0 = min(k0, M)                                           # first bin entirely >= 0
    if nv > 0:
        C += _branch_cdf(Pm[:nv], edges[0], h, edges, br_v)
    if nc0 < M:
        C += _branch_cdf(Pm[nc0:], edges[nc0], h, edges, br_c)
    if nv < nc0:                                               # the bin straddling 0
        C += _column_cdfs(edges, br_c, br_v, slice(nv, nc0)) @ Pm[nv:nc0]
    total = Pm.sum(axis=0)
    np.maximum.accumulate(C, axis=0, out=C)
    C = np.clip(C, 0.0, total)
    out, lo, hi = np.diff(C, axis=0), C[0], total - C[-1]
    if squeeze:
        return out[:, 0], float(lo[0]), float(hi[0])
    return out, lo, hi
