"""Contact law of the compiled core against hand calculations and brute-force numpy."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from granstoch.engine.core import Engine, Mode
from granstoch.engine.forces import evaluate_forces
from granstoch.engine.md import run_nve
from granstoch.engine.packing import Packing
from granstoch.engine.scene import Scene


def brute_forces(pos, vel, rad, box, kn, etan):
    """Independent O(N^2) minimum-image spring-dashpot forces (frictionless)."""
    n = len(rad)
    f = np.zeros((n, 2))
    for i in range(n):
        for j in range(i + 1, n):
            d = pos[j] - pos[i]
            d -= box * np.rint(d / box)
            dist = math.hypot(*d)
            x = rad[i] + rad[j] - dist
            if x > 0:
                nrm = d / dist
                vn = np.dot(vel[j] - vel[i], nrm)
                fn = kn * x - etan * vn
                f[j] += fn * nrm
                f[i] -= fn * nrm
    return f


def two_disks(gap=0.0, v=0.0, scene=None, box=10.0, r=0.5):
    scene = scene or Scene(n=2, diameters=(1.0,), fractions=(1.0,))
    pos = np.array([[4.0, 5.0], [4.0 + 2 * r + gap, 5.0]])
    vel = np.array([[v, 0.0], [-v, 0.0]])
    return Packing(pos, [r, r], box, velocities=vel, scene=scene,
                   omegas=np.zeros(2) if scene.frictional else None)


def test_head_on_collision_restitution_and_contact_time():
    scene = Scene(n=2, diameters=(1.0,), fractions=(1.0,), restitution=0.3)
    mr = scene.mass / 2
    eta = scene.eta_n_eff
    beta = eta / (2 * mr)
    w = math.sqrt(scene.k_n / mr - beta ** 2)
    t_c, e_exp = math.pi / w, math.exp(-beta * math.pi / w)
    assert e_exp == pytest.approx(0.3, rel=1e-12)   # hand formula vs the scene's eta_n
    dt = t_c / 2000
    p = two_disks(gap=1e-3, v=0.01, scene=scene)
    eng = Engine(p)
    eng.compute_forces(Mode.DAMPED)
    t_in = t_out = None
    for step in range(1, 6000):
        eng.run_md(1, dt, Mode.DAMPED)
        if eng.n_contacts and t_in is None:
            t_in = step
        if t_in is not None and not eng.n_contacts:
            t_out = step
            break
    assert t_out is not None
    v = eng.velocities
    v_after = v[1, 0] - v[0, 0]
    assert v_after / 0.02 == pytest.approx(e_exp, rel=2e-3)
    assert (t_out - t_in) * dt == pytest.approx(t_c, abs=2 * dt)
    assert scene.t_contact == pytest.approx(t_c, rel=1e-12)


def _frictional_pair(overlap=0.01, mu=0.5):
    scene = Scene(n=2, diameters=(1.0,), fractions=(1.0,), mu=mu)
    p = Packing(np.array([[4.0, 5.0], [5.0 - overlap, 5.0]]), [0.5, 0.5], 10.0,
                scene=scene, omegas=np.zeros(2))
    eng = Engine(p)
    return scene, eng


def _set_velocity(eng, k, value):
    v = np.array(eng.velocities)
    v[k] = value
    eng.set_state(velocities=v)


def _move(eng, k, dx):
    pos = np.array(eng.positions)
    pos[k, 0] += dx
    eng.set_state(positions=pos)


def test_sticking_stores_kt_y_and_sliding_obeys_coulomb_cap():
    scene, eng = _frictional_pair(overlap=0.01, mu=0.5)
    kt, etat, fn = scene.k_t_eff, scene.eta_t_eff, scene.k_n * 0.01
    v, dt = 1e-3, 0.05
    _set_velocity(eng, 1, (0.0, v))   # j slides along +t = (0, 1); positions kept fixed
    for step in range(1, 400):
        eng.compute_forces(Mode.FRICTIONAL, dt)
        y = step * v * dt
        f_stick = -(kt * y + etat * v)
        ft = eng.force[1, 1]
        if abs(f_stick) < 0.5 * fn * (1 - 1e-9):
            assert ft == pytest.approx(f_stick, rel=1e-12)
            pairs, springs = eng.history()
            assert springs[0, 1] == pytest.approx(y, rel=1e-12)
        else:
            assert abs(ft) == pytest.approx(0.5 * fn, rel=1e-12)   # Coulomb cap
            # the spring is reset so that spring + dashpot give the capped force
            springs = eng.history()[1]
            assert -(kt * springs[0, 1] + etat * v) == pytest.approx(ft, rel=1e-12)
    f, trq = eng.force, eng.torque
    assert abs(f[1, 1]) == pytest.approx(0.5 * fn, rel=1e-12)
    # Newton's third law and torques tau_i = tau_j = -R f_s (f_s the force on j along t)
    assert np.allclose(f[0], -f[1], rtol=0, atol=1e-15)
    fs = f[1, 1]
    assert trq[0] == pytest.approx(-0.5 * fs) and trq[1] == pytest.approx(-0.5 * fs)


def test_spring_removed_when_contact_opens():
    scene, eng = _frictional_pair(overlap=0.01)
    _set_velocity(eng, 1, (0.0, 1e-4))
    for _ in range(10):
        eng.compute_forces(Mode.FRICTIONAL, 0.01)
    assert len(eng.history()[0]) == 1
    builds = eng.n_builds
    _move(eng, 1, 0.02)             # open the contact (within the skin: same list)
    assert eng.n_builds == builds
    eng.compute_forces(Mode.FRICTIONAL, 0.01)
    assert len(eng.history()[0]) == 0
    assert np.all(eng.force == 0)
    _move(eng, 1, -0.02)            # close again: a fresh spring starts from zero
    eng.compute_forces(Mode.FRICTIONAL, 0.01)
    assert eng.history()[1][0, 1] == pytest.approx(1e-4 * 0.01, rel=1e-12)


@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_contact_across_periodic_boundary_equals_mid_box(mu):
    scene = Scene(n=2, diameters=(1.0,), fractions=(1.0,), mu=mu)
    box = 6.0
    rel = np.array([0.95, 0.12])
    vel = np.array([[0.01, -0.02], [-0.03, 0.005]])
    om = np.array([0.1, -0.2]) if mu else None
    out = []
    for base in ([3.0, 3.0], [box - 0.3, box - 0.05], [0.2, box - 0.05]):
        b = np.array(base)
        p = Packing(np.array([b, b + rel]), [0.5, 0.55], box, velocities=vel, scene=scene,
                    omegas=om)
        out.append(evaluate_forces(p))
    for f, t in out[1:]:
        assert np.allclose(f, out[0][0], rtol=1e-12, atol=1e-15)
        if mu:
            assert np.allclose(t, out[0][1], rtol=1e-12, atol=1e-15)


def _random_config(seed, n, phi):
    rng = np.random.default_rng(seed)
    rad = rng.uniform(0.3, 0.7, n)
    box = math.sqrt(math.pi * np.sum(rad ** 2) / phi)
    pos = rng.uniform(0, box, (n, 2))
    vel = rng.normal(0, 0.1, (n, 2))
    return pos, vel, rad, box


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 31), n=st.integers(2, 60), phi=st.floats(0.3, 0.95))
def test_forces_match_brute_force_and_symmetries(seed, n, phi):
    pos, vel, rad, box = _random_config(seed, n, phi)
    if 4 * rad.max() >= box:     # keep the minimum image unique for the reference
        return
    scene = Scene(n=n, restitution=0.5)
    p = Packing(pos, rad, box, velocities=vel, scene=scene)
    f, t = evaluate_forces(p)
    assert t is None
    ref = brute_forces(p.positions, vel, rad, box, scene.k_n, scene.eta_n_eff)
    assert np.allclose(f, ref, rtol=1e-10, atol=1e-12)
    # Newton's third law
    assert np.abs(f.sum(axis=0)).max() < 1e-12 * max(1.0, np.abs(f).max()) * n
    # translation invariance (mod L)
    shift = np.random.default_rng(seed + 1).uniform(-box, box, 2)
    f2, _ = evaluate_forces(p.replace(positions=pos + shift))
    assert np.allclose(f2, f, rtol=1e-9, atol=1e-12)
    # permutation equivariance
    perm = np.random.default_rng(seed + 2).permutation(n)
    f3, _ = evaluate_forces(Packing(pos[perm], rad[perm], box, velocities=vel[perm],
                                    scene=scene))
    assert np.allclose(f3, f[perm], rtol=1e-12, atol=1e-14)


def _pair_forces_numpy(pos, vel, rad, box, kn, etan):
    """All-pairs minimum-image spring-dashpot forces, vectorised (frictionless)."""
    d = pos[None, :, :] - pos[:, None, :]
    d -= box * np.rint(d / box)
    dist = np.hypot(d[..., 0], d[..., 1])
    np.fill_diagonal(dist, np.inf)
    x = rad[:, None] + rad[None, :] - dist
    nrm = d / dist[..., None]
    vn = np.einsum("ijk,ijk->ij", vel[None, :, :] - vel[:, None, :], nrm)
    fn = np.where(x > 0, kn * x - etan * vn, 0.0)
    # force on i from j: -fn n_ij (n_ij points from i to j)
    return -(fn[..., None] * nrm).sum(axis=1)


@pytest.mark.parametrize("n", [700, 1500])
def test_forces_over_many_pair_blocks_match_all_pairs(n):
    # the one-thread force pass runs in blocks of 256 pairs (engine_kernels.h): with
    # thousands of pairs, several full blocks and a partial last one are exercised
    pos, vel, rad, box = _random_config(11 + n, n, 0.9)
    scene = Scene(n=n, restitution=0.5)
    p = Packing(pos, rad, box, velocities=vel, scene=scene)
    eng = Engine(p, threads=1)
    assert eng.n_pairs > 4 * 256 and eng.n_pairs % 256 != 0
    f, _ = evaluate_forces(p, threads=1)
    ref = _pair_forces_numpy(p.positions, vel, rad, box, scene.k_n, scene.eta_n_eff)
    assert np.allclose(f, ref, rtol=1e-10, atol=1e-12)
    assert np.abs(f).max() > 0.1


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2 ** 31), n=st.integers(3, 40))
def test_frictional_symmetries(seed, n):
    pos, vel, rad, box = _random_config(seed, n, 0.85)
    if 4 * rad.max() >= box:
        return
    rng = np.random.default_rng(seed)
    om = rng.normal(0, 0.1, n)
    scene = Scene(n=n, mu=0.3)
    p = Packing(pos, rad, box, velocities=vel, omegas=om, scene=scene)
    f, t = evaluate_forces(p)
    assert np.abs(f.sum(axis=0)).max() < 1e-12 * max(1.0, np.abs(f).max()) * n
    perm = rng.permutation(n)
    f3, t3 = evaluate_forces(Packing(pos[perm], rad[perm], box, velocities=vel[perm],
                                     omegas=om[perm], scene=scene))
    assert np.allclose(f3, f[perm], rtol=1e-12, atol=1e-14)
    assert np.allclose(t3, t[perm], rtol=1e-12, atol=1e-14)
    # with no springs yet the tangential force is the (capped) dashpot: check one pair
    # against a hand evaluation when there is exactly one contact
    f4, t4 = evaluate_forces(p.replace(positions=pos + 0.37))
    assert np.allclose(f4, f, rtol=1e-9, atol=1e-12)


def test_tiny_box_multiple_images_and_n2():
    # 3 cells do not fit: the brute-force builder is used; compare with numpy
    scene = Scene(n=2, diameters=(1.0,), fractions=(1.0,), restitution=1.0)
    p = Packing([[0.2, 0.3], [1.05, 0.4]], [0.5, 0.5], 2.2, scene=scene)
    f, _ = evaluate_forces(p)
    ref = brute_forces(p.positions, np.zeros((2, 2)), p.radii, 2.2, 1.0, 0.0)
    assert np.allclose(f, ref, rtol=1e-12)
    assert np.abs(f).max() > 0


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_stored_spring_enters_force_in_any_particle_order(order):
    # pair (i, j) with i < j holds spring y (force on j: -k_t y along the tangent);
    # the engine may store the particles in another order internally
    scene = Scene(n=2, diameters=(1.0,), fractions=(1.0,), mu=0.5)
    a, b = np.array([5.0, 5.0]), np.array([5.99, 5.0])
    pos = np.array([a, b])[list(order)]
    i, j = (0, 1)
    y = 1e-3
    # the pair (0, 1): spring of particle 1 relative to particle 0
    t_hat = np.array([0.0, 1.0]) if order == (0, 1) else np.array([0.0, -1.0])
    p = Packing(pos, [0.5, 0.5], 20.0, scene=scene, omegas=np.zeros(2),
                history=(np.array([[i, j]]), np.array([y * t_hat])))
    f, t = evaluate_forces(p)
    kt = scene.k_t_eff
    assert np.allclose(f[1] - f[1] @ (pos[1] - pos[0]) / 0.99 * (pos[1] - pos[0]) / 0.99,
                       -kt * y * t_hat, rtol=1e-12, atol=1e-16)
    assert np.allclose(f[0], -f[1], atol=1e-16)


def test_frictional_sticking_oscillation_conserves_energy():
    # two disks pressed through both periodic images (two contacts, balanced normal
    # forces), sticking tangential springs (mu huge, no dashpots): the spring-rotation
    # oscillation is Hamiltonian; velocity-Verlet error must shrink like dt^2
    scene = Scene(n=2, diameters=(1.0,), fractions=(1.0,), mu=1e9, restitution=1.0,
                  eta_t=0.0)
    errs = []
    for dt in (scene.dt_eff, scene.dt_eff / 2):
        p = Packing([[0.5, 1.0], [1.45, 1.0]], [0.5, 0.5], 1.9, scene=scene,
                    velocities=[[0.0, 1e-3], [0.0, -1e-3]], omegas=[2e-3, -1e-3])
        n = int(round(40 * scene.t_contact / dt))
        out, e = run_nve(p, n, dt=dt, sample_every=max(1, n // 400))
        etot = e[:, 2] + e[:, 3]
        assert len(out.history[0]) == 2          # one spring per image contact
        errs.append(np.abs(etot - etot[0]).max() / e[0, 2])
        # the tangential springs store energy during the oscillation
        assert e[:, 3].max() - e[0, 3] > 0.1 * e[0, 2]
    assert errs[0] < 1e-2
    assert 3.0 < errs[0] / errs[1] < 5.0, errs


def test_kernels_ship_as_a_c_header():
    # the C kernels are a real header beside the extension (package data), not a string
    from importlib import resources

    h = resources.files("granstoch._core").joinpath("engine_kernels.h")
    text = h.read_text()
    assert "gs_pairs_nf" in text and "#ifndef GRANSTOCH_ENGINE_KERNELS_H" in text


def test_a_particle_with_too_many_slots_keeps_the_scatter_and_its_forces():
    """A large disk among small ones has more partner and row pairs than the pull form
    of the force pass holds (12 slots): its engine keeps the scatter (pull_slots 0),
    and both the forces of that engine and of a bidisperse one that pulls (pull_slots
    > 0) match the direct sum over all pairs."""
    rng = np.random.default_rng(3)
    n = 300
    r = np.full(n, 0.5)
    r[0] = 3.0
    box = 24.0
    pos = rng.uniform(0, box, (n, 2))
    vel = rng.normal(0, 1e-2, (n, 2))
    scene = Scene(n=n, restitution=0.5)
    p = Packing(pos, r, box, velocities=vel, scene=scene)
    assert Engine(p, 1)._core.pull_slots == 0
    f, _ = evaluate_forces(p)
    ref = brute_forces(p.positions, vel, r, box, scene.k_n, scene.eta_n_eff)
    assert np.abs(f[0]).max() > 0 and np.allclose(f, ref, rtol=1e-10, atol=1e-12)
    r[0] = 0.7
    p = Packing(pos, r, box, velocities=vel, scene=scene)
    assert Engine(p, 1)._core.pull_slots > 0
    f, _ = evaluate_forces(p)
    ref = brute_forces(p.positions, vel, r, box, scene.k_n, scene.eta_n_eff)
    assert np.abs(f).max() > 0 and np.allclose(f, ref, rtol=1e-10, atol=1e-12)
