"""Relaxers, NVE and edge cases of the engine."""

import math

import numpy as np
import pytest

from granstoch.errors import ConvergenceError, NotJammedError, UnstableTimeStepError
from granstoch.engine.packing import Packing
from granstoch.engine.core import Engine, Mode, Status
from granstoch.engine.forces import evaluate_forces
from granstoch.engine.md import run_nve
from granstoch.engine.minimize import DampedMD, FIRE, RelaxResult, default_relaxer
from granstoch.engine.packing import rattler_mask
from granstoch.engine.scene import Scene


def random_packing(scene, phi, seed=0):
    rng = np.random.default_rng(seed)
    rad = scene.sample_radii(rng)
    box = math.sqrt(math.pi * np.sum(rad ** 2) / phi)
    kw = dict(omegas=np.zeros(scene.n)) if scene.frictional else {}
    return Packing(rng.uniform(0, box, (scene.n, 2)), rad, box, scene=scene, **kw)


def brute(p):
    """Independent numpy evaluation: forces (N, 2) and virial pressure p/k_n."""
    pos, rad, box = p.positions, p.radii, p.box
    d = pos[None, :, :] - pos[:, None, :]
    d -= box * np.rint(d / box)
    dist = np.sqrt((d ** 2).sum(-1))
    np.fill_diagonal(dist, np.inf)
    x = rad[:, None] + rad[None, :] - dist
    x[x < 0] = 0
    fmag = p.scene.k_n * x
    f = -(fmag / dist)[:, :, None] * d       # force on i from j
    forces = f.sum(axis=1)
    pressure = 0.5 * np.sum(np.where(x > 0, fmag * np.where(x > 0, dist, 0), 0)) / (2 * box ** 2) / p.scene.k_n
    return forces, pressure


@pytest.fixture(scope="module")
def relaxed():
    scene = Scene.preset("BL", n=256)
    p, res = FIRE().relax(random_packing(scene, 0.87), tol=1e-10)
    return p, res


def test_fire_reaches_tol_and_matches_brute_force(relaxed):
    p, res = relaxed
    assert res.converged and res.max_acceleration < 1e-10
    assert p.max_acceleration < 1e-10
    f, t = evaluate_forces(p)
    fb, pb = brute(p)
    assert t is None
    assert np.allclose(f, fb, rtol=0, atol=1e-13)
    assert np.abs(fb).max() < 1e-10
    assert p.pressure == pytest.approx(pb, rel=1e-12)
    assert p.pressure > 0
    # FIRE time step really grew to dt_max = 10 dt
    assert res.params["dt_largest"] == pytest.approx(10 * p.scene.dt_eff, rel=1e-12)
    md = p.metadata
    assert md["relaxer"] == "fire" and md["tol"] == 1e-10 and md["converged"]
    # frictionless path carries no history and no spins
    assert p.history is None and p.omegas is None
    assert np.all(p.velocities == 0)


def test_threads_give_same_forces(relaxed):
    p, _ = relaxed
    q = p.replace(velocities=np.random.default_rng(3).normal(0, 1e-3, (p.n, 2)))
    f1, _ = evaluate_forces(q, threads=1)
    f2, _ = evaluate_forces(q, threads=2)
    assert np.allclose(f1, f2, rtol=1e-12, atol=1e-15)


def test_damped_md_frictional_reaches_static_state(relaxed):
    p, _ = relaxed
    scene = Scene.preset("BN", n=256)
    q = p.replace(scene=scene, omegas=np.zeros(p.n), radii=p.radii * 1.001)
    r, res = DampedMD().relax(q, tol=1e-7)
    assert res.converged
    assert res.max_acceleration < 1e-7
    assert r.max_acceleration < 1e-7          # independent re-evaluation incl. torques
    assert np.abs(r.velocities).max() < 1e-7 * scene.t_contact
    pairs, springs = r.history
    assert len(pairs) > 0 and np.all(pairs[:, 0] < pairs[:, 1])
    assert res.params["background_damping"] == 0.1
    assert r.metadata["relaxer"] == "damped"
    assert isinstance(default_relaxer(scene), DampedMD)
    assert isinstance(default_relaxer(p.scene), FIRE)


