"""Relaxation to static packings, force evaluation and plain MD on the compiled core.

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

Below jamming (no state with a force-carrying contact network) a converged relaxation is
reported by :class:`granstoch.errors.NotJammedError`: the packing is jammed when the
contacts whose elastic force k_n x exceeds tol, with rattlers (fewer than 3 such contacts)
removed iteratively, leave a non-empty backbone.

Time step: the MD step ``dt`` (default ``scene.dt_eff``) is checked against
:meth:`granstoch.scene.Scene.dt_limit` for the smallest particle mass of the packing
(``Packing.masses`` may differ from ``scene.mass``), with the contact dashpots for
:class:`DampedMD` and :func:`run_nve` and without them for :class:`FIRE` (which integrates
the conservative springs only); a step above it raises
:class:`granstoch.errors.UnstableTimeStepError`.  A state that still becomes non-finite
(NaN / inf positions, velocities or forces, tested after every block of steps) raises
:class:`granstoch.errors.ConvergenceError` with ``status = "nonfinite"`` (also with
``raise_on_failure=False``: no Packing can hold such a state), naming dt and the step.

Reproducibility: the kernels are deterministic for a given thread count, so results are
bit-identical for the same input (seed) and the same ``threads``.  The OpenMP force loop
sums the per-particle forces in a thread-dependent order, so results with different
thread counts may differ in the last bits (about 1e-11 sigma_bar in positions after a
relaxation; larger after many steps of chaotic MD).

Neighbour list skin: 0.2 sigma_bar by default (0.2 times the mean diameter).  A skin of
that size costs about 30 % more candidate pairs than the contact pairs themselves, while
near-static relaxations then rebuild only every ~10^3-10^5 steps.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Optional

# OMP_WAIT_POLICY is set in granstoch/__init__.py, before libgomp can load.

import numpy as np  # noqa: E402

from ..errors import ConvergenceError, NotJammedError, UnstableTimeStepError  # noqa: E402
from .packing import Packing  # noqa: E402
from .scene import _positive  # noqa: E402
from .._core import _engine  # noqa: E402

__all__ = ["FIRE", "DampedMD", "RelaxResult", "evaluate_forces", "run_nve",
           "default_relaxer", "is_jammed", "make_engine", "engine_array", "engine_history",
           "spatial_order", "DEFAULT_SKIN", "DEFAULT_BACKGROUND_DAMPING"]

#: Verlet skin in units of the mean diameter.
DEFAULT_SKIN = 0.2
#: Background viscous damping rate of DampedMD [sqrt(k_n / m)].
DEFAULT_BACKGROUND_DAMPING = 0.1
#: Steps run inside one nogil call before Python checks limits.
DEFAULT_BLOCK = 5000


# ----------------------------------------------------------------- validation
def _check_threads(threads):
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)):
        raise TypeError(f"threads must be an int, got {threads!r}")
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    return int(threads)


# one validator for every positive real argument, shared with Scene
_check_positive = _positive


def _check_int(name, value, minimum=1):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def _time_step(scene, dt, masses=None, damped=True):
    """The MD time step: ``dt`` (default ``scene.dt_eff``) checked against the limit.

    The limit is :meth:`Scene.dt_limit` for the smallest of ``masses`` (default
    ``scene.mass``), with the dashpots if ``damped``.
    """
    given = dt is not None
    dt = _check_positive("dt", dt) if given else scene.dt_eff
    m = scene.mass if masses is None or len(masses) == 0 else float(np.min(masses))
    limit = scene.dt_limit(m, damped=damped)
    if dt > limit:
        what = f"dt = {dt!r}" if given else f"the default time step dt_eff = {dt!r}"
        raise UnstableTimeStepError(
            f"{what} exceeds the stability limit {limit:.6g} (k_n = {scene.k_n}, "
            f"eta_n = {scene.eta_n_eff if damped else 0.0:.6g}, smallest mass = {m!r}, "
            f"frictional = {scene.frictional}); pass dt <= {limit:.6g}")
    return dt


def _finite_state(eng, fr):
    """True if positions, velocities and forces (and spins, torques) are all finite."""
    arrays = [eng.pos, eng.vel, eng.frc]
    if fr:
        arrays += [eng.omg, eng.trq]
    return all(bool(np.isfinite(a).all()) for a in arrays)


def _nonfinite_error(relaxer, dt, steps, result=None):
    return ConvergenceError(
        f"{relaxer}: the state became non-finite (NaN or inf) by step {steps} with "
        f"dt = {dt!r} (status nonfinite): the time step is too large for the stiffness, "
        f"damping and masses, or the velocities / parameters are unphysical",
        result=result, packing=None)


def _skin(packing, skin):
    if skin is None:
        return DEFAULT_SKIN * 2.0 * float(np.mean(packing.radii))
    return _check_positive("skin", skin)


def _check_open_unit(name, value):
    v = _check_positive(name, value)
    if not v < 1:
        raise ValueError(f"{name} must be in (0, 1), got {value!r}")
    return v


def _check_packing(packing):
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a granstoch.Packing, got {type(packing).__name__}")


def spatial_order(positions, box, cell=2.0):
    """A permutation putting particles in serpentine cell order (cache locality).

    Cells of side ``cell`` [sigma_bar] are visited row by row, alternating direction, so
    that contact partners sit within about one row of cells in memory.
    """
    nc = max(1, int(box // cell))
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim == 2 and pos.shape[1] == 2 and len(pos) and np.abs(pos).max() < 1e15 * box:
        # O(N) counting sort in the core (the same permutation as the argsort below)
        return _engine.cell_order(np.ascontiguousarray(pos), float(box), nc)
    c = np.floor(pos / box * nc).astype(np.int64) % nc
    cx = np.where(c[:, 1] % 2 == 0, c[:, 0], nc - 1 - c[:, 0])
    return np.argsort(c[:, 1] * nc + cx, kind="stable")


def _map_pairs(pairs, springs, index):
    """Relabel tangential-spring pairs by ``index``; keep i < j (a swap flips y)."""
    a = index[pairs[:, 0]]
    b = index[pairs[:, 1]]
    swap = a > b
    out = np.stack([np.where(swap, b, a), np.where(swap, a, b)], axis=1).astype(np.int64)
    y = np.where(swap[:, None], -springs, springs)
    return out, y


def make_engine(packing, threads=1, skin=None, frictional=None, radii=None, sort=False,
                velocities=None):
    """An :class:`granstoch._core._engine.Engine` loaded with the state of ``packing``.

    ``radii`` and ``velocities`` override the packing's (no new Packing is built).

    With ``sort`` the particles are stored in :func:`spatial_order`; ``eng.perm`` maps
    internal slot k to particle ``perm[k]``; use :func:`engine_array` and
    :func:`engine_history` to read results in the packing's order.
    """
    scene = packing.scene
    fr = scene.frictional if frictional is None else bool(frictional)
    rad = packing.radii if radii is None else np.asarray(radii, dtype=np.float64)
    sk = _skin(packing, skin)
    if packing.box <= 2 * float(np.max(rad)) + sk:
        raise ValueError(
            f"box = {packing.box!r} is too small for the largest diameter "
            f"{2 * float(np.max(rad))!r} plus the skin {sk!r}")
    pos, vel, mass, om = packing.positions, packing.velocities, packing.masses, packing.omegas
    if velocities is not None:
        vel = velocities
    pairs = springs = None
    if fr and packing.history is not None:
        pairs, springs = packing.history
    perm = inv = None
    if sort:
        perm = spatial_order(pos, packing.box)
        inv = np.empty_like(perm)
        inv[perm] = np.arange(len(perm), dtype=perm.dtype)
        # np.take: several times faster than fancy indexing of (N, 2) rows
        pos, vel, mass, rad = (np.take(a, perm, axis=0) for a in (pos, vel, mass, rad))
        om = np.take(om, perm) if om is not None else None
        if pairs is not None and len(pairs):
            pairs, springs = _map_pairs(pairs, springs, inv)
    eng = _engine.Engine(pos, vel, rad, mass, packing.box, scene.k_n, scene.eta_n_eff,
                         scene.k_t_eff, scene.eta_t_eff, scene.mu, fr, sk,
                         _check_threads(threads), omegas=om if fr else None,
                         hist_pairs=pairs, hist_springs=springs)
    eng.perm = perm
    eng.inv_perm = inv
    return eng


def engine_array(eng, a):
    """Copy of an engine array (first axis over particles) in the packing's order."""
    if eng.perm is None:
        return np.array(a)
    return np.take(a, eng.inv_perm, axis=0)


