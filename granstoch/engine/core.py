"""The typed boundary over the compiled core: contact-law modes, FIRE state, the engine.

Every call into the compiled kernels (:mod:`granstoch._core._engine`) goes through
:class:`Engine` in this module.  It owns

* the **spatial ordering**: particles are stored in serpentine cell order
  (:func:`spatial_order`) for cache locality, while every array it hands out and takes in
  is in the packing's order (as HOOMD-blue sorts particles internally and keeps
  snapshots in tag order);
* the **modes** of the contact law (:class:`Mode`, chosen for a scene in one place,
  :meth:`Mode.of`) and the kernels' **status codes** (:class:`Status`);
* the **FIRE state** between blocks of iterations (:class:`FireState`, frozen, with
  the parameters in :class:`FireParams`), in the spirit of JAX MD's
  ``FireDescentState``;
* read-only access to the state: positions, velocities, forces, torques, spins, radii
  (copies in the packing's order) and one method, :meth:`Engine.set_state`, that
  changes them.

Units: the kernels integrate the scene in its own units (:meth:`Scene.reduced`: sigma_bar,
k_n and the scene's mass m set to 1), so that a scene with k_n and m rescaled runs the very
same arithmetic and gives the same positions bit for bit.  At this boundary:

* positions, radii and springs are lengths [sigma_bar] (unchanged);
* velocities and spins that go in and come out are in the caller's units (converted with
  :attr:`Scene.rate_scale` = sqrt(k_n / m) and :attr:`Scene.time_scale`), forces and
  torques come out in the caller's units (k_n sigma_bar), energies in k_n sigma_bar^2;
* the kernel arguments are in scene units: time steps in sqrt(m / k_n) (what
  :func:`time_step` returns), damping rates in sqrt(k_n / m), acceleration tolerances in
  k_n sigma_bar / m, velocity tolerances in sigma_bar sqrt(k_n / m), and
  :meth:`Engine.max_norms` reports in the same units.

Time step: :func:`time_step` checks the MD step against :meth:`Scene.dt_limit` for the
smallest particle mass of the packing (``Packing.masses`` may differ from
``scene.mass``), with the contact dashpots for damped dynamics and without them for FIRE
(which integrates the conservative springs only); a step above it raises
:class:`granstoch.errors.UnstableTimeStepError`.

Neighbour list skin: 0.2 sigma_bar by default (0.2 times the mean diameter).  A skin of
that size costs about 30 % more candidate pairs than the contact pairs themselves, while
near-static relaxations then rebuild only every ~10^3-10^5 steps.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Optional, Tuple

import numpy as np

from .._core._engine import CONVERGED, FIRE_STUCK, NONFINITE, OK, OVERFLOW
from .._core._engine import Engine as CoreEngine
from .._core._engine import cell_order, inverse_permutation
from ..errors import UnstableTimeStepError
from .._core._engine import resolve_threads
from ..validation import check_int, check_positive

__all__ = ["Mode", "Status", "FireParams", "FireState", "Engine", "make_engine",
           "spatial_order", "time_step", "default_skin", "DEFAULT_SKIN"]

#: Verlet skin in units of the mean diameter.
DEFAULT_SKIN = 0.2


class Mode(enum.IntEnum):
    """Contact law of a force evaluation (the compiled kernels' mode codes)."""

    #: Frictionless linear springs only (what FIRE minimises).
    CONSERVATIVE = 0
    #: Frictionless springs with the normal dashpot.
    DAMPED = 1
    #: Springs, dashpots, tangential springs with Coulomb friction, torques.
    FRICTIONAL = 2

    @classmethod
    def of(cls, scene, damped: bool = True) -> "Mode":
        """The law of ``scene``: FRICTIONAL when mu > 0, else DAMPED when ``damped``
        and the scene has a normal dashpot (eta_n > 0), else CONSERVATIVE."""
        if scene.frictional:
            return cls.FRICTIONAL
        return cls.DAMPED if (damped and scene.eta_n_eff > 0) else cls.CONSERVATIVE


class Status(enum.IntEnum):
    """How a block of kernel steps ended."""

    OK = OK                    #: the block of steps finished
    CONVERGED = CONVERGED      #: the block's convergence criterion was met
    OVERFLOW = OVERFLOW        #: (internal) the list was reallocated; never returned
    FIRE_STUCK = FIRE_STUCK    #: FIRE saw P <= 0 more than n_neg_max times in a row
    NONFINITE = NONFINITE      #: a force or position became NaN or inf


@dataclasses.dataclass(frozen=True)
class FireParams:
    """Parameters of FIRE 2.0 (Guenole et al. 2020, Algorithm 2).

    Attributes
    ----------
    dt_max, dt_min : float
        Bounds of the FIRE time step [time].
    f_inc, f_dec : float
        Growth (> 1) and reduction (in (0, 1)) factors of the time step.
    alpha0, f_alpha : float
        Initial mixing parameter and its decay factor, in (0, 1).
    n_delay : int
        Iterations with P > 0 before dt may grow (and the initial delay).
    n_neg_max : int
        Consecutive iterations with P <= 0 after which FIRE gives up.
    """

    dt_max: float
    dt_min: float
    f_inc: float
    f_dec: float
    alpha0: float
    f_alpha: float
    n_delay: int
    n_neg_max: int


@dataclasses.dataclass(frozen=True)
class FireState:
    """The state FIRE carries from one block of iterations to the next.

    Attributes
    ----------
    dt : float
        Current FIRE time step [time].
    alpha : float
        Current mixing parameter.
    iteration : int
        Iterations done (one force evaluation each).
    n_pos, n_neg : int
        Consecutive iterations with power P = F.v > 0, and with P <= 0.
    n_resets : int
        P <= 0 events so far (half step back, v = 0).
    dt_largest : float
        Largest dt reached [time].
    max_acceleration : float
        max_i |F_i| / m_i after the last iteration [k_n sigma_bar / m] (nan before any).
    """

    dt: float
    alpha: float
    iteration: int = 0
    n_pos: int = 0
    n_neg: int = 0
    n_resets: int = 0
    dt_largest: float = 0.0
    max_acceleration: float = math.nan

    @classmethod
    def start(cls, dt: float, params: FireParams) -> "FireState":
        """The state before the first iteration: step ``dt``, alpha = alpha0."""
        return cls(dt=dt, alpha=params.alpha0, dt_largest=dt)


def time_step(scene, dt: Optional[float] = None, masses: Optional[np.ndarray] = None,
              damped: bool = True) -> float:
    """The MD time step in scene units: ``dt`` (default ``scene.dt_eff``) checked against
    the stability limit.

    Parameters
    ----------
    scene : Scene
    dt : float, optional
        Requested step [time, the caller's units], > 0.
    masses : (N,) array, optional
        Particle masses; the limit is that of the smallest (default ``scene.mass``).
    damped : bool
        Include the contact dashpots in the limit (False for FIRE).

    Returns
    -------
    float
        The time step [sqrt(m / k_n)]: the kernels' argument (multiply by
        ``scene.time_scale`` for the caller's units).

    Raises
    ------
    UnstableTimeStepError
        The step exceeds :meth:`Scene.dt_limit` for the smallest mass.
    """
    red, tau = scene.reduced(), scene.time_scale
    given = dt is not None
    dt_r = check_positive("dt", dt) / tau if given else red.dt_eff
    m = scene.mass if masses is None or len(masses) == 0 else float(np.min(masses))
    limit = red.dt_limit(m / scene.mass, damped=damped)
    # (1 + 1e-15): a dt exactly at the limit in the caller's units may land an ulp above
    # it after the division by the time unit
    if dt_r > limit * (1.0 + 1e-15):
        dt_a, lim_a = dt_r * tau, limit * tau
        what = f"dt = {dt!r}" if given else f"the default time step dt_eff = {dt_a!r}"
        raise UnstableTimeStepError(
            f"{what} exceeds the stability limit {lim_a:.6g} (k_n = {scene.k_n}, "
            f"eta_n = {scene.eta_n_eff if damped else 0.0:.6g}, smallest mass = {m!r}, "
            f"frictional = {scene.frictional}); pass dt <= {lim_a:.6g}")
    return dt_r


def default_skin(radii: np.ndarray, skin: Optional[float] = None) -> float:
    """The Verlet skin [sigma_bar]: ``skin`` if given (> 0), else 0.2 mean diameters."""
    if skin is None:
        return DEFAULT_SKIN * 2.0 * float(np.mean(radii))
    return check_positive("skin", skin)


def spatial_order(positions: np.ndarray, box: float, cell: float = 2.0) -> np.ndarray:
    """A permutation putting particles in serpentine cell order (cache locality).

    Parameters
    ----------
    positions : (N, 2) array
        Centres [sigma_bar].
    box : float
        Side of the periodic box [sigma_bar].
    cell : float
        Side of the cells [sigma_bar]; they are visited row by row, alternating
        direction, so that contact partners sit within about one row of cells in memory.

    Returns
    -------
    (N,) int64 array
        ``order[k]`` is the particle stored in slot k.
    """
    nc = max(1, int(box // cell))
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim == 2 and pos.shape[1] == 2 and len(pos) and np.abs(pos).max() < 1e15 * box:
        # O(N) counting sort in the core (the same permutation as the argsort below)
        return cell_order(np.ascontiguousarray(pos), float(box), nc)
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


def _snapshot(a: Optional[np.ndarray], inv: Optional[np.ndarray],
              unit: float = 1.0) -> Optional[np.ndarray]:
    """A read-only copy of engine array ``a`` in the packing's order, times ``unit``."""
    if a is None:
        return None
    out = np.array(a) if inv is None else np.take(a, inv, axis=0)
    if unit != 1.0:
        out *= unit
    out.setflags(write=False)
    return out


class Engine:
    """The state of a packing loaded into the compiled core, in the packing's order.

    Parameters
    ----------
    packing : Packing
        Positions, velocities, masses, radii, spins, springs and scene (contact law).
    threads : int or None
        OpenMP threads, >= 1 (None: one thread below 4096 particles, above that the usable cores, at most one per 2048 particles; the same bits for every count).
    skin : float, optional
        Verlet skin [sigma_bar], > 0 (default 0.2 mean diameters).
    frictional : bool, optional
        Load the frictional state (spins, springs); default ``scene.frictional``.
    radii : (N,) array, optional
        Radii to use instead of the packing's [sigma_bar].
    velocities : (N, 2) array, optional
        Velocities to use instead of the packing's.
    sort : bool
        Store particles in :func:`spatial_order` (default).  Results do not depend on
        it beyond the last bits of floating-point sums.

    Notes
    -----
    Every array property returns a read-only copy in the packing's order; the kernels'
    own buffers are never exposed writable.  After :meth:`set_state`, call
    :meth:`compute_forces` before a kernel that needs valid forces.
    """

    def __init__(self, packing, threads: Optional[int] = None, *, skin: Optional[float] = None,
                 frictional: Optional[bool] = None, radii: Optional[np.ndarray] = None,
                 velocities: Optional[np.ndarray] = None, sort: bool = True):
        scene = packing.scene
        fr = scene.frictional if frictional is None else bool(frictional)
        rad = packing.radii if radii is None else np.asarray(radii, dtype=np.float64)
        sk = default_skin(packing.radii, skin)
        if packing.box <= 2 * float(np.max(rad)) + sk:
            raise ValueError(
                f"box = {packing.box!r} is too small for the largest diameter "
                f"{2 * float(np.max(rad))!r} plus the skin {sk!r}")
        pos, mass, om = packing.positions, packing.masses, packing.omegas
        vel = packing.velocities if velocities is None else velocities
        pairs = springs = None
        if fr and packing.history is not None:
            pairs, springs = packing.history
        perm = inv = None
        if sort:
            perm = spatial_order(pos, packing.box)
            inv = inverse_permutation(perm)
            # np.take: several times faster than fancy indexing of (N, 2) rows
            pos, vel, mass, rad = (np.take(a, perm, axis=0) for a in (pos, vel, mass, rad))
            om = np.take(om, perm) if om is not None else None
            if pairs is not None and len(pairs):
                pairs, springs = _map_pairs(pairs, springs, inv)
        self._scene = scene
        self._perm = perm
        self._inv = inv
        # the kernels integrate the reduced scene (k_n = m = 1; module docstring)
        red = scene.reduced()
        self._kn, self._vs, self._tau = scene.k_n, scene.rate_scale, scene.time_scale
        vel = np.asarray(vel, dtype=np.float64) / self._vs
        om = None if om is None else np.asarray(om, dtype=np.float64) * self._tau
        self._core = CoreEngine(pos, vel, rad, np.asarray(mass) / scene.mass, packing.box,
                                red.k_n, red.eta_n_eff, red.k_t_eff, red.eta_t_eff, red.mu,
                                fr, sk, resolve_threads(threads, len(rad)), omegas=om if fr else None,
                                hist_pairs=pairs, hist_springs=springs)

    # ------------------------------------------------------------------ state
    @property
    def n(self) -> int:
        """Number of particles."""
        return len(self._core.inv_mass)

    @property
    def frictional(self) -> bool:
        """True when spins, torques and springs are loaded."""
        return self._core.frictional

    @property
    def positions(self) -> np.ndarray:
        """(N, 2) positions [sigma_bar] (wrapped into [0, L) at list builds)."""
        return _snapshot(self._core.positions, self._inv)

    @property
    def velocities(self) -> np.ndarray:
        """(N, 2) velocities [sigma_bar / time]."""
        return _snapshot(self._core.velocities, self._inv, self._vs)

    @property
    def radii(self) -> np.ndarray:
        """(N,) radii [sigma_bar] (the rescaling protocol changes them)."""
        return _snapshot(self._core.radii, self._inv)

    @property
    def force(self) -> np.ndarray:
        """(N, 2) contact forces of the last evaluation [k_n sigma_bar]."""
        return _snapshot(self._core.force, self._inv, self._kn)

    @property
    def torque(self) -> Optional[np.ndarray]:
        """(N,) torques of the last evaluation [k_n sigma_bar^2], None if frictionless."""
        return _snapshot(self._core.torque, self._inv, self._kn)

    @property
    def omegas(self) -> Optional[np.ndarray]:
        """(N,) angular velocities [1 / time], None if frictionless."""
        return _snapshot(self._core.omegas, self._inv, 1.0 / self._tau)

    def history(self) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """Tangential springs ``(pairs (K, 2) int64 i < j, springs (K, 2))`` in the
        packing's labels, or None for a frictionless engine."""
        h = self._core.history()
        if h is None or self._perm is None:
            return h
        return _map_pairs(h[0], h[1], self._perm)

    def set_state(self, positions=None, velocities=None, omegas=None) -> None:
        """Replace positions (N, 2), velocities (N, 2) or spins (N,), packing order.

        The neighbour list is rebuilt if new positions moved a particle beyond the skin;
        forces are not re-evaluated (call :meth:`compute_forces`).
        """
        args = {}
        n = self.n
        for name, a, shape, unit in (("positions", positions, (n, 2), 1.0),
                                     ("velocities", velocities, (n, 2), 1.0 / self._vs),
                                     ("omegas", omegas, (n,), self._tau)):
            if a is not None:
                a = np.asarray(a, dtype=np.float64)
                if a.shape != shape:
                    raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
                a = a if self._perm is None else np.take(a, self._perm, axis=0)
                args[name] = a * unit if unit != 1.0 else a
        self._core.set_state(**args)

    @property
    def skin(self) -> float:
        """Verlet skin [sigma_bar]."""
        return self._core.skin

    @property
    def mean_diameter(self) -> float:
        """Mean diameter the rescaling protocol tracks [sigma_bar at construction]."""
        return self._core.mean_diameter

    @property
    def n_builds(self) -> int:
        """Neighbour-list builds so far."""
        return self._core.n_builds

    @property
    def n_pairs(self) -> int:
        """Listed pairs (within R_i + R_j + skin at the last build)."""
        return self._core.n_pairs

    @property
    def capacity(self) -> int:
        """Slots allocated for the neighbour list."""
        return self._core.capacity

    def reserve(self, cap: int) -> None:
        """Resize the neighbour list to ``cap`` slots (>= :attr:`n_pairs`)."""
        self._core.reserve(check_int("cap", cap, 1))

    @property
    def n_contacts(self) -> int:
        """Contacts (overlap > 0) at the last force evaluation."""
        return self._core.n_contacts

    @property
    def overlap_sum(self) -> float:
        """Sum of the overlaps at the last force evaluation [sigma_bar]."""
        return self._core.overlap_sum

    # ---------------------------------------------------------------- kernels
    def compute_forces(self, mode: Mode, dt: float = 0.0) -> None:
        """Evaluate forces (and torques) at the current state with law ``mode``.

        ``dt`` [sqrt(m / k_n)] advances the tangential springs (FRICTIONAL only; 0 keeps
        them).
        """
        self._core.compute_forces(int(mode), dt)

    def contact_forces(self) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """Forces (N, 2) and torques (N,) or None with the scene's full contact law at
        the loaded velocities (springs projected, not advanced)."""
        self.compute_forces(Mode.of(self._scene), 0.0)
        return self.force, (self.torque if self._scene.frictional else None)

    def run_md(self, n_steps: int, dt: float, mode: Mode, damping: float = 0.0,
               tol: Optional[float] = None, vtol: float = 0.0) -> Tuple[Status, int]:
        """Up to ``n_steps`` velocity-Verlet steps; returns (status, steps done).

        Parameters
        ----------
        n_steps : int
        dt : float
            Time step [sqrt(m / k_n)], from :func:`time_step`.
        mode : Mode
        damping : float
            Background viscous damping rate gamma [sqrt(k_n / m)] (-gamma m v on every
            particle, -gamma I omega on every spin).
        tol, vtol : float, optional
            With ``tol`` the run stops (CONVERGED) once every |F/m| < tol
            [k_n sigma_bar / m] and every |v| < vtol [sigma_bar sqrt(k_n / m)]
            (frictional: also R |alpha| < tol and R |omega| < vtol).
        """
        conv = tol is not None
        st, done = self._core.md(n_steps, dt, damping, int(mode), conv,
                                 tol if conv else 0.0, vtol)
        return Status(st), int(done)

    def run_rescale(self, n_steps: int, dt: float, mode: Mode, tol: float, x_target: float,
                    rescale_length: float, rtol: float,
                    damping: float = 0.0) -> Tuple[Status, int]:
        """Up to ``n_steps`` steps of the paper's radius-rescaling protocol.

        After every velocity-Verlet step every radius is multiplied by
        1 + (x_target - x_m / d) / rescale_length, with x_target, rescale_length and tol
        in units of the current mean diameter d (:attr:`mean_diameter`, which the same
        factor multiplies).  CONVERGED once every |F/m| < tol d and
        |x_m / d - x_target| < rtol x_target.  Returns (status, steps done).
        """
        st, done = self._core.rescale_md(n_steps, dt, damping, int(mode), tol,
                                         x_target, rescale_length, rtol)
        return Status(st), int(done)

    def run_fire(self, until: int, tol: float, params: FireParams,
                 state: FireState) -> Tuple[Status, FireState]:
        """FIRE iterations (conservative springs) until ``state.iteration == until`` or
        every |F/m| < tol [k_n sigma_bar / m]; returns (status, new state).

        Forces must be valid for the current state (:meth:`compute_forces` with
        ``Mode.CONSERVATIVE``) when the first block starts.
        """
        st, fields = self._core.fire(until, tol, params, state)
        return Status(st), FireState(**fields)

    # ------------------------------------------------------------ diagnostics
    def max_norms(self) -> Tuple[float, float]:
        """(max |F_i| / m_i [k_n sigma_bar / m], max |v_i| [sigma_bar sqrt(k_n / m)]) of
        the current state (frictional: also R |T| / I and R |omega|); (nan, nan) if any
        value is NaN."""
        return self._core.max_norms()

    def is_finite(self) -> bool:
        """True if positions, velocities and forces (and spins, torques) are finite."""
        return self._core.all_finite()

    def jammed(self, min_overlap: float) -> bool:
        """True if the contacts with overlap > ``min_overlap`` [sigma_bar] have a rigid
        backbone (3-core of the contact graph, rattlers peeled iteratively)."""
        return self._core.jammed(min_overlap)

    def energies(self) -> Tuple[float, float]:
        """(kinetic, potential) energy [k_n sigma_bar^2] of the current state.

        Potential: k_n x^2 / 2 over contacts plus k_t |y|^2 / 2 of the springs, at the
        last force evaluation.
        """
        c, red = self._core, self._scene.reduced()
        m = 1.0 / np.asarray(c.inv_mass)
        vel = c.velocities
        ke = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", vel, vel)))
        pe = 0.5 * red.k_n * c.overlap2_sum
        if c.frictional:
            ke += 0.5 * float(np.sum(c.omegas ** 2 / c.inv_inertia))
            pe += 0.5 * red.k_t_eff * c.spring2_sum
        return ke * self._kn, pe * self._kn


def make_engine(packing, threads: Optional[int] = None, skin: Optional[float] = None,
                frictional: Optional[bool] = None, radii: Optional[np.ndarray] = None,
                sort: bool = True, velocities: Optional[np.ndarray] = None) -> Engine:
    """An :class:`Engine` loaded with ``packing`` (the arguments of :class:`Engine`)."""
    return Engine(packing, threads, skin=skin, frictional=frictional, radii=radii,
                  velocities=velocities, sort=sort)
