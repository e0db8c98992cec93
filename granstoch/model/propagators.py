"""Propagators of the overlap PDF: Chapman-Kolmogorov steps and the master equation.

Discretisation (shared by both)
-------------------------------
``grid`` is an array of M+1 strictly increasing bin edges (uniform spacing is what the
benchmarks use; 0 should be an edge so that the c/v branches and the gap at xi = 0 are
resolved, see :func:`uniform_grid`).  A PDF is represented by its **bin masses**
``P`` (M,) (probability per bin, not density; :func:`to_density` converts), read as a
density that is uniform inside each bin.  Mass beyond the grid is never dropped: every
operation returns it as ``lost_low`` (below grid[0]) and ``lost_high`` (above grid[-1]),
and ``P.sum() + lost_low + lost_high`` equals the input mass to rounding.

Chapman-Kolmogorov matrix (seed Eq. 9)
--------------------------------------
``W[j, i]`` = probability that mass spread uniformly over source bin i ends in target bin j,
``(1/h_i) int_{bin i} [F(e_{j+1}|x) - F(e_j|x)] dx``.  Because the mean line is linear in
x within a branch and the width does not depend on x, the source average has a closed form
through the integrated t cdf (``granstoch.kernel.std_int_cdf0``): no quadrature and no
smearing.  Consequences: columns sum to exactly 1 minus what leaves the grid; all entries are
>= 0; for a width far below the bin width (gamma -> 0) the step tends to the exact shift of
the piecewise-uniform density (linear splitting between two bins), and at gamma = 0 it is the
identity; an affine kernel shifts the piecewise-uniform PDF exactly.

Master equation (seed Eq. 10) -- what the generator is, physically
------------------------------------------------------------------
With the self-similar kernel (width V_s gamma, i.e. proportional to the step, not to its
square root) the literal rate ``T = lim W / dphi`` degenerates.  Splitting a step into n
sub-steps shrinks the accumulated spread by n^(1 - 1/alpha) (alpha = min(nu, 2): sqrt(n) for
q < 5/3, where the variance is finite; n^(1 - 1/nu) for 5/3 <= q < 2), so for q < 2 the
continuum generator is pure drift d xi / d gamma = A_s xi + B_s (a Liouville equation); q = 2
(Cauchy, nu = 1) is the only self-similar stable case, and for q > 2 the jump rate diverges.
Two generators are therefore offered:

* ``h=None`` (default, q_c, q_v < 2 only, i.e. E|Z| finite): the exact derivative
  ``dM/dgamma`` at gamma = 0 of the *discretised* CK matrix.  It is tridiagonal: mass leaves
  bin i across an edge at rate ``E[(v + V Z)^+] / h_i`` (upwards) resp. ``E[(v + V Z)^-] / h_i``
  (downwards) with v the drift at that edge -- an upwind finite-volume scheme for the drift
  whose grid-scale diffusion (~ V E|Z| h / 2) is the footprint of the fluctuations; it
  converges to pure transport as h -> 0.  One CK step and the master equation agree to
  O(gamma^2) (tested).  Convergence of (M(d) - I)/d to it is slow (~ d^(nu-1)) when q is
  close to 2.
* ``h > 0``: the generator ``G_h = (M(h) - I) / h`` of the CK chain with reference step h
  (e.g. the protocol's gamma).  ``exp(Gamma G_h) = sum_n Poisson(n; Gamma/h) M(h)^n`` exactly:
  compression steps of size h arriving as a Poisson process.  This keeps the measured
  fluctuations and is defined for every q.

Mass that leaves the grid is kept in two absorbing states appended to the state vector, so
the master equation also conserves probability exactly (up to integrator error, reported).
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import integrate, sparse
from scipy.sparse.linalg import expm_multiply

from ..errors import GranstochError
from .kernel import TransitionKernel, fit_kernel
from .qgaussian import check_gamma, std_int_cdf0, std_positive_part_mean
from .statistics import as_transitions

__all__ = [
    "Propagated", "PathPrediction", "PdfComparison",
    "uniform_grid", "to_density", "histogram_masses", "mass_above", "positive_moment",
    "ChapmanKolmogorov", "MasterEquation", "rescale_matrix",
    "propagate_path", "monte_carlo_path", "compare_pdfs", "predict_step",
]


# --------------------------------------------------------------------------------------
def _check_grid(grid):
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
        raise ValueError(f"grid edges must be strictly increasing, got grid[{k}]={float(e[k])!r} "
                         f">= grid[{k + 1}]={float(e[k + 1])!r}")
    e.setflags(write=False)
    return e


def uniform_grid(lo, hi, n_bins):
    """Uniform bin edges covering [lo, hi] with ``n_bins`` bins and 0 as an edge when lo < 0 < hi.

    The bin width is h = (hi - lo) / n_bins; lo and hi are moved outwards by less than one bin
    so that 0 falls on an edge (the grid then has n_bins or n_bins + 1 bins).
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