def engine_history(eng):
    """Tangential springs of an engine as (pairs, springs) in the packing's labels."""
    h = eng.history()
    if h is None or eng.perm is None:
        return h
    return _map_pairs(h[0], h[1], np.asarray(eng.perm))


def _mode(scene, damped=True):
    if scene.frictional:
        return 2
    return 1 if (damped and scene.eta_n_eff > 0) else 0


# -------------------------------------------------------------------- results
@dataclasses.dataclass
class RelaxResult:
    """Diagnostics of one relaxation.

    Attributes
    ----------
    converged : bool
    steps : int
        Time steps / FIRE iterations taken.
    force_evals : int
        Force evaluations (one per step).
    wall_time : float
        Seconds of the whole relax() call (engine set-up, kernels, building the new
        Packing and the jamming test).
    max_acceleration : float
        Final max |F/m| (and R |tau| / I) [k_n sigma_bar / m].
    max_velocity : float
        Final max |v| (and R |omega|).
    relaxer : str
    params : dict
        Relaxer parameters and diagnostics (FIRE: largest dt reached, resets).
    jammed : bool or None
        Whether a force-carrying backbone exists (None if not tested).
    status : str
    """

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


def _backbone(i, j, n):
    """True if the contact graph (i, j) keeps particles after iterative rattler removal."""
    alive = np.ones(n, dtype=bool)
    while True:
        k = alive[i] & alive[j]
        z = np.bincount(i[k], minlength=n) + np.bincount(j[k], minlength=n)
        drop = alive & (z < 3)
        if not drop.any():
            break
        alive &= ~drop
    return bool(alive.any())