def test_nve_energy_drift_shrinks_like_dt2(relaxed):
    p, _ = relaxed
    scene = p.scene.replace(restitution=1.0)
    rng = np.random.default_rng(1)
    q = p.replace(scene=scene, velocities=rng.normal(0, 2e-3, (p.n, 2)))
    errs = []
    dt0 = scene.dt_eff
    for dt in (dt0, dt0 / 2):
        n = int(round(20 * scene.t_contact / dt))
        _, e = run_nve(q, n, dt=dt, sample_every=max(1, n // 200))
        etot = e[:, 2] + e[:, 3]
        errs.append(np.abs(etot - etot[0]).max() / etot[0])
    ratio = errs[0] / errs[1]
    assert 2.8 < ratio < 5.5, (errs, ratio)
    assert errs[0] < 1e-2


@pytest.mark.parametrize("kn", [1.0, 1e3, 1e6])
def test_stiff_contacts_stable_with_auto_dt(kn):
    scene = Scene.preset("BL", n=64, k_n=kn, restitution=1.0)
    p, res = FIRE().relax(random_packing(scene, 0.9, seed=2), tol=1e-9)   # [k_n sigma_bar / m]
    assert res.converged
    q = p.replace(velocities=np.random.default_rng(0).normal(0, 1e-3 * math.sqrt(kn),
                                                            (64, 2)))
    _, e = run_nve(q, 2000)
    etot = e[:, 2] + e[:, 3]
    assert np.all(np.isfinite(etot))
    assert np.abs(etot - etot[0]).max() < 1e-2 * etot[0]
    # same relaxation in units where k_n = 1: same number of FIRE steps (scale-free)
    if kn == 1e6:
        s1 = Scene.preset("BL", n=64, restitution=1.0)
        p1, r1 = FIRE().relax(random_packing(s1, 0.9, seed=2), tol=1e-9)
        # the kernels integrate the reduced scene: the very same iterations
        assert r1.steps == res.steps
        assert np.array_equal(p1.positions, p.positions)


def test_size_ratio_one_to_ten():
    scene = Scene(n=120, diameters=(1.0, 10.0), fractions=(0.9, 0.1))
    p, res = FIRE().relax(random_packing(scene, 0.9, seed=4), tol=1e-9, require_jammed=False)
    assert res.converged
    fb, _ = brute(p)
    assert np.abs(fb).max() < 1e-9


def test_two_disks_below_jamming_reported():
    scene = Scene(n=2, diameters=(1.0,), fractions=(1.0,))
    p = Packing([[1.0, 1.0], [1.6, 1.0]], [0.5, 0.5], 5.0, scene=scene)
    with pytest.raises(NotJammedError) as exc:
        FIRE().relax(p)
    assert exc.value.packing.n_contacts == 0 or exc.value.packing.mean_overlap < 1e-6
    out, res = FIRE().relax(p, raise_on_failure=False)
    assert res.converged and res.jammed is False


def test_dilute_packing_not_jammed_frictional():
    scene = Scene.preset("BN", n=100)
    with pytest.raises(NotJammedError):
        DampedMD(background_damping=0.5).relax(random_packing(scene, 0.5, seed=1),
                                               tol=1e-5)


def test_mean_overlap_1e7_resolved():
    # a pair at overlap 1e-7 far from the origin and across the boundary: force k x
    scene = Scene(n=2, diameters=(1.0,), fractions=(1.0,))
    box = 200.0
    x = 1e-7
    p = Packing([[box - 0.3, 123.4], [0.7 - x, 123.4]], [0.5, 0.5], box, scene=scene)
    f, _ = evaluate_forces(p)
    assert f[1, 0] == pytest.approx(x, rel=1e-6)
    assert f[0, 0] == pytest.approx(-x, rel=1e-6)


def test_convergence_error_carries_partial_packing():
    scene = Scene.preset("BL", n=64)
    p = random_packing(scene, 0.9)
    with pytest.raises(ConvergenceError) as exc:
        FIRE().relax(p, max_steps=5)
    assert isinstance(exc.value.packing, Packing)
    out, res = FIRE().relax(p, max_steps=5, raise_on_failure=False)
    assert not res.converged and res.steps == 5


def test_large_n_short_run():
    scene = Scene.preset("BL", n=65536)
    p = random_packing(scene, 0.86, seed=5)
    out, res = FIRE().relax(p, max_steps=20, raise_on_failure=False)
    assert res.steps == 20 and np.all(np.isfinite(out.positions))
    f0 = np.abs(evaluate_forces(p)[0]).max()
    assert res.max_acceleration < f0


def test_bad_input():
    scene = Scene.preset("BL", n=64)
    p = random_packing(scene, 0.9)
    with pytest.raises(UnstableTimeStepError):
        run_nve(p, 10, dt=10 * scene.dt_max)
    with pytest.raises(UnstableTimeStepError):
        FIRE(dt=2 * scene.dt_limit(damped=False)).relax(p)   # FIRE: springs only
    with pytest.raises(ValueError, match="tol"):
        FIRE().relax(p, tol=-1.0)
    with pytest.raises(ValueError, match="threads"):
        FIRE(threads=0)
    with pytest.raises(TypeError, match="packing"):
        FIRE().relax(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="frictionless"):
        FIRE().relax(p.replace(scene=Scene.preset("BN", n=64), omegas=np.zeros(64)))
    with pytest.raises(ValueError, match="n_steps"):
        run_nve(p, -1)


@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_neighbour_list_overflow_reallocates_and_resumes(mu):
    # more list slots are needed than reserved (growing radii in the rescaling kernel;
    # moving frictional disks): the kernel returns OVERFLOW mid-block, Python reallocates
    # and re-enters; the result must be bit-identical to a run that never overflowed
    scene = Scene.preset("BN" if mu else "BL", n=200)
    p = random_packing(scene, 0.75 if mu else 0.6, seed=8)
    if mu:
        rng = np.random.default_rng(9)
        p = p.replace(velocities=rng.normal(0, 0.05, (200, 2)),
                      omegas=rng.normal(0, 0.05, 200))
    out = []
    for tight in (False, True):
        eng = Engine(p)
        if tight:
            eng.reserve(eng.n_pairs)
        cap0 = eng.capacity
        if mu:
            eng.compute_forces(Mode.FRICTIONAL)
            st, done = eng.run_md(3000, scene.dt_eff, Mode.FRICTIONAL)
        else:
            eng.compute_forces(Mode.DAMPED)
            # tol = 0: the rescaling never stops by itself
            st, done = eng.run_rescale(3000, scene.dt_eff, Mode.DAMPED, 0.0, 0.05, 1.0, 0.0)
        assert st == Status.OK and done == 3000 and eng.n_builds > 1
        out.append((eng.positions, eng.radii, eng.history(), cap0, eng.capacity))
    assert out[1][4] > out[1][3]                   # the tight run really reallocated
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
    if mu:
        assert len(out[0][2][0]) > 0
        assert np.array_equal(out[0][2][0], out[1][2][0])
        assert np.array_equal(out[0][2][1], out[1][2][1])


# ---------------------------------------------------------------- review fixes
def test_stability_check_uses_the_smallest_mass():
    scene = Scene.preset("BL", n=64)
    p = random_packing(scene, 0.9)
    m = np.ones(64)
    m[7] = 1e-4
    light = p.replace(masses=m)
    # the default dt (from scene.mass) is far above the limit of the light particle
    for call in (lambda: run_nve(light, 10), lambda: FIRE().relax(light),
                 lambda: DampedMD().relax(light)):
        with pytest.raises(UnstableTimeStepError, match="smallest mass = 0.0001"):
            call()
    # the limit scales like sqrt(m) (undamped): a dt below it is accepted
    dt_ok = 0.9 * scene.dt_limit(1e-4, damped=False)
    FIRE(dt=dt_ok).relax(light, max_steps=5, raise_on_failure=False)


def test_damping_lowers_the_limit_for_md_not_for_fire():
    scene = Scene.preset("BL", n=64)
    p = random_packing(scene, 0.9)
    dt = 0.5 * (scene.dt_max + scene.dt_limit(damped=False))   # between the two limits
    with pytest.raises(UnstableTimeStepError, match="dt"):
        run_nve(p, 10, dt=dt)
    with pytest.raises(UnstableTimeStepError, match="dt"):
        DampedMD(dt=dt).relax(p)
    FIRE(dt=dt).relax(p, max_steps=5, raise_on_failure=False)  # conservative springs


def test_nonfinite_states_raise_convergence_error():
    scene = Scene.preset("BL", n=64)
    p = random_packing(scene, 0.9)
    fast = p.replace(velocities=np.full((64, 2), 1e300))
    with pytest.raises(ConvergenceError, match=r"non-finite.*step \d+.*dt = ") as ei:
        run_nve(fast, 50, sample_every=5)
    with pytest.raises(ConvergenceError, match="non-finite") as ei:
        DampedMD().relax(fast, raise_on_failure=False)   # no Packing can hold it
    assert ei.value.result.status == "nonfinite" and ei.value.packing is None
    wild = FIRE(dt_max_factor=1e300, f_inc=1e10, n_delay=0, f_dec=0.999)
    with pytest.raises(ConvergenceError, match="non-finite") as ei:
        wild.relax(p, max_steps=2000, raise_on_failure=False)
    assert ei.value.result.status == "nonfinite" and not ei.value.result.converged


@pytest.mark.parametrize("kw", [dict(f_dec=2.0), dict(f_dec=1.0), dict(f_inc=0.5),
                                dict(f_inc=1.0), dict(alpha0=2.0), dict(f_alpha=1.5),
                                dict(skin=-1.0), dict(skin=0.0)])
def test_fire_parameter_ranges(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        FIRE(**kw)
    if "skin" in kw:
        with pytest.raises(ValueError, match="skin"):
            DampedMD(**kw)


def _brute_contacts(p, min_overlap):
    pos, rad, box = p.positions, p.radii, p.box
    d = pos[None, :, :] - pos[:, None, :]
    d -= box * np.rint(d / box)
    x = rad[:, None] + rad[None, :] - np.sqrt((d ** 2).sum(-1))
    i, j = np.nonzero(np.triu(x > min_overlap, 1))
    return i, j


@pytest.mark.parametrize("phi, seed", [(0.80, 1), (0.84, 2), (0.86, 3), (0.90, 4)])
def test_compiled_backbone_matches_sweeps(phi, seed):
    scene = Scene.preset("BL", n=300)
    p = random_packing(scene, phi, seed=seed)
    p, _ = FIRE().relax(p, tol=1e-7, require_jammed=False, raise_on_failure=False)
    for thr in (0.0, 1e-4, 1e-3, 5e-3):
        i, j = _brute_contacts(p, thr)
        expect = bool((~rattler_mask(i, j, p.n)).any())   # numpy sweeps, brute-force list
        assert Engine(p, sort=True).jammed(thr) is expect
        assert Engine(p, sort=False).jammed(thr) is expect


def test_compiled_backbone_small_graphs():
    scene = Scene.preset("BL", n=4)
    # a square of 4 touching disks: every disk has 2 contacts -> no 3-core
    r = np.full(4, 0.5)
    pos = np.array([[2.0, 2.0], [2.99, 2.0], [2.0, 2.99], [2.99, 2.99]])
    p = Packing(pos, r, 10.0, scene=scene)
    assert Engine(p).jammed(0.0) is False
    # a triangle lattice patch: the 7 disks of a hexagon with centre all overlap
    a = 0.99
    ang = np.arange(6) * np.pi / 3
    pos = np.vstack([[5.0, 5.0], np.c_[5 + a * np.cos(ang), 5 + a * np.sin(ang)]])
    p = Packing(pos, np.full(7, 0.5), 10.0, scene=Scene.preset("BL", n=7))
    i, j = _brute_contacts(p, 0.0)
    # centre 6 contacts, rim 3 each: the whole patch is the 3-core
    assert list(np.bincount(np.r_[i, j], minlength=7)) == [6, 3, 3, 3, 3, 3, 3]
    assert Engine(p).jammed(0.0) is True
    assert Engine(p).jammed(0.02) is False     # overlaps are 0.01


def test_max_norms_match_numpy():
    for name in ("BL", "BN"):
        scene = Scene.preset(name, n=200)
        p = random_packing(scene, 0.88, seed=5)
        rng = np.random.default_rng(0)
        kw = dict(omegas=rng.normal(size=p.n)) if scene.frictional else {}
        p = p.replace(velocities=rng.normal(size=(p.n, 2)), masses=rng.uniform(0.5, 2, p.n),
                      **kw)
        e = Engine(p)
        e.compute_forces(Mode.of(scene), scene.dt_eff)
        am, vm = e.max_norms()
        f, v = e.force, e.velocities
        a = np.hypot(f[:, 0], f[:, 1]) / p.masses
        v = np.hypot(v[:, 0], v[:, 1])
        if scene.frictional:
            inertia = 0.5 * p.masses * p.radii ** 2
            a = np.r_[a, p.radii * np.abs(e.torque) / inertia]
            v = np.r_[v, p.radii * np.abs(e.omegas)]
        assert am == pytest.approx(a.max(), rel=1e-14) and vm == pytest.approx(v.max(), rel=1e-15)
        vel = np.array(p.velocities)
        vel[3, 1] = np.nan
        e.set_state(velocities=vel)
        assert all(math.isnan(x) for x in e.max_norms())


def _frictional_state(p, seed=11):
    """The relaxed packing as a BN scene, compressed a little, with random v, omega."""
    scene = Scene.preset("BN", n=p.n)
    rng = np.random.default_rng(seed)
    q = p.replace(scene=scene, radii=p.radii * 1.002, omegas=rng.normal(0, 1e-2, p.n),
                  velocities=rng.normal(0, 1e-2, (p.n, 2)))
    r, _ = run_nve(q, 40)        # builds tangential springs, some of them sliding
    return r


def test_threads_give_same_frictional_forces_and_torques(relaxed):
    p, _ = relaxed
    r = _frictional_state(p)
    assert r.history is not None and len(r.history[0]) > 0
    f1, t1 = evaluate_forces(r, threads=1)
    for th in (2, 3):
        f, t = evaluate_forces(r, threads=th)
        assert np.allclose(f, f1, rtol=1e-12, atol=1e-15)
        assert np.allclose(t, t1, rtol=1e-12, atol=1e-15)
    # the forces still sum to zero (Newton's third law) and the torques are not trivial
    assert np.abs(f1.sum(axis=0)).max() < 1e-12
    assert np.abs(t1).max() > 1e-6


def test_frictionless_modes_on_frictional_engine_leave_no_torque(relaxed):
    p, _ = relaxed
    r = _frictional_state(p)
    ref = Engine(r.replace(scene=Scene.preset("BL", n=r.n), omegas=None, history=None))
    ref.compute_forces(Mode.DAMPED)
    for th in (1, 2):
        e = Engine(r, threads=th)
        e.compute_forces(Mode.FRICTIONAL, r.scene.dt_eff)
        assert np.abs(e.torque).max() > 0
        e.compute_forces(Mode.DAMPED)        # the damped frictionless law
        assert np.all(e.torque == 0)
        assert np.allclose(e.force, ref.force, rtol=1e-12, atol=1e-15)


def test_frictional_mode_refused_on_frictionless_engine(relaxed):
    p, _ = relaxed
    e = Engine(p)
    with pytest.raises(ValueError, match="frictional=True"):
        e.compute_forces(Mode.FRICTIONAL, 0.01)
    with pytest.raises(ValueError, match="frictional=True"):
        e.run_md(10, 0.01, Mode.FRICTIONAL)
    with pytest.raises(ValueError, match="mode must be"):
        e.compute_forces(5)


def test_engine_buffers_are_read_only_and_in_packing_order(relaxed):
    p, _ = relaxed
    q = p.replace(velocities=np.random.default_rng(4).normal(0, 1e-3, (p.n, 2)))
    for sort in (True, False):
        e = Engine(q, sort=sort)
        e.compute_forces(Mode.DAMPED)
        for a in (e.positions, e.velocities, e.radii, e.force):
            assert not a.flags.writeable
            with pytest.raises(ValueError):
                a[0] = 0.0
        # the spatial sort stays inside the engine: arrays come back in packing order
        assert np.array_equal(e.positions, q.positions)
        assert np.array_equal(e.velocities, q.velocities)
        assert np.array_equal(e.radii, q.radii)
    # set_state takes packing order too; a far move rebuilds the list
    e = Engine(q)
    builds = e.n_builds
    pos = np.array(q.positions)
    pos[0] += 3.0 * e.skin
    e.set_state(positions=pos)
    assert e.n_builds == builds + 1
    assert np.allclose(e.positions[0], np.mod(pos[0], q.box), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="velocities must have shape"):
        e.set_state(velocities=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="omegas"):
        e.set_state(omegas=np.zeros(q.n))


def test_modes_chosen_in_one_place():
    assert Mode.of(Scene.preset("BN", n=8)) is Mode.FRICTIONAL
    assert Mode.of(Scene.preset("BL", n=8)) is Mode.DAMPED
    assert Mode.of(Scene.preset("BL", n=8, restitution=1.0)) is Mode.CONSERVATIVE
    assert Mode.of(Scene.preset("BL", n=8), damped=False) is Mode.CONSERVATIVE


def test_results_are_frozen_and_unpack(relaxed):
    import dataclasses

    p, res = relaxed
    assert isinstance(res, RelaxResult) and res.packing is p
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.converged = False
    out = run_nve(p, 10)
    q, e = out
    assert q is out.packing and e is out.energies and e.shape[1] == 4
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.steps = 3


@pytest.mark.parametrize("change", [dict(mass=5.0), dict(k_n=1e3), dict(k_n=1e-2, mass=0.3)])
def test_tolerances_and_jamming_are_in_scene_units(relaxed, change):
    # the same packing in a scene with k_n and m rescaled: FIRE takes the same path (the
    # kernels integrate the reduced scene) and the rigidity test counts the same contacts
    # (overlap > tol sigma_bar, whatever k_n and m), for the relaxer and for is_jammed
    from granstoch.engine.forces import is_jammed

    p, _ = relaxed
    scene = p.scene.replace(**change)
    q0 = random_packing(p.scene, 0.87)
    q = q0.replace(scene=scene, masses=np.full(q0.n, scene.mass))
    a, ra = FIRE().relax(q0, tol=1e-10)
    b, rb = FIRE().relax(q, tol=1e-10)
    assert rb.steps == ra.steps and np.array_equal(a.positions, b.positions)
    assert rb.max_acceleration == pytest.approx(ra.max_acceleration, rel=1e-9)
    assert rb.jammed is ra.jammed is True
    assert rb.params["dt"] == pytest.approx(ra.params["dt"] * scene.time_scale, rel=1e-12)
    x = np.sort(a.overlaps)
    for tol in (1e-300, x[len(x) // 4], x[len(x) // 2], x[-5], 2 * x[-1]):
        i, j, _ = a.contacts()
        keep = a.overlaps > tol
        expect = bool((~rattler_mask(i[keep], j[keep], a.n)).any())
        for pk in (a, b):
            assert is_jammed(pk, tol) is expect
            assert Engine(pk).jammed(tol) is expect
    # energies and times of NVE scale with k_n and sqrt(m / k_n)
    v = np.random.default_rng(2).normal(0, 1e-3, (p.n, 2))
    ea = run_nve(a.replace(velocities=v), 50).energies
    eb = run_nve(b.replace(velocities=v * scene.rate_scale), 50).energies
    assert np.allclose(eb[:, 1], ea[:, 1] * scene.time_scale, rtol=1e-12)
    assert np.allclose(eb[:, 2:], ea[:, 2:] * scene.k_n, rtol=1e-9, atol=0)
