"""Predictions along a compression path and comparisons with measured PDFs.

* :func:`propagate_path` -- the PDF on a grid along phis[0] < phis[1] < ... with any
  :class:`~granstoch.model.propagators.Propagator` (CK steps in O(M log M), or the master
  equation), rescaled to the growing mean overlap after every step;
* :func:`monte_carlo_path` -- the same with samples drawn from the kernel (no grid);
* :func:`compare_pdfs`, :func:`predict_step` -- distances between predicted and measured
  PDFs, and the leave-one-out test of a fitted kernel on one measured step.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..validation import RandomLike, as_rng
from .grid import check_grid, check_masses, histogram_masses, mass_above, positive_moment
from .kernel import TransitionKernel, fit_kernel
from .propagators import ChapmanKolmogorov, Propagated
from .statistics import StepLike, as_transitions

__all__ = ["PathPrediction", "PdfComparison", "StepPrediction", "pressure_from_moment",
           "propagate_path", "monte_carlo_path", "compare_pdfs", "predict_step"]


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


def pressure_from_moment(pressure_moment, n: int, box: float, d_mean: float = 1.0):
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


def propagate_path(propagator, P0, phis, phi_j: float, A: float = 1.0, rescale: bool = True,
                   **step_kw) -> "PathPrediction":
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
    P = check_masses(P0, propagator.M)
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


def monte_carlo_path(kernel: TransitionKernel, samples, phis, phi_j: float,
                     rng: RandomLike = None, rescale: bool = True) -> list:
    """Monte-Carlo propagation of overlap samples along a path (independent of any grid).

    Parameters
    ----------
    kernel : TransitionKernel
    samples : (n,) array_like
        Scaled overlaps at phis[0].
    phis : (n_phi,) array_like
        Non-decreasing area fractions, all > phi_j.
    phi_j : float
    rng : None, int or numpy.random.Generator
    rescale : bool
        Rescale to the growing mean overlap after every step (as :func:`propagate_path`).

    Returns
    -------
    list of n_phi (n,) ndarrays
        The samples at every phi (the first is a copy of ``samples``).
    """
    rng = as_rng(rng)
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


def compare_pdfs(predicted, measured, grid, kind: str = "masses") -> "PdfComparison":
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
    e = check_grid(grid)
    if isinstance(predicted, Propagated):
        p, plo, phi_ = predicted.P, float(predicted.lost_low), float(predicted.lost_high)
        for name, v in (("predicted.lost_low", plo), ("predicted.lost_high", phi_)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
    else:
        p, plo, phi_ = predicted, 0.0, 0.0
    p = check_masses(p, e.size - 1, name="predicted", ndim=(1,))
    Fp_edges = plo + np.concatenate([[0.0], np.cumsum(p)])
    if kind == "masses":
        m = check_masses(measured, p.shape[0], name="measured", ndim=(1,))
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


@dataclass(frozen=True)
class StepPrediction:
    """Result of :func:`predict_step`; unpacks as (comparison, propagated, kernel).

    Attributes
    ----------
    comparison : PdfComparison
        Prediction against the measured xi_after.
    propagated : Propagated
        The predicted bin masses.
    kernel : TransitionKernel
        The kernel fitted on the other steps.
    """

    comparison: "PdfComparison"
    propagated: Propagated
    kernel: TransitionKernel

    def __iter__(self):
        return iter((self.comparison, self.propagated, self.kernel))


def predict_step(transitions_list: Sequence[StepLike], index: int, grid,
                 **fit_kw) -> StepPrediction:
    """Leave-one-out test of the model on one measured step.

    Fits a kernel on every step except ``index`` (:func:`granstoch.model.kernel.fit_kernel`
    with ``fit_kw``), propagates the measured xi histogram of step ``index`` by one CK step
    with that step's gamma, and compares with its measured xi_after.

    Returns
    -------
    StepPrediction
        ``comparison, propagated, kernel = predict_step(...)`` still works.
    """
    trs = list(transitions_list)
    if not 0 <= index < len(trs):
        raise ValueError(f"index must be in [0, {len(trs)}), got {index}")
    others = [t for k, t in enumerate(trs) if k != index]
    if not others:
        raise ValueError("need at least two steps for a leave-one-out prediction")
    kernel = fit_kernel(others, **fit_kw).kernel
    test = as_transitions(trs[index])
    P0, lo, hi = histogram_masses(test.xi, grid)
    if lo + hi > 0:
        warnings.warn(f"{lo + hi:.3g} of the measured xi lie outside the grid and are not "
                      "propagated", RuntimeWarning, stacklevel=2)
    out = ChapmanKolmogorov(kernel, grid).step(P0, test.gamma)
    return StepPrediction(compare_pdfs(out, test.xi_after, grid, kind="samples"), out, kernel)
