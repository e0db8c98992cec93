"""Propagators of the overlap PDF: Chapman-Kolmogorov steps and the master equation.

Both share one protocol (:class:`Propagator`): ``Propagator(kernel, grid, **options)``,
``.step(P, gamma, *, max_loss=None) -> Propagated`` (one compression step of scaled strain
increment gamma), ``.propagate(P, gammas, *, rescale=False, max_loss=None) -> Propagated``
(several steps in sequence) and ``.rescale(P, factor) -> Propagated``.  Bin masses and
grids are those of :mod:`granstoch.model.grid`.  Mass beyond the grid is never dropped:
every operation returns it as ``lost_low`` (below grid[0]) and ``lost_high`` (above
grid[-1]), and ``P.sum() + lost_low + lost_high`` equals the input mass to rounding.

Chapman-Kolmogorov (Eq. 9 of the paper by Saitoh, Magnanimo and Luding)
-----------------------------------------------------------------------
One step is the transfer of :mod:`granstoch.model.grid`: on a uniform grid the affine
push-forward plus FFT convolution, O(M log M) (``method="fft"``, the default there); the
dense matrix (``method="dense"``, any grid, O(M^2)) is the reference and what
:meth:`ChapmanKolmogorov.matrix` returns.  For a width far below the bin width (gamma -> 0)
the step tends to the exact shift of the piecewise-uniform density, at gamma = 0 it is the
identity; an affine kernel shifts the piecewise-uniform PDF exactly.

Master equation (Eq. 10) -- what the generator is, physically
--------------------------------------------------------------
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
  fluctuations and is defined for every q (dense: for grids of a few thousand bins).

Mass that leaves the grid is kept in two absorbing states appended to the state vector, so
the master equation also conserves probability exactly (up to integrator error, reported).
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Optional, Protocol, Sequence, runtime_checkable

import numpy as np
from scipy import integrate, sparse, stats
from scipy.sparse.linalg import expm_multiply

from ..errors import GranstochError
from ..validation import check_int, freeze
from .grid import check_grid, check_masses, dense_transfer, fft_transfer, is_uniform
from .kernel import Branch, TransitionKernel
from .qgaussian import check_gamma, std_positive_part_mean

__all__ = ["Propagated", "Propagator", "ChapmanKolmogorov", "MasterEquation",
           "rescale_matrix", "METHODS"]

#: Transfer implementations of :class:`ChapmanKolmogorov`.
METHODS = ("auto", "fft", "dense")


@dataclass(frozen=True)
class Propagated:
    """Result of a propagation: bin masses and the mass that left the grid during it.

    Attributes
    ----------
    P : (M,) or (M, k) ndarray
        Bin masses.
    lost_low, lost_high : float or (k,) ndarray
        Mass that left below grid[0] / above grid[-1].
    info : dict
        What was done (method, gamma, wall_time [s], clipped_mass, ...).
    """

    P: np.ndarray
    lost_low: object
    lost_high: object
    info: dict = field(default_factory=dict)

    @property
    def total(self) -> np.ndarray:
        """Mass on the grid plus mass that left it (equals the input mass)."""
        return self.P.sum(axis=0) + self.lost_low + self.lost_high


@runtime_checkable
class Propagator(Protocol):
    """What every propagator of an overlap PDF offers (module docstring)."""

    kernel: TransitionKernel
    grid: np.ndarray
    M: int

    def step(self, P, gamma: float, *, max_loss: Optional[float] = None) -> Propagated:
        """One compression step of scaled strain increment gamma >= 0."""

    def propagate(self, P, gammas: Sequence[float], *, rescale: bool = False,
                  max_loss: Optional[float] = None) -> Propagated:
        """The steps ``gammas`` in sequence (rescaled after each when ``rescale``)."""

    def rescale(self, P, factor: float) -> Propagated:
        """The deterministic map xi -> factor * xi."""


def _check_max_loss(max_loss) -> Optional[float]:
    if max_loss is None:
        return None
    try:
        v = float(max_loss)
    except (TypeError, ValueError):
        raise TypeError(f"max_loss must be a real number or None, got {max_loss!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"max_loss must be finite and >= 0 (or None), got {max_loss!r}")
    return v


def _check_loss(out: Propagated, max_loss: Optional[float]) -> None:
    if max_loss is not None:
        lost = np.max(np.asarray(out.lost_low) + np.asarray(out.lost_high))
        if lost > max_loss:
            raise GranstochError(f"{lost:.3g} of the mass left the grid (max_loss="
                                 f"{max_loss!r}); widen the grid")


def _cache_key(x) -> float:
    """gamma (or factor) rounded to 13 significant digits: steps along a path whose gammas
    agree to ~1e-13 (round-off of phi differences) share one matrix instead of rebuilding."""
    return float(f"{float(x):.12e}")


def _deterministic(factor: float) -> Branch:
    return Branch(s=factor, b=0.0, w=0.0, nu=1.0)


def rescale_matrix(grid, factor: float):
    """Transfer matrix of the deterministic map xi -> factor * xi on ``grid`` (factor > 0).

    Used between compression steps: xi scaled by x_bar(phi) becomes xi / (1 + gamma) when
    rescaled by x_bar(phi + dphi) = (1 + gamma) x_bar(phi).

    Returns
    -------
    W : (M, M) ndarray
    lost_low, lost_high : (M,) ndarray
    """
    factor = float(factor)
    if not factor > 0:
        raise ValueError(f"factor must be > 0, got {factor!r}")
    d = _deterministic(factor)
    return dense_transfer(check_grid(grid), d, d)


class _GridPropagator:
    """Shared part of the propagators: kernel, grid, rescaling and sequences of steps."""

    def __init__(self, kernel: TransitionKernel, grid, method: str = "auto"):
        if not isinstance(kernel, TransitionKernel):
            raise TypeError(f"kernel must be a TransitionKernel, got {type(kernel).__name__}")
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        self.kernel = kernel
        self.grid = check_grid(grid)
        self.M = self.grid.size - 1
        uniform = is_uniform(self.grid)
        if method == "fft" and not uniform:
            raise ValueError("method='fft' needs a uniform grid (equal bin widths)")
        self.method = "fft" if method == "fft" or (method == "auto" and uniform) else "dense"
        self._rescale_cache = {}

    @property
    def centres(self) -> np.ndarray:
        """(M,) bin centres."""
        return 0.5 * (self.grid[1:] + self.grid[:-1])

    def rescale(self, P, factor: float) -> Propagated:
        """Apply xi -> factor * xi (factor > 0) to bin masses P (M,) or (M, k)."""
        P = check_masses(P, self.M)
        key = _cache_key(factor)
        if not key > 0:
            raise ValueError(f"factor must be > 0, got {factor!r}")
        if self.method == "fft":
            d = _deterministic(key)
            new, lo, hi = fft_transfer(self.grid, d, d, P)
            return Propagated(new, lo, hi, {"method": "rescale", "factor": key})
        if key not in self._rescale_cache:
            if len(self._rescale_cache) > 8:
                self._rescale_cache.clear()
            # read-only: the cache is shared by every later call
            self._rescale_cache[key] = freeze(*rescale_matrix(self.grid, key))
        W, lo, hi = self._rescale_cache[key]
        return Propagated(W @ P, lo @ P, hi @ P, {"method": "rescale", "factor": key})

    def step(self, P, gamma: float, *, max_loss: Optional[float] = None) -> Propagated:
        """One compression step (implemented by each propagator)."""
        raise NotImplementedError

    def propagate(self, P, gammas: Sequence[float], *, rescale: bool = False,
                  max_loss: Optional[float] = None) -> Propagated:
        """Several steps in sequence.

        Parameters
        ----------
        P : (M,) or (M, k) bin masses
        gammas : sequence of float >= 0
            The steps' scaled strain increments.
        rescale : bool
            After each step, rescale xi -> xi / (1 + gamma) (x_bar grows with the step).
        max_loss : float, optional
            Raise GranstochError if more than this mass has left the grid in the end.

        Returns
        -------
        Propagated
            With the cumulative lost masses; info holds 'n_steps' and 'wall_time'.
        """
        t0 = time.perf_counter()
        max_loss = _check_max_loss(max_loss)
        P = check_masses(P, self.M)
        lo = hi = 0.0
        gammas = [float(g) for g in np.atleast_1d(np.asarray(gammas, dtype=float))]
        for g in gammas:
            out = self.step(P, g)
            P, lo, hi = out.P, lo + out.lost_low, hi + out.lost_high
            if rescale:
                r = self.rescale(P, 1.0 / (1.0 + g))
                P, lo, hi = r.P, lo + r.lost_low, hi + r.lost_high
        out = Propagated(P, lo, hi, {"method": type(self).__name__, "n_steps": len(gammas),
                                     "rescale": bool(rescale),
                                     "wall_time": time.perf_counter() - t0})
        _check_loss(out, max_loss)
        return out


class ChapmanKolmogorov(_GridPropagator):
    """One compression step of the overlap PDF by Eq. 9 on a grid (module docstring).

    Parameters
    ----------
    kernel : TransitionKernel
    grid : array_like (M+1,)
        Bin edges (units of xi).
    method : {'auto', 'fft', 'dense'}
        Transfer implementation: 'fft' (uniform grids, O(M log M)), 'dense' (any grid,
        O(M^2), cached matrices); 'auto' takes 'fft' on a uniform grid.
    cache_size : int
        Number of dense matrices kept (by gamma).

    Examples
    --------
    >>> import numpy as np
    >>> from granstoch.model import TransitionKernel, uniform_grid
    >>> kernel = TransitionKernel(q_c=1.13, q_v=1.39, V_c=0.3, V_v=1.22, A_c=0.39, B_c=0.81,
    ...                           B_v=1.32)
    >>> grid = uniform_grid(-3, 6, 900)
    >>> P = np.zeros(grid.size - 1)
    >>> P[500] = 1.0                  # all mass in one bin at xi ~ 2
    >>> ck = ChapmanKolmogorov(kernel, grid)
    >>> ck.method
    'fft'
    >>> out = ck.step(P, 0.01)        # out.P bin masses, out.lost_low / out.lost_high
    >>> round(float(out.total), 12)
    1.0
    """

    def __init__(self, kernel: TransitionKernel, grid, *, method: str = "auto",
                 cache_size: int = 8):
        super().__init__(kernel, grid, method)
        self._cache = {}
        self._cache_size = check_int("cache_size", cache_size, 1)

    def matrix(self, gamma: float):
        """The dense transfer of step gamma >= 0 (read-only, cached).

        Returns
        -------
        W : (M, M) ndarray
            ``W[j, i]``: probability that the mass of bin i ends in bin j.
        lost_low, lost_high : (M,) ndarray
        """
        g = _cache_key(check_gamma(gamma, allow_zero=True))
        if g in self._cache:
            return self._cache[g]
        if g == 0.0:
            out = (np.eye(self.M), np.zeros(self.M), np.zeros(self.M))
        else:
            out = dense_transfer(self.grid, self.kernel.branch("c", g),
                                 self.kernel.branch("v", g))
        # read-only: the cached arrays are returned to every later caller and used by step()
        out = freeze(*out)
        if len(self._cache) >= self._cache_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[g] = out
        return out

    def step(self, P, gamma: float, *, max_loss: Optional[float] = None) -> Propagated:
        """Propagate bin masses by one CK step of scaled strain increment gamma.

        Parameters
        ----------
        P : (M,) or (M, k) array_like
            Non-negative bin masses.
        gamma : float >= 0
            0 is the identity.
        max_loss : float, optional
            Raise GranstochError if more than this mass leaves the grid.

        Returns
        -------
        Propagated
        """
        P = check_masses(P, self.M)
        max_loss = _check_max_loss(max_loss)
        g = float(check_gamma(gamma, allow_zero=True))
        t0 = time.perf_counter()
        if g == 0.0:
            new, lo, hi = P.copy(), *((0.0, 0.0) if P.ndim == 1 else
                                      (np.zeros(P.shape[1]), np.zeros(P.shape[1])))
        elif self.method == "fft":
            new, lo, hi = fft_transfer(self.grid, self.kernel.branch("c", g),
                                       self.kernel.branch("v", g), P)
        else:
            W, lo_, hi_ = self.matrix(g)
            new, lo, hi = W @ P, lo_ @ P, hi_ @ P
        out = Propagated(new, lo, hi, {"method": "ck-" + self.method, "gamma": g,
                                       "wall_time": time.perf_counter() - t0})
        _check_loss(out, max_loss)
        return out


class MasterEquation(_GridPropagator):
    """Master equation dP/dgamma = G P (Eq. 10) on a grid (module docstring).

    Parameters
    ----------
    kernel : TransitionKernel
    grid : array_like (M+1,)
        Bin edges (units of xi).
    h : float or None
        None: generator = dM/dgamma at 0 of the CK matrix (requires q_s < 2 on branches
        with V_s > 0).  h > 0: generator (M(h) - I)/h of the CK chain with step h.
    method : {'expm', 'ivp', 'poisson'}
        Default integrator of :meth:`step` (see :meth:`integrate`); 'poisson' (h > 0 only)
        sums the Poisson series of CK steps in O(M log M) per step, without building the
        dense generator (large grids).

    Attributes
    ----------
    generator : scipy.sparse.csc_matrix (M+2, M+2)
        Columns are sources; rows M and M+1 are the absorbing states 'left below the grid'
        and 'left above the grid'.
    """

    def __init__(self, kernel: TransitionKernel, grid, h: Optional[float] = None, *,
                 method: str = "expm"):
        super().__init__(kernel, grid, "auto")
        if method not in ("expm", "ivp", "poisson"):
            raise ValueError(f"method must be 'expm', 'ivp' or 'poisson', got {method!r}")
        if h is not None:
            h = float(h)
            if not (math.isfinite(h) and h > 0):
                raise ValueError(f"h must be > 0 or None, got {h!r}")
        elif method == "poisson":
            raise ValueError("method='poisson' needs a reference step h > 0")
        self.h = h
        self.integrator = method
        self._generator = None
        if method != "poisson":
            _ = self.generator      # built now: bad kernels fail here, not in the first step

    @property
    def generator(self) -> sparse.csc_matrix:
        """The (M+2, M+2) generator (read-only; built on first use for method='poisson')."""
        if self._generator is None:
            if self.h is None:
                G = self._derivative_generator()
            else:
                k, h, M = self.kernel, self.h, self.M
                W, lo, hi = dense_transfer(self.grid, k.branch("c", h), k.branch("v", h))
                D = np.zeros((M + 2, M + 2))
                D[:M, :M] = (W - np.eye(M)) / h
                D[M, :M] = lo / h
                D[M + 1, :M] = hi / h
                G = sparse.csc_matrix(D)
            # read-only: a modified generator would silently change every later integration
            freeze(G.data, G.indices, G.indptr)
            self._generator = G
        return self._generator

    def _poisson(self, P, gamma_total):
        """exp(Gamma G_h) P = sum_n Poisson(n; Gamma/h) M(h)^n P with O(M log M) CK steps."""
        lam = gamma_total / self.h
        n_max = int(stats.poisson.isf(1e-16, lam)) + 1
        w = stats.poisson.pmf(np.arange(n_max + 1), lam)
        ck = ChapmanKolmogorov(self.kernel, self.grid)
        cur = P.reshape(self.M, -1)
        lo = np.zeros(cur.shape[1])
        hi = np.zeros(cur.shape[1])
        Y = np.zeros((self.M + 2, cur.shape[1]))
        for n in range(n_max + 1):
            Y[: self.M] += w[n] * cur
            Y[self.M] += w[n] * lo
            Y[self.M + 1] += w[n] * hi
            if n < n_max:
                out = ck.step(cur, self.h)
                cur, lo, hi = out.P, lo + out.lost_low, hi + out.lost_high
        return Y, n_max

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
                f"q_{branch}={getattr(k, 'q_' + branch)!r} >= 2: the rate lim W/dphi of the "
                "self-similar kernel is infinite on the grid (E|Z| diverges); pass "
                "h=<reference step> to MasterEquation")
        return V * std_positive_part_mean(v / V, nu), V * std_positive_part_mean(-v / V, nu)

    def _derivative_generator(self):
        e, M = self.grid, self.M
        hb = np.diff(e)
        lower, upper = e[:-1], e[1:]
        # branch of the source side adjacent to each edge of a bin
        up = np.where(upper > 0, self._rates(upper, "c")[0], self._rates(upper, "v")[0]) / hb
        down = np.where(lower >= 0, self._rates(lower, "c")[1], self._rates(lower, "v")[1]) / hb
        idx = np.arange(M)
        rows = np.concatenate([np.where(idx < M - 1, idx + 1, M + 1),
                               np.where(idx > 0, idx - 1, M), idx])
        cols = np.concatenate([idx, idx, idx])
        vals = np.concatenate([up, down, -(up + down)])
        return sparse.csc_matrix((vals, (rows, cols)), shape=(M + 2, M + 2))

    def _ivp(self, Y, dt, n_steps, rtol, atol, ivp_method):
        G = self.generator
        Gd = G.toarray() if ivp_method in ("LSODA",) else G
        cols, nfev = [], 0
        for j in range(Y.shape[1]):
            y = Y[:, j]
            for _ in range(n_steps):
                sol = integrate.solve_ivp(lambda t, yy: G @ yy, (0.0, dt), y,
                                          method=ivp_method, jac=Gd, rtol=rtol, atol=atol,
                                          t_eval=[dt])
                if not sol.success:
                    raise GranstochError(f"solve_ivp failed: {sol.message}")
                y = sol.y[:, -1]
                nfev += sol.nfev
            cols.append(y)
        return np.column_stack(cols), nfev

    def integrate(self, P, gamma_total: float, method: Optional[str] = None,
                  n_steps: int = 1, rtol: float = 1e-8, atol: float = 1e-12,
                  ivp_method: str = "BDF", max_loss: Optional[float] = None) -> Propagated:
        """Integrate the master equation over gamma_total (>= 0) starting from bin masses P.

        Parameters
        ----------
        P : (M,) or (M, k) non-negative bin masses
        gamma_total : float >= 0
        method : {'expm', 'ivp', 'poisson'}, optional
            'expm': scipy.sparse.linalg.expm_multiply (n_steps equal sub-intervals);
            'ivp': scipy.integrate.solve_ivp with ``ivp_method``, rtol, atol and the sparse
            generator as Jacobian (n_steps sub-intervals, each restarted); 'poisson' (h > 0):
            ``sum_n Poisson(n; gamma_total / h) M(h)^n P`` truncated below 1e-16, with the
            CK steps of :class:`ChapmanKolmogorov` (``nfev`` = number of steps).  Default:
            the constructor's ``method``.
        n_steps : int >= 1
        rtol, atol : float
            Tolerances of 'ivp'.
        ivp_method : str
            solve_ivp method.
        max_loss : float, optional (see ChapmanKolmogorov.step)

        Returns
        -------
        Propagated
            info holds 'clipped_mass' (negative round-off set to zero; reported, a loose
            ivp tolerance shows up here), 'nfev' for ivp, 'wall_time' [s].
        """
        P = check_masses(P, self.M)
        g = float(check_gamma(gamma_total, allow_zero=True))
        n_steps = check_int("n_steps", n_steps, 1)
        max_loss = _check_max_loss(max_loss)
        method = self.integrator if method is None else method
        if method not in ("expm", "ivp", "poisson") or (method == "poisson" and self.h is None):
            raise ValueError(f"method must be 'expm', 'ivp' or ('poisson' with h), got "
                             f"{method!r}")
        t0 = time.perf_counter()
        squeeze = P.ndim == 1
        Y = np.vstack([P.reshape(self.M, -1), np.zeros((2, 1 if squeeze else P.shape[1]))])
        dt = g / n_steps
        nfev = 0
        if g > 0 and method == "poisson":
            Y, nfev = self._poisson(P, g)
        elif g > 0 and method == "expm":
            for _ in range(n_steps):
                Y = expm_multiply(self.generator * dt, Y)
        elif g > 0:
            Y, nfev = self._ivp(Y, dt, n_steps, rtol, atol, ivp_method)
        neg = Y < 0
        clipped = float(-Y[neg].sum())
        Y[neg] = 0.0
        if clipped > 1e-10:
            warnings.warn(f"master equation produced {clipped:.3g} of negative mass (set to "
                          "0); tighten the integrator tolerance", RuntimeWarning, stacklevel=2)
        Pn, lo, hi = Y[: self.M], Y[self.M], Y[self.M + 1]
        if squeeze:
            Pn, lo, hi = Pn[:, 0], float(lo[0]), float(hi[0])
        out = Propagated(Pn, lo, hi, {"method": method, "gamma": g, "n_steps": n_steps,
                                      "clipped_mass": clipped, "nfev": nfev, "h": self.h,
                                      "wall_time": time.perf_counter() - t0})
        _check_loss(out, max_loss)
        return out

    def step(self, P, gamma: float, *, max_loss: Optional[float] = None,
             **integrate_kw) -> Propagated:
        """One step of scaled strain increment gamma: :meth:`integrate` over gamma."""
        return self.integrate(P, gamma, max_loss=max_loss, **integrate_kw)
