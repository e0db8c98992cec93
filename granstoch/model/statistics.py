"""Statistics of overlap transitions (seed Sec. 3.2 and 3.4).

* :func:`fit_mean_lines` -- mean lines m_s(xi) = (a_s + 1) xi + b_s and widths v_s of one step.
* :func:`fit_scaling` -- Eq. 7: a_c = A_c gamma, b_s = B_s gamma, v_s = V_s gamma over steps.
* :func:`fit_q_gaussian` -- maximum-likelihood q-Gaussian (Student t) fit with bootstrap CI.
* :func:`scaled_residuals`, :func:`collapse` -- the self-similar CPDs gamma W vs Xi_s/gamma.
* :func:`fit_kernel` -- everything above combined into a :class:`TransitionKernel`.
* :func:`synthetic_transitions` -- Transitions-like records sampled from a known kernel.

Input data
----------
Every fit takes either a Transitions-like object (duck typed: attributes ``xi``,
``xi_after``, ``kind`` and ``gamma``) or a tuple ``(xi, xi_after, kind, gamma)`` of arrays.
Kind codes: CC=0, VV=1, CV=2, VC=3.

Definitions (so that numbers can be compared)
---------------------------------------------
* region="seed" (default): the CC mean line is fitted on edges with xi > 0 *and* xi' > 0,
  the VV line on xi < 0 and xi' < 0 (the seed's Fig. 3c regions).  Conditioning on the sign
  of xi' truncates the conditional distribution for |xi| of the order of the width, which
  biases b_s upwards (CC) / downwards (VV) and v_s downwards near xi = 0.  This is the seed's
  definition and it is kept; region="source" selects by the sign of xi only (all of CC+CV,
  resp. VV+VC), which is what :class:`TransitionKernel` models and is unbiased for it.
* v_s is the standard deviation (ddof = 2) of the residuals Xi_s = xi' - m_s(xi) pooled over
  all xi of the region, i.e. an xi-averaged width; its error uses the sample kurtosis
  (valid for heavy tails as long as the 4th moment exists).
* q-Gaussian fits are done on Xi_s / gamma, location fixed at 0 (the mean line already
  removes the location), scale V and q free; V is the Student-t scale of seed Eq. 11, not
  the standard deviation v_s / gamma.  Bootstrap intervals resample edges, which ignores the
  correlation between edges of one packing and is far narrower than the spread between
  independent packings: use independent samples for error bars of q.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from .kernel import TransitionKernel, _std_cdf, _std_logpdf, q_from_nu

__all__ = [
    "CC", "VV", "CV", "VC",
    "MeanLineFit", "ScalingFit", "QFit", "CPDFit", "KernelFitReport", "SyntheticTransitions",
    "as_arrays", "fit_mean_lines", "fit_scaling", "fit_q_gaussian", "scaled_residuals",
    "fit_cpd", "collapse", "fit_kernel", "synthetic_transitions",
]

CC, VV, CV, VC = 0, 1, 2, 3


# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SyntheticTransitions:
    """Transitions-like record (same attribute names as granstoch.transitions.Transitions)."""

    xi: np.ndarray
    xi_affine: np.ndarray
    xi_after: np.ndarray
    kind: np.ndarray
    gamma: float
    x_bar: float = 1.0
    dphi: float = float("nan")
    phi: float = float("nan")
    phi_j: float = float("nan")


def _kind_codes(xi, xi_after):
    kind = np.empty(xi.shape, dtype=np.int8)
    pos, pos2 = xi > 0, xi_after > 0
    kind[pos & pos2] = CC
    kind[~pos & ~pos2] = VV
    kind[pos & ~pos2] = CV
    kind[~pos & pos2] = VC
    return kind


def synthetic_transitions(kernel, xi, gamma, rng, B_a=None, dphi=float("nan"), phi=float("nan"),
                          phi_j=float("nan")):
    """Sample xi' from ``kernel`` for given source overlaps: a known-truth Transitions record.

    Parameters
    ----------
    kernel : TransitionKernel
    xi : array_like (E,)
        Source scaled overlaps.
    gamma : float > 0
    rng : numpy.random.Generator
    B_a : float, optional
        Affine offset amplitude for ``xi_affine = xi + B_a gamma`` (default kernel.B_v).

    Returns
    -------
    SyntheticTransitions with kind codes from the signs of xi and xi'.
    """
    xi = np.ascontiguousarray(xi, dtype=float)
    gamma = float(gamma)
    xa = kernel.sample(xi, gamma, rng)
    B_a = kernel.B_v if B_a is None else float(B_a)
    return SyntheticTransitions(xi=xi, xi_affine=xi + B_a * gamma, xi_after=xa,
                                kind=_kind_codes(xi, xa), gamma=gamma, dphi=dphi, phi=phi, phi_j=phi_j)


def as_arrays(data):
    """(xi, xi_after, kind, gamma) from a Transitions-like object or a 3/4-tuple of arrays.

    ``kind`` may be None (recomputed from the signs); gamma may be None (NaN) for fits that
    do not need it.
    """
    if hasattr(data, "xi") and hasattr(data, "xi_after"):
        xi, xa = data.xi, data.xi_after
        kind = getattr(data, "kind", None)
        gamma = getattr(data, "gamma", None)
    elif isinstance(data, (tuple, list)) and len(data) in (3, 4):
        xi, xa, kind = data[0], data[1], data[2]
        gamma = data[3] if len(data) == 4 else None
    else:
        raise TypeError("transitions must be a Transitions-like object (xi, xi_after, kind, gamma) "
                        f"or a tuple (xi, xi_after, kind[, gamma]), got {type(data).__name__}")
    xi = np.asarray(xi, dtype=float)
    xa = np.asarray(xa, dtype=float)
    if xi.ndim != 1 or xi.shape != xa.shape:
        raise ValueError(f"xi and xi_after must be 1-d of equal length, got shapes {xi.shape} and {xa.shape}")
    for name, a in (("xi", xi), ("xi_after", xa)):
        bad = ~np.isfinite(a)
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(f"{name} must be finite, got {float(a[k])!r} at index {k}")
    if kind is None:
        kind = _kind_codes(xi, xa)
    else:
        kind = np.asarray(kind)
        if kind.shape != xi.shape:
            raise ValueError(f"kind must have shape {xi.shape}, got {kind.shape}")
        bad = ~np.isin(kind, (CC, VV, CV, VC))
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(f"kind codes must be in {{0, 1, 2, 3}} (CC, VV, CV, VC), got "
                             f"{kind[k].item()!r} at index {k}")
    gamma = float("nan") if gamma is None else float(gamma)
    return xi, xa, kind, gamma


def _region_mask(xi, xa, kind, branch, region):
    if region == "seed":
        return kind == (CC if branch == "c" else VV)
    if region == "source":
        return (xi > 0) if branch == "c" else (xi <= 0)
    raise ValueError(f"region must be 'seed' or 'source', got {region!r}")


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
    region: str = "seed"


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


def fit_mean_lines(transitions, region="seed"):
    """Fit m_s(xi) = (a_s + 1) xi + b_s and v_s in the CC and VV regions of one step.

    Parameters
    ----------
    transitions : Transitions-like or (xi, xi_after, kind[, gamma])
    region : {'seed', 'source'}
        Edge selection, see the module docstring (seed: CC/VV by both signs).

    Returns
    -------
    MeanLineFit

    Raises
    ------
    ValueError
        Fewer than 3 edges in both regions (nothing can be fitted); one region with fewer
        than 3 edges only gives NaN entries for that branch.
    """
    xi, xa, kind, gamma = as_arrays(transitions)
    n_c = int(np.count_nonzero(_region_mask(xi, xa, kind, "c", region)))
    n_v = int(np.count_nonzero(_region_mask(xi, xa, kind, "v", region)))
    if n_c < 3 and n_v < 3:
        raise ValueError(f"too few CC/VV edges to fit a mean line (need >= 3 in a region): "
                         f"n_c={n_c}, n_v={n_v} (region={region!r})")
    out, errs, ns = {}, {}, {}
    for s in ("c", "v"):
        m = _region_mask(xi, xa, kind, s, region)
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


def fit_scaling(fits, gammas=None, gamma_range=None, method="wls"):
    """Fit Eq. 7 (a_c = A_c gamma, b_s = B_s gamma, v_s = V_s gamma) over many steps.

    Parameters
    ----------
    fits : sequence of MeanLineFit
    gammas : array_like, optional
        gamma of every fit (default: each fit's own ``gamma``).
    gamma_range : (lo, hi), optional
        Only steps with lo <= gamma <= hi are used (the seed uses 1e-6..5e-3).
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
@dataclass(frozen=True)
class QFit:
    """Maximum-likelihood q-Gaussian fit of samples.

    q, V (Eq. 11 width = t scale), loc; nu = (3-q)/(q-1); ci: {'q': (lo, hi), 'V': (lo, hi)}
    bootstrap percentile intervals (empty when n_boot = 0); loglik and loglik_gauss (normal
    fit with the same location treatment); delta_aic = AIC_gauss - AIC_q (> 0 favours the
    q-Gaussian; one extra parameter); ks: Kolmogorov-Smirnov distance to the fitted cdf and
    its asymptotic p-value ks_pvalue (optimistic since parameters were fitted); n samples.
    """

    q: float
    V: float
    loc: float
    nu: float
    ci: dict
    loglik: float
    loglik_gauss: float
    delta_aic: float
    ks: float
    ks_pvalue: float
    n: int
    at_gauss_bound: bool = False

    def dist(self):
        """Frozen scipy distribution of the fit."""
        from .kernel import q_gaussian

        return q_gaussian(self.q, self.V, self.loc)


_LOGNU_MIN, _LOGNU_MAX = math.log(0.05), math.log(1e7)   # q in (1.0000002, 2.905)


def _ml_t(x, loc, x0, multi_start=True):
    """ML over (ln nu, ln V[, loc]); returns (nu, V, loc, loglik, params)."""
    fit_loc = loc is None

    def nll(p):
        nu, V = math.exp(p[0]), math.exp(p[1])
        mu = p[2] if fit_loc else loc
        u = (x - mu) / V
        return -(np.sum(_std_logpdf(u, nu)) - x.size * p[1])

    bounds = [(_LOGNU_MIN, _LOGNU_MAX), (x0[1] - 12, x0[1] + 12)] + ([(None, None)] if fit_loc else [])
    # several starts guard against the flat ln(nu) direction near the Gaussian end (where
    # L-BFGS-B may stop early); the last start sits on the Gaussian bound itself
    best = None
    for lnu in ((x0[0], math.log(50.0), _LOGNU_MAX) if multi_start else (x0[0],)):
        start = np.array(x0, dtype=float)
        start[0] = lnu
        res = optimize.minimize(nll, start, method="L-BFGS-B", bounds=bounds,
                                options={"ftol": 1e-13, "gtol": 1e-9})
        if best is None or res.fun < best.fun:
            best = res
    p = best.x
    res = best
    return math.exp(p[0]), math.exp(p[1]), (float(p[2]) if fit_loc else float(loc)), -float(res.fun), p


def fit_q_gaussian(samples, loc=0.0, n_boot=200, ci_level=0.95, rng=0):
    """Maximum-likelihood q-Gaussian (Student t) fit of 1-d samples.

    Parameters
    ----------
    samples : array_like (n,), n >= 10
        Typically Xi_s / gamma (see :func:`scaled_residuals`).
    loc : float or None
        Fixed location (default 0); None fits it too.
    n_boot : int
        Number of bootstrap resamples for the percentile intervals of q and V (0: none).
    ci_level : float in (0, 1)
    rng : int or numpy.random.Generator
        Seed of the bootstrap.

    Returns
    -------
    QFit. q is restricted to (1 + 2e-7, 2.905) (nu in [0.05, 1e7]); ``at_gauss_bound`` flags
    a fit that ran into the Gaussian end (q indistinguishable from 1).
    """
    x = np.asarray(samples, dtype=float).ravel()
    if x.size < 10:
        raise ValueError(f"samples must hold at least 10 values, got {x.size}")
    bad = ~np.isfinite(x)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"samples must be finite, got {float(x[k])!r} at (flattened) index {k}")
    if not np.ptp(x) > 0:
        raise ValueError(f"samples have zero spread (all equal to {float(x[0])!r}): no scale to fit")
    if loc is not None:
        if isinstance(loc, (str, bytes)):
            raise TypeError(f"loc must be a real number or None, got {loc!r}")
        try:
            loc = float(loc)
        except (TypeError, ValueError):
            raise TypeError(f"loc must be a real number or None, got {loc!r}") from None
        if not math.isfinite(loc):
            raise ValueError(f"loc must be finite (or None to fit it), got {loc!r}")
    if not 0 < ci_level < 1:
        raise ValueError(f"ci_level must be in (0, 1), got {ci_level!r}")
    if isinstance(n_boot, (bool, np.bool_)) or not isinstance(n_boot, (int, np.integer, float, np.floating)):
        raise TypeError(f"n_boot must be an integer >= 0, got {n_boot!r}")
    if isinstance(n_boot, (float, np.floating)) and not (math.isfinite(n_boot) and float(n_boot).is_integer()):
        raise ValueError(f"n_boot must be an integer >= 0, got {n_boot!r}")
    n_boot = int(n_boot)
    if n_boot < 0:
        raise ValueError(f"n_boot must be >= 0, got {n_boot}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    c = float(np.median(x)) if loc is None else float(loc)
    mad = float(np.median(np.abs(x - c))) * 1.4826
    if not mad > 0:
        mad = float(np.std(x)) or 1.0
    x0 = [math.log(5.0), math.log(mad)] + ([c] if loc is None else [])
    nu, V, mu, ll, p = _ml_t(x, loc, x0)
    q = float(q_from_nu(nu))
    # Gaussian alternative with the same location treatment
    if loc is None:
        mg, sg = float(x.mean()), float(x.std())
    else:
        mg, sg = float(loc), float(np.sqrt(np.mean((x - loc) ** 2)))
    llg = float(np.sum(stats.norm.logpdf(x, mg, sg)))
    ks = stats.kstest(x, lambda z: _std_cdf((z - mu) / V, nu))
    ci = {}
    if n_boot > 0:
        qs, Vs = np.empty(n_boot), np.empty(n_boot)
        for k in range(n_boot):
            xb = x[rng.integers(0, x.size, x.size)]
            nub, Vb, _, _, _ = _ml_t(xb, loc, p, multi_start=False)   # warm start at the MLE
            qs[k], Vs[k] = q_from_nu(nub), Vb
        a = 0.5 * (1 - ci_level)
        ci = {"q": tuple(float(v) for v in np.quantile(qs, [a, 1 - a])),
              "V": tuple(float(v) for v in np.quantile(Vs, [a, 1 - a]))}
    return QFit(q=q, V=V, loc=mu, nu=nu, ci=ci, loglik=ll, loglik_gauss=llg,
                delta_aic=2 * (ll - llg) - 2, ks=float(ks.statistic), ks_pvalue=float(ks.pvalue),
                n=int(x.size), at_gauss_bound=bool(nu > 0.99 * 1e7))


# --------------------------------------------------------------------------------------
def scaled_residuals(transitions, branch="c", mean_fit=None, region="seed"):
    """Xi_s / gamma = (xi' - m_s(xi)) / gamma of one step in region CC (branch 'c') or VV ('v').

    ``mean_fit`` (a MeanLineFit, or a TransitionKernel whose mean lines are used) defaults
    to the step's own fit (:func:`fit_mean_lines`).
    """
    if branch not in ("c", "v"):
        raise ValueError(f"branch must be 'c' or 'v', got {branch!r}")
    xi, xa, kind, gamma = as_arrays(transitions)
    if not (math.isfinite(gamma) and gamma > 0):
        raise ValueError(f"gamma must be > 0 to scale residuals, got {gamma!r}")
    m = _region_mask(xi, xa, kind, branch, region)
    if isinstance(mean_fit, TransitionKernel):
        mean = mean_fit.mean(xi[m], gamma)
    else:
        f = fit_mean_lines((xi, xa, kind, gamma), region=region) if mean_fit is None else mean_fit
        a, b = getattr(f, f"a_{branch}"), getattr(f, f"b_{branch}")
        mean = (a + 1.0) * xi[m] + b
    return (xa[m] - mean) / gamma


@dataclass(frozen=True)
class CPDFit:
    """q-Gaussian fits of one branch: per step (list of QFit, same order as gammas) and pooled."""

    branch: str
    gammas: np.ndarray
    per_step: list
    pooled: QFit


def fit_cpd(transitions_list, branch="c", region="seed", n_boot=200, rng=0, min_samples=30):
    """Per-step and pooled ML q-Gaussian fits of Xi_s/gamma (each step about its own mean line).

    Steps with fewer than ``min_samples`` residuals get None in ``per_step``.  Pooling mixes
    steps whose widths per gamma may differ (e.g. different phi - phi_J), which fattens tails:
    compare the per-step q's with the pooled one.
    """
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    res, gam, per = [], [], []
    for tr in transitions_list:
        r = scaled_residuals(tr, branch, region=region)
        gam.append(as_arrays(tr)[3])
        res.append(r)
        per.append(fit_q_gaussian(r, n_boot=n_boot, rng=rng) if r.size >= min_samples else None)
    pooled = np.concatenate(res) if res else np.empty(0)
    return CPDFit(branch=branch, gammas=np.array(gam), per_step=per,
                  pooled=fit_q_gaussian(pooled, n_boot=n_boot, rng=rng))


def collapse(transitions_list, branch="c", bins=81, limit=None, region="seed"):
    """Self-similar collapse data: for every step, gamma W against Xi_s / gamma.

    Returns (centres (bins,), densities (steps, bins), gammas (steps,)): densities are the
    histogram densities of Xi_s / gamma (= gamma W_s as a function of Xi_s / gamma), all on
    common bins spanning [-limit, limit] (default: 99th percentile of |Xi_s/gamma| pooled).
    """
    res = [scaled_residuals(tr, branch, region=region) for tr in transitions_list]
    gam = np.array([as_arrays(tr)[3] for tr in transitions_list])
    if limit is None:
        pooled = np.concatenate(res)
        limit = float(np.quantile(np.abs(pooled), 0.99)) if pooled.size else 1.0
    edges = np.linspace(-limit, limit, int(bins) + 1)
    dens = np.array([np.histogram(r, edges)[0] / max(r.size, 1) / np.diff(edges) for r in res])
    return 0.5 * (edges[1:] + edges[:-1]), dens, gam


# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KernelFitReport:
    """What :func:`fit_kernel` measured: mean-line fits per step, scaling fit, CPD fits."""

    mean_lines: list
    scaling: ScalingFit
    cpd_c: CPDFit
    cpd_v: CPDFit
    gammas: np.ndarray = field(repr=False)


def fit_kernel(transitions_list, gamma_range=None, region="seed", method="wls", n_boot=0, rng=0):
    """Fit a :class:`TransitionKernel` to the transitions of several steps.

    A_c, B_c, B_v and a_v come from the Eq. 7 scaling fit of the mean lines; q_s and V_s from
    the pooled ML q-Gaussian fit of Xi_s / gamma over the steps in ``gamma_range`` (V_s is the
    Eq. 11 scale, so ScalingFit.V_s, an amplitude of the standard deviation, is reported
    separately in the report, not used).

    Returns
    -------
    (TransitionKernel, KernelFitReport)
    """
    trs = list(transitions_list) if isinstance(transitions_list, (list, tuple)) else [transitions_list]
    if not trs:
        raise ValueError("transitions_list must hold at least one step, got none")
    fits = [fit_mean_lines(t, region=region) for t in trs]
    g = np.array([f.gamma for f in fits])
    sc = fit_scaling(fits, g, gamma_range=gamma_range, method=method)
    lo, hi = sc.gamma_range
    sel = [t for t, gg in zip(trs, g) if lo <= gg <= hi]
    cpd_c = fit_cpd(sel, "c", region=region, n_boot=n_boot, rng=rng)
    cpd_v = fit_cpd(sel, "v", region=region, n_boot=n_boot, rng=rng)
    kern = TransitionKernel(q_c=cpd_c.pooled.q, q_v=cpd_v.pooled.q, V_c=cpd_c.pooled.V, V_v=cpd_v.pooled.V,
                            A_c=sc.A_c, B_c=sc.B_c, B_v=sc.B_v, a_v=(sc.A_v if math.isfinite(sc.A_v) else 0.0))
    return kern, KernelFitReport(mean_lines=fits, scaling=sc, cpd_c=cpd_c, cpd_v=cpd_v, gammas=g)
