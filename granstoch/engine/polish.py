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

from ..errors import ConvergenceError, NotJammedError
from ..validation import check_int, check_positive, check_threads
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
        self.threads = None if threads is None else check_threads(threads)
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
        (default 5,000,000) bounds both stages together, and a_0 is the imbalance the
        first stage started from.
        """
        t0 = time.perf_counter()
        check_packing(packing)
        tol = packing.scene.tol if tol is None else check_positive("tol", tol)
        rel_tol = None if rel_tol is None else check_positive("rel_tol", rel_tol)
        max_steps = check_int("max_steps", 5_000_000 if max_steps is None else max_steps, 1)
        then = self.then if self.then is not None else _fast_relaxer(packing, self.threads)
        if packing.scene.frictional and isinstance(then, FIRE):
            raise ValueError(f"then = {then!r} cannot relax the frictional packing (scene "
                             f"{packing.scene.name!r}, mu = {packing.scene.mu}): use "
                             f"DampedMD or leave then=None")
        if criterion(tol, rel_tol, packing.max_acceleration) >= self.handover_tol:
            # the criterion is not below the hand-over: the first dynamics alone
            return self.first.relax(packing, tol=tol, max_steps=max_steps,
                                    raise_on_failure=raise_on_failure,
                                    require_jammed=require_jammed, metadata=metadata,
                                    rel_tol=rel_tol)
        r1 = self.first.relax(packing, tol=self.handover_tol, max_steps=max_steps,
                              raise_on_failure=False, require_jammed=False,
                              metadata=metadata)
        final = criterion(tol, rel_tol, r1.initial_acceleration)
        left = max_steps - r1.steps
        if not r1.converged or final >= self.handover_tol or left < 1:
            # no second stage: failed, already there, or no steps left
            status = r1.status if not r1.converged or final >= self.handover_tol \
                else "max_steps"
            return self._combined(r1, None, final, rel_tol, status, raise_on_failure, t0)
        r2 = then.relax(r1.packing, tol=final, max_steps=left, raise_on_failure=False,
                        require_jammed=require_jammed, metadata=metadata)
        return self._combined(r1, r2, final, rel_tol, r2.status, raise_on_failure, t0)

    def _combined(self, r1: RelaxResult, r2: Optional[RelaxResult], final: float,
                  rel_tol: Optional[float], status: str, raise_on_failure: bool,
                  t0: float) -> RelaxResult:
        """One RelaxResult of both stages (raising as a single relaxer would)."""
        last = r2 if r2 is not None else r1
        steps = r1.steps + (r2.steps if r2 is not None else 0)
        params = dict(first=r1.relaxer, first_params=r1.params, first_steps=r1.steps,
                      handover_tol=self.handover_tol,
                      then=r2.relaxer if r2 is not None else None,
                      then_params=r2.params if r2 is not None else None,
                      then_steps=r2.steps if r2 is not None else 0)
        converged = status == "converged" and last.converged
        new = last.packing
        if new is not None:
            md = new.metadata
            md.update(relaxer=self.name, relaxer_params=params, steps=steps, tol=final,
                      converged=converged, initial_acceleration=r1.initial_acceleration)
            if rel_tol is not None:
                md.update(rel_tol=rel_tol)
            new = new.replace(metadata=md)
        res = RelaxResult(new, converged, steps,
                          r1.force_evals + (r2.force_evals if r2 is not None else 0),
                          time.perf_counter() - t0, last.max_acceleration,
                          last.max_velocity, self.name, params,
                          jammed=r2.jammed if r2 is not None else None, status=status,
                          tol=final, initial_acceleration=r1.initial_acceleration)
        if raise_on_failure and not converged:
            raise ConvergenceError(
                f"{self.name} did not reach tol = {final:g} in {steps} steps ({r1.steps} "
                f"{r1.relaxer} to {self.handover_tol:g}, then "
                f"{params['then_steps']} {params['then']}; max |a| = "
                f"{last.max_acceleration:.3g}, status {status})", result=res, packing=new)
        if raise_on_failure and res.jammed is False:
            raise NotJammedError(
                f"the packing relaxed to a state without a force-carrying contact network "
                f"(phi = {new.phi:.6f}, {new.n_contacts} contacts): it is below jamming",
                result=res, packing=new)
        return res
