"""Relaxation to static packings: the relaxer protocol, FIRE and damped MD.

Relaxers
--------
:class:`FIRE`
    FIRE 2.0 (Guenole et al., Comput. Mater. Sci. 175, 109584 (2020), Algorithm 2) with
    the semi-implicit Euler integrator and the published parameters
    (N_delay = 20, N_neg_max = 2000, f_inc = 1.1, f_dec = 0.5, alpha_0 = 0.25,
    f_alpha = 0.99, dt_max = 10 dt, dt_min = 0.02 dt, initial delay on, on P <= 0 a half
    step back and v = 0).  Conservative normal springs only (contact damping is zero at
    rest, so the static states are those of the damped model).  Frictionless scenes only.
    Convergence: every |F_i| / m_i < tol.
:class:`DampedMD`
    Velocity Verlet with the full contact law (normal and tangential dashpots, Coulomb
    friction, rotations with I = m R^2 / 2) plus a background viscous damping
    -gamma m v on every particle (and -gamma I omega on every spin), so that rattlers come
    to rest too.  Default gamma = 0.1 sqrt(k_n/m) (``scene.background_damping`` if set).
    Measured (BN, N = 8192, phi = 0.852, dphi = 4e-5, tol 1e-6): gamma = 0.05 / 0.1 / 0.2
    took 955 / 491 / 298 steps and gave x_m, Z and p equal to 6 significant digits;
    without background damping free rattlers never satisfy the velocity condition.
    Convergence: every |F_i|/m_i < tol and R_i |tau_i| / I_i < tol (accelerations of the
    contact forces) and every |v_i| < tol t_c and R_i |omega_i| < tol t_c (the velocity
    condition: a particle that still moves is not static even when its force is small).

Both follow the :class:`Relaxer` protocol, which is all that :class:`Compressor` and
:func:`prepare` rely on: ``relax(packing, tol=None, max_steps=..., raise_on_failure=True,
require_jammed=True, metadata=None, rel_tol=None) -> RelaxResult``.

Tolerances are dimensionless, in the scene's units (:attr:`Scene.acceleration_scale` =
k_n sigma_bar / m): the relaxers stop when every |F_i| / m_i < tol k_n / m, so that a scene
with k_n and m rescaled relaxes to the same packing (its time and forces rescaled).  With
``rel_tol`` the criterion becomes ``min(tol, rel_tol * a_0)``, a_0 the largest acceleration
of the input state (:attr:`RelaxResult.initial_acceleration`): the relaxation then removes
the imbalance it started from by the factor ``rel_tol`` at least, whatever its size.
The background damping of DampedMD is a rate in units of sqrt(k_n / m).

Below jamming (no state with a force-carrying contact network) a converged relaxation is
reported by :class:`granstoch.errors.NotJammedError` (see :mod:`granstoch.engine.forces`).

The time step is checked by :func:`granstoch.engine.core.time_step`; a state that still
becomes non-finite (NaN / inf positions, velocities or forces, tested after every block of
steps) raises :class:`granstoch.errors.ConvergenceError` with ``status = "nonfinite"``
(also with ``raise_on_failure=False``: no Packing can hold such a state), naming dt and
the step.

Reproducibility: results are bit-identical for the same input (seed), whatever
``threads``: the multi-threaded kernels add every particle's pair forces, and every sum
over particles, in the one-thread order (granstoch/_core/gs_threads.h).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Mapping, Optional, Protocol, runtime_checkable

import numpy as np

from ..errors import ConvergenceError, NotJammedError
from ..validation import check_int, check_open_unit, check_positive, check_threads
from .core import Engine, FireParams, FireState, Mode, Status, time_step
from .forces import check_packing, jamming_overlap
from .packing import Packing
from .results import PairResult

__all__ = ["RelaxResult", "Relaxer", "FIRE", "DampedMD", "default_relaxer",
           "nonfinite_error", "criterion", "DEFAULT_BACKGROUND_DAMPING", "DEFAULT_BLOCK"]

#: Background viscous damping rate of DampedMD [sqrt(k_n / m)].
DEFAULT_BACKGROUND_DAMPING = 0.1
#: Steps run inside one nogil call before Python checks limits.
DEFAULT_BLOCK = 5000


@dataclasses.dataclass(frozen=True)
class RelaxResult(PairResult):
    """One relaxation: the relaxed packing and its diagnostics.

    ``packing, result = relaxer.relax(p)`` unpacks to ``(self.packing, self)``.

    Attributes
    ----------
    packing : Packing or None
        The relaxed (or, if not converged, partial) packing; None only for a state that
        became non-finite.
    converged : bool
    steps : int
        Time steps / FIRE iterations taken.
    force_evals : int
        Force evaluations (one per step, plus the initial one).
    wall_time : float
        Seconds of the whole relax() call (engine set-up, kernels, building the new
        Packing and the jamming test).
    max_acceleration : float
        Final max |F/m| (and R |tau| / I) [k_n sigma_bar / m].
    initial_acceleration : float
        The same before the first step (the imbalance the relaxation started from).
    max_velocity : float
        Final max |v| (and R |omega|) [sigma_bar / time].
    relaxer : str
        ``"fire"`` or ``"damped"`` (or a custom relaxer's name).
    params : dict
        Relaxer parameters and diagnostics (FIRE: largest dt reached, resets).
    jammed : bool or None
        Whether a force-carrying backbone exists (None if not tested).
    status : str
        ``"converged"``, ``"max_steps"``, ``"fire_stuck"`` or ``"nonfinite"``.
    tol : float
        The acceleration criterion used [k_n sigma_bar / m] (``min(tol, rel_tol a_0)``
        when a relative tolerance was given).
    """

    packing: Optional[Packing]
    converged: bool
    steps: int
    force_evals: int
    wall_time: float
    max_acceleration: float
    max_velocity: float
    relaxer: str
    params: dict
    jammed: Optional[bool] = None
    status: str = ""
    tol: float = float("nan")
    initial_acceleration: float = float("nan")

    def as_pair(self):
        """``(packing, self)``: what the operation returned before."""
        return (self.packing, self)


@runtime_checkable
class Relaxer(Protocol):
    """What :class:`Compressor` and :func:`prepare` need of a relaxer."""

    name: str

    def relax(self, packing: Packing, tol: Optional[float] = None,
              max_steps: Optional[int] = None, raise_on_failure: bool = True,
              require_jammed: bool = True, metadata: Optional[Mapping] = None,
              rel_tol: Optional[float] = None) -> RelaxResult:
        """Relax ``packing`` to every |a| < min(tol, rel_tol a_0) [k_n sigma_bar / m];
        ``metadata`` is added to the new packing's metadata."""
        ...


def criterion(tol: float, rel_tol: Optional[float], initial: float) -> float:
    """The stop criterion ``min(tol, rel_tol * initial)`` (``tol`` without ``rel_tol``,
    or when the initial acceleration is zero) [k_n sigma_bar / m]."""
    if rel_tol is None or not initial > 0:
        return tol
    return min(tol, rel_tol * initial)


def nonfinite_error(who: str, dt: float, steps: int,
                    result: Optional[RelaxResult] = None) -> ConvergenceError:
    """The error for a state that became NaN or inf by step ``steps`` with step ``dt``."""
    return ConvergenceError(
        f"{who}: the state became non-finite (NaN or inf) by step {steps} with "
        f"dt = {dt!r} (status nonfinite): the time step is too large for the stiffness, "
        f"damping and masses, or the velocities / parameters are unphysical",
        result=result, packing=None)


@dataclasses.dataclass(frozen=True)
class _Run:
    """What a relaxer's kernel loop measured (before the packing is built); accelerations
    in the scene's units."""

    status: str
    steps: int
    max_acceleration: float
    max_velocity: float
    params: dict
    initial_acceleration: float
    rel_tol: Optional[float]


def _finish(packing: Packing, eng: Engine, run: _Run, name: str, tol: float,
            raise_on_failure: bool, require_jammed: bool, metadata: Optional[Mapping],
            t0: float, zero_velocities: bool = False) -> RelaxResult:
    """The RelaxResult of a finished kernel loop (raising as the relaxers document)."""
    fr = eng.frictional
    converged = run.status == "converged"
    if run.status == "nonfinite" or not eng.is_finite():
        # a non-finite state cannot be stored in a Packing: report it before building one
        res = RelaxResult(None, False, run.steps, run.steps + 1, time.perf_counter() - t0,
                          run.max_acceleration, run.max_velocity, name, run.params,
                          status="nonfinite", tol=tol,
                          initial_acceleration=run.initial_acceleration)
        raise nonfinite_error(name, run.params.get("dt"), run.steps, res)
    vel = np.zeros((eng.n, 2)) if zero_velocities else eng.velocities
    md = packing.metadata
    md.update(metadata or {})
    md.update(relaxer=name, relaxer_params=run.params, tol=tol, steps=run.steps,
              converged=converged, initial_acceleration=run.initial_acceleration)
    if run.rel_tol is not None:
        md.update(rel_tol=run.rel_tol)
    new = packing.replace(positions=eng.positions, velocities=vel,
                          omegas=eng.omegas if fr else None,
                          history=eng.history() if fr else None, metadata=md)
    jammed = None
    if converged and require_jammed:
        jammed = eng.jammed(jamming_overlap(new, tol))
    res = RelaxResult(new, converged, run.steps, run.steps + 1, time.perf_counter() - t0,
                      run.max_acceleration, run.max_velocity, name, run.params,
                      jammed=jammed, status=run.status, tol=tol,
                      initial_acceleration=run.initial_acceleration)
    if raise_on_failure and not converged:
        raise ConvergenceError(
            f"{name} did not reach tol = {tol:g} in {run.steps} steps "
            f"(max |a| = {run.max_acceleration:.3g}, max |v| = "
            f"{run.max_velocity:.3g}, status {run.status})", result=res, packing=new)
    if raise_on_failure and jammed is False:
        raise NotJammedError(
            f"the packing relaxed to a state without a force-carrying contact "
            f"network (phi = {new.phi:.6f}, {new.n_contacts} contacts): it is "
            f"below jamming", result=res, packing=new)
    return res


class FIRE:
    """FIRE 2.0 minimiser for frictionless packings (parameters as published).

    Parameters
    ----------
    n_delay, n_neg_max, f_inc, f_dec, alpha0, f_alpha : FIRE 2.0 parameters.
        n_delay >= 0, n_neg_max >= 1, f_inc > 1, f_dec, alpha0 and f_alpha in (0, 1).
    dt_max_factor, dt_min_factor : float
        dt_max and dt_min in units of the MD time step ``dt`` (10 and 0.02).
    dt : float, optional
        The MD time step [time] (default ``scene.dt_eff``); must not exceed the stability
        limit for the smallest particle mass.
    threads : int or None
        OpenMP threads (None: one thread below 4096 particles, above that the usable cores, at most one per 2048 particles; the same bits for every count).
    block : int
        Iterations per nogil call.
    skin : float, optional
        Verlet skin [sigma_bar], > 0 (default 0.2 mean diameters).
    """

    name = "fire"

    def __init__(self, n_delay: int = 20, n_neg_max: int = 2000, f_inc: float = 1.1,
                 f_dec: float = 0.5, alpha0: float = 0.25, f_alpha: float = 0.99,
                 dt_max_factor: float = 10.0, dt_min_factor: float = 0.02,
                 dt: Optional[float] = None, threads: Optional[int] = None,
                 block: int = DEFAULT_BLOCK,
                 skin: Optional[float] = None):
        self.n_delay = check_int("n_delay", n_delay, 0)
        self.n_neg_max = check_int("n_neg_max", n_neg_max, 1)
        self.f_inc = check_positive("f_inc", f_inc)
        if not self.f_inc > 1:
            raise ValueError(f"f_inc must be > 1, got {f_inc!r}")
        self.f_dec = check_open_unit("f_dec", f_dec)
        self.alpha0 = check_open_unit("alpha0", alpha0)
        self.f_alpha = check_open_unit("f_alpha", f_alpha)
        self.dt_max_factor = check_positive("dt_max_factor", dt_max_factor)
        self.dt_min_factor = check_positive("dt_min_factor", dt_min_factor)
        self.dt = None if dt is None else check_positive("dt", dt)
        self.threads = None if threads is None else check_threads(threads)
        self.block = check_int("block", block, 1)
        self.skin = None if skin is None else check_positive("skin", skin)

    @property
    def params(self) -> dict:
        """The FIRE 2.0 parameters (JSON-serialisable)."""
        return dict(n_delay=self.n_delay, n_neg_max=self.n_neg_max, f_inc=self.f_inc,
                    f_dec=self.f_dec, alpha0=self.alpha0, f_alpha=self.f_alpha,
                    dt_max_factor=self.dt_max_factor, dt_min_factor=self.dt_min_factor,
                    integrator="semi-implicit Euler")

    def fire_params(self, dt: float) -> FireParams:
        """The kernel parameters for MD time step ``dt`` [time]."""
        return FireParams(dt_max=self.dt_max_factor * dt, dt_min=self.dt_min_factor * dt,
                          f_inc=self.f_inc, f_dec=self.f_dec, alpha0=self.alpha0,
                          f_alpha=self.f_alpha, n_delay=self.n_delay,
                          n_neg_max=self.n_neg_max)

    def __repr__(self) -> str:
        return f"FIRE({self.params})"

    def relax(self, packing: Packing, tol: Optional[float] = None,
              max_steps: Optional[int] = 2_000_000, raise_on_failure: bool = True,
              require_jammed: bool = True, metadata: Optional[Mapping] = None,
              rel_tol: Optional[float] = None) -> RelaxResult:
        """Relax ``packing`` to every |F_i|/m_i < tol k_n / m.

        Parameters
        ----------
        packing : Packing
            A frictionless packing (its velocities are ignored: FIRE starts at rest).
        tol : float, optional
            Acceleration tolerance [k_n sigma_bar / m] (default ``scene.tol``).
        max_steps : int, optional
            Iteration budget (default 2,000,000).
        raise_on_failure : bool
            Raise (see below) instead of returning an unconverged or unjammed result.
        require_jammed : bool
            Test the relaxed state for a rigid backbone.
        metadata : mapping, optional
            Added to the new packing's metadata.
        rel_tol : float, optional
            Relative criterion: stop at ``min(tol, rel_tol a_0)`` with a_0 the largest
            initial acceleration (see the module docstring).

        Returns
        -------
        RelaxResult
            ``.packing`` has zero velocities; ``p, res = FIRE().relax(q)`` works.

        Raises
        ------
        ConvergenceError
            Not converged in ``max_steps`` iterations or FIRE stuck (N_neg_max); the
            partial packing is ``exc.packing``.  Not raised with raise_on_failure=False.
            A state that became non-finite raises ConvergenceError with
            ``exc.result.status == "nonfinite"`` and ``exc.packing`` None, also with
            raise_on_failure=False.
        UnstableTimeStepError
            ``dt`` above the stability limit for the smallest particle mass.
        NotJammedError
            Converged to a state below jamming (``require_jammed``).
        """
        t0 = time.perf_counter()
        check_packing(packing)
        scene = packing.scene
        if scene.frictional:
            raise ValueError(f"FIRE relaxes frictionless scenes only, got mu = {scene.mu}; "
                             f"use DampedMD")
        tol = scene.tol if tol is None else check_positive("tol", tol)
        rel_tol = None if rel_tol is None else check_positive("rel_tol", rel_tol)
        max_steps = check_int("max_steps", 2_000_000 if max_steps is None else max_steps, 1)
        # FIRE integrates the conservative springs only: the undamped limit applies
        dt = time_step(scene, self.dt, packing.masses, damped=False)
        eng = Engine(packing, self.threads, skin=self.skin, frictional=False,
                     velocities=np.zeros((packing.n, 2)))
        eng.compute_forces(Mode.CONSERVATIVE)
        params = self.fire_params(dt)
        state = FireState.start(dt, params)
        # accelerations and tolerances in the scene's units (k_n sigma_bar / m)
        amax, _ = eng.max_norms()
        amax0 = amax
        tol = criterion(tol, rel_tol, amax0)
        status, state = (("converged", state) if amax < tol
                         else self._iterate(eng, tol, params, state, max_steps))
        amax, _ = eng.max_norms()
        if status == "converged" and not amax < tol:
            status = "max_steps"
        tau = scene.time_scale       # time steps reported in the caller's units
        info = dict(self.params, dt=dt * tau, dt_final=state.dt * tau,
                    dt_largest=state.dt_largest * tau, n_resets=state.n_resets,
                    neighbour_builds=int(eng.n_builds), skin=float(eng.skin))
        run = _Run(status, state.iteration, amax, 0.0, info, amax0, rel_tol)
        return _finish(packing, eng, run, "fire", tol, raise_on_failure, require_jammed,
                       metadata, t0, zero_velocities=True)


    def _iterate(self, eng: Engine, tol: float, params, state: FireState,
                 max_steps: int):
        """Blocks of FIRE iterations until converged, stuck, non-finite or out of budget;
        returns (status, final FireState)."""
        while state.iteration < max_steps:
            st, state = eng.run_fire(min(max_steps, state.iteration + self.block), tol,
                                     params, state)
            if st == Status.CONVERGED:
                return "converged", state
            if st == Status.FIRE_STUCK:
                return "fire_stuck", state
            if st == Status.NONFINITE or not eng.is_finite():
                return "nonfinite", state
        return "max_steps", state


class DampedMD:
    """Damped molecular dynamics (full contact law + background viscous damping).

    Parameters
    ----------
    background_damping : float, optional
        gamma [sqrt(k_n/m)]; default ``scene.background_damping`` if set, else 0.1.
    velocity_tol_factor : float
        The velocity condition is |v| < velocity_tol_factor * (tol k_n / m) * t_c.
    dt, threads, block, skin : as for :class:`FIRE`.
    """

    name = "damped"

    def __init__(self, background_damping: Optional[float] = None,
                 velocity_tol_factor: float = 1.0, dt: Optional[float] = None,
                 threads: Optional[int] = None, block: int = DEFAULT_BLOCK,
                 skin: Optional[float] = None):
        self.background_damping = (None if background_damping is None else
                                   check_positive("background_damping", background_damping,
                                                  allow_zero=True))
        self.velocity_tol_factor = check_positive("velocity_tol_factor",
                                                  velocity_tol_factor)
        self.dt = None if dt is None else check_positive("dt", dt)
        self.threads = None if threads is None else check_threads(threads)
        self.block = check_int("block", block, 1)
        self.skin = None if skin is None else check_positive("skin", skin)

    def gamma(self, scene) -> float:
        """The background damping rate for ``scene`` [sqrt(k_n / m)]."""
        if self.background_damping is not None:
            return self.background_damping
        if scene.background_damping is not None:
            return scene.background_damping
        return DEFAULT_BACKGROUND_DAMPING

    def __repr__(self) -> str:
        return (f"DampedMD(background_damping={self.background_damping}, "
                f"velocity_tol_factor={self.velocity_tol_factor})")

    def relax(self, packing: Packing, tol: Optional[float] = None,
              max_steps: Optional[int] = 5_000_000, raise_on_failure: bool = True,
              require_jammed: bool = True, metadata: Optional[Mapping] = None,
              rel_tol: Optional[float] = None) -> RelaxResult:
        """Relax until forces and velocities vanish (see the module doc).

        Parameters, returns, raises: as :meth:`FIRE.relax` (default budget 5,000,000
        steps); the packing keeps its (tiny) final velocities, spins and springs.
        """
        t0 = time.perf_counter()
        check_packing(packing)
        scene = packing.scene
        tol = scene.tol if tol is None else check_positive("tol", tol)
        rel_tol = None if rel_tol is None else check_positive("rel_tol", rel_tol)
        max_steps = check_int("max_steps", 5_000_000 if max_steps is None else max_steps, 1)
        dt = time_step(scene, self.dt, packing.masses)
        gam = self.gamma(scene)
        mode = Mode.of(scene)
        eng = Engine(packing, self.threads, skin=self.skin)
        eng.compute_forces(mode)
        # accelerations, velocities, rates and tolerances in the scene's units
        amax, vmax = eng.max_norms()
        amax0 = amax
        tol = criterion(tol, rel_tol, amax0)
        vtol = self.velocity_tol_factor * tol * scene.reduced().t_contact
        steps = 0
        status = "converged" if (amax < tol and vmax < vtol) else "max_steps"
        while status != "converged" and steps < max_steps:
            st, done = eng.run_md(min(self.block, max_steps - steps), dt, mode, gam,
                                  tol=tol, vtol=vtol)
            steps += done
            if st == Status.CONVERGED:
                status = "converged"
            elif st == Status.NONFINITE or not eng.is_finite():
                status = "nonfinite"
                break
        amax, vmax = eng.max_norms()
        vs = scene.rate_scale          # velocities and time reported in the caller's units
        info = dict(background_damping=gam, velocity_tol=vtol * vs, dt=dt * scene.time_scale,
                    integrator="velocity Verlet", neighbour_builds=int(eng.n_builds),
                    skin=float(eng.skin))
        run = _Run(status, steps, amax, vmax * vs, info, amax0, rel_tol)
        return _finish(packing, eng, run, "damped", tol, raise_on_failure, require_jammed,
                       metadata, t0)


def default_relaxer(scene, threads: Optional[int] = None) -> Relaxer:
    """FIRE for frictionless scenes, DampedMD for frictional ones (or ``scene.relaxer``)."""
    if scene.relaxer_eff == "fire" and not scene.frictional:
        return FIRE(threads=threads)
    return DampedMD(threads=threads)