def is_jammed(packing, tol=None) -> bool:
    """True if the contacts with k_n x > tol have a rigid backbone (see module doc)."""
    tol = packing.scene.tol if tol is None else tol
    i, j, _ = packing.contacts()
    keep = packing.scene.k_n * packing.overlaps > tol
    return _backbone(i[keep], j[keep], packing.n)


def _engine_jammed(eng, scene, tol):
    # the compiled 3-core peeling over the engine's list (same rule as _backbone)
    return eng.jammed(tol / scene.k_n)


def _finish(packing, eng, result, fr, tol, raise_on_failure, require_jammed, metadata,
            zero_velocities=False, radii=None, t0=None):
    # a non-finite state cannot be stored in a Packing: report it before building one
    if result.status == "nonfinite" or not _finite_state(eng, fr):
        result.status = "nonfinite"
        result.converged = False
        if t0 is not None:
            result.wall_time = time.perf_counter() - t0
        raise _nonfinite_error(result.relaxer, result.params.get("dt"), result.steps,
                               result)
    vel = np.zeros_like(eng.vel) if zero_velocities else engine_array(eng, eng.vel)
    md = packing.metadata
    md.update(metadata)
    md.update(relaxer=result.relaxer, relaxer_params=result.params, tol=tol,
              steps=result.steps, converged=result.converged)
    new = packing.replace(positions=engine_array(eng, eng.pos), velocities=vel,
                          radii=packing.radii if radii is None else radii,
                          omegas=(engine_array(eng, eng.omg) if fr else None),
                          history=(engine_history(eng) if fr else None), metadata=md)
    if not result.converged:
        if t0 is not None:
            result.wall_time = time.perf_counter() - t0
        if raise_on_failure:
            raise ConvergenceError(
                f"{result.relaxer} did not reach tol = {tol:g} in {result.steps} steps "
                f"(max |a| = {result.max_acceleration:.3g}, max |v| = "
                f"{result.max_velocity:.3g}, status {result.status})", result=result,
                packing=new)
        return new, result
    if require_jammed:
        result.jammed = _engine_jammed(eng, packing.scene, tol)
    if t0 is not None:
        # the whole call: engine set-up, kernels, the new Packing and the jamming test
        result.wall_time = time.perf_counter() - t0
    if require_jammed:
        if not result.jammed:
            if raise_on_failure:
                raise NotJammedError(
                    f"the packing relaxed to a state without a force-carrying contact "
                    f"network (phi = {new.phi:.6f}, {new.n_contacts} contacts): it is "
                    f"below jamming", result=result, packing=new)
    return new, result


