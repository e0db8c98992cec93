"""Plain molecular dynamics (NVE with the scene's contact law)."""

from __future__ import annotations

import dataclasses
import time
from typing import Optional

import numpy as np

from ..validation import check_int
from .core import Engine, Mode, Status, time_step
from .forces import check_packing
from .minimize import nonfinite_error
from .packing import Packing
from .results import PairResult

__all__ = ["NVEResult", "run_nve"]


@dataclasses.dataclass(frozen=True)
class NVEResult(PairResult):
    """A run of :func:`run_nve`; ``packing, energies = run_nve(...)`` still works.

    Attributes
    ----------
    packing : Packing
        The final state.
    energies : (M, 4) float array
        Columns: step, time [time], kinetic and potential energy [k_n sigma_bar^2]
        (potential: k_n x^2 / 2 over contacts plus k_t |y|^2 / 2 of the springs).
    steps : int
    dt : float
        The time step [time].
    wall_time : float
        Seconds of the kernel loop.
    neighbour_builds : int
    """

    packing: Packing
    energies: np.ndarray
    steps: int
    dt: float
    wall_time: float
    neighbour_builds: int

    def as_pair(self):
        """``(packing, energies)``: what the operation returned before."""
        return (self.packing, self.energies)


def run_nve(packing: Packing, n_steps: int, dt: Optional[float] = None, threads: Optional[int] = None,
            sample_every: Optional[int] = None, skin: Optional[float] = None) -> NVEResult:
    """Plain velocity-Verlet MD with the scene's contact law (no background damping).

    With ``restitution = 1`` (eta_n = eta_t = 0) and mu = 0 the dynamics is Hamiltonian.

    Parameters
    ----------
    packing : Packing
    n_steps : int
        Time steps, >= 0.
    dt : float, optional
        Time step [time], default ``scene.dt_eff``; above the stability limit for the
        smallest particle mass (``scene.dt_limit(min(packing.masses))``, dashpots
        included) raises UnstableTimeStepError.
    threads : int or None
        OpenMP threads (None: one thread below 4096 particles, above that the usable cores, at most one per 2048 particles; the same bits for every count).
    sample_every : int, optional
        Steps between energy samples (default n_steps // 10, at least 1: each sample
        ends a block of kernel steps, costs a serial energy sum and a finiteness check,
        about 1 ms at N = 131072, so a dense default would cost 10 % of a 2-thread run).
    skin : float, optional
        Verlet skin [sigma_bar].

    Returns
    -------
    NVEResult
        ``.packing`` (the final state) and ``.energies`` (M, 4): step, time, kinetic,
        potential energy.

    Raises
    ------
    UnstableTimeStepError
        ``dt`` above the stability limit.
    ConvergenceError
        The state became non-finite (message names dt and the step; checked after every
        block of ``sample_every`` steps).
    """
    check_packing(packing)
    n_steps = check_int("n_steps", n_steps, 0)
    scene = packing.scene
    dt = time_step(scene, dt, packing.masses)     # in sqrt(m / k_n)
    tau = scene.time_scale
    fr = scene.frictional
    mode = Mode.of(scene)
    sample_every = (max(1, n_steps // 10) if sample_every is None
                    else check_int("sample_every", sample_every, 1))
    eng = Engine(packing, threads, skin=skin)
    eng.compute_forces(mode)
    rows = [(0, 0.0) + eng.energies()]
    step = 0
    t0 = time.perf_counter()
    while step < n_steps:
        st, done = eng.run_md(min(sample_every, n_steps - step), dt, mode)
        step += done
        # the kernel flags non-finite forces; positions that overflowed while no contact
        # existed are only seen here (checked once per sample block)
        if st == Status.NONFINITE or not eng.is_finite():
            raise nonfinite_error("run_nve", dt, step)
        rows.append((step, step * dt * tau) + eng.energies())
    wall = time.perf_counter() - t0
    md = packing.metadata
    md.update(nve_steps=n_steps, nve_dt=dt * tau, nve_wall_time=wall,
              neighbour_builds=int(eng.n_builds))
    new = packing.replace(positions=eng.positions, velocities=eng.velocities,
                          omegas=eng.omegas if fr else None,
                          history=eng.history() if fr else None, metadata=md)
    return NVEResult(new, np.array(rows, dtype=np.float64), n_steps, dt * tau, wall,
                     int(eng.n_builds))
