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
        random_placement([0.5, 0.5], 10.0, 0)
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
