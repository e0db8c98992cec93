"""Statistics of overlap transitions (Sec. 3.2 and 3.4 of the paper by Saitoh, Magnanimo
and Luding).

* :func:`fit_mean_lines` -- mean lines m_s(xi) = (a_s + 1) xi + b_s and widths v_s of one step.
* :func:`fit_scaling` -- Eq. 7: a_c = A_c gamma, b_s = B_s gamma, v_s = V_s gamma over steps.
* :func:`fit_q_gaussian` -- maximum-likelihood q-Gaussian (Student t) fit with bootstrap CI
  (defined in :mod:`granstoch.model.qgaussian`, re-exported here).
* :func:`scaled_residuals`, :func:`collapse` -- the self-similar CPDs gamma W vs Xi_s/gamma.
* :func:`fit_cpd` -- per-step, shape-pooled and Xi/gamma-pooled q-Gaussian fits.
* :func:`synthetic_transitions` -- a :class:`~granstoch.geometry.Transitions` record sampled
  from a known kernel.

Input data
----------
Every fit takes a :class:`~granstoch.geometry.Transitions` record.  A tuple
``(xi, xi_after, kind[, gamma])`` of arrays is still accepted (it is turned into a record by
:meth:`Transitions.from_arrays`, a copy of the arrays; ``kind`` may be None).

Definitions (so that numbers can be compared)
---------------------------------------------
* region="paper" (default; "seed" is an old alias): the CC mean line is fitted on edges
  with xi > 0 *and* xi' > 0, the VV line on xi < 0 and xi' < 0 (the paper's Fig. 3c
  regions).  Conditioning on the sign of xi' truncates the conditional distribution for
  |xi| of the order of the width, which biases b_s upwards (CC) / downwards (VV) and v_s
  downwards near xi = 0.  This is the paper's definition and it is kept; region="source"
  selects by the sign of xi only (all of CC+CV, resp. VV+VC), which is what
  :class:`~granstoch.model.kernel.TransitionKernel` models and is unbiased for it.
* v_s is the standard deviation (ddof = 2) of the residuals Xi_s = xi' - m_s(xi) pooled over
  all xi of the region, i.e. an xi-averaged width; its error uses the sample kurtosis
  (valid for heavy tails as long as the 4th moment exists).
* q-Gaussian fits are done on Xi_s / gamma, location fixed at 0 (the mean line already
  removes the location), scale V and q free; V is the Student-t scale of Eq. 11, not
  the standard deviation v_s / gamma.  Bootstrap intervals resample edges, which ignores the
  correlation between edges of one packing and is far narrower than the spread between
  independent packings: use independent samples for error bars of q.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import numpy as np
from scipy import stats

from ..geometry.transitions import CC, CV, VC, VV, Transitions
from ..validation import RandomLike, as_rng
from .qgaussian import QFit, fit_q_gaussian

__all__ = [
    "CC", "VV", "CV", "VC", "REGIONS",
    "MeanLineFit", "ScalingFit", "QFit", "CPDFit", "Collapse",
    "as_transitions", "check_region", "fit_mean_lines", "fit_scaling", "fit_q_gaussian",
    "scaled_residuals", "fit_cpd", "collapse", "synthetic_transitions",
]

#: Edge selections of the fits ("seed" is accepted as an old name of "paper").
REGIONS = ("paper", "source")

#: What the fits accept as one step's data.
StepLike = Union[Transitions, tuple]


def as_transitions(data: StepLike) -> Transitions:
    """The :class:`Transitions` record of one step.

    Parameters
    ----------
    data : Transitions or tuple
        A record (returned as it is), or ``(xi, xi_after, kind[, gamma])`` arrays (kind may
        be None: derived from the signs; gamma NaN when absent).

    Returns
    -------
    Transitions
    """
    if isinstance(data, Transitions):
        return data
    if isinstance(data, (tuple, list)) and len(data) in (3, 4):
        gamma = float("nan") if len(data) == 3 or data[3] is None else float(data[3])
        return Transitions.from_arrays(data[0], data[1], data[2], gamma=gamma)
    raise TypeError("transitions must be a Transitions record or a tuple "
                    f"(xi, xi_after, kind[, gamma]), got {type(data).__name__}")


def check_region(region: str) -> str:
    """The canonical region name: 'paper' (alias 'seed') or 'source'."""
    if region == "seed":
        return "paper"
    if region not in REGIONS:
        raise ValueError(f"region must be 'paper' (or its old name 'seed') or 'source', "
                         f"got {region!r}")
    return region


def _region_mask(tr: Transitions, branch: str, region: str) -> np.ndarray:
    if check_region(region) == "paper":
        return tr.kind == (int(CC) if branch == "c" else int(VV))
    return (tr.xi > 0) if branch == "c" else (tr.xi <= 0)


def synthetic_transitions(kernel, xi, gamma: float, rng: RandomLike = None,
                          B_a: Optional[float] = None, dphi: float = float("nan"),
                          phi: float = float("nan"), phi_j: float = float("nan")
                          ) -> Transitions:
    """Sample xi' from ``kernel`` for given source overlaps: a known-truth record.

    Parameters
    ----------
    kernel : TransitionKernel
        Anything with ``sample(xi, gamma, rng)`` and a ``B_v`` attribute.
    xi : (E,) array_like
        Source scaled overlaps.
    gamma : float > 0
        Scaled strain increment.
    rng : None, int or numpy.random.Generator
    B_a : float, optional
        Affine offset amplitude for ``xi_affine = xi + B_a gamma`` (default kernel.B_v).
    dphi, phi, phi_j : float
        Stored in the record (NaN: unknown); ``gamma`` is stored as given.

    Returns
    -------
    Transitions
        Built with :meth:`Transitions.from_arrays`; kind codes from the signs of xi and xi'.
    """
    xi = np.ascontiguousarray(xi, dtype=float)
    gamma = float(gamma)
    xa = kernel.sample(xi, gamma, as_rng(rng))
    B_a = kernel.B_v if B_a is None else float(B_a)
    return Transitions.from_arrays(xi, xa, xi_affine=xi + B_a * gamma, dphi=dphi, phi=phi,
                                   phi_j=phi_j, gamma=gamma)


# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MeanLineFit:
    """Mean lines and widths of one compression step.

    a_s, b_s: m_s(xi) = (a_s + 1) xi + b_s; v_s: std of xi' about m_s.  errors holds the
    one-sigma errors under keys 'a_c', 'b_c', 'v_c', 'a_v', 'b_v', 'v_v'; n_c, n_v the
    number of edges used.  Entries are NaN where a region holds fewer than 3 edges.
    """

    a_c: float
    b_c: float
    v_c: float
    a_v: float
    b_v: float
    v_v: float
    errors: dict
    n_c: int
    n_v: int
    gamma: float = float("nan")
    region: str = "paper"


def _line_fit(x, y):
    """OLS y = slope x + b with standard errors and the residual std (ddof 2) and its error."""
    n = x.size
    nan = float("nan")
    if n < 3:
        return (nan,) * 6
    X = np.column_stack([x, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ coef
    s2 = float(r @ r) / (n - 2)
    try:
        cov = s2 * np.linalg.inv(X.T @ X)
        ea, eb = math.sqrt(max(cov[0, 0], 0.0)), math.sqrt(max(cov[1, 1], 0.0))
    except np.linalg.LinAlgError:  # all x equal: slope undetermined
        ea = eb = nan
    v = math.sqrt(s2)
    # var(s^2) ~ (m4 - s^4 (n-3)/(n-1)) / n  (kurtosis-aware); sd(s) = sd(s^2) / (2 s)
    m4 = float(np.mean(r ** 4))
    var_s2 = max(m4 - s2 * s2 * (n - 3) / (n - 1), 0.0) / n
    ev = math.sqrt(var_s2) / (2 * v) if v > 0 else nan
    return float(coef[0]), float(coef[1]), v, ea, eb, ev


def fit_mean_lines(transitions: StepLike, region: str = "paper") -> MeanLineFit:
    """Fit m_s(xi) = (a_s + 1) xi + b_s and v_s in the CC and VV regions of one step.

    Parameters
    ----------
    transitions : Transitions or (xi, xi_after, kind[, gamma])
        One step (see :func:`as_transitions`).
    region : {'paper', 'source'}
        Edge selection, see the module docstring (paper: CC/VV by both signs; 'seed' is
        accepted as an old name of 'paper').

    Returns
    -------
    MeanLineFit

    Raises
    ------
    ValueError
        Fewer than 3 edges in both regions (nothing can be fitted); one region with fewer
        than 3 edges only gives NaN entries for that branch.
    """
    tr = as_transitions(transitions)
    region = check_region(region)
    xi, xa, gamma = tr.xi, tr.xi_after, tr.gamma
    n_c = int(np.count_nonzero(_region_mask(tr, "c", region)))
    n_v = int(np.count_nonzero(_region_mask(tr, "v", region)))
    if n_c < 3 and n_v < 3:
        raise ValueError(f"too few CC/VV edges to fit a mean line (need >= 3 in a region): "
                         f"n_c={n_c}, n_v={n_v} (region={region!r})")
    out, errs, ns = {}, {}, {}
    for s in ("c", "v"):
        m = _region_mask(tr, s, region)
        slope, b, v, ea, eb, ev = _line_fit(xi[m], xa[m])
        out[f"a_{s}"], out[f"b_{s}"], out[f"v_{s}"] = slope - 1.0, b, v
        errs[f"a_{s}"], errs[f"b_{s}"], errs[f"v_{s}"] = ea, eb, ev
        ns[s] = int(m.sum())
    return MeanLineFit(errors=errs, n_c=ns["c"], n_v=ns["v"], gamma=gamma, region=region, **out)


# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ScalingFit:
    """Eq. 7 amplitudes with one-sigma errors.

    A_c, B_c, B_v, V_c, V_v (and A_v, the VV slope amplitude, expected ~ 0): the coefficient
    of one step is amplitude * gamma.  errors: one-sigma errors by name; exponents: the free
    log-log slopes d ln|coef| / d ln gamma (1 if Eq. 7 holds) with their errors in
    exponent_errors; chi2_red by name; n_steps, gamma_range, method.
    """

    A_c: float
    B_c: float
    B_v: float
    V_c: float
    V_v: float
    A_v: float
    errors: dict
    exponents: dict
    exponent_errors: dict
    chi2_red: dict
    n_steps: int
    gamma_range: tuple
    method: str


def _through_origin(g, y, e, method):
    """Fit y = K g. Returns K, err, chi2_red.

    wls: weights 1/e^2 (e = per-step errors; steps with non-finite/zero errors get the median
    error); the error is inflated by sqrt(chi2_red) when chi2_red > 1 (Birge ratio), because
    per-step errors from one packing underestimate the scatter between steps.
    loglog: ln K = mean(ln y - ln g) (requires y > 0), error from the scatter.
    """
    n = g.size
    if n == 0:
        return (float("nan"),) * 3
    if method == "wls":
        e = np.asarray(e, dtype=float).copy()
        good = np.isfinite(e) & (e > 0)
        if not np.any(good):
            e[:] = 1.0
        else:
            e[~good] = np.median(e[good])
        w = 1.0 / e ** 2
        S = float(np.sum(w * g * g))
        K = float(np.sum(w * g * y)) / S
        err = math.sqrt(1.0 / S)
        chi2 = float(np.sum(w * (y - K * g) ** 2)) / max(n - 1, 1)
        if chi2 > 1 and n > 1:
            err *= math.sqrt(chi2)
        return K, err, chi2
    if method == "loglog":
        ok = y > 0
        if not np.any(ok):
            return (float("nan"),) * 3
        d = np.log(y[ok]) - np.log(g[ok])
        K = float(np.exp(d.mean()))
        err = K * (float(d.std(ddof=1)) / math.sqrt(d.size) if d.size > 1 else float("nan"))
        return K, err, float("nan")
    raise ValueError(f"method must be 'wls' or 'loglog', got {method!r}")


def _loglog_slope(g, y):
    ok = (y != 0) & np.isfinite(y)
    if ok.sum() < 3:
        return float("nan"), float("nan")
    res = stats.linregress(np.log(g[ok]), np.log(np.abs(y[ok])))
    return float(res.slope), float(res.stderr)


def fit_scaling(fits: Sequence[MeanLineFit], gammas=None, gamma_range=None,
                method: str = "wls") -> ScalingFit:
    """Fit Eq. 7 (a_c = A_c gamma, b_s = B_s gamma, v_s = V_s gamma) over many steps.

    Parameters
    ----------
    fits : sequence of MeanLineFit
    gammas : array_like, optional
        gamma of every fit (default: each fit's own ``gamma``).
    gamma_range : (lo, hi), optional
        Only steps with lo <= gamma <= hi are used (the paper uses 1e-6..5e-3).
    method : {'wls', 'loglog'}
        Through-origin weighted least squares (default) or the geometric mean of coef/gamma.

    Returns
    -------
    ScalingFit
    """
    fits = list(fits)
    if not fits:
        raise ValueError("fits must hold at least one MeanLineFit, got none")
    g = np.array([f.gamma for f in fits] if gammas is None else gammas, dtype=float)
    if g.shape != (len(fits),):
        raise ValueError(f"gammas must have length {len(fits)}, got shape {g.shape}")
    if np.any(~np.isfinite(g) | (g <= 0)):
        raise ValueError(f"every gamma must be finite and > 0, got {g.tolist()}")
    lo, hi = (0.0, np.inf) if gamma_range is None else (float(gamma_range[0]), float(gamma_range[1]))
    if not lo <= hi:
        raise ValueError(f"gamma_range must be (lo, hi) with lo <= hi, got {gamma_range!r}")
    sel = (g >= lo) & (g <= hi)
    if not np.any(sel):
        raise ValueError(f"no step has gamma in {gamma_range!r} (gammas {g.min():.3g}..{g.max():.3g})")
    fits_s = [f for f, k in zip(fits, sel) if k]
    g = g[sel]
    names = {"A_c": "a_c", "B_c": "b_c", "B_v": "b_v", "V_c": "v_c", "V_v": "v_v", "A_v": "a_v"}
    amp, err, expo, expo_err, chi2 = {}, {}, {}, {}, {}
    for A, c in names.items():
        y = np.array([getattr(f, c) for f in fits_s], dtype=float)
        e = np.array([f.errors.get(c, np.nan) for f in fits_s], dtype=float)
        ok = np.isfinite(y)
        amp[A], err[A], chi2[A] = _through_origin(g[ok], y[ok], e[ok], method)
        expo[A], expo_err[A] = _loglog_slope(g[ok], y[ok])
    return ScalingFit(errors=err, exponents=expo, exponent_errors=expo_err, chi2_red=chi2,
                      n_steps=int(sel.sum()), gamma_range=(lo, hi), method=method, **amp)


# --------------------------------------------------------------------------------------
def scaled_residuals(transitions: StepLike, branch: str = "c", mean_fit=None,
                     region: str = "paper") -> np.ndarray:
    """Xi_s / gamma = (xi' - m_s(xi)) / gamma of one step in region CC ('c') or VV ('v').

    Parameters
    ----------
    transitions : Transitions or (xi, xi_after, kind, gamma)
        One step with a finite gamma > 0.
    branch : {'c', 'v'}
    mean_fit : MeanLineFit or TransitionKernel, optional
        The mean lines to subtract (a kernel's ``mean(xi, gamma)``); default: the step's
        own fit (:func:`fit_mean_lines`).
    region : {'paper', 'source'}
        Edge selection (module docstring).

    Returns
    -------
    (n,) ndarray
        Dimensionless residuals per unit gamma of the n edges of the region.
    """
    if branch not in ("c", "v"):
        raise ValueError(f"branch must be 'c' or 'v', got {branch!r}")
    tr = as_transitions(transitions)
    gamma = tr.gamma
    if not (math.isfinite(gamma) and gamma > 0):
        raise ValueError(f"gamma must be > 0 to scale residuals, got {gamma!r}")
    m = _region_mask(tr, branch, region)
    xi, xa = tr.xi, tr.xi_after
    if callable(getattr(mean_fit, "mean", None)):
        mean = mean_fit.mean(xi[m], gamma)
    else:
        f = fit_mean_lines(tr, region=region) if mean_fit is None else mean_fit
        a, b = getattr(f, f"a_{branch}"), getattr(f, f"b_{branch}")
        mean = (a + 1.0) * xi[m] + b
    return (xa[m] - mean) / gamma


@dataclass(frozen=True)
class CPDFit:
    """q-Gaussian fits of the scaled residuals Xi_s/gamma of one branch over several steps.

    Attributes
    ----------
    branch : str
        'c' or 'v'.
    gammas : (S,) ndarray
        gamma of every step (input order).
    per_step : tuple of QFit or None
        One fit per step (input order); None where a step has fewer than ``min_samples``
        residuals.  Each step is a linear response at one gamma: these are the estimates
        of q that do not assume the collapse of Eq. 7 across steps.
    pooled : QFit
        The paper's method: one fit of Xi_s/gamma of all steps concatenated.  When the
        width per gamma differs between steps (the collapse fails), the pool is a scale
        mixture and its q is inflated above that of every member.
    shape_pooled : QFit or None
        Shape only: every step's Xi_s/gamma divided by its own fitted per-step scale V
        before pooling (steps without a per-step fit are left out), so V ~ 1 by
        construction and q measures the common shape.  None when no step has a fit.
    """

    branch: str
    gammas: np.ndarray
    per_step: tuple
    pooled: QFit
    shape_pooled: Optional[QFit] = None

    def per_step_q(self) -> np.ndarray:
        """(S,) q of every step's own fit (NaN where it has none)."""
        return np.array([f.q if f is not None else np.nan for f in self.per_step])

    def per_step_V(self) -> np.ndarray:
        """(S,) Eq. 11 scale V of every step's own fit (NaN where it has none)."""
        return np.array([f.V if f is not None else np.nan for f in self.per_step])


def fit_cpd(transitions_list: Sequence[StepLike], branch: str = "c", region: str = "paper",
            n_boot: int = 200, rng: RandomLike = 0, min_samples: int = 30) -> CPDFit:
    """Per-step, Xi/gamma-pooled and shape-pooled ML q-Gaussian fits of Xi_s/gamma.

    Each step's residuals are taken about its own mean line (:func:`scaled_residuals`).

    Parameters
    ----------
    transitions_list : sequence of Transitions (or tuples, see :func:`as_transitions`)
        The steps, each with a finite gamma > 0.
    branch : {'c', 'v'}
    region : {'paper', 'source'}
    n_boot : int
        Bootstrap resamples of every fit (0: no intervals).
    rng : None, int or numpy.random.Generator
        Random state of the bootstraps (default 0: reproducible); used by the per-step
        fits in input order, then the pooled fit, then the shape-pooled fit.
    min_samples : int
        Steps with fewer residuals get None in ``per_step`` (and are left out of the shape
        pool; they stay in the Xi/gamma pool).

    Returns
    -------
    CPDFit

    Examples
    --------
    Two synthetic steps of one q = 1.3 whose widths per gamma differ 4x:

    >>> import numpy as np
    >>> from granstoch.model import TransitionKernel, synthetic_transitions
    >>> rng = np.random.default_rng(0)
    >>> xi = np.concatenate([0.05 + rng.exponential(1.0, 2000), -0.05 - rng.exponential(1.0, 2000)])
    >>> steps = [synthetic_transitions(TransitionKernel(1.3, 1.4, V, 1.2, 0.4, 0.8, 1.3), xi, g, rng)
    ...          for V, g in ((0.25, 0.01), (1.0, 0.02))]
    >>> cpd = fit_cpd(steps, "c", region="source", n_boot=0)
    >>> [round(f.q, 1) for f in cpd.per_step], round(cpd.shape_pooled.q, 1)
    ([1.3, 1.3], 1.3)
    >>> bool(cpd.pooled.q > 1.4)          # the Xi/gamma pool of different widths: inflated
    True
    """
    rng = as_rng(rng)
    trs = [as_transitions(t) for t in transitions_list]
    if not trs:
        raise ValueError("transitions_list must hold at least one step, got none")
    res, per = [], []
    for tr in trs:
        r = scaled_residuals(tr, branch, region=region)
        res.append(r)
        per.append(fit_q_gaussian(r, n_boot=n_boot, rng=rng) if r.size >= min_samples else None)
    pooled = fit_q_gaussian(np.concatenate(res), n_boot=n_boot, rng=rng)
    shape = [r / f.V for r, f in zip(res, per) if f is not None]
    shape_pooled = fit_q_gaussian(np.concatenate(shape), n_boot=n_boot, rng=rng) \
        if shape else None
    return CPDFit(branch=branch, gammas=np.array([t.gamma for t in trs]), per_step=tuple(per),
                  pooled=pooled, shape_pooled=shape_pooled)


@dataclass(frozen=True)
class Collapse:
    """Self-similar collapse data of :func:`collapse`; unpacks as (centres, densities, gammas).

    Attributes
    ----------
    centres : (bins,) ndarray
        Bin centres of Xi_s / gamma.
    densities : (S, bins) ndarray
        gamma W_s against Xi_s / gamma, one row per step.
    gammas : (S,) ndarray
    """

    centres: np.ndarray
    densities: np.ndarray
    gammas: np.ndarray

    def __iter__(self):
        return iter((self.centres, self.densities, self.gammas))


def collapse(transitions_list: Sequence[StepLike], branch: str = "c", bins: int = 81,
             limit: Optional[float] = None, region: str = "paper") -> Collapse:
    """Self-similar collapse data: for every step, gamma W against Xi_s / gamma.

    Parameters
    ----------
    transitions_list : sequence of Transitions
    branch : {'c', 'v'}
    bins : int
        Number of common bins.
    limit : float, optional
        Bins span [-limit, limit] (default: 99th percentile of |Xi_s/gamma| pooled).
    region : {'paper', 'source'}

    Returns
    -------
    Collapse
        Histogram densities of Xi_s / gamma (= gamma W_s as a function of Xi_s / gamma);
        ``centres, densities, gammas = collapse(...)`` still works.
    """
    trs = [as_transitions(t) for t in transitions_list]
    res = [scaled_residuals(tr, branch, region=region) for tr in trs]
    gam = np.array([tr.gamma for tr in trs])
    if limit is None:
        pooled = np.concatenate(res)
        limit = float(np.quantile(np.abs(pooled), 0.99)) if pooled.size else 1.0
    edges = np.linspace(-limit, limit, int(bins) + 1)
    dens = np.array([np.histogram(r, edges)[0] / max(r.size, 1) / np.diff(edges) for r in res])
    return Collapse(0.5 * (edges[1:] + edges[:-1]), dens, gam)
