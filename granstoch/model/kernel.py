"""The q-Gaussian transition kernel W(xi'|xi) of one compression step (Sec. 3.2-3.4 of the
paper by Saitoh, Magnanimo and Luding) and its fit to measured steps.

For a compression step with scaled strain increment ``gamma = dphi / (phi - phi_J)`` the
scaled overlap ``xi`` of a Delaunay edge becomes ``xi'`` with conditional density

* ``xi > 0`` (contacts, the CC/CV branch "c"):
  ``xi' = m_c(xi) + V_c * gamma * Z_c``, ``m_c(xi) = (A_c gamma + 1) xi + B_c gamma``;
* ``xi <= 0`` (virtual contacts, the VV/VC branch "v"):
  ``xi' = m_v(xi) + V_v * gamma * Z_v``, ``m_v(xi) = (a_v gamma + 1) xi + B_v gamma``;

where ``Z_s`` is a standard q-Gaussian with index ``q_s`` (Eq. 11; see
:mod:`granstoch.model.qgaussian`: a Student t with ``nu = (3-q)/(q-1)``).  That is the
self-similar form ``gamma W(xi'|xi) = f_s(Xi_s / gamma)`` with ``Xi_s = xi' - m_s(xi)``.

Interpretation of ``a_v``: the VV slope is taken to scale with gamma like the CC slope,
``a_v(gamma) = a_v * gamma``, so that the kernel stays self-similar and tends to the
identity as ``gamma -> 0``.  The paper finds ``a_v ~ 0``.

A branch width ``V_s = 0`` is allowed and means a deterministic (delta) branch; the affine
response of the paper's footnote 5 is :meth:`TransitionKernel.affine`.
"""
from __future__ import annotations

import dataclasses
import math
import os
import warnings
from dataclasses import dataclass
from typing import Optional, Sequence

import h5py
import numpy as np

from .. import fileio
from ..errors import FileFormatError
from ..validation import RandomLike, as_rng
from .qgaussian import (NU_GAUSS, check_finite, check_gamma, check_q, nu_from_q, q_from_nu,
                        q_gaussian, std_cdf, std_logpdf, std_ppf)
from .statistics import (CPDFit, ScalingFit, StepLike, as_transitions,
                         check_region, fit_cpd, fit_mean_lines, fit_scaling,
                         synthetic_transitions)

__all__ = ["NU_GAUSS", "nu_from_q", "q_from_nu", "q_gaussian", "Branch", "TransitionKernel",
           "KernelFit", "KernelFitReport", "fit_kernel"]

SCHEMA = "granstoch.kernel"
#: version 2: written through granstoch.fileio (``complete`` attribute); 1 is still read
SCHEMA_VERSION = 2
_PARAMS = ("q_c", "q_v", "V_c", "V_v", "A_c", "B_c", "B_v", "a_v")


@dataclass(frozen=True)
class Branch:
    """One branch at a given gamma: ``xi' = s xi + b + w Z`` with ``Z ~ t(nu)``.

    Attributes
    ----------
    s : float
        Slope of the mean line (> 0).
    b : float
        Offset of the mean line (units of xi).
    w : float
        Width (t scale) of the fluctuation (units of xi); 0 is deterministic.
    nu : float
        Degrees of freedom of Z.
    """

    s: float
    b: float
    w: float
    nu: float


