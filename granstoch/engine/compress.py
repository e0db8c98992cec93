"""Quasi-static isotropic compression: affine radius scaling, then relaxation.

Stop criterion (no silent under-relaxation): the affine step creates a force imbalance
a_0 = max_i |F_i| / m_i of the scaled packing, which is small for a small step (about
4e-6 k_n sigma_bar / m for dphi = 4e-6 near jamming).  By default (``tol=None``) the
relaxation stops at ``min(scene.tol, rel_tol a_0)`` with ``rel_tol = 1e-4``
(:data:`DEFAULT_REL_TOL`), so every step removes its own imbalance by four orders of
magnitude at least, whatever dphi; an absolute tolerance alone (``tol`` given, or
``rel_tol=None``) that lies within a factor 10 of a_0 leaves the step barely relaxed and
gets a :class:`UserWarning` naming both numbers.  The criterion used, a_0 and rel_tol are
recorded in the result (:attr:`CompressionResult.tol`, ``.imbalance``, ``.rel_tol``) and
in the packing's metadata.

One step by dphi multiplies every radius by sqrt(1 + dphi/phi) (positions and box fixed,
so the area fraction becomes phi + dphi exactly and the step is affine), then relaxes with
the scene's relaxer (FIRE for mu = 0, DampedMD for mu > 0) or the one given.  The input
packing is never mutated.  Tangential springs and spins of a frictional packing are
carried into the relaxation (they belong to the state).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from typing import Iterator, Optional

import numpy as np

from ..validation import check_int, check_positive
from .forces import check_packing
from .minimize import RelaxResult, Relaxer, default_relaxer
from .packing import Packing
from .results import PairResult

__all__ = ["Compressor", "CompressionResult", "DEFAULT_REL_TOL", "UNDER_RELAXED_FACTOR"]

#: Default relative stop criterion of a compression step (see the module docstring).
DEFAULT_REL_TOL = 1e-4
#: An absolute tolerance above imbalance / UNDER_RELAXED_FACTOR gets a warning.
UNDER_RELAXED_FACTOR = 10.0


@dataclasses.dataclass(frozen=True)
class CompressionResult(PairResult):
    """One compression step: the relaxed packing and the diagnostics.

    ``packing, result = Compressor(dphi).compress(p)`` unpacks to ``(self.packing, self)``.

    Attributes
    ----------
    packing : Packing
        The compressed and relaxed packing.
    relax : RelaxResult
        The relaxation after the affine step.
    phi_before, phi_after, dphi : float
        Area fractions before and after, and the increment.
    steps, force_evals : int
        Of the relaxation.
    wall_time : float
        Seconds (scaling + relaxation).
    max_acceleration, max_velocity : float
        Final residuals [k_n sigma_bar / m], [sigma_bar / time].
    converged : bool
    relaxer : str
    imbalance : float
        max |F_i| / m_i right after the affine step [k_n sigma_bar / m].
    tol : float
        The stop criterion used [k_n sigma_bar / m].
    rel_tol : float or None
        The relative criterion (None: the absolute tolerance alone).
    """

    packing: Packing
    relax: RelaxResult
    phi_before: float
    phi_after: float
    dphi: float
    steps: int
    force_evals: int
    wall_time: float
    max_acceleration: float
    max_velocity: float
    converged: bool
    relaxer: str
    imbalance: float = float("nan")
    tol: float = float("nan")
    rel_tol: Optional[float] = None

    @property
    def relax_result(self) -> RelaxResult:
        """Alias of :attr:`relax` (the former name)."""
        return self.relax

    def as_pair(self):
        """``(packing, self)``: what the operation returned before."""
        return (self.packing, self)


class Compressor:
    """Isotropic compression by ``dphi`` followed by relaxation.

    Parameters
    ----------
    dphi : float
        Area-fraction increment (negative values decompress), |dphi| > 0.
    relaxer : Relaxer, optional
        Any object with the :class:`granstoch.engine.minimize.Relaxer` protocol (FIRE,
        DampedMD, ...).  Default: :func:`default_relaxer` of the packing's scene.
    tol : float, optional
        Absolute tolerance [k_n sigma_bar / m].  Default: ``min(scene.tol, rel_tol a_0)``
        with a_0 the imbalance of the affine step (module docstring); given, it is used
        alone (warning if within a factor 10 of a_0).
    rel_tol : float or None
        Relative criterion when ``tol`` is None (default 1e-4); None: ``scene.tol``
        alone.
    max_steps : int
        Step budget of each relaxation, >= 1.
    raise_on_failure : bool
        Passed to the relaxer (ConvergenceError / NotJammedError, or a result with
        ``converged`` False).
    """

    def __init__(self, dphi: float, relaxer: Optional[Relaxer] = None,
                 tol: Optional[float] = None, max_steps: int = 5_000_000,
                 raise_on_failure: bool = True, rel_tol: Optional[float] = DEFAULT_REL_TOL):
        try:
            dphi = float(dphi)
        except (TypeError, ValueError):
            raise TypeError(f"dphi must be a real number, got {dphi!r}") from None
        if not math.isfinite(dphi) or dphi == 0:
            raise ValueError(f"dphi must be finite and non-zero, got {dphi!r}")
        self.dphi = dphi
        if relaxer is not None and not isinstance(relaxer, Relaxer):
            raise TypeError(f"relaxer must have a name and a relax() method (the Relaxer "
                            f"protocol), got {relaxer!r}")
        self.relaxer = relaxer
        self.tol = None if tol is None else check_positive("tol", tol)
        self.rel_tol = None if rel_tol is None else check_positive("rel_tol", rel_tol)
        if self.rel_tol is not None and not self.rel_tol < 1:
            raise ValueError(f"rel_tol must be < 1, got {rel_tol!r}")
        self.max_steps = check_int("max_steps", max_steps, 1)
        self.raise_on_failure = bool(raise_on_failure)

    def __repr__(self) -> str:
        return (f"Compressor(dphi={self.dphi!r}, relaxer={self.relaxer!r}, tol={self.tol!r}, "
                f"rel_tol={self.rel_tol!r})")

    def scaled_radii(self, packing: Packing) -> np.ndarray:
        """(N,) radii after the affine step, R' = R sqrt(1 + dphi / phi) [sigma_bar]."""
        check_packing(packing)
        phi = packing.phi
        if phi + self.dphi >= 1 or phi + self.dphi <= 0:
            raise ValueError(f"dphi = {self.dphi!r} takes phi = {phi!r} out of (0, 1)")
        return packing.radii * math.sqrt(1.0 + self.dphi / phi)

    def scaled(self, packing: Packing) -> Packing:
        """The affinely compressed (unrelaxed) packing: R' = R sqrt(1 + dphi / phi)."""
        return packing.replace(radii=self.scaled_radii(packing))

    def compress(self, packing: Packing) -> CompressionResult:
        """Compress once and relax.

        Returns
        -------
        CompressionResult
            ``after, info = Compressor(dphi).compress(p)`` still works.
        """
        t0 = time.perf_counter()
        check_packing(packing)
        relaxer = self.relaxer if self.relaxer is not None else default_relaxer(packing.scene)
        extra = dict(compression_dphi=self.dphi, phi_before=packing.phi)
        rel_tol = self.rel_tol if self.tol is None else None
        res = relaxer.relax(self.scaled(packing), tol=self.tol, max_steps=self.max_steps,
                            raise_on_failure=self.raise_on_failure, metadata=extra,
                            rel_tol=rel_tol)
        a0 = res.initial_acceleration
        if rel_tol is None and res.tol > a0 / UNDER_RELAXED_FACTOR:
            warnings.warn(
                f"Compressor(dphi={self.dphi:g}): the tolerance {res.tol:.3g} k_n sigma_bar/m "
                f"is within a factor {UNDER_RELAXED_FACTOR:g} of the force imbalance "
                f"{a0:.3g} k_n sigma_bar/m that the affine step created, so the step is "
                f"barely relaxed; leave tol=None (relative criterion) or pass "
                f"tol <= {a0 / UNDER_RELAXED_FACTOR / 10:.3g}", UserWarning, stacklevel=2)
        new = res.packing
        return CompressionResult(new, res, packing.phi, new.phi, self.dphi, res.steps,
                                 res.force_evals, time.perf_counter() - t0,
                                 res.max_acceleration, res.max_velocity, res.converged,
                                 res.relaxer, a0, res.tol, rel_tol)

    def path(self, packing: Packing, n_steps: int) -> Iterator[CompressionResult]:
        """Yield a :class:`CompressionResult` for each of ``n_steps`` successive
        compressions (each unpacks to ``(packing, result)``)."""
        n_steps = check_int("n_steps", n_steps, 0)
        current = packing
        for _ in range(n_steps):
            out = self.compress(current)
            current = out.packing
            yield out
