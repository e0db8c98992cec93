"""The q-Gaussian (Student's t) of Eq. 11 of the paper by Saitoh, Magnanimo and Luding, its
standard-form helpers and its maximum-likelihood fit.

Eq. 11 reads ``f(x) = [1 + x^2 / (n V^2)]^(1/(1-q)) / c(q)`` with ``n(q) = (3-q)/(q-1)`` and
``c(q) = V sqrt(n) B(1/2, n/2)``.  Since ``1/(1-q) = -(n+1)/2`` this is exactly Student's t
with ``nu = n(q)`` degrees of freedom and scale ``V`` (``scipy.stats.t(df=nu, scale=V)``);
``tests/test_kernel.py`` checks this against Eq. 11 written out by hand.  ``V`` is therefore
the *scale* of the t distribution, not its standard deviation (which is
``V sqrt(nu/(nu-2))`` for ``q < 5/3`` and infinite above).  For ``nu > NU_GAUSS`` (q within
~2e-6 of 1) the normal distribution is used (the t and normal cdf differ by < 1e-6 there).

The ``std_*`` functions are those of the *standard* (unit-scale) q-Gaussian with ``nu``
degrees of freedom; the kernel, the fits and the propagators all use them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy import optimize, special, stats

from ..validation import RandomLike, as_rng, check_int

__all__ = ["NU_GAUSS", "nu_from_q", "q_from_nu", "check_q", "check_gamma", "check_finite",
           "q_gaussian", "std_cdf", "std_logpdf", "std_ppf", "std_partial_mean",
           "std_int_cdf0", "std_positive_part_mean", "QFit", "fit_q_gaussian"]

#: Above this number of degrees of freedom the q-Gaussian is replaced by the normal law.
NU_GAUSS = 1e6
#: Largest sample for the exact Kolmogorov-Smirnov p-value of a fit (scipy.stats.kstwo);
#: above it Kolmogorov's asymptotic distribution (kstwobign).  The exact one cost 12-21
#: ms per fit at n = 24576 for distances 0.01-0.1 (more than the fit itself: 18 s of a
#: full Table 2 analysis) and at most ~3.5 ms up to 5000 samples; just above 5000 the
#: asymptotic p-value is 0.7 % higher at p = 0.5, 1.5 % at p = 0.015 and 3 % at p = 1e-6
#: (0.3-1.2 % at n = 24576).
KS_EXACT_MAX = 5000


def nu_from_q(q) -> np.ndarray:
    """Degrees of freedom ``nu = (3 - q)/(q - 1)`` of the q-Gaussian with index ``q``.

    Parameters
    ----------
    q : float or array_like
        q-index in (1, 3) (q = 1 is the Gaussian, nu infinite).

    Returns
    -------
    ndarray (same shape as ``q``)

    Raises
    ------
    ValueError
        q outside (1, 3).
    """
    q = np.asarray(q, dtype=float)
    bad = ~((q > 1.0) & (q < 3.0))
    if np.any(bad):
        val = float(q[bad].flat[0]) if q.ndim else float(q)
        raise ValueError(f"q must be in (1, 3) (q-Gaussian index), got {val!r}")
    return (3.0 - q) / (q - 1.0)


def q_from_nu(nu) -> np.ndarray:
    """Inverse of :func:`nu_from_q`: ``q = (nu + 3)/(nu + 1)`` (array_like -> ndarray)."""
    nu = np.asarray(nu, dtype=float)
    return (nu + 3.0) / (nu + 1.0)


def check_q(name: str, q) -> float:
    """``q`` as a float in (1, 3); TypeError / ValueError naming ``name`` otherwise."""
    if isinstance(q, (str, bytes, bool, np.bool_)) or q is None:
        raise TypeError(f"{name} must be a real number, got {q!r}")
    try:
        q = float(q)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {q!r}") from None
    if not (1.0 < q < 3.0):
        raise ValueError(f"{name} must be in (1, 3) (q-Gaussian index), got {q!r}")
    return q


def check_gamma(gamma, allow_zero: bool = False) -> np.ndarray:
    """``gamma`` as a float array, finite and > 0 (>= 0 with ``allow_zero``).

    Raises
    ------
    ValueError
        Naming the first offending value.
    """
    g = np.asarray(gamma, dtype=float)
    bad = ~np.isfinite(g) | ((g < 0) if allow_zero else (g <= 0))
    if np.any(bad):
        val = g[bad].flat[0] if g.ndim else float(g)
        raise ValueError(f"gamma must be {'>= 0' if allow_zero else '> 0'} and finite, "
                         f"got {val!r}")
    return g


def check_finite(name: str, a: np.ndarray) -> np.ndarray:
    """Raise ValueError naming ``name``, the first non-finite index and its value."""
    bad = ~np.isfinite(a)
    if np.any(bad):
        if a.ndim == 0:
            raise ValueError(f"{name} must be finite, got {float(a)!r}")
        k = tuple(int(v) for v in np.argwhere(bad)[0])
        idx = k[0] if len(k) == 1 else k
        raise ValueError(f"{name} must be finite, got {float(a[k])!r} at index {idx}")
    return a


def q_gaussian(q: float, scale: float = 1.0, loc: float = 0.0):
    """Frozen scipy distribution of the q-Gaussian of Eq. 11.

    Parameters
    ----------
    q : float
        q-index in (1, 3).
    scale : float
        Width ``V`` of Eq. 11 (> 0): the Student-t scale, not the standard deviation.
    loc : float
        Location.

    Returns
    -------
    scipy.stats frozen distribution
        ``t(df=(3-q)/(q-1), loc, scale)``, or ``norm(loc, scale)`` when ``nu > NU_GAUSS``.
    """
    q = check_q("q", q)
    scale = float(scale)
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale!r}")
    nu = float(nu_from_q(q))
    if nu > NU_GAUSS:
        return stats.norm(loc=loc, scale=scale)
    return stats.t(df=nu, loc=loc, scale=scale)


# --------------------------------------------------------------------------------------
def std_cdf(u, nu: float):
    """cdf G(u) of the standard q-Gaussian (Student t, nu d.o.f.; normal for huge nu)."""
    if nu > NU_GAUSS:
        return special.ndtr(u)
    return special.stdtr(nu, u)


def std_logpdf(u, nu: float):
    """log f(u) of the standard q-Gaussian with nu degrees of freedom."""
    if nu > NU_GAUSS:
        return -0.5 * u * u - 0.5 * math.log(2 * math.pi)
    lc = special.gammaln(0.5 * (nu + 1)) - special.gammaln(0.5 * nu) \
        - 0.5 * math.log(nu * math.pi)
    return lc - 0.5 * (nu + 1) * np.log1p(u * u / nu)


def std_ppf(p, nu: float):
    """Quantile function G^-1(p) of the standard q-Gaussian."""
    if nu > NU_GAUSS:
        return special.ndtri(p)
    return special.stdtrit(nu, p)


def _f0(nu: float) -> float:
    """Density of the standard t at 0."""
    return math.exp(special.gammaln(0.5 * (nu + 1)) - special.gammaln(0.5 * nu)) \
        / math.sqrt(nu * math.pi)


def std_partial_mean(u, nu: float) -> np.ndarray:
    """J(u) = int_0^u z f(z) dz for the standard q-Gaussian density f (even in u).

    Closed form: with y = 1 + z^2/nu, J = f(0) nu/2 * (Y^eps - 1)/eps, eps = (1 - nu)/2,
    evaluated with expm1/log1p so that it is stable through nu = 1 (Cauchy, where it is
    f(0) nu/2 log Y) and for tiny and huge u.
    """
    u = np.asarray(u, dtype=float)
    if nu > NU_GAUSS:
        return -np.expm1(-0.5 * u * u) / math.sqrt(2 * math.pi)
    L = np.log1p(u * u / nu)
    eps = 0.5 * (1.0 - nu)
    g = L if abs(eps) < 1e-300 else np.expm1(eps * L) / eps
    return _f0(nu) * 0.5 * nu * g


def std_int_cdf0(u, nu: float) -> np.ndarray:
    """I0(u) = int_0^u G(z) dz for the standard cdf G (finite for every nu > 0).

    Written as u/2 + K(|u|) with K(a) = a (1/2 - G(-a)) - J(a), which uses only the
    accurate lower tail of G.
    """
    u = np.asarray(u, dtype=float)
    a = np.abs(u)
    K = a * (0.5 - std_cdf(-a, nu)) - std_partial_mean(a, nu)
    return 0.5 * u + K


def std_positive_part_mean(u, nu: float) -> np.ndarray:
    """H(u) = E[(u + Z)^+] = int_{-inf}^u G(z) dz (finite for nu > 1 only).

    Raises
    ------
    ValueError
        nu <= 1 (q >= 2), where E|Z| is infinite.
    """
    if nu <= 1.0:
        raise ValueError(f"E[(u+Z)^+] is infinite for nu <= 1 (q >= 2), got nu={nu!r}")
    ezp = 1.0 / math.sqrt(2 * math.pi) if nu > NU_GAUSS else _f0(nu) * nu / (nu - 1.0)
    return std_int_cdf0(u, nu) + ezp


# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class QFit:
    """Maximum-likelihood q-Gaussian fit of samples.

    Attributes
    ----------
    q, V, loc, nu : float
        q-index, Eq. 11 width (t scale, units of the samples), location, ``(3-q)/(q-1)``.
    ci : dict
        ``{'q': (lo, hi), 'V': (lo, hi)}`` bootstrap percentile intervals (empty when
        ``n_boot = 0``).
    loglik, loglik_gauss : float
        Log-likelihoods of the fit and of a normal fit with the same location treatment.
    delta_aic : float
        AIC_gauss - AIC_q (> 0 favours the q-Gaussian; one extra parameter).
    ks, ks_pvalue : float
        Kolmogorov-Smirnov distance to the fitted cdf and its p-value (optimistic since
        parameters were fitted): from the exact distribution of the distance for n <=
        ``KS_EXACT_MAX`` = 5000 samples, from Kolmogorov's asymptotic one above.
    n : int
        Number of samples.
    at_gauss_bound : bool
        The fit ran into the Gaussian end (q indistinguishable from 1).
    """

    q: float
    V: float
    loc: float
    nu: float
    ci: dict = field(default_factory=dict)
    loglik: float = math.nan
    loglik_gauss: float = math.nan
    delta_aic: float = math.nan
    ks: float = math.nan
    ks_pvalue: float = math.nan
    n: int = 0
    at_gauss_bound: bool = False

    def dist(self) -> "stats.rv_continuous":
        """Frozen scipy distribution of the fit."""
        return q_gaussian(self.q, self.V, self.loc)


_LOGNU_MIN, _LOGNU_MAX = math.log(0.05), math.log(1e7)   # q in (1.0000002, 2.905)


def _ml_t(x, loc, x0, multi_start=True):
    """ML over (ln nu, ln V[, loc]); returns (nu, V, loc, loglik, params)."""
    fit_loc = loc is None

    def nll(p):
        nu, V = math.exp(p[0]), math.exp(p[1])
        mu = p[2] if fit_loc else loc
        u = (x - mu) / V
        return -(np.sum(std_logpdf(u, nu)) - x.size * p[1])

    bounds = [(_LOGNU_MIN, _LOGNU_MAX), (x0[1] - 12, x0[1] + 12)] + \
        ([(None, None)] if fit_loc else [])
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
    return (math.exp(p[0]), math.exp(p[1]), (float(p[2]) if fit_loc else float(loc)),
            -float(best.fun), p)


def _check_samples(samples) -> np.ndarray:
    x = np.asarray(samples, dtype=float).ravel()
    if x.size < 10:
        raise ValueError(f"samples must hold at least 10 values, got {x.size}")
    bad = ~np.isfinite(x)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"samples must be finite, got {float(x[k])!r} at (flattened) index {k}")
    if not np.ptp(x) > 0:
        raise ValueError(f"samples have zero spread (all equal to {float(x[0])!r}): "
                         "no scale to fit")
    return x


def _check_loc(loc) -> Optional[float]:
    if loc is None:
        return None
    if isinstance(loc, (str, bytes)):
        raise TypeError(f"loc must be a real number or None, got {loc!r}")
    try:
        loc = float(loc)
    except (TypeError, ValueError):
        raise TypeError(f"loc must be a real number or None, got {loc!r}") from None
    if not math.isfinite(loc):
        raise ValueError(f"loc must be finite (or None to fit it), got {loc!r}")
    return loc


def _check_n_boot(n_boot) -> int:
    if isinstance(n_boot, (float, np.floating)) and math.isfinite(n_boot) and \
            float(n_boot).is_integer():
        n_boot = int(n_boot)
    if isinstance(n_boot, (float, np.floating)):
        raise ValueError(f"n_boot must be an integer >= 0, got {n_boot!r}")
    try:
        return check_int("n_boot", n_boot, 0)
    except TypeError:
        raise TypeError(f"n_boot must be an integer >= 0, got {n_boot!r}") from None


def fit_q_gaussian(samples, loc: Optional[float] = 0.0, n_boot: int = 200,
                   ci_level: float = 0.95, rng: RandomLike = 0) -> QFit:
    """Maximum-likelihood q-Gaussian (Student t) fit of 1-d samples.

    Parameters
    ----------
    samples : array_like (n,), n >= 10
        Typically Xi_s / gamma (see :func:`granstoch.model.statistics.scaled_residuals`).
    loc : float or None
        Fixed location (default 0); None fits it too.
    n_boot : int
        Number of bootstrap resamples for the percentile intervals of q and V (0: none).
    ci_level : float in (0, 1)
    rng : None, int or numpy.random.Generator
        Random state of the bootstrap (default 0: reproducible).

    Returns
    -------
    QFit
        q is restricted to (1 + 2e-7, 2.905) (nu in [0.05, 1e7]); ``at_gauss_bound`` flags
        a fit that ran into the Gaussian end (q indistinguishable from 1).
    """
    x = _check_samples(samples)
    loc = _check_loc(loc)
    if not 0 < ci_level < 1:
        raise ValueError(f"ci_level must be in (0, 1), got {ci_level!r}")
    n_boot = _check_n_boot(n_boot)
    rng = as_rng(rng)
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
    ks = stats.kstest(x, lambda z: std_cdf((z - mu) / V, nu),
                      method="exact" if x.size <= KS_EXACT_MAX else "asymp")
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
                delta_aic=2 * (ll - llg) - 2, ks=float(ks.statistic),
                ks_pvalue=float(ks.pvalue), n=int(x.size), at_gauss_bound=bool(nu > 0.99 * 1e7))
