"""Preparation at a target mean overlap."""

import numpy as np
import pytest

from granstoch.engine.prepare import prepare, random_placement
from granstoch.engine.scene import Scene


@pytest.mark.parametrize("x_target", [5e-2, 1e-3, 3e-6])
def test_fire_route_hits_target(x_target):
    scene = Scene.preset("PL", n=200, seed=3)
    p = prepare(scene, x_target=x_target)
    assert abs(p.mean_overlap - x_target) < 1e-2 * x_target
    assert p.max_acceleration < min(scene.tol, 1e-2 * x_target)
    assert 2 * np.mean(p.radii) == pytest.approx(1.0, rel=1e-12)   # units: sigma_bar
    md = p.metadata
    assert md["method"] == "fire" and md["prepared_frictionless"] and md["x_target"] == x_target
    assert p.coordination > 3.5


def test_same_seed_bit_identical_and_seed_matters():
    scene = Scene.preset("BL", n=128, seed=11)
    a = prepare(scene, x_target=1e-3)
    b = prepare(scene, x_target=1e-3)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.radii, b.radii)
    assert a.box == b.box
    c = prepare(scene.replace(seed=12), x_target=1e-3)
    assert not np.array_equal(a.positions, c.positions)


def test_frictional_scene_prepared_frictionless():
    scene = Scene.preset("BN", n=128)
    p = prepare(scene, x_target=1e-2)
    assert p.scene.mu == 0.5
    assert p.metadata["prepared_frictionless"]
    assert np.all(p.omegas == 0) and len(p.history[0]) == 0
    assert p.max_acceleration < scene.tol


def test_rescale_route_paper_protocol():
    scene = Scene.preset("BL", n=100, seed=1)
    p = prepare(scene, x_target=5e-2, method="rescale")
    assert abs(p.mean_overlap - 5e-2) < 1e-2 * 5e-2
    assert p.max_acceleration < scene.tol
    assert p.metadata["method"] == "rescale"


def test_random_placement_has_no_overlaps():
    rng = np.random.default_rng(0)
    r = Scene.preset("PL", n=300).sample_radii(rng)
    box = np.sqrt(np.pi * np.sum(r ** 2) / 0.4)
    pos = random_placement(r, box, rng)
    d = pos[:, None] - pos[None]
    d -= box * np.rint(d / box)
    dist = np.sqrt((d ** 2).sum(-1)) + np.eye(len(r)) * 1e9
    assert np.all(dist >= r[:, None] + r[None])


def test_unreachable_target_reported():
    # x_m = 0.1 needs sum(pi R^2) / L^2 > 1, which Packing rejects
    with pytest.raises(ValueError, match="area fraction"):
        prepare(Scene.preset("BL", n=64), x_target=0.1)


def test_bad_arguments():
    scene = Scene.preset("BL", n=64)
    with pytest.raises(ValueError, match="x_target"):
        prepare(scene, x_target=-1e-3)
    with pytest.raises(ValueError, match="x_target"):
        prepare(scene, x_target=0.5)
    with pytest.raises(ValueError, match="method"):
        prepare(scene, x_target=1e-3, method="magic")
    with pytest.raises(TypeError, match="scene"):
        prepare("BL", x_target=1e-3)
    with pytest.raises(ValueError, match="unknown preset"):
        Scene.preset("XX")


def test_fire_search_does_not_stall_at_small_targets():
    # regression: at N = 400, x_target = 2e-4 the secant step vanished at a jump of
    # x_m(phi) and the search repeated one phi 60 times; the bracket makes it bisect
    from granstoch import Scene, prepare

    p = prepare(Scene.preset("PL", n=400, seed=3), x_target=2e-4)
    assert abs(p.mean_overlap - 2e-4) < 1e-2 * 2e-4
    assert p.max_acceleration < p.scene.tol


def test_random_placement_validates():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="radii"):
        random_placement(np.array([0.5, -0.5]), 10.0, rng)
    with pytest.raises(ValueError, match="radii"):
        random_placement(-0.5, 10.0, rng)
    with pytest.raises(ValueError, match="radii.*nan.*index 1"):
        random_placement([0.5, np.nan], 10.0, rng)
    for box in (np.nan, -1.0, 0.9):
        with pytest.raises(ValueError, match="box"):
            random_placement([0.5, 0.5], box, rng)
    with pytest.raises(TypeError, match="rng"):
        random_placement([0.5, 0.5], 10.0, "seed")
    # an int seed is a random source too (numpy's default_rng convention)
    assert np.array_equal(random_placement([0.5, 0.5], 10.0, 4),
                          random_placement([0.5, 0.5], 10.0, np.random.default_rng(4)))
    pos = random_placement([0.5, 0.5, 0.3], 10.0, rng)
    assert pos.shape == (3, 2)


def test_prepare_argument_messages():
    scene = Scene(n=16, seed=1)
    with pytest.raises(TypeError, match="relaxer"):
        prepare(scene, 1e-3, relaxer=3)
    with pytest.raises(ValueError, match="phi_start"):
        prepare(scene, 1e-3, phi_start=1.5)
    with pytest.raises(ValueError, match="phi_start"):
        prepare(scene, 1e-3, method="rescale", phi_start=0.7)


def test_estimate_phi_j_rejects_non_packings():
    from granstoch.engine.jamming import estimate_phi_j

    with pytest.raises(TypeError, match="packings.*index 0"):
        estimate_phi_j([1, 2])
    with pytest.raises(TypeError, match="packings"):
        estimate_phi_j(3)


@pytest.mark.parametrize("change", [dict(k_n=1e-3), dict(k_n=1e3), dict(mass=7.0),
                                    dict(k_n=1e3, mass=1e-2)])
def test_rescaling_kn_and_mass_rescales_time_and_forces_only(change):
    # the model is scale-free in k_n and m: every threshold is in the scene's units, so
    # the same seed gives the same packing; forces scale with k_n, times with sqrt(m/k_n)
    ref_scene = Scene(n=400, seed=3)
    ref = prepare(ref_scene, x_target=1e-3)
    scene = Scene(n=400, seed=3, **change)
    p = prepare(scene, x_target=1e-3)
    assert p.box == pytest.approx(ref.box, rel=1e-12)
    d = np.abs(p.positions - ref.positions)
    assert np.minimum(d, p.box - d).max() <= 1e-12 * p.box
    assert np.allclose(p.radii, ref.radii, rtol=1e-12, atol=0)
    assert p.metadata["steps"] == ref.metadata["steps"]
    assert p.max_acceleration == pytest.approx(ref.max_acceleration, rel=1e-6, abs=1e-15)
    kn = change.get("k_n", 1.0)
    # a perturbed state: forces scale with k_n (an independent evaluation)
    q, qr = (x.replace(radii=x.radii * 1.01) for x in (p, ref))
    assert np.allclose(q.forces()[0], kn * qr.forces()[0], rtol=1e-9, atol=1e-15 * kn)
    # the scene's time unit: the default time step is dt_eff(k=m=1) sqrt(m / k_n)
    assert scene.dt_eff == pytest.approx(ref_scene.dt_eff * scene.time_scale, rel=1e-12)


def test_rescale_route_is_scale_free():
    a = prepare(Scene.preset("BL", n=60, seed=2), x_target=5e-2, method="rescale")
    b = prepare(Scene.preset("BL", n=60, seed=2, k_n=1e3, mass=3.0), x_target=5e-2,
                method="rescale")
    assert np.allclose(a.positions, b.positions, rtol=0, atol=1e-12 * a.box)
    assert a.metadata["steps"] == b.metadata["steps"]
