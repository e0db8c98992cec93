"""Quasi-static isotropic compression: affine radius scaling, then relaxation.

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
from typing import Iterator

from .packing import Packing
from .relax import DampedMD, FIRE, _check_int, _check_packing, _check_positive, default_relaxer

__all__ = ["Compressor", "CompressionResult"]


@dataclasses.dataclass
class CompressionResult:
    """Diagnostics of one compression step.

    Attributes
    ----------
    phi_before, phi_after, dphi : float
    steps, force_evals : int
    wall_time : float
        Seconds (scaling + relaxation).
    max_acceleration, max_velocity : float
        Final residuals.
    converged : bool
    relaxer : str
    relax_result : RelaxResult
    """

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
    relax_result: object


class Compressor:
    """Isotropic compression by ``dphi`` followed by relaxation.

    Parameters
    ----------
    dphi : float
        Area-fraction increment (negative values decompress), |dphi| > 0.
    relaxer : FIRE or DampedMD, optional
        Default: :func:`granstoch.relax.default_relaxer` of the packing's scene.
    tol : float, optional
        Relaxation tolerance (default the scene's).
    max_steps : int
        Step budget of each relaxation, >= 1.
    raise_on_failure : bool
        Passed to the relaxer (ConvergenceError / NotJammedError, or a result with
        ``converged`` False).
    """

    def __init__(self, dphi, relaxer=None, tol=None, max_steps=5_000_000,
                 raise_on_failure=True):
        try:
            dphi = float(dphi)
        except (TypeError, ValueError):
            raise TypeError(f"dphi must be a real number, got {dphi!r}") from None
        if not math.isfinite(dphi) or dphi == 0:
            raise ValueError(f"dphi must be finite and non-zero, got {dphi!r}")
        self.dphi = dphi
        if relaxer is not None and not hasattr(relaxer, "relax"):
            raise TypeError(f"relaxer must have a relax() method, got {relaxer!r}")
        self.relaxer = relaxer
        self.tol = None if tol is None else _check_positive("tol", tol)
        self.max_steps = _check_int("max_steps", max_steps)
        self.raise_on_failure = bool(raise_on_failure)

    def __repr__(self):
        return f"Compressor(dphi={self.dphi!r}, relaxer={self.relaxer!r}, tol={self.tol!r})"

    def _scaled_radii(self, packing):
        if not isinstance(packing, Packing):
            raise TypeError(f"packing must be a granstoch.Packing, got "
                            f"{type(packing).__name__}")
        phi = packing.phi
        if phi + self.dphi >= 1 or phi + self.dphi <= 0:
            raise ValueError(f"dphi = {self.dphi!r} takes phi = {phi!r} out of (0, 1)")
        return packing.radii * math.sqrt(1.0 + self.dphi / phi)

    def scaled(self, packing: Packing) -> Packing:
        """The affinely compressed (unrelaxed) packing: R' = R sqrt(1 + dphi / phi)."""
        return packing.replace(radii=self._scaled_radii(packing))

    def compress(self, packing: Packing):
        """Compress once; returns (new Packing, CompressionResult)."""
        t0 = time.perf_counter()
        _check_packing(packing)
        relaxer = self.relaxer if self.relaxer is not None else default_relaxer(packing.scene)
        extra = dict(compression_dphi=self.dphi, phi_before=packing.phi)
        if isinstance(relaxer, (FIRE, DampedMD)):
            # granstoch's own relaxers take the scaled radii and the metadata directly:
            # no intermediate Packing is built and validated (same result)
            radii = self._scaled_radii(packing)
            if 2 * float(radii.max()) >= packing.box:
                self.scaled(packing)            # raises the Packing's own error
            new, res = relaxer.relax(packing, tol=self.tol, max_steps=self.max_steps,
                                     raise_on_failure=self.raise_on_failure, _radii=radii,
                                     _metadata=extra)
        else:
            scaled = self.scaled(packing)
            new, res = relaxer.relax(scaled, tol=self.tol, max_steps=self.max_steps,
                                     raise_on_failure=self.raise_on_failure)
            md = new.metadata
            md.update(extra)
            new = new.replace(metadata=md)
        out = CompressionResult(packing.phi, new.phi, self.dphi, res.steps, res.force_evals,
                                time.perf_counter() - t0, res.max_acceleration,
                                res.max_velocity, res.converged, res.relaxer, res)
        return new, out

    def path(self, packing: Packing, n_steps: int) -> Iterator:
        """Yield (Packing, CompressionResult) for ``n_steps`` successive compressions."""
        if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 0:
            raise ValueError(f"n_steps must be an int >= 0, got {n_steps!r}")
        current = packing
        for _ in range(n_steps):
            current, res = self.compress(current)
            yield current, res