# ------------------------------------------------------------------- relaxers
class FIRE:
    """FIRE 2.0 minimiser for frictionless packings (parameters as published).

    Parameters
    ----------
    n_delay, n_neg_max, f_inc, f_dec, alpha0, f_alpha : FIRE 2.0 parameters.
        n_delay >= 0, n_neg_max >= 1, f_inc > 1, f_dec, alpha0 and f_alpha in (0, 1).
    dt_max_factor, dt_min_factor : float
        dt_max and dt_min in units of the MD time step ``dt`` (10 and 0.02).
    dt : float, optional
        The MD time step (default ``scene.dt_eff``); must not exceed the stability limit
        for the smallest particle mass (see the module docstring).
    threads : int
        OpenMP threads of the force loop.
    block : int
        Iterations per nogil call.
    skin : float, optional
        Verlet skin [sigma_bar], > 0 (default 0.2 mean diameters).
    """

    name = "fire"

    def __init__(self, n_delay=20, n_neg_max=2000, f_inc=1.1, f_dec=0.5, alpha0=0.25,
                 f_alpha=0.99, dt_max_factor=10.0, dt_min_factor=0.02, dt=None, threads=1,
                 block=DEFAULT_BLOCK, skin=None):
        self.n_delay = _check_int("n_delay", n_delay, 0)
        self.n_neg_max = _check_int("n_neg_max", n_neg_max, 1)
        self.f_inc = _check_positive("f_inc", f_inc)
        if not self.f_inc > 1:
            raise ValueError(f"f_inc must be > 1, got {f_inc!r}")
        self.f_dec = _check_open_unit("f_dec", f_dec)
        self.alpha0 = _check_open_unit("alpha0", alpha0)
        self.f_alpha = _check_open_unit("f_alpha", f_alpha)
        self.dt_max_factor = _check_positive("dt_max_factor", dt_max_factor)
        self.dt_min_factor = _check_positive("dt_min_factor", dt_min_factor)
        self.dt = None if dt is None else _check_positive("dt", dt)
        self.threads = _check_threads(threads)
        self.block = _check_int("block", block)
        self.skin = None if skin is None else _check_positive("skin", skin)

    @property
    def params(self):
        return dict(n_delay=self.n_delay, n_neg_max=self.n_neg_max, f_inc=self.f_inc,
                    f_dec=self.f_dec, alpha0=self.alpha0, f_alpha=self.f_alpha,
                    dt_max_factor=self.dt_max_factor, dt_min_factor=self.dt_min_factor,
                    integrator="semi-implicit Euler")

    def __repr__(self):
        return f"FIRE({self.params})"

    def relax(self, packing, tol=None, max_steps=2_000_000, raise_on_failure=True,
              require_jammed=True, _radii=None, _metadata=None):
        """Relax ``packing`` to every |F_i|/m_i < tol.

        Returns
        -------
        (Packing, RelaxResult)
            The new packing has zero velocities.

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
        _check_packing(packing)
        scene = packing.scene
        if scene.frictional:
            raise ValueError(f"FIRE relaxes frictionless scenes only, got mu = {scene.mu}; "
                             f"use DampedMD")
        tol = scene.tol if tol is None else _check_positive("tol", tol)
        max_steps = _check_int("max_steps", max_steps)
        # FIRE integrates the conservative springs only: the undamped limit applies
        dt = _time_step(scene, self.dt, packing.masses, damped=False)
        eng = make_engine(packing, self.threads, self.skin, frictional=False, radii=_radii,
                          sort=True, velocities=np.zeros((packing.n, 2)))
        eng.forces(0)
        dst = np.array([dt, self.alpha0, self.dt_max_factor * dt, self.dt_min_factor * dt,
                        self.f_inc, self.f_dec, self.alpha0, self.f_alpha, 0.0, dt])
        ist = np.array([0, 0, 0, 0, self.n_delay, self.n_neg_max, 0], dtype=np.int64)
        amax, _ = eng.max_norms()
        status = "converged" if amax < tol else "max_steps"
        steps = 0
        while amax >= tol and steps < max_steps:
            st = eng.fire(min(max_steps, steps + self.block), tol, dst, ist)
            steps = int(ist[0])
            if st == _engine.CONVERGED:
                status = "converged"
                break
            if st == _engine.FIRE_STUCK:
                status = "fire_stuck"
                break
            if st == _engine.NONFINITE or not _finite_state(eng, False):
                status = "nonfinite"
                break
        amax, _ = eng.max_norms()
        converged = status == "converged" and amax < tol
        params = dict(self.params, dt=dt, dt_final=float(dst[0]), dt_largest=float(dst[9]),
                      n_resets=int(ist[6]), neighbour_builds=int(eng.n_builds),
                      skin=float(eng.skin))
        res = RelaxResult(converged, steps, steps + 1, time.perf_counter() - t0, amax,
                          0.0, "fire", params, status=status)
        return _finish(packing, eng, res, False, tol, raise_on_failure, require_jammed,
                       _metadata or {}, zero_velocities=True, radii=_radii, t0=t0)


class DampedMD:
    """Damped molecular dynamics (full contact law + background viscous damping).

    Parameters
    ----------
    background_damping : float, optional
        gamma [sqrt(k_n/m)]; default ``scene.background_damping`` if set, else 0.1.
    velocity_tol_factor : float
        The velocity condition is |v| < velocity_tol_factor * tol * t_c.
    dt, threads, block, skin : as for :class:`FIRE`.
    """

    name = "damped"

    def __init__(self, background_damping=None, velocity_tol_factor=1.0, dt=None,
                 threads=1, block=DEFAULT_BLOCK, skin=None):
        self.background_damping = (None if background_damping is None else
                                   _check_positive("background_damping",
                                                   background_damping, allow_zero=True))
        self.velocity_tol_factor = _check_positive("velocity_tol_factor",
                                                   velocity_tol_factor)
        self.dt = None if dt is None else _check_positive("dt", dt)
        self.threads = _check_threads(threads)
        self.block = _check_int("block", block)
        self.skin = None if skin is None else _check_positive("skin", skin)

    def gamma(self, scene):
        if self.background_damping is not None:
            return self.background_damping
        if scene.background_damping is not None:
            return scene.background_damping
        return DEFAULT_BACKGROUND_DAMPING

    def __repr__(self):
        return (f"DampedMD(background_damping={self.background_damping}, "
                f"velocity_tol_factor={self.velocity_tol_factor})")

    def relax(self, packing, tol=None, max_steps=5_000_000, raise_on_failure=True,
              require_jammed=True, _radii=None, _metadata=None):
        """Relax until forces and velocities vanish (see module doc for the criterion).

        Returns, raises: as :meth:`FIRE.relax`; the packing keeps its (tiny) final
        velocities, spins and tangential springs.
        """
        t0 = time.perf_counter()
        _check_packing(packing)
        scene = packing.scene
        tol = scene.tol if tol is None else _check_positive("tol", tol)
        max_steps = _check_int("max_steps", max_steps)
        dt = _time_step(scene, self.dt, packing.masses)
        gam = self.gamma(scene)
        vtol = self.velocity_tol_factor * tol * scene.t_contact
        fr = scene.frictional
        mode = _mode(scene)
        eng = make_engine(packing, self.threads, self.skin, sort=True, radii=_radii)
        eng.forces(mode, 0.0)
        amax, vmax = eng.max_norms()
        steps = 0
        status = "converged" if (amax < tol and vmax < vtol) else "max_steps"
        while status != "converged" and steps < max_steps:
            st, done = eng.md(min(self.block, max_steps - steps), dt, gam, mode, True, tol,
                              vtol)
            steps += done
            if st == _engine.CONVERGED:
                status = "converged"
            elif st == _engine.NONFINITE or not _finite_state(eng, fr):
                status = "nonfinite"
                break
        amax, vmax = eng.max_norms()
        converged = status == "converged"
        params = dict(background_damping=gam, velocity_tol=vtol, dt=dt,
                      integrator="velocity Verlet", neighbour_builds=int(eng.n_builds),
                      skin=float(eng.skin))
        res = RelaxResult(converged, steps, steps + 1, time.perf_counter() - t0, amax, vmax,
                          "damped", params, status=status)
        return _finish(packing, eng, res, fr, tol, raise_on_failure, require_jammed,
                       _metadata or {}, radii=_radii, t0=t0)


def default_relaxer(scene, threads=1):
    """FIRE for frictionless scenes, DampedMD for frictional ones (or ``scene.relaxer``)."""
    kind = scene.relaxer_eff
    if kind == "fire" and not scene.frictional:
        return FIRE(threads=threads)
    return DampedMD(threads=threads)


# ------------------------------------------------------------------ utilities
def evaluate_forces(packing, threads=1):
    """Contact forces (N, 2) and torques (N,) or None of ``packing`` as it stands.

    Uses the packing's velocities (dashpots) and, for frictional scenes, its tangential
    springs (projected on the current tangent, not advanced in time, Coulomb-capped).
    """
    _check_packing(packing)
    scene = packing.scene
    eng = make_engine(packing, threads, sort=True)
    eng.forces(_mode(scene), 0.0)
    f = engine_array(eng, eng.frc)
    t = engine_array(eng, eng.trq) if scene.frictional else None
    return f, t


def energies_of(eng, scene, fr):
    """(kinetic, potential) of an engine's state."""
    m = 1.0 / eng.invm
    ke = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", eng.vel, eng.vel)))
    pe = 0.5 * scene.k_n * eng.overlap2_sum
    if fr:
        ke += 0.5 * float(np.sum(eng.omg ** 2 / eng.invI))
        pe += 0.5 * scene.k_t_eff * eng.spring2_sum
    return ke, pe


