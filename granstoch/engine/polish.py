"""A relaxation in two stages: one dynamics to a hand-over tolerance, another to the end.

Why: the paper's relaxation dynamics (molecular dynamics of the contact law, damping in
the contacts only) loses the slow modes of a packing near jamming: its damping rate falls
like omega^2, so the last decades of the residual force take millions of steps (measured
on an N = 1872 poly-dispersed frictional packing: 1.24 million steps from every |a| < 1e-6
to 1e-10, and a dphi = 4e-5 step not at 1e-10 after 3 million).  To ask what a tighter
tolerance changes *after* the paper's own relaxation, :class:`Polished` runs the paper's
dynamics to its tolerance and hands the packing over to a fast relaxer for the rest.
"""
from __future__ import annotations

import time
from typing import Mapping, Optional

from ..validation import check_positive
from .forces import check_packing
from .minimize import DEFAULT_BACKGROUND_DAMPING, FIRE, DampedMD, Relaxer, RelaxResult, \
    criterion
from .packing import Packing

__all__ = ["Polished"]


def _fast_relaxer(packing: Packing, threads: Optional[int]) -> Relaxer:
    """FIRE without friction, damped MD with background damping with it (whatever the
    scene's own relaxer fields say: those describe the first stage)."""
    if packing.scene.frictional:
        return DampedMD(background_damping=DEFAULT_BACKGROUND_DAMPING, threads=threads)
    return FIRE(threads=threads)


class Polished:
    """``first`` until every |a| < ``handover_tol``, then ``then`` to the criterion.

    Parameters
    ----------
    first : Relaxer
        The first stage's dynamics (for example the paper's
        ``DampedMD(background_damping=0.0, velocity_tol_factor=1e3)``).
    handover_tol : float
        Acceleration at which the first stage stops [k_n sigma_bar / m].  When the
        requested criterion is not below it, ``first`` alone does the whole relaxation.
    then : Relaxer, optional
        The second stage; default :class:`FIRE` for frictionless packings and
        :class:`DampedMD` with background damping 0.1 sqrt(k_n/m) for frictional ones.
    threads : int, optional
        Threads of the default second stage.

    Notes
    -----
    The relative criterion (``rel_tol``) is taken against the imbalance the *first*
    stage started from, so ``Compressor``'s default criterion means the same as with a
    single relaxer.  The result's ``steps`` and ``force_evals`` add both stages; its
    ``params`` name each stage, its parameters and its steps.
    """

    def __init__(self, first: Relaxer, handover_tol: float,
                 then: Optional[Relaxer] = None, threads: Optional[int] = None):
        for who, r in (("first", first), ("then", then)):
            if r is not None and not isinstance(r, Relaxer):
                raise TypeError(f"{who} must be a relaxer (e.g. granstoch.FIRE), got {r!r}")
        if first is None:
            raise TypeError("first must be a relaxer (e.g. granstoch.DampedMD), got None")
        self.first = first
        self.handover_tol = check_positive("handover_tol", handover_tol)
        self.then = then
        self.threads = threads
        self.name = f"{first.name}+polish"

    def __repr__(self) -> str:
        return (f"Polished({self.first!r}, handover_tol={self.handover_tol:g}, "
                f"then={self.then!r})")

    def relax(self, packing: Packing, tol: Optional[float] = None,
              max_steps: Optional[int] = 5_000_000, raise_on_failure: bool = True,
              require_jammed: bool = True, metadata: Optional[Mapping] = None,
              rel_tol: Optional[float] = None) -> RelaxResult:
        """Relax ``packing`` to every |a| < min(tol, rel_tol a_0) in two stages.

        Parameters, returns, raises: as :meth:`granstoch.FIRE.relax`; ``max_steps``
        bounds both stages together.
        """
        t0 = time.perf_counter()
        check_packing(packing)
        tol = packing.scene.tol if tol is None else check_positive("tol", tol)
        rel_tol = None if rel_tol is None else check_positive("rel_tol", rel_tol)
        final = criterion(tol, rel_tol, packing.max_acceleration)
        if final >= self.handover_tol:
            return self.first.relax(packing, tol=final, max_steps=max_steps,
                                    raise_on_failure=raise_on_failure,
                                    require_jammed=require_jammed, metadata=metadata)
        r1 = self.first.relax(packing, tol=self.handover_tol, max_steps=max_steps,
                              raise_on_failure=raise_on_failure, require_jammed=False,
                              metadata=metadata)
        if not r1.converged:
            return r1
        then = self.then if self.then is not None else _fast_relaxer(packing, self.threads)
        left = None if max_steps is None else max(1, max_steps - r1.steps)
        r2 = then.relax(r1.packing, tol=final, max_steps=left,
                        raise_on_failure=raise_on_failure, require_jammed=require_jammed,
                        metadata=metadata)
        params = dict(first=r1.relaxer, first_params=r1.params, first_steps=r1.steps,
                      handover_tol=self.handover_tol, then=r2.relaxer,
                      then_params=r2.params, then_steps=r2.steps)
        new = r2.packing
        if new is not None:
            md = new.metadata
            md.update(relaxer=self.name, relaxer_params=params, steps=r1.steps + r2.steps,
                      initial_acceleration=r1.initial_acceleration)
            new = new.replace(metadata=md)
        return RelaxResult(new, r2.converged, r1.steps + r2.steps,
                           r1.force_evals + r2.force_evals, time.perf_counter() - t0,
                           r2.max_acceleration, r2.max_velocity, self.name, params,
                           jammed=r2.jammed, status=r2.status, tol=final,
                           initial_acceleration=r1.initial_acceleration)