def _real(name, val) -> float:
    if isinstance(val, (str, bytes, bool, np.bool_)):
        raise TypeError(f"{name} must be a real number, got {val!r}")
    try:
        v = float(val)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {val!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


@dataclass(frozen=True)
class TransitionKernel:
    """Self-similar q-Gaussian transition kernel W(xi'|xi) of one compression step.

    Frozen and hashable (equal kernels have equal hashes).

    Parameters
    ----------
    q_c, q_v : float
        q-indices of the contact (xi > 0) and virtual-contact (xi <= 0) branches, in (1, 3).
    V_c, V_v : float
        Widths per unit gamma (Eq. 11 scale of Xi_s/gamma, units of xi), >= 0; 0 means a
        delta branch.
    A_c : float
        CC slope amplitude, a_c = A_c gamma.
    B_c, B_v : float
        Offset amplitudes, b_s = B_s gamma (units of xi).
    a_v : float, optional
        VV slope amplitude (a_v(gamma) = a_v gamma), default 0 (paper: a_v ~ 0).

    Notes
    -----
    The branch is chosen by the sign of the *source* overlap xi: xi > 0 uses the c branch
    (which contains both CC and CV outcomes), xi <= 0 the v branch.
    """

    q_c: float
    q_v: float
    V_c: float
    V_v: float
    A_c: float
    B_c: float
    B_v: float
    a_v: float = 0.0

    def __post_init__(self):
        put = object.__setattr__
        put(self, "q_c", check_q("q_c", self.q_c))
        put(self, "q_v", check_q("q_v", self.q_v))
        for name in _PARAMS[2:]:
            put(self, name, _real(name, getattr(self, name)))
        for name in ("V_c", "V_v"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0 (0 = deterministic branch), got "
                                 f"{getattr(self, name)!r}")

    # ---- constructors ---------------------------------------------------------------
    @classmethod
    def affine(cls, B_a: float) -> "TransitionKernel":
        """Deterministic affine kernel xi' = xi + B_a gamma (Eq. 5 and footnote 5)."""
        return cls(q_c=2.0, q_v=2.0, V_c=0.0, V_v=0.0, A_c=0.0, B_c=B_a, B_v=B_a, a_v=0.0)

    @classmethod
    def fit(cls, transitions, gamma_range=None, region: str = "paper",
            return_report: Optional[bool] = None, **kw) -> "KernelFit":
        """Fit a kernel to measured steps: the same as :func:`fit_kernel`.

        Returns
        -------
        KernelFit
            Always (``kernel, report = TransitionKernel.fit(...)`` unpacks it);
            ``return_report`` is accepted for old callers and ignored.
        """
        if return_report is not None:
            warnings.warn("TransitionKernel.fit always returns a KernelFit (.kernel, "
                          ".report); return_report is ignored", DeprecationWarning,
                          stacklevel=2)
        return fit_kernel(transitions, gamma_range=gamma_range, region=region, **kw)

    # ---- parameters -----------------------------------------------------------------
    @property
    def nu_c(self) -> float:
        """Degrees of freedom of the c branch."""
        return float(nu_from_q(self.q_c))

    @property
    def nu_v(self) -> float:
        """Degrees of freedom of the v branch."""
        return float(nu_from_q(self.q_v))

    @property
    def is_affine(self) -> bool:
        """True for a deterministic common shift (:meth:`affine`)."""
        return self.V_c == 0 and self.V_v == 0 and self.A_c == 0 and self.a_v == 0 \
            and self.B_c == self.B_v

    def branch(self, s: str, gamma: float) -> Branch:
        """The slope, offset, width and nu of branch ``s`` ('c' or 'v') at scalar gamma >= 0.

        Raises
        ------
        ValueError
            Unknown branch, or a gamma that makes the slope <= 0.
        """
        gamma = float(check_gamma(gamma, allow_zero=True))
        if s == "c":
            slope = 1.0 + self.A_c * gamma
            out = Branch(slope, self.B_c * gamma, self.V_c * gamma, self.nu_c)
        elif s == "v":
            slope = 1.0 + self.a_v * gamma
            out = Branch(slope, self.B_v * gamma, self.V_v * gamma, self.nu_v)
        else:
            raise ValueError(f"branch must be 'c' or 'v', got {s!r}")
        if not slope > 0:
            raise ValueError(
                f"gamma={gamma!r} makes the {s}-branch mean line non-increasing (slope "
                f"{slope!r} <= 0); the kernel is not valid for such large steps")
        return out

    def mean(self, xi, gamma) -> np.ndarray:
        """Mean line m_s(xi) (Eq. 6 with Eq. 7); branch by sign of xi. Broadcasts.

        Raises ValueError for non-finite xi and, like :meth:`branch`, for a gamma that makes
        the slope 1 + A_s gamma of a branch in use <= 0.
        """
        xi = check_finite("xi", np.asarray(xi, dtype=float))
        g = check_gamma(gamma, allow_zero=True)
        pos = xi > 0
        slope = np.where(pos, 1.0 + self.A_c * g, 1.0 + self.a_v * g)
        bad = ~(slope > 0)
        if np.any(bad):
            k = tuple(int(v) for v in np.argwhere(bad)[0]) if slope.ndim else ()
            gk = float(np.broadcast_to(g, slope.shape)[k])
            s = "c" if bool(np.broadcast_to(pos, slope.shape)[k]) else "v"
            raise ValueError(
                f"gamma={gk!r} makes the {s}-branch mean line non-increasing (slope "
                f"{float(slope[k])!r} <= 0); the kernel is not valid for such large steps")
        off = np.where(pos, self.B_c * g, self.B_v * g)
        return slope * xi + off

    def width(self, xi, gamma) -> np.ndarray:
        """Scale V_s gamma of the q-Gaussian about m_s(xi). Broadcasts."""
        xi = np.asarray(xi, dtype=float)
        g = check_gamma(gamma, allow_zero=True)
        return np.where(xi > 0, self.V_c, self.V_v) * g

    def _standardise(self, xi_after, xi, gamma):
        xi_after = check_finite("xi_after", np.asarray(xi_after, dtype=float))
        xi = np.asarray(xi, dtype=float)
        g = check_gamma(gamma)
        m = self.mean(xi, g)
        w = self.width(xi, g)
        xa, m, w, pos = np.broadcast_arrays(xi_after, m, w, xi > 0)
        return xa, m, w, pos

    def pdf(self, xi_after, xi, gamma) -> np.ndarray:
        """Conditional density W(xi'|xi) (per unit xi'). Broadcasts over all arguments.

        Raises ValueError for a deterministic (V_s = 0) branch, whose density is a delta.
        """
        xa, m, w, pos = self._standardise(xi_after, xi, gamma)
        out = np.empty(xa.shape)
        for mask, V, nu, name in ((pos, self.V_c, self.nu_c, "V_c"),
                                  (~pos, self.V_v, self.nu_v, "V_v")):
            if not np.any(mask):
                continue
            if V == 0:
                raise ValueError(f"pdf of a deterministic branch ({name} = 0) is a delta "
                                 "function; use cdf")
            u = (xa[mask] - m[mask]) / w[mask]
            out[mask] = np.exp(std_logpdf(u, nu)) / w[mask]
        return out

    def cdf(self, xi_after, xi, gamma) -> np.ndarray:
        """Conditional cdf Prob(xi' <= xi_after | xi). Broadcasts; exact step for V_s = 0."""
        xa, m, w, pos = self._standardise(xi_after, xi, gamma)
        out = np.empty(xa.shape)
        for mask, V, nu in ((pos, self.V_c, self.nu_c), (~pos, self.V_v, self.nu_v)):
            if not np.any(mask):
                continue
            if V == 0:
                out[mask] = (xa[mask] >= m[mask]).astype(float)
            else:
                out[mask] = std_cdf((xa[mask] - m[mask]) / w[mask], nu)
        return out

    def sample(self, xi, gamma, rng: RandomLike = None) -> np.ndarray:
        """Draw xi' for every xi at scaled strain increment gamma.

        Parameters
        ----------
        xi : (E,) array_like
            Source scaled overlaps.
        gamma : float or array_like broadcastable to xi
            >= 0 (0 gives xi back).
        rng : None, int or numpy.random.Generator

        Returns
        -------
        (E,) ndarray
            xi' (one uniform stream by inverse cdf: reproducible per seed whatever the
            split between branches).
        """
        rng = as_rng(rng)
        xi = np.asarray(xi, dtype=float)
        g = check_gamma(gamma, allow_zero=True)
        m = self.mean(xi, g)
        w = np.broadcast_to(self.width(xi, g), m.shape)
        pos = np.broadcast_to(xi > 0, m.shape)
        u = rng.random(m.shape)
        u = np.clip(u, 1e-300, 1 - 1e-16)
        z = np.where(pos, std_ppf(u, self.nu_c), std_ppf(u, self.nu_v))
        return m + w * z

    def sample_transitions(self, xi, gamma: float, rng: RandomLike = None,
                           B_a: Optional[float] = None):
        """A synthetic Transitions record sampled from this kernel.

        See :func:`granstoch.model.statistics.synthetic_transitions`.
        """
        return synthetic_transitions(self, xi, gamma, rng, B_a=B_a)

    # ---- serialisation ----------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain dict of the eight parameters (floats)."""
        return {k: float(getattr(self, k)) for k in _PARAMS}

    @classmethod
    def from_dict(cls, d: dict) -> "TransitionKernel":
        """Inverse of :meth:`to_dict`; unknown or missing keys raise ValueError."""
        unknown = set(d) - set(_PARAMS)
        if unknown:
            raise ValueError(f"unknown TransitionKernel parameters: {sorted(unknown)}")
        missing = set(_PARAMS[:-1]) - set(d)
        if missing:
            raise ValueError(f"missing TransitionKernel parameters: {sorted(missing)}")
        return cls(**d)

    def save(self, group) -> None:
        """Write to an h5py Group, or to a file path (a whole new file, atomically).

        The group gets the schema attributes of :mod:`granstoch.fileio`
        (``granstoch.kernel``, version 2) and the eight parameters as attributes.
        """
        if isinstance(group, (str, bytes)) or hasattr(group, "__fspath__"):
            with fileio.atomic_group(os.fspath(group), "/") as g:
                self._write(g)
            return
        if not isinstance(group, h5py.Group):
            raise TypeError(f"group must be an h5py.Group or a path, got "
                            f"{type(group).__name__}")
        group.attrs["complete"] = False
        self._write(group)
        group.attrs["complete"] = True

    def _write(self, g) -> None:
        fileio.write_schema(g, SCHEMA, SCHEMA_VERSION)
        for k, v in self.to_dict().items():
            g.attrs[k] = v

    @classmethod
    def load(cls, group) -> "TransitionKernel":
        """Read a kernel written by :meth:`save` (a group or a path).

        Raises
        ------
        granstoch.errors.FileFormatError
            Foreign, incomplete or damaged groups.
        """
        if isinstance(group, (str, bytes)) or hasattr(group, "__fspath__"):
            with fileio.open_group(os.fsdecode(group)) as g:
                return _read_kernel(cls, g)
        if not isinstance(group, h5py.Group):
            raise TypeError(f"group must be an h5py.Group or a path, got "
                            f"{type(group).__name__}")
        return _read_kernel(cls, group)

    def __repr__(self):
        p = ", ".join(f"{k}={getattr(self, k):.6g}" for k in _PARAMS)
        return f"TransitionKernel({p})"


def _read_kernel(cls, g) -> TransitionKernel:
    # version 1 files were written before granstoch.fileio and have no 'complete' flag
    legacy = "complete" not in g.attrs and g.attrs.get("schema") in (SCHEMA, SCHEMA.encode()) \
        and g.attrs.get("schema_version") == 1
    if not legacy:
        fileio.check_schema(g, SCHEMA, SCHEMA_VERSION)
    try:
        d = {k: float(g.attrs[k]) for k in _PARAMS}
    except KeyError as exc:
        raise FileFormatError(f"kernel group {g.name!r} lacks attribute {exc}") from None
    except (TypeError, ValueError) as exc:
        raise FileFormatError(f"kernel group {g.name!r} holds a non-numeric parameter: "
                              f"{exc}") from None
    try:
        return cls.from_dict(d)
    except (TypeError, ValueError) as exc:
        raise FileFormatError(f"kernel group {g.name!r} holds invalid parameters: "
                              f"{exc}") from exc


# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KernelFitReport:
    """What :func:`fit_kernel` measured.

    Attributes
    ----------
    mean_lines : tuple of MeanLineFit
        Per step (input order).
    scaling : ScalingFit
        Eq. 7 fit over the steps in the gamma range.
    cpd_c, cpd_v : CPDFit
        q-Gaussian fits of the two branches over the steps in the gamma range.
    gammas : (S,) ndarray
        gamma of every step.
    """

    mean_lines: tuple
    scaling: ScalingFit
    cpd_c: CPDFit
    cpd_v: CPDFit
    gammas: np.ndarray = dataclasses.field(repr=False)


@dataclass(frozen=True)
class KernelFit:
    """Result of :func:`fit_kernel`: the kernel and the report; unpacks as (kernel, report)."""

    kernel: TransitionKernel
    report: KernelFitReport

    def __iter__(self):
        return iter((self.kernel, self.report))


def fit_kernel(transitions_list: Sequence[StepLike], gamma_range=None, region: str = "paper",
               method: str = "wls", n_boot: int = 0, rng: RandomLike = 0,
               pooling: str = "pooled") -> KernelFit:
    """Fit a :class:`TransitionKernel` to the transitions of several steps.

    A_c, B_c, B_v and a_v come from the Eq. 7 scaling fit of the mean lines
    (:func:`granstoch.model.statistics.fit_scaling`); q_s and V_s from the ML q-Gaussian fit
    of Xi_s / gamma over the steps in ``gamma_range`` (V_s is the Eq. 11 scale, so
    ScalingFit.V_s, an amplitude of the standard deviation, is reported, not used).

    Parameters
    ----------
    transitions_list : sequence of Transitions (or one Transitions)
    gamma_range : (lo, hi), optional
        Steps used for the scaling and the CPD fits.
    region : {'paper', 'source'}
        Edge selection ('seed' is an old name of 'paper').
    method : {'wls', 'loglog'}
        Of the scaling fit.
    n_boot : int
        Bootstrap resamples of the CPD fits.
    rng : None, int or numpy.random.Generator
        Random state of the bootstraps.
    pooling : {'pooled', 'shape_pooled'}
        Which CPD estimate gives q_s and V_s: the paper's Xi/gamma pool (default) or
        the shape pool (q only; V_s is then the median per-step scale).

    Returns
    -------
    KernelFit
        ``kernel, report = fit_kernel(...)`` still works.
    """
    trs = list(transitions_list) if isinstance(transitions_list, (list, tuple)) \
        else [transitions_list]
    if not trs:
        raise ValueError("transitions_list must hold at least one step, got none")
    if pooling not in ("pooled", "shape_pooled"):
        raise ValueError(f"pooling must be 'pooled' or 'shape_pooled', got {pooling!r}")
    region = check_region(region)
    trs = [as_transitions(t) for t in trs]
    fits = tuple(fit_mean_lines(t, region=region) for t in trs)
    g = np.array([f.gamma for f in fits])
    sc = fit_scaling(fits, g, gamma_range=gamma_range, method=method)
    lo, hi = sc.gamma_range
    sel = [t for t, gg in zip(trs, g) if lo <= gg <= hi]
    # an int seeds each branch's bootstrap afresh (as before); a Generator is shared
    cpd = {s: fit_cpd(sel, s, region=region, n_boot=n_boot, rng=rng) for s in ("c", "v")}
    q, V = {}, {}
    for s, c in cpd.items():
        if pooling == "pooled" or c.shape_pooled is None:
            q[s], V[s] = c.pooled.q, c.pooled.V
        else:
            q[s], V[s] = c.shape_pooled.q, float(np.nanmedian(c.per_step_V()))
    kern = TransitionKernel(q_c=q["c"], q_v=q["v"], V_c=V["c"], V_v=V["v"], A_c=sc.A_c,
                            B_c=sc.B_c, B_v=sc.B_v,
                            a_v=(sc.A_v if math.isfinite(sc.A_v) else 0.0))
    return KernelFit(kern, KernelFitReport(mean_lines=fits, scaling=sc, cpd_c=cpd["c"],
                                           cpd_v=cpd["v"], gammas=g))


