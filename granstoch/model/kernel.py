"""The q-Gaussian transition kernel W(xi'|xi) of one compression step (seed Sec. 3.2-3.4).

For a compression step with scaled strain increment ``gamma = dphi / (phi - phi_J)`` the
scaled overlap ``xi`` of a Delaunay edge becomes ``xi'`` with conditional density

* ``xi > 0`` (contacts, the CC/CV branch "c"):
  ``xi' = m_c(xi) + V_c * gamma * Z_c``, ``m_c(xi) = (A_c gamma + 1) xi + B_c gamma``;
* ``xi <= 0`` (virtual contacts, the VV/VC branch "v"):
  ``xi' = m_v(xi) + V_v * gamma * Z_v``, ``m_v(xi) = (a_v gamma + 1) xi + B_v gamma``;

where ``Z_s`` is a standard q-Gaussian with index ``q_s`` (seed Eq. 11).  That is the
self-similar form ``gamma W(xi'|xi) = f_s(Xi_s / gamma)`` with ``Xi_s = xi' - m_s(xi)``.

q-Gaussian = Student's t
------------------------
Eq. 11 reads ``f(x) = [1 + x^2 / (n V^2)]^(1/(1-q)) / c(q)`` with ``n(q) = (3-q)/(q-1)`` and
``c(q) = V sqrt(n) B(1/2, n/2)``.  Since ``1/(1-q) = -(n+1)/2`` this is exactly Student's t
with ``nu = n(q)`` degrees of freedom and scale ``V`` (``scipy.stats.t(df=nu, scale=V)``);
``tests/test_kernel.py`` checks this against Eq. 11 written out by hand.  ``V`` is therefore
the *scale* of the t distribution, not its standard deviation (which is
``V sqrt(nu/(nu-2))`` for ``q < 5/3`` and infinite above).  For ``nu > NU_GAUSS`` (q within
~2e-6 of 1) the normal distribution is used (the t and normal cdf differ by < 1e-6 there).

Interpretation of ``a_v``: the VV slope is taken to scale with gamma like the CC slope,
``a_v(gamma) = a_v * gamma``, so that the kernel stays self-similar and tends to the
identity as ``gamma -> 0``.  The seed finds ``a_v ~ 0``.

A branch width ``V_s = 0`` is allowed and means a deterministic (delta) branch; the affine
response of the seed's footnote 5 is :meth:`TransitionKernel.affine`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special, stats

from ..errors import FileFormatError

__all__ = [
    "NU_GAUSS",
    "nu_from_q",
    "q_from_nu",
    "q_gaussian",
    "TransitionKernel",
]

#: Above this number of degrees of freedom the q-Gaussian is replaced by the normal law.
NU_GAUSS = 1e6

SCHEMA = "granstoch.kernel"
SCHEMA_VERSION = 1
_PARAMS = ("q_c", "q_v", "V_c", "V_v", "A_c", "B_c", "B_v", "a_v")


def nu_from_q(q):
    """Degrees of freedom ``nu = (3 - q)/(q - 1)`` of the q-Gaussian with index ``q`` in (1, 3).

    Raises ValueError for q outside (1, 3) (q = 1 is the Gaussian, nu infinite).
    """
    q = np.asarray(q, dtype=float)
    bad = ~((q > 1.0) & (q < 3.0))
    if np.any(bad):
        val = float(q[bad].flat[0]) if q.ndim else float(q)
        raise ValueError(f"q must be in (1, 3) (q-Gaussian index), got {val!r}")
    return (3.0 - q) / (q - 1.0)


def q_from_nu(nu):
    """Inverse of :func:`nu_from_q`: ``q = (nu + 3)/(nu + 1)``."""
    nu = np.asarray(nu, dtype=float)
    return (nu + 3.0) / (nu + 1.0)


def _check_q(name, q):
    if isinstance(q, (str, bytes)) or q is None:
        raise TypeError(f"{name} must be a real number, got {q!r}")
    try:
        q = float(q)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {q!r}") from None
    if not (1.0 < q < 3.0):
        raise ValueError(f"{name} must be in (1, 3) (q-Gaussian index), got {q!r}")
    return q


def q_gaussian(q, scale=1.0, loc=0.0):
    """Frozen scipy distribution of the q-Gaussian of seed Eq. 11.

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
    scipy.stats frozen distribution: ``t(df=(3-q)/(q-1), loc, scale)``, or ``norm(loc, scale)``
    when ``nu > NU_GAUSS``.
    """
    q = _check_q("q", q)
    scale = float(scale)
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale!r}")
    nu = float(nu_from_q(q))
    if nu > NU_GAUSS:
        return stats.norm(loc=loc, scale=scale)
    return stats.t(df=nu, loc=loc, scale=scale)


def _check_finite(name, a):
    """Raise ValueError naming ``name``, the first non-finite index and its value."""
    bad = ~np.isfinite(a)
    if np.any(bad):
        if a.ndim == 0:
            raise ValueError(f"{name} must be finite, got {float(a)!r}")
        k = tuple(int(v) for v in np.argwhere(bad)[0])
        idx = k[0] if len(k) == 1 else k
        raise ValueError(f"{name} must be finite, got {float(a[k])!r} at index {idx}")
    return a


# --------------------------------------------------------------------------------------
# standard (unit scale) helpers shared with granstoch.propagators
def _std_cdf(u, nu):
    """cdf of the standard q-Gaussian (Student t with nu d.o.f., or normal for huge nu)."""
    if nu > NU_GAUSS:
        return special.ndtr(u)
    return special.stdtr(nu, u)


def _std_logpdf(u, nu):
    if nu > NU_GAUSS:
        return -0.5 * u * u - 0.5 * math.log(2 * math.pi)
    lc = special.gammaln(0.5 * (nu + 1)) - special.gammaln(0.5 * nu) - 0.5 * math.log(nu * math.pi)
    return lc - 0.5 * (nu + 1) * np.log1p(u * u / nu)


def _std_ppf(p, nu):
    if nu > NU_GAUSS:
        return special.ndtri(p)
    return special.stdtrit(nu, p)


def _std_partial_mean(u, nu):
    """J(u) = int_0^u z f(z) dz for the standard q-Gaussian density f (even in u).

    Closed form: with y = 1 + z^2/nu, J = f(0) nu/2 * (Y^eps - 1)/eps, eps = (1 - nu)/2,
    evaluated with expm1/log1p so that it is stable through nu = 1 (Cauchy, where it is
    f(0) nu/2 log Y) and for tiny and huge u.
    """
    u = np.asarray(u, dtype=float)
    if nu > NU_GAUSS:
        return -np.expm1(-0.5 * u * u) / math.sqrt(2 * math.pi)
    f0 = math.exp(special.gammaln(0.5 * (nu + 1)) - special.gammaln(0.5 * nu)) / math.sqrt(nu * math.pi)
    L = np.log1p(u * u / nu)
    eps = 0.5 * (1.0 - nu)
    if abs(eps) < 1e-300:
        g = L
    else:
        g = np.expm1(eps * L) / eps
    return f0 * 0.5 * nu * g


def _std_int_cdf0(u, nu):
    """I0(u) = int_0^u G(z) dz for the standard cdf G (finite for every nu > 0).

    Written as u/2 + K(|u|) with K(a) = a (1/2 - G(-a)) - J(a), which uses only the
    accurate lower tail of G.
    """
    u = np.asarray(u, dtype=float)
    a = np.abs(u)
    K = a * (0.5 - _std_cdf(-a, nu)) - _std_partial_mean(a, nu)
    return 0.5 * u + K


def _std_positive_part_mean(u, nu):
    """H(u) = E[(u + Z)^+] = int_{-inf}^u G(z) dz (finite for nu > 1 only)."""
    if nu <= 1.0:
        raise ValueError(f"E[(u+Z)^+] is infinite for nu <= 1 (q >= 2), got nu={nu!r}")
    if nu > NU_GAUSS:
        ezp = 1.0 / math.sqrt(2 * math.pi)
    else:
        f0 = math.exp(special.gammaln(0.5 * (nu + 1)) - special.gammaln(0.5 * nu)) / math.sqrt(nu * math.pi)
        ezp = f0 * nu / (nu - 1.0)
    return _std_int_cdf0(u, nu) + ezp


# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Branch:
    """Parameters of one branch at a given gamma: xi' = s xi + b + w Z, Z ~ t(nu)."""

    s: float
    b: float
    w: float
    nu: float