def to_density(P, grid):
    """Bin masses -> piecewise-constant density values (mass / bin width)."""
    return np.asarray(P, dtype=float) / np.diff(np.asarray(grid, dtype=float)).reshape((-1,) + (1,) * (np.ndim(P) - 1))


def histogram_masses(samples, grid):
    """Bin masses of samples on ``grid``: (P (M,), lost_low, lost_high), all fractions of the total."""
    x = np.asarray(samples, dtype=float).ravel()
    e = np.asarray(grid, dtype=float)
    if x.size == 0:
        raise ValueError("samples must not be empty")
    counts = np.histogram(x, e)[0].astype(float)
    lo = float(np.sum(x < e[0]))
    hi = float(np.sum(x > e[-1]))
    n = float(x.size)
    return counts / n, lo / n, hi / n


def mass_above(P, grid, x=0.0):
    """Mass of the piecewise-uniform PDF above x (a bin straddling x is split pro rata)."""
    e = np.asarray(grid, dtype=float)
    frac = np.clip((e[1:] - x) / np.diff(e), 0.0, 1.0)
    return np.tensordot(frac, np.asarray(P, dtype=float), axes=(0, 0))


def positive_moment(P, grid):
    """E[xi^+] = int_0^inf xi p(xi) dxi of the piecewise-uniform PDF (exact, bin straddling 0 split)."""
    e = np.asarray(grid, dtype=float)
    a, b = np.clip(e[:-1], 0, None), np.clip(e[1:], 0, None)
    w = (b * b - a * a) / (2.0 * np.diff(e))       # int over the positive part of the bin of x / h
    return np.tensordot(w, np.asarray(P, dtype=float), axes=(0, 0))


def _check_P(P, m, name="P", ndim=(1, 2)):
    P = np.array(P, dtype=float)
    if P.ndim not in ndim or P.shape[0] != m:
        shapes = " or ".join([f"({m},)", f"({m}, k)"][: len(ndim)])
        raise ValueError(f"{name} must be bin masses of shape {shapes}, got shape {P.shape}")
    bad = ~np.isfinite(P) | (P < 0)
    if np.any(bad):
        k = tuple(int(v) for v in np.argwhere(bad)[0])
        idx = k[0] if len(k) == 1 else k
        raise ValueError(f"{name} must be finite and non-negative (bin masses), got {float(P[k])!r} "
                         f"at index {idx}")
    return P


