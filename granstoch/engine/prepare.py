"""Preparation of static packings at a target mean overlap x_target [sigma_bar].

Two routes, both frictionless during preparation (mu = 0, as in the paper; a frictional
scene gets the frictionless-static packing with zero spins and no springs, recorded as
``metadata["prepared_frictionless"] = True``):

``method="fire"`` (default, fast)
    Uniform random positions (overlaps allowed) at phi_0 = 0.842 + max(2 x_target / A_0,
    0.015) with A_0 = 0.25, FIRE 2.0 to the tolerance; then a secant/bracketing search
    on phi: compress or decompress affinely (positions and box scaled, radii fixed) and
    re-relax with FIRE from the previous state, with the secant of the last two jammed
    (phi, x_m) points (x_m = A (phi - phi_J) near jamming), bisection against the
    lowest unjammed phi when a step falls below jamming.  Stops when
    |x_m - x_target| < rtol x_target.
``method="rescale"`` (the paper's protocol)
    Random sequential placement without overlaps at phi = ``phi_start`` (0.4), then
    damped MD (contact dashpots, restitution of the scene) in which every radius is
    multiplied after every step by 1 + (x_target - x_m(t)) / lambda (lambda =
    ``scene.rescale_length``, x_target and lambda in units of the current mean
    diameter).  While no contact exists and nothing moves the rule only inflates the
    disks, so that phase is done in one exact jump to the first contact.  Stops when
    every |a| < tol and |x_m - x_target| < rtol x_target.  Its cost grows like
    lambda / x_target steps (about 0.3 lambda / x_target to reach jamming).  The stop test
    sees the accelerations of the damped dynamics; the state is then put at rest (v = 0)
    and, if the elastic residual is still above tol, polished with FIRE at fixed radii
    (``metadata["polish_steps"]``).  ``rescale_tol`` stops the rescaling run at a looser
    tolerance and leaves the rest to that FIRE polish (the paper's 1e-6 run taken on to a
    tighter ``tol``: the damped MD of the contact law needs millions of steps for the
    last decades, see :mod:`granstoch.engine.polish`).

Measured statics at x_target = 1e-3 (one packing each, "fire" vs "rescale"): PL N = 1872
phi 0.85665 / 0.85647, p/k_n 1.004e-3 / 0.997e-3, Z 4.145 / 4.156; BL N = 8192 phi
0.84584 / 0.84429, p/k_n 1.077e-3 / 1.075e-3, Z 4.159 / 4.167.  The "fire" route jams
slightly denser (phi_J higher by ~2e-4 for PL, ~1.5e-3 for BL); pressure, coordination and
rattler fraction at equal x_m agree.  Cost: "fire" 4 s (PL, x = 3e-6) and 21 s (BL,
x = 1e-5); "rescale" 22 s (PL, 1e-3), 108 s (PL, 1e-4), 250 s (BL, 1e-3), growing like
1 / x_target.

Reproducibility: the result is a deterministic function of the scene (its ``seed``) and
the arguments, bit-identical for every thread count (the multi-threaded kernels add the
forces in the one-thread order; granstoch/_core/gs_threads.h).

In both routes the relaxation tolerance is ``min(tol, 1e-2 x_target)`` [k_n sigma_bar / m]
so that the residual forces are at most 1 % of a typical contact force k_n x_target; the
tolerance used is stored in the metadata.  Every threshold is in the scene's units, so a
scene with k_n (and the mass) rescaled gives the same packing, up to rounding.  Finally lengths are rescaled so the mean diameter is exactly 1
and velocities are set to zero.
"""

from __future__ import annotations

import math
import time
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

from ..errors import ConvergenceError, NotJammedError
from ..validation import RandomLike, as_rng, check_int, check_positive, check_threads
from .core import Engine, Mode, Status, time_step
from .forces import is_jammed
from .minimize import FIRE, Relaxer
from .packing import Packing
from .scene import Scene

__all__ = ["prepare", "random_placement", "PHI_J_GUESS", "A_GUESS"]

PHI_J_GUESS = 0.842
#: Largest area fraction the search tries (Packing requires phi < 1).
PHI_MAX = 0.995
A_GUESS = 0.25