class TransitionKernel:
    """Self-similar q-Gaussian transition kernel W(xi'|xi) of one compression step.

    Parameters
    ----------
    q_c, q_v : float
        q-indices of the contact (xi > 0) and virtual-contact (xi <= 0) branches, in (1, 3).
    V_c, V_v : float
        Widths per unit gamma (Eq. 11 scale of Xi_s/gamma), >= 0; 0 means a delta branch.
    A_c : float
        CC slope amplitude, a_c = A_c gamma.
    B_c, B_v : float
        Offset amplitudes, b_s = B_s gamma.
    a_v : float, optional
        VV slope amplitude (a_v(gamma) = a_v gamma), default 0 (seed: a_v ~ 0).

    Notes
    -----
    The branch is chosen by the sign of the *source* overlap xi: xi > 0 uses the c branch
    (which contains both CC and CV outcomes), xi <= 0 the v branch.
    """

    def __init__(self, q_c, q_v, V_c, V_v, A_c, B_c, B_v, a_v=0.0):
        self.q_c = _check_q("q_c", q_c)
        self.q_v = _check_q("q_v", q_v)
        vals = {}
        for name, val in (("V_c", V_c), ("V_v", V_v), ("A_c", A_c), ("B_c", B_c), ("B_v", B_v), ("a_v", a_v)):
            try:
                v = float(val)
            except (TypeError, ValueError):
                raise TypeError(f"{name} must be a real number, got {val!r}") from None
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
            vals[name] = v
        for name in ("V_c", "V_v"):
            if vals[name] < 0:
                raise ValueError(f"{name} must be >= 0 (0 = deterministic branch), got {vals[name]!r}")
        self.V_c, self.V_v = vals["V_c"], vals["V_v"]
        self.A_c, self.B_c, self.B_v, self.a_v = vals["A_c"], vals["B_c"], vals["B_v"], vals["a_v"]

    # ---- constructors ---------------------------------------------------------------
    @classmethod
    def affine(cls, B_a):
        """Deterministic affine kernel xi' = xi + B_a gamma (seed Eq. 5 and footnote 5)."""
        return cls(q_c=2.0, q_v=2.0, V_c=0.0, V_v=0.0, A_c=0.0, B_c=B_a, B_v=B_a, a_v=0.0)

    @classmethod
    def fit(cls, transitions, gamma_range=None, region="seed", return_report=False, **kw):
        """Fit a kernel to a list of Transitions (or arrays), see :func:`granstoch.statistics.fit_kernel`."""
        from .statistics import fit_kernel

        kernel, report = fit_kernel(transitions, gamma_range=gamma_range, region=region, **kw)
        return (kernel, report) if return_report else kernel

    # ---- parameters -----------------------------------------------------------------
    @property
    def nu_c(self):
        return float(nu_from_q(self.q_c))

    @property
    def nu_v(self):
        return float(nu_from_q(self.q_v))

    @property
    def is_affine(self):
        return self.V_c == 0 and self.V_v == 0 and self.A_c == 0 and self.a_v == 0 and self.B_c == self.B_v

    @staticmethod
    def _check_gamma(gamma, allow_zero=False):
        g = np.asarray(gamma, dtype=float)
        bad = ~np.isfinite(g) | ((g < 0) if allow_zero else (g <= 0))
        if np.any(bad):
            val = g[bad].flat[0] if g.ndim else float(g)
            raise ValueError(f"gamma must be {'>= 0' if allow_zero else '> 0'} and finite, got {val!r}")
        return g

    def branch(self, s, gamma):
        """Return the (slope, offset, width, nu) of branch ``s`` ('c' or 'v') at scalar gamma."""
        gamma = float(self._check_gamma(gamma, allow_zero=True))
        if s == "c":
            slope = 1.0 + self.A_c * gamma
            out = _Branch(slope, self.B_c * gamma, self.V_c * gamma, self.nu_c)
        elif s == "v":
            slope = 1.0 + self.a_v * gamma
            out = _Branch(slope, self.B_v * gamma, self.V_v * gamma, self.nu_v)
        else:
            raise ValueError(f"branch must be 'c' or 'v', got {s!r}")
        if not slope > 0:
            raise ValueError(
                f"gamma={gamma!r} makes the {s}-branch mean line non-increasing (slope {slope!r} <= 0); "
                "the kernel is not valid for such large steps")
        return out

    def mean(self, xi, gamma):
        """Mean line m_s(xi) (Eq. 6 with Eq. 7); branch by sign of xi. Broadcasts.

        Raises ValueError for non-finite xi and, like :meth:`branch`, for a gamma that makes
        the slope 1 + A_s gamma of a branch in use <= 0.
        """
        xi = _check_finite("xi", np.asarray(xi, dtype=float))
        g = self._check_gamma(gamma, allow_zero=True)
        pos = xi > 0
        slope = np.where(pos, 1.0 + self.A_c * g, 1.0 + self.a_v * g)
        bad = ~(slope > 0)
        if np.any(bad):
            k = tuple(int(v) for v in np.argwhere(bad)[0]) if slope.ndim else ()
            gk = float(np.broadcast_to(g, slope.shape)[k])
            s = "c" if bool(np.broadcast_to(pos, slope.shape)[k]) else "v"
            raise ValueError(
                f"gamma={gk!r} makes the {s}-branch mean line non-increasing (slope {float(slope[k])!r} <= 0); "
                "the kernel is not valid for such large steps")
        off = np.where(pos, self.B_c * g, self.B_v * g)
        return slope * xi + off

    def width(self, xi, gamma):
        """Scale V_s gamma of the q-Gaussian about m_s(xi). Broadcasts."""
        xi = np.asarray(xi, dtype=float)
        g = self._check_gamma(gamma, allow_zero=True)
        return np.where(xi > 0, self.V_c, self.V_v) * g

    def _standardise(self, xi_after, xi, gamma):
        xi_after = _check_finite("xi_after", np.asarray(xi_after, dtype=float))
        xi = np.asarray(xi, dtype=float)
        g = self._check_gamma(gamma)
        m = self.mean(xi, g)
        w = self.width(xi, g)
        xa, m, w, pos = np.broadcast_arrays(xi_after, m, w, xi > 0)
        return xa, m, w, pos

    def pdf(self, xi_after, xi, gamma):
        """Conditional density W(xi'|xi) (per unit xi'). Broadcasts over all arguments.

        Raises ValueError for a deterministic (V_s = 0) branch, whose density is a delta.
        """
        xa, m, w, pos = self._standardise(xi_after, xi, gamma)
        out = np.empty(xa.shape)
        for mask, V, nu, name in ((pos, self.V_c, self.nu_c, "V_c"), (~pos, self.V_v, self.nu_v, "V_v")):
            if not np.any(mask):
                continue
            if V == 0:
                raise ValueError(f"pdf of a deterministic branch ({name} = 0) is a delta function; use cdf")
            u = (xa[mask] - m[mask]) / w[mask]
            out[mask] = np.exp(_std_logpdf(u, nu)) / w[mask]
        return out

    def cdf(self, xi_after, xi, gamma):
        """Conditional cdf Prob(xi' <= xi_after | xi). Broadcasts; exact step for V_s = 0."""
        xa, m, w, pos = self._standardise(xi_after, xi, gamma)
        out = np.empty(xa.shape)
        for mask, V, nu in ((pos, self.V_c, self.nu_c), (~pos, self.V_v, self.nu_v)):
            if not np.any(mask):
                continue
            if V == 0:
                out[mask] = (xa[mask] >= m[mask]).astype(float)
            else:
                out[mask] = _std_cdf((xa[mask] - m[mask]) / w[mask], nu)
        return out

    def sample(self, xi, gamma, rng):
        """Draw xi' for every xi (array) at scaled strain increment gamma.

        Parameters
        ----------
        xi : array_like (E,)
        gamma : float or array_like broadcastable to xi, > 0 (0 gives xi back)
        rng : numpy.random.Generator

        Returns
        -------
        ndarray (E,) of xi'.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        xi = np.asarray(xi, dtype=float)
        g = self._check_gamma(gamma, allow_zero=True)
        m = self.mean(xi, g)
        w = np.broadcast_to(self.width(xi, g), m.shape)
        pos = np.broadcast_to(xi > 0, m.shape)
        # inverse-cdf sampling from one uniform stream keeps results reproducible per seed
        # independent of the split between branches
        u = rng.random(m.shape)
        u = np.clip(u, 1e-300, 1 - 1e-16)
        z = np.where(pos, _std_ppf(u, self.nu_c), _std_ppf(u, self.nu_v))
        return m + w * z

    def sample_transitions(self, xi, gamma, rng, B_a=None):
        """Synthetic Transitions-like record sampled from this kernel (for tests and benchmarks).

        See :func:`granstoch.statistics.synthetic_transitions`.
        """
        from .statistics import synthetic_transitions

        return synthetic_transitions(self, xi, gamma, rng, B_a=B_a)

    # ---- serialisation ----------------------------------------------------------------
    def to_dict(self):
        """Plain dict of the eight parameters (floats)."""
        return {k: float(getattr(self, k)) for k in _PARAMS}

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError."""
        unknown = set(d) - set(_PARAMS)
        if unknown:
            raise ValueError(f"unknown TransitionKernel parameters: {sorted(unknown)}")
        missing = set(_PARAMS[:-1]) - set(d)
        if missing:
            raise ValueError(f"missing TransitionKernel parameters: {sorted(missing)}")
        return cls(**d)

    def save(self, group):
        """Write to an h5py Group (or a file path, written atomically at the root).

        Attributes: schema="granstoch.kernel", schema_version=1 and the eight parameters.
        """
        import h5py

        if isinstance(group, (str, bytes)) or hasattr(group, "__fspath__"):
            import os

            path = os.fspath(group)
            tmp = f"{path}.tmp{os.getpid()}"
            with h5py.File(tmp, "w") as fh:
                self.save(fh)
            os.replace(tmp, path)
            return
        if not isinstance(group, h5py.Group):
            raise TypeError(f"group must be an h5py.Group or a path, got {type(group).__name__}")
        group.attrs["schema"] = SCHEMA
        group.attrs["schema_version"] = SCHEMA_VERSION
        for k, v in self.to_dict().items():
            group.attrs[k] = v

    @classmethod
    def load(cls, group):
        """Read a kernel written by :meth:`save`; foreign or damaged groups raise FileFormatError."""
        import h5py

        if isinstance(group, (str, bytes)) or hasattr(group, "__fspath__"):
            try:
                with h5py.File(group, "r") as fh:
                    return cls.load(fh)
            except FileFormatError:
                raise
            except OSError as exc:
                raise FileFormatError(f"cannot read kernel file {group!r}: {exc}") from exc
        if not isinstance(group, h5py.Group):
            raise TypeError(f"group must be an h5py.Group or a path, got {type(group).__name__}")
        schema = group.attrs.get("schema")
        if isinstance(schema, bytes):
            schema = schema.decode()
        if schema != SCHEMA:
            raise FileFormatError(f"group {group.name!r} is not a {SCHEMA} group (schema={schema!r})")
        try:
            version = int(group.attrs.get("schema_version", -1))
        except (TypeError, ValueError):
            raise FileFormatError(f"kernel group {group.name!r} has a corrupt schema_version "
                                  f"{group.attrs.get('schema_version')!r}") from None
        if version != SCHEMA_VERSION:
            raise FileFormatError(f"unsupported {SCHEMA} schema_version {version} (expected {SCHEMA_VERSION})")
        try:
            d = {k: float(group.attrs[k]) for k in _PARAMS}
        except KeyError as exc:
            raise FileFormatError(f"kernel group {group.name!r} lacks attribute {exc}") from None
        except (TypeError, ValueError) as exc:
            raise FileFormatError(f"kernel group {group.name!r} holds a non-numeric parameter: {exc}") from None
        try:
            return cls.from_dict(d)
        except (TypeError, ValueError) as exc:
            raise FileFormatError(f"kernel group {group.name!r} holds invalid parameters: {exc}") from exc

    def __eq__(self, other):
        if not isinstance(other, TransitionKernel):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self):
        return hash(tuple(self.to_dict().values()))

    def __repr__(self):
        p = ", ".join(f"{k}={getattr(self, k):.6g}" for k in _PARAMS)
        return f"TransitionKernel({p})"