def _check_int(name, value, minimum):
    """An integer >= minimum (bool, non-integral and non-finite values are refused, named)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer, float, np.floating)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if isinstance(value, (float, np.floating)) and not (math.isfinite(value) and float(value).is_integer()):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def _check_max_loss(max_loss):
    if max_loss is None:
        return None
    try:
        v = float(max_loss)
    except (TypeError, ValueError):
        raise TypeError(f"max_loss must be a real number or None, got {max_loss!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"max_loss must be finite and >= 0 (or None), got {max_loss!r}")
    return v


def _readonly(*arrays):
    for a in arrays:
        a.setflags(write=False)
    return arrays


@dataclass(frozen=True)
class Propagated:
    """Result of a propagation: bin masses and the mass that left the grid during it.

    P : (M,) or (M, k) bin masses; lost_low, lost_high : float or (k,) mass that left below
    grid[0] / above grid[-1]; info : dict (method, wall time, clipped_mass, ...).
    """

    P: np.ndarray
    lost_low: object
    lost_high: object
    info: dict = field(default_factory=dict)

    @property
    def total(self):
        """Mass on the grid plus mass that left it (equals the input mass)."""
        return self.P.sum(axis=0) + self.lost_low + self.lost_high


# --------------------------------------------------------------------------------------
def _branches_for(kernel, gamma):
    return kernel.branch("c", gamma), kernel.branch("v", gamma)


def _transfer(edges, br_c, br_v, chunk_elems=4_000_000):
    """Dense transfer matrix W (M, M) and lost_low, lost_high (M,) for branch parameters.

    br_*: objects with s (slope), b (offset), w (width), nu; source x > 0 uses br_c.
    """
    M = edges.size - 1
    hb = np.diff(edges)
    x0, x1 = edges[:-1], edges[1:]
    W = np.empty((M, M))
    lost_lo = np.empty(M)
    lost_hi = np.empty(M)
    chunk = max(1, chunk_elems // (M + 1))
    e = edges[:, None]
    for start in range(0, M, chunk):
        sl = slice(start, min(M, start + chunk))
        C = np.zeros((M + 1, sl.stop - sl.start))
        for br, a, b in ((br_v, x0[sl], np.minimum(x1[sl], 0.0)), (br_c, np.maximum(x0[sl], 0.0), x1[sl])):
            ln = b - a
            has = ln > 0
            if not np.any(has):
                continue
            cols = np.nonzero(has)[0]
            a, b, ln = a[has], b[has], ln[has]
            if br.w <= 1e-13 * br.s * ln.min():
                # deterministic map x -> s x + b: fraction of the piece mapped below e
                piece = np.clip((e - br.b) / br.s, a, b) - a
            else:
                ua = (e - br.s * a - br.b) / br.w
                ub = (e - br.s * b - br.b) / br.w
                piece = (br.w / br.s) * (std_int_cdf0(ua, br.nu) - std_int_cdf0(ub, br.nu))
                piece = np.clip(piece, 0.0, ln)
            C[:, cols] += piece / hb[sl][has]
        # cdf of each column must be monotone and within [0, 1]; enforce against rounding
        np.maximum.accumulate(C, axis=0, out=C)
        np.clip(C, 0.0, 1.0, out=C)
        W[:, sl] = np.diff(C, axis=0)
        lost_lo[sl] = C[0]
        lost_hi[sl] = 1.0 - C[-1]
    return W, lost_lo, lost_hi


@dataclass(frozen=True)
class _Det:
    s: float
    b: float
    w: float = 0.0
    nu: float = 1.0


def rescale_matrix(grid, factor):
    """Transfer matrix of the deterministic map xi -> factor * xi on ``grid`` (factor > 0).

    Used between compression steps: xi scaled by x_bar(phi) becomes xi / (1 + gamma) when
    rescaled by x_bar(phi + dphi) = (1 + gamma) x_bar(phi).  Returns (W, lost_low, lost_high).
    """
    factor = float(factor)
    if not factor > 0:
        raise ValueError(f"factor must be > 0, got {factor!r}")
    e = _check_grid(grid)
    d = _Det(s=factor, b=0.0)
    return _transfer(e, d, d)


def _cache_key(x):
    """gamma (or factor) rounded to 13 significant digits: steps along a path whose gammas agree
    to ~1e-13 (round-off of phi differences) share one matrix instead of rebuilding it."""
    return float(f"{float(x):.12e}")


class _GridPropagator:
    def __init__(self, kernel, grid):
        if not isinstance(kernel, TransitionKernel):
            raise TypeError(f"kernel must be a TransitionKernel, got {type(kernel).__name__}")
        self.kernel = kernel
        self.grid = _check_grid(grid)
        self.M = self.grid.size - 1
        self._rescale_cache = {}

    @property
    def centres(self):
        return 0.5 * (self.grid[1:] + self.grid[:-1])

    def rescale(self, P, factor):
        """Apply xi -> factor * xi to bin masses P (see :func:`rescale_matrix`)."""
        P = _check_P(P, self.M)
        key = _cache_key(factor)
        if key not in self._rescale_cache:
            if len(self._rescale_cache) > 8:
                self._rescale_cache.clear()
            # read-only: the cache is shared by every later call
            self._rescale_cache[key] = _readonly(*rescale_matrix(self.grid, key))
        W, lo, hi = self._rescale_cache[key]
        return Propagated(W @ P, lo @ P, hi @ P, {"method": "rescale", "factor": key})


class ChapmanKolmogorov(_GridPropagator):
    """One compression step of the overlap PDF by seed Eq. 9 on a grid (see module docstring).

    Parameters
    ----------
    kernel : TransitionKernel
    grid : array_like (M+1,) bin edges

    Examples
    --------
    >>> ck = ChapmanKolmogorov(kernel, uniform_grid(-3, 6, 900))
    >>> out = ck.step(P, 0.01)      # out.P bin masses, out.lost_low / out.lost_high
    """

    def __init__(self, kernel, grid, cache_size=8):
        super().__init__(kernel, grid)
        self._cache = {}
        self._cache_size = _check_int("cache_size", cache_size, 1)

    def matrix(self, gamma):
        """(W (M, M), lost_low (M,), lost_high (M,)) for step gamma >= 0; W[j, i]: bin i -> bin j."""
        g = _cache_key(check_gamma(gamma, allow_zero=True))
        if g in self._cache:
            return self._cache[g]
        if g == 0.0:
            out = (np.eye(self.M), np.zeros(self.M), np.zeros(self.M))
        else:
            out = _transfer(self.grid, *_branches_for(self.kernel, g))
        # read-only: the cached arrays are returned to every later caller and used by step()
        out = _readonly(*out)
        if len(self._cache) >= self._cache_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[g] = out
        return out

    def step(self, P, gamma, max_loss=None):
        """Propagate bin masses P (M,) or (M, k) by one CK step of scaled strain increment gamma.

        Parameters
        ----------
        P : array_like, non-negative bin masses
        gamma : float >= 0 (0: identity)
        max_loss : float, optional
            Raise GranstochError if more than this mass leaves the grid.

        Returns
        -------
        Propagated
        """
        P = _check_P(P, self.M)
        max_loss = _check_max_loss(max_loss)
        t0 = time.perf_counter()
        W, lo, hi = self.matrix(gamma)
        out = Propagated(W @ P, lo @ P, hi @ P, {"method": "ck", "gamma": float(gamma),
                                                  "wall_time": time.perf_counter() - t0})
        _check_loss(out, max_loss)
        return out


def _check_loss(out, max_loss):
    if max_loss is not None:
        lost = np.max(np.asarray(out.lost_low) + np.asarray(out.lost_high))
        if lost > max_loss:
            raise GranstochError(f"{lost:.3g} of the mass left the grid (max_loss={max_loss!r}); widen the grid")


class MasterEquation(_GridPropagator):
    """Master equation dP/dgamma = G P (seed Eq. 10) on a grid (see module docstring).

    Parameters
    ----------
    kernel : TransitionKernel
    grid : array_like (M+1,) bin edges
    h : float or None
        None: generator = dM/dgamma at 0 of the CK matrix (requires q_s < 2 on branches
        with V_s > 0).  h > 0: generator (M(h) - I)/h of the CK chain with step h.

    Attributes
    ----------
    generator : scipy.sparse.csc_matrix (M+2, M+2): columns are sources; rows M and M+1 are
        the absorbing states 'left below the grid' and 'left above the grid'.
    """

    def __init__(self, kernel, grid, h=None):
        super().__init__(kernel, grid)
        if h is None:
            self.h = None
            self.generator = self._derivative_generator()
        else:
            h = float(h)
            if not (math.isfinite(h) and h > 0):
                raise ValueError(f"h must be > 0 or None, got {h!r}")
            self.h = h
            W, lo, hi = _transfer(self.grid, *_branches_for(kernel, h))
            M = self.M
            G = np.zeros((M + 2, M + 2))
            G[:M, :M] = (W - np.eye(M)) / h
            G[M, :M] = lo / h
            G[M + 1, :M] = hi / h
            self.generator = sparse.csc_matrix(G)
        # read-only: a modified generator would silently change every later integration
        _readonly(self.generator.data, self.generator.indices, self.generator.indptr)

    def _rates(self, x, branch):
        k = self.kernel
        if branch == "c":
            v, V, nu = k.A_c * x + k.B_c, k.V_c, k.nu_c
        else:
            v, V, nu = k.a_v * x + k.B_v, k.V_v, k.nu_v
        if V == 0:
            return np.maximum(v, 0.0), np.maximum(-v, 0.0)
        if nu <= 1.0:
            raise ValueError(
                f"q_{branch}={getattr(k, 'q_' + branch)!r} >= 2: the rate lim W/dphi of the self-similar kernel "
                "is infinite on the grid (E|Z| diverges); pass h=<reference step> to MasterEquation")
        return V * std_positive_part_mean(v / V, nu), V * std_positive_part_mean(-v / V, nu)

    def _derivative_generator(self):
        e, M = self.grid, self.M
        hb = np.diff(e)
        lower, upper = e[:-1], e[1:]
        # branch of the source side adjacent to each edge of a bin
        up = np.where(upper > 0, self._rates(upper, "c")[0], self._rates(upper, "v")[0]) / hb
        down = np.where(lower >= 0, self._rates(lower, "c")[1], self._rates(lower, "v")[1]) / hb
        idx = np.arange(M)
        rows = np.concatenate([np.where(idx < M - 1, idx + 1, M + 1), np.where(idx > 0, idx - 1, M), idx])
        cols = np.concatenate([idx, idx, idx])
        vals = np.concatenate([up, down, -(up + down)])
        return sparse.csc_matrix((vals, (rows, cols)), shape=(M + 2, M + 2))

    def integrate(self, P, gamma_total, method="expm", n_steps=1, rtol=1e-8, atol=1e-12,
                  ivp_method="BDF", max_loss=None):
        """Integrate the master equation over gamma_total (>= 0) starting from bin masses P.

        Parameters
        ----------
        P : (M,) or (M, k) non-negative bin masses
        gamma_total : float >= 0
        method : {'expm', 'ivp'}
            'expm': scipy.sparse.linalg.expm_multiply (n_steps equal sub-intervals);
            'ivp': scipy.integrate.solve_ivp with ``ivp_method``, rtol, atol and the sparse
            generator as Jacobian (n_steps sub-intervals, each restarted).
        n_steps : int >= 1
        max_loss : float, optional (see ChapmanKolmogorov.step)

        Returns
        -------
        Propagated; info holds 'clipped_mass' (negative round-off set to zero; reported, a
        loose ivp tolerance shows up here), 'nfev' for ivp, 'wall_time'.
        """
        P = _check_P(P, self.M)
        g = float(check_gamma(gamma_total, allow_zero=True))
        n_steps = _check_int("n_steps", n_steps, 1)
        max_loss = _check_max_loss(max_loss)
        t0 = time.perf_counter()
        squeeze = P.ndim == 1
        Y = np.vstack([P.reshape(self.M, -1), np.zeros((2, 1 if squeeze else P.shape[1]))])
        dt = g / n_steps
        nfev = 0
        if g > 0:
            G = self.generator
            if method == "expm":
                for _ in range(n_steps):
                    Y = expm_multiply(G * dt, Y)
            elif method == "ivp":
                Gd = G.toarray() if ivp_method in ("LSODA",) else G
                cols = []
                for j in range(Y.shape[1]):
                    y = Y[:, j]
                    for _ in range(n_steps):
                        sol = integrate.solve_ivp(lambda t, yy: G @ yy, (0.0, dt), y, method=ivp_method,
                                                  jac=Gd, rtol=rtol, atol=atol, t_eval=[dt])
                        if not sol.success:
                            raise GranstochError(f"solve_ivp failed: {sol.message}")
                        y = sol.y[:, -1]
                        nfev += sol.nfev
                    cols.append(y)
                Y = np.column_stack(cols)
            else:
                raise ValueError(f"method must be 'expm' or 'ivp', got {method!r}")
        neg = Y < 0
        clipped = float(-Y[neg].sum())
        Y[neg] = 0.0
        if clipped > 1e-10:
            warnings.warn(f"master equation produced {clipped:.3g} of negative mass (set to 0); "
                          "tighten the integrator tolerance", RuntimeWarning, stacklevel=2)
        Pn, lo, hi = Y[: self.M], Y[self.M], Y[self.M + 1]
        if squeeze:
            Pn, lo, hi = Pn[:, 0], float(lo[0]), float(hi[0])
        out = Propagated(Pn, lo, hi, {"method": method, "gamma": g, "n_steps": n_steps,
                                      "clipped_mass": clipped, "nfev": nfev, "h": self.h,
                                      "wall_time": time.perf_counter() - t0})
        _check_loss(out, max_loss)
        return out

    def step(self, P, gamma, **kw):
        """Alias of :meth:`integrate` so both propagators share ``step(P, gamma)``."""
        return self.integrate(P, gamma, **kw)


# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PathPrediction:
    """Prediction along a compression path phis[0] < phis[1] < ...

    P (n_phi, M) bin masses (xi scaled by x_bar(phi) when rescaled), gammas (n_phi - 1,),
    Z (n_phi,) = 6 (mass at xi > 0 + mass lost above the grid), positive_moment (n_phi,)
    = E[xi^+] on the grid, pressure_moment (n_phi,) = x_bar(phi) E[xi^+] (x_bar = A (phi -
    phi_J)), cumulative lost_low / lost_high (n_phi,).  For a periodic 2D Delaunay
    triangulation (3N edges), p / k_n ~= 3 N d / (2 L^2) * pressure_moment with d the mean
    contact distance (~ sigma_bar = 1) -- see :func:`pressure_from_moment`.  Z counts every
    contact edge (rattlers are not removed, unlike Packing.coordination).
    """

    phis: np.ndarray
    gammas: np.ndarray
    P: np.ndarray
    Z: np.ndarray
    positive_moment: np.ndarray
    pressure_moment: np.ndarray
    lost_low: np.ndarray
    lost_high: np.ndarray
    grid: np.ndarray


def pressure_from_moment(pressure_moment, n, box, d_mean=1.0):
    """p / k_n ~= 3 n d_mean pressure_moment / (2 box^2) (3n Delaunay edges, linear springs)."""
    return 3.0 * n * d_mean * np.asarray(pressure_moment) / (2.0 * box * box)


def _check_path(phis, phi_j):
    phis = np.asarray(phis, dtype=float)
    if phis.ndim != 1 or phis.size < 1:
        raise ValueError(f"phis must be a non-empty 1-d array, got shape {phis.shape}")
    if np.any(np.diff(phis) < 0):
        raise ValueError("phis must be non-decreasing (compression)")
    if not np.all(phis > phi_j):
        raise ValueError(f"every phi must be > phi_j={phi_j!r}, got min {phis.min()!r}")
    return phis, np.diff(phis) / (phis[:-1] - phi_j)


def propagate_path(propagator, P0, phis, phi_j, A=1.0, rescale=True, **step_kw):
    """Predict the PDF along a compression path with CK steps or the master equation.

    Each step k uses gamma_k = (phi_{k+1} - phi_k)/(phi_k - phi_J), then (rescale=True)
    rescales xi to the new mean overlap: xi -> xi / (1 + gamma_k), because
    x_bar(phi_{k+1}) / x_bar(phi_k) = 1 + gamma_k for x_bar = A (phi - phi_J).

    Parameters
    ----------
    propagator : ChapmanKolmogorov or MasterEquation
    P0 : (M,) bin masses at phis[0]
    phis : (n_phi,) area fractions
    phi_j : float
    A : float
        Amplitude of x_bar = A (phi - phi_J) (only scales pressure_moment).
    rescale : bool
        False keeps xi in units of x_bar(phis[0]) (then the kernel is, strictly, used in the
        wrong units after the first step; for tests only).

    Returns
    -------
    PathPrediction
    """
    phis, gammas = _check_path(phis, float(phi_j))
    P = _check_P(P0, propagator.M)
    if P.ndim != 1:
        raise ValueError("propagate_path takes a single PDF (M,)")
    grid = propagator.grid
    Ps, lo, hi = [P], [0.0], [0.0]
    for g in gammas:
        out = propagator.step(P, g, **step_kw)
        P, l_, h_ = out.P, lo[-1] + out.lost_low, hi[-1] + out.lost_high
        if rescale:
            r = propagator.rescale(P, 1.0 / (1.0 + g))
            P, l_, h_ = r.P, l_ + r.lost_low, h_ + r.lost_high
        Ps.append(P)
        lo.append(l_)
        hi.append(h_)
    Ps = np.array(Ps)
    lo, hi = np.array(lo), np.array(hi)
    units = A * (phis - phi_j) if rescale else np.full(phis.shape, A * (phis[0] - phi_j))
    mom = np.array([positive_moment(p, grid) for p in Ps])
    Z = 6.0 * (np.array([mass_above(p, grid, 0.0) for p in Ps]) + (hi if grid[-1] > 0 else 0.0))
    return PathPrediction(phis=phis, gammas=gammas, P=Ps, Z=Z, positive_moment=mom,
                          pressure_moment=units * mom, lost_low=lo, lost_high=hi, grid=grid)


def monte_carlo_path(kernel, samples, phis, phi_j, rng, rescale=True):
    """Monte-Carlo propagation of overlap samples along a path (independent of any grid).

    Returns a list of n_phi arrays of samples (the first is a copy of ``samples``).
    """
    phis, gammas = _check_path(phis, float(phi_j))
    x = np.array(samples, dtype=float)
    bad = ~np.isfinite(x)
    if np.any(bad):
        k = tuple(int(v) for v in np.argwhere(bad)[0])
        idx = k[0] if len(k) == 1 else k
        raise ValueError(f"samples must be finite, got {float(x[k])!r} at index {idx}")
    out = [x.copy()]
    for g in gammas:
        x = kernel.sample(x, g, rng)
        if rescale:
            x = x / (1.0 + g)
        out.append(x)
    return out


# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PdfComparison:
    """L1 distance (sum of |mass differences| over bins and the two out-of-grid masses,
    = int |p - m| dxi at the grid resolution, in [0, 2]) and KS distance (sup |F_p - F_m|)."""

    l1: float
    ks: float
    n_measured: int


def compare_pdfs(predicted, measured, grid, kind="masses"):
    """Distances between a predicted PDF and a measured one.

    Parameters
    ----------
    predicted : Propagated or (M,) bin masses (total mass incl. out-of-grid taken as given)
    measured : (M,) bin masses (kind='masses', normalised to 1) or 1-d samples (kind='samples',
        e.g. the xi_after of a Transitions).
    grid : (M+1,) bin edges

    Returns
    -------
    PdfComparison.  KS is exact for the piecewise-uniform prediction: against masses it is
    the max over edges; against samples the prediction's cdf is evaluated at every sample and
    compared with both one-sided limits of the empirical cdf.
    """
    e = _check_grid(grid)
    if isinstance(predicted, Propagated):
        p, plo, phi_ = predicted.P, float(predicted.lost_low), float(predicted.lost_high)
        for name, v in (("predicted.lost_low", plo), ("predicted.lost_high", phi_)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
    else:
        p, plo, phi_ = predicted, 0.0, 0.0
    p = _check_P(p, e.size - 1, name="predicted", ndim=(1,))
    Fp_edges = plo + np.concatenate([[0.0], np.cumsum(p)])
    if kind == "masses":
        m = _check_P(measured, p.shape[0], name="measured", ndim=(1,))
        if not m.sum() > 0:
            raise ValueError("measured bin masses must not all be zero")
        m = m / m.sum()
        l1 = float(np.abs(p - m).sum() + plo + phi_)
        Fm = np.concatenate([[0.0], np.cumsum(m)])
        ks = float(np.max(np.abs(Fp_edges - Fm)))
        ks = max(ks, plo, phi_)
        return PdfComparison(l1=l1, ks=ks, n_measured=0)
    if kind == "samples":
        x = np.sort(np.asarray(measured, float).ravel())
        if x.size == 0:
            raise ValueError("measured samples must not be empty")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"measured samples must be finite, got {float(x[~np.isfinite(x)][0])!r}")
        m, mlo, mhi = histogram_masses(x, e)
        l1 = float(np.abs(p - m).sum() + abs(plo - mlo) + abs(phi_ - mhi))
        Fp = np.interp(x, e, Fp_edges, left=plo, right=Fp_edges[-1])
        n = x.size
        ks = float(max(np.max(np.arange(1, n + 1) / n - Fp), np.max(Fp - np.arange(n) / n)))
        return PdfComparison(l1=l1, ks=ks, n_measured=int(n))
    raise ValueError(f"kind must be 'masses' or 'samples', got {kind!r}")


def predict_step(transitions_list, index, grid, **fit_kw):
    """Leave-one-out test of the model on one measured step.

    Fits a kernel on every step except ``index`` (``granstoch.statistics.fit_kernel``),
    propagates the measured xi histogram of step ``index`` by one CK step with that step's
    gamma, and compares with its measured xi_after.

    Returns
    -------
    (PdfComparison, Propagated, TransitionKernel)
    """
    trs = list(transitions_list)
    if not 0 <= index < len(trs):
        raise ValueError(f"index must be in [0, {len(trs)}), got {index}")
    others = [t for k, t in enumerate(trs) if k != index]
    if not others:
        raise ValueError("need at least two steps for a leave-one-out prediction")
    kernel, _ = fit_kernel(others, **fit_kw)
    test = as_transitions(trs[index])
    xi, xa, gamma = test.xi, test.xi_after, test.gamma
    P0, lo, hi = histogram_masses(xi, grid)
    if lo + hi > 0:
        warnings.warn(f"{lo + hi:.3g} of the measured xi lie outside the grid and are not propagated",
                      RuntimeWarning, stacklevel=2)
    out = ChapmanKolmogorov(kernel, grid).step(P0, gamma)
    return compare_pdfs(out, xa, grid, kind="samples"), out, kernel