def random_placement(radii: np.ndarray, box: float, rng: RandomLike = None,
                     max_tries: int = 100000) -> np.ndarray:
    """Random sequential placement without overlaps (largest disks first).

    Parameters
    ----------
    radii : array_like, shape (N,)
        Finite radii > 0 [length].
    box : float
        Side of the periodic square box [length], larger than the largest diameter.
    rng : None, int or numpy.random.Generator
        Random source (``numpy.random.default_rng`` convention).
    max_tries : int
        Attempts per disk.

    Returns
    -------
    (N, 2) positions in [0, box).

    Raises
    ------
    TypeError, ValueError
        Bad arguments (named in the message).
    ConvergenceError
        A disk found no free spot in ``max_tries`` attempts (phi too high).
    """
    try:
        radii = np.asarray(radii, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"radii must be an array of real numbers, got {radii!r}") from None
    if radii.ndim != 1 or radii.size == 0:
        raise ValueError(f"radii must have shape (N,) with N >= 1, got shape {radii.shape}")
    bad = ~(np.isfinite(radii) & (radii > 0))
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"radii must be finite and > 0, got {float(radii[k])!r} at index {k}")
    box = check_positive("box", box)
    if not box > 2.0 * float(radii.max()):
        raise ValueError(f"box must exceed the largest diameter {2.0 * float(radii.max())!r}, "
                         f"got {box!r}")
    rng = as_rng(rng)
    max_tries = check_int("max_tries", max_tries, 1)
    n = len(radii)
    cs = 2.0 * float(np.max(radii))
    nc = max(1, int(box // cs))
    cs = box / nc
    cells = {}
    pos = np.zeros((n, 2))
    order = np.argsort(-radii, kind="stable")
    for idx in order:
        r = radii[idx]
        for _ in range(max_tries):
            p = rng.uniform(0.0, box, 2)
            cx, cy = int(p[0] / cs) % nc, int(p[1] / cs) % nc
            ok = True
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    for j in cells.get(((cx + dx) % nc, (cy + dy) % nc), ()):
                        d = pos[j] - p
                        d -= box * np.rint(d / box)
                        if d[0] * d[0] + d[1] * d[1] < (r + radii[j]) ** 2:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                pos[idx] = p
                cells.setdefault((cx, cy), []).append(idx)
                break
        else:
            raise ConvergenceError(
                f"random placement found no free spot for disk {idx} after {max_tries} "
                f"tries (phi too high)")
    return pos


def _box_for(radii, phi):
    return math.sqrt(math.pi * float(np.sum(radii ** 2)) / phi)


def _affine(packing, phi_new):
    """Scale positions and box so the area fraction becomes phi_new (radii fixed)."""
    s = math.sqrt(packing.phi / phi_new)
    return packing.replace(positions=packing.positions * s, box=packing.box * s,
                           velocities=np.zeros((packing.n, 2)))


def _unit_diameter(packing):
    d = 2.0 * float(np.mean(packing.radii))
    return packing.replace(positions=packing.positions / d, radii=packing.radii / d,
                           box=packing.box / d, velocities=np.zeros((packing.n, 2)))


def _run_tolerance(scene, tol, x_target):
    """The relaxations' tolerance [k_n sigma_bar / m]: residual forces at most 1 % of the
    typical contact force k_n x_target (an acceleration x_target in the scene's units)."""
    return min(tol, 1e-2 * x_target)


def _checked_args(scene, x_target, method, tol, rtol, max_iter, max_steps, threads,
                  phi_start, relaxer, rescale_tol=None):
    """The arguments of :func:`prepare`, validated (errors name the argument)."""
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a granstoch.Scene, got {type(scene).__name__}")
    if x_target is None:
        raise TypeError("prepare() needs x_target (the target mean overlap)")
    x_target = check_positive("x_target", x_target)
    if x_target > 0.2:
        raise ValueError(f"x_target must be <= 0.2 sigma_bar, got {x_target!r}")
    rtol = check_positive("rtol", rtol)
    tol = scene.tol if tol is None else check_positive("tol", tol)
    threads = None if threads is None else check_threads(threads)
    max_steps = check_int("max_steps", max_steps, 1)
    max_iter = check_int("max_iter", max_iter, 1)
    if method not in ("fire", "rescale"):
        raise ValueError(f"method must be 'fire' or 'rescale', got {method!r}")
    if rescale_tol is not None:
        rescale_tol = check_positive("rescale_tol", rescale_tol)
        if method != "rescale":
            raise ValueError(f"rescale_tol = {rescale_tol!r} is an argument of "
                             f"method='rescale', not of method={method!r}")
        if rescale_tol < tol:
            raise ValueError(f"rescale_tol = {rescale_tol!r} must not be below tol = "
                             f"{tol!r}: the rescaling run stops at the looser one")
    if relaxer is not None and not isinstance(relaxer, Relaxer):
        raise TypeError(f"relaxer must be a relaxer (e.g. granstoch.FIRE) or None, got "
                        f"{relaxer!r}")
    if phi_start is not None:
        phi_start = check_positive("phi_start", phi_start)
        top = PHI_MAX if method == "fire" else 0.6
        if not phi_start < top:
            raise ValueError(f"phi_start must be in (0, {top}) for method={method!r}, "
                             f"got {phi_start!r}")
    return x_target, tol, rtol, max_iter, max_steps, threads, phi_start, rescale_tol


def prepare(scene: Scene, x_target: Optional[float] = None, *, method: str = "fire",
            tol: Optional[float] = None, rtol: float = 1e-2, max_iter: int = 60,
            max_steps: int = 5_000_000, threads: Optional[int] = None,
            phi_start: Optional[float] = None,
            relaxer: Optional[Relaxer] = None, rescale_tol: Optional[float] = None,
            verbose: bool = False) -> Packing:
    """A static packing of ``scene`` with mean overlap x_m = x_target (within rtol).

    Parameters
    ----------
    scene : Scene
    x_target : float
        Target mean overlap over contacts [sigma_bar], in (0, 0.2].
    method : {"fire", "rescale"}
        See the module docstring.  "fire" is the default.
    tol : float, optional
        Acceleration tolerance [k_n sigma_bar / m] (default ``scene.tol``); the
        relaxations use ``min(tol, 1e-2 x_target)``.
    rtol : float
        Relative tolerance on x_m (default 1e-2).
    max_iter : int
        Relaxations of the FIRE search.
    max_steps : int
        Step budget of each relaxation ("fire") or of the whole run ("rescale").
    threads : int or None
        OpenMP threads (None: one thread below 4096 particles, above that the usable
        cores, at most one per 2048 particles; the same bits for every count).
    phi_start : float, optional
        "fire": area fraction of the random start (default see module doc);
        "rescale": area fraction of the random sequential placement (default 0.4).
    relaxer : FIRE, optional
        FIRE instance used by the "fire" route.
    rescale_tol : float, optional
        "rescale" only: tolerance at which the rescaling run stops [k_n sigma_bar / m],
        >= ``tol`` (default: the same as the relaxations'); like ``tol`` it is capped at
        1e-2 x_target.  When it is looser, FIRE at fixed radii polishes the packing on
        to ``min(tol, 1e-2 x_target)``.

    Notes
    -----
    Bit-identical for the same seed, whatever ``threads`` (see the module docstring).

    Returns
    -------
    Packing
        Scene ``scene`` (with its mu), zero velocities, metadata with method, x_target,
        rtol, tolerance, steps, wall time, iterations.

    Raises
    ------
    ValueError, TypeError
        Bad arguments.
    ConvergenceError
        The target was not reached within the budgets.
    """
    x_target, tol, rtol, max_iter, max_steps, threads, phi_start, rescale_tol = _checked_args(
        scene, x_target, method, tol, rtol, max_iter, max_steps, threads, phi_start, relaxer,
        rescale_tol)
    tol_run = _run_tolerance(scene, tol, x_target)
    if rescale_tol is not None:     # >= tol (checked), so this is >= tol_run
        rescale_tol = _run_tolerance(scene, rescale_tol, x_target)
    fl_scene = scene.replace(mu=0.0) if scene.frictional else scene
    t0 = time.perf_counter()
    if method == "fire":
        pk, info = _prepare_fire(fl_scene, x_target, tol_run, rtol, max_iter, max_steps,
                                 threads, phi_start, relaxer, verbose)
    else:
        pk, info = _prepare_rescale(fl_scene, x_target, tol_run, rtol, max_steps, threads,
                                    phi_start, verbose, rescale_tol)
    pk = _unit_diameter(pk)
    md = pk.metadata
    md.update(info)
    md.update(method=method, x_target=x_target, rtol=rtol, tol=tol_run, seed=scene.seed,
              prepare_wall_time=time.perf_counter() - t0,
              prepared_frictionless=True, mean_overlap=pk.mean_overlap)
    kw = dict(scene=scene, metadata=md)
    if scene.frictional:
        kw.update(omegas=np.zeros(pk.n), history=(np.zeros((0, 2), np.int64),
                                                  np.zeros((0, 2))))
    return pk.replace(**kw)


def _prepare_fire(scene, x_target, tol, rtol, max_iter, max_steps, threads, phi_start,
                  relaxer, verbose):
    rng = np.random.default_rng(scene.seed)
    radii = scene.sample_radii(rng)
    fire = relaxer if relaxer is not None else FIRE(threads=threads)
    phi0 = (min(0.98, PHI_J_GUESS + max(2 * x_target / A_GUESS, 0.015)) if phi_start is None
            else check_positive("phi_start", phi_start))
    box = _box_for(radii, phi0)
    pk = Packing(rng.uniform(0.0, box, (scene.n, 2)), radii, box, scene=scene)
    jammed = []        # (phi, x_m, packing) of jammed relaxed states
    phi_lo = None      # highest phi found unjammed
    steps = 0
    evals = 0
    history = []
    phi = phi0
    start = pk
    for it in range(max_iter):
        cand = start if it == 0 else _affine(start, phi)
        res = fire.relax(cand, tol=tol, max_steps=max_steps, raise_on_failure=False,
                         require_jammed=True)
        new = res.packing
        steps += res.steps
        evals += res.force_evals
        if not res.converged:
            raise ConvergenceError(f"FIRE did not converge at phi = {phi:.8f} "
                                   f"({res.status}, max|a| = {res.max_acceleration:.3g})",
                                   result=res, packing=new)
        xm = new.mean_overlap if res.jammed else 0.0
        history.append((float(phi), float(xm), int(res.steps)))
        if verbose:
            print(f"prepare[fire] it {it}: phi = {phi:.8f} x_m = {xm:.4e} "
                  f"steps = {res.steps} jammed = {res.jammed}")
        if res.jammed:
            if abs(xm - x_target) < rtol * x_target:
                return new, dict(iterations=it + 1, steps=steps, force_evals=evals,
                                 search=history, relaxer="fire",
                                 relaxer_params=res.params)
            jammed.append((phi, xm, new))
            start = new
        elif not jammed:
            # the random start is below jamming: go denser
            phi = phi + 0.02
            start = Packing(rng.uniform(0.0, _box_for(radii, phi), (scene.n, 2)), radii,
                            _box_for(radii, phi), scene=scene)
            continue
        else:
            phi_lo = phi if phi_lo is None else max(phi_lo, phi)
        phi, start = _next_phi(jammed, phi_lo, x_target)
    raise ConvergenceError(f"prepare(method='fire') did not reach x_target = {x_target:g} "
                           f"within rtol = {rtol:g} in {max_iter} relaxations "
                           f"(search: {history[-5:]})")


def _next_phi(jammed, phi_lo, x_target):
    """The next area fraction of the FIRE search and the state to start it from.

    ``jammed``: (phi, x_m, packing) of the jammed relaxed states so far; ``phi_lo``: the
    highest phi found unjammed (or None).
    """
    # next phi from the secant of the two jammed points closest to the target
    pts = sorted(jammed, key=lambda t: abs(math.log(t[1] / x_target)))[:2]
    if len(pts) == 2 and pts[0][0] != pts[1][0]:
        a = (pts[0][1] - pts[1][1]) / (pts[0][0] - pts[1][0])
        if not a > 0:
            a = A_GUESS
    else:
        a = A_GUESS
    ref_phi, ref_x, ref_pk = min(jammed, key=lambda t: abs(math.log(t[1] / x_target)))
    # continue from the jammed state closest to the target
    nxt = ref_phi + (x_target - ref_x) / a
    # Safeguard the secant with the bracket [highest phi below target, lowest phi
    # above target]: x_m(phi) of small packings jumps at rearrangements, where the
    # secant slope is huge and the step vanishes; bisect then, and stop with a clear
    # error once the bracket has collapsed around a jump.
    below = [t[0] for t in jammed if t[1] < x_target]
    if phi_lo is not None:
        below.append(phi_lo)
    above = [t[0] for t in jammed if t[1] > x_target]
    lo = max(below) if below else None
    top = min(above) if above else None
    if lo is not None and top is not None:
        if top - lo < 1e-12 * top:
            x_below = max([t[1] for t in jammed if t[1] < x_target], default=0.0)
            x_above = min(t[1] for t in jammed if t[1] > x_target)
            raise ConvergenceError(
                f"prepare(method='fire') cannot reach x_target = {x_target:g}: x_m jumps "
                f"across it at phi = {top:.12f} (a rearrangement; x_m = {x_below:.4g} "
                f"below, {x_above:.4g} above). Use another seed, a larger N or a larger "
                f"rtol.", packing=ref_pk)
        width = top - lo
        if not (lo + 0.05 * width < nxt < top - 0.05 * width):
            nxt = 0.5 * (lo + top)
    elif lo is not None and nxt <= lo:
        nxt = lo + abs(x_target - ref_x) / A_GUESS
    elif any(abs(nxt - t[0]) <= 1e-14 * nxt for t in jammed):
        # a repeated phi would repeat the same relaxation: take the model step instead
        nxt = ref_phi + (x_target - ref_x) / A_GUESS
    if nxt >= PHI_MAX:
        if any(t[0] >= PHI_MAX * (1 - 1e-12) for t in jammed):
            raise ValueError(
                f"x_target = {x_target!r} needs an area fraction (sum of disk areas / "
                f"L^2) >= {PHI_MAX}, which a Packing does not accept (x_m = "
                f"{max(t[1] for t in jammed):.4g} at phi = {PHI_MAX})")
        nxt = PHI_MAX
    return nxt, ref_pk


def _prepare_rescale(scene, x_target, tol, rtol, max_steps, threads, phi_start, verbose,
                     rescale_tol=None):
    run_tol = tol if rescale_tol is None else rescale_tol
    rng = np.random.default_rng(scene.seed)
    radii = scene.sample_radii(rng)
    phi_s = 0.4 if phi_start is None else check_positive("phi_start", phi_start)
    if phi_s >= 0.6:
        raise ValueError(f"phi_start must be < 0.6 for random sequential placement, "
                         f"got {phi_s!r}")
    box = _box_for(radii, phi_s)
    pos = random_placement(radii, box, rng)
    # exact jump through the contact-free inflation: scale radii to the first contact
    tree = cKDTree(pos, boxsize=box)
    r_cut = 2.0 * float(radii.max()) * 1.6
    pairs = tree.query_pairs(r_cut, output_type="ndarray")
    d = pos[pairs[:, 1]] - pos[pairs[:, 0]]
    d -= box * np.rint(d / box)
    ratio = np.sqrt(np.einsum("ij,ij->i", d, d)) / (radii[pairs[:, 0]] + radii[pairs[:, 1]])
    s = float(ratio.min()) if ratio.size else 1.5
    radii = radii * min(s, 1.5)
    pk = Packing(pos, radii, box, scene=scene)
    dt = time_step(scene, None, pk.masses)
    eng = Engine(pk, threads, skin=0.2 * 2 * float(np.mean(radii)), frictional=False)
    mode = Mode.of(scene)
    eng.compute_forces(mode)
    steps = 0
    status = None
    block = 5000
    while steps < max_steps:
        # x_target, lambda and tol are given in units of the current mean diameter,
        # which the kernel tracks exactly (every radius gets the same factor)
        st, done = eng.run_rescale(min(block, max_steps - steps), dt, mode, run_tol, x_target,
                                   scene.rescale_length, rtol)
        steps += done
        if st == Status.CONVERGED:
            status = "converged"
            break
        if st == Status.NONFINITE or not eng.is_finite():
            raise ConvergenceError(f"non-finite state in the rescaling run by step {steps} "
                                   f"with dt = {dt!r} (status nonfinite)")
        if verbose:
            xm = eng.overlap_sum / max(1, eng.n_contacts)
            print(f"prepare[rescale] steps {steps}: x_m/d = {xm / eng.mean_diameter:.4e} "
                  f"phi = {np.pi * np.sum(eng.radii ** 2) / box ** 2:.6f}")
    new = pk.replace(positions=eng.positions, radii=eng.radii, velocities=eng.velocities)
    if status != "converged":
        raise ConvergenceError(f"prepare(method='rescale') did not converge in {steps} "
                               f"steps", packing=new)
    # The stop test saw accelerations of the damped dynamics (dashpots included); at
    # rest (v = 0) the elastic residual may differ slightly, so polish with FIRE at
    # fixed radii if needed (recorded as polish_steps).
    unit = _unit_diameter(new)
    polish = 0
    if unit.max_acceleration >= tol:
        res = FIRE(threads=threads).relax(unit, tol=tol, require_jammed=False)
        unit, polish = res.packing, res.steps
    if not is_jammed(unit, tol):
        raise NotJammedError("the rescaling run ended below jamming", packing=unit)
    return unit, dict(steps=steps, force_evals=steps + 1, relaxer="rescale-md",
                      polish_steps=polish, rescale_tol=run_tol,
                      relaxer_params=dict(rescale_length=scene.rescale_length,
                                          dt=dt * scene.time_scale,
                                          restitution=scene.restitution,
                                          background_damping=0.0, phi_start=phi_s))