def run_nve(packing, n_steps, dt=None, threads=1, sample_every=None, skin=None):
    """Plain velocity-Verlet MD with the scene's contact law (no background damping).

    With ``restitution = 1`` (eta_n = eta_t = 0) and mu = 0 the dynamics is Hamiltonian.

    Parameters
    ----------
    packing : Packing
    n_steps : int
    dt : float, optional
        Default ``scene.dt_eff``; above the stability limit for the smallest particle
        mass (``scene.dt_limit(min(packing.masses))``, dashpots included) raises
        UnstableTimeStepError.
    threads : int
    sample_every : int, optional
        Steps between energy samples (default n_steps // 100, at least 1).

    Returns
    -------
    (Packing, energies)
        energies is a float array (M, 4): step, time, kinetic, potential energy
        (potential: k_n x^2 / 2 over contacts plus k_t |y|^2 / 2 of the springs).

    Raises
    ------
    UnstableTimeStepError
        ``dt`` above the stability limit.
    ConvergenceError
        The state became non-finite (message names dt and the step; checked after every
        block of ``sample_every`` steps).
    """
    _check_packing(packing)
    n_steps = _check_int("n_steps", n_steps, 0)
    scene = packing.scene
    dt = _time_step(scene, dt, packing.masses)
    fr = scene.frictional
    mode = _mode(scene)
    sample_every = (max(1, n_steps // 100) if sample_every is None
                    else _check_int("sample_every", sample_every))
    eng = make_engine(packing, threads, skin, sort=True)
    eng.forces(mode, 0.0)
    rows = [(0, 0.0) + energies_of(eng, scene, fr)]
    step = 0
    t0 = time.perf_counter()
    while step < n_steps:
        k = min(sample_every, n_steps - step)
        st, done = eng.md(k, dt, 0.0, mode)
        step += done
        # the kernel flags non-finite forces; positions that overflowed while no contact
        # existed are only seen here (checked once per sample block)
        if st == _engine.NONFINITE or not _finite_state(eng, fr):
            raise _nonfinite_error("run_nve", dt, step)
        rows.append((step, step * dt) + energies_of(eng, scene, fr))
    wall = time.perf_counter() - t0
    md = packing.metadata
    md.update(nve_steps=n_steps, nve_dt=dt, nve_wall_time=wall,
              neighbour_builds=int(eng.n_builds))
    new = packing.replace(positions=engine_array(eng, eng.pos),
                          velocities=engine_array(eng, eng.vel),
                          omegas=(engine_array(eng, eng.omg) if fr else None),
                          history=(engine_history(eng) if fr else None), metadata=md)
    return new, np.array(rows, dtype=np.float64)
