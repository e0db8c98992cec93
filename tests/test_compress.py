"""Compressor: affine step then relaxation."""

import numpy as np
import pytest

from granstoch.engine.compress import Compressor
from granstoch.engine.prepare import prepare
from granstoch.engine.minimize import FIRE
from granstoch.engine.scene import Scene


@pytest.fixture(scope="module")
def packing():
    return prepare(Scene.preset("BL", n=256, seed=5), x_target=1e-3)


def test_compress_step(packing):
    before = packing.positions.copy()
    comp = Compressor(4e-4)
    new, res = comp.compress(packing)
    assert np.array_equal(packing.positions, before)          # input untouched
    assert new.phi == pytest.approx(packing.phi + 4e-4, rel=1e-12)
    assert res.converged and res.max_acceleration < packing.scene.tol
    assert new.max_acceleration < packing.scene.tol
    assert res.steps > 0 and res.wall_time > 0 and res.relaxer == "fire"
    assert new.mean_overlap > packing.mean_overlap
    assert new.metadata["compression_dphi"] == 4e-4
    # radii scaled by sqrt(1 + dphi/phi) exactly
    assert np.allclose(new.radii / packing.radii, np.sqrt(1 + 4e-4 / packing.phi),
                       rtol=1e-14)


def test_path_and_tight_tolerance(packing):
    comp = Compressor(4e-5, relaxer=FIRE(), tol=1e-10)
    steps = list(comp.path(packing, 3))
    assert len(steps) == 3
    phis = [p.phi for p, _ in steps]
    assert np.allclose(np.diff(phis), 4e-5, rtol=1e-9)
    assert all(r.converged and r.max_acceleration < 1e-10 for _, r in steps)


def test_frictional_compression_keeps_history(packing):
    scene = Scene.preset("BN", n=256)
    p = packing.replace(scene=scene, omegas=np.zeros(packing.n), history=None)
    new, res = Compressor(4e-4).compress(p)
    assert res.converged and res.relaxer == "damped"
    assert new.history is not None and len(new.history[0]) > 0
    new2, res2 = Compressor(4e-4).compress(new)
    assert res2.converged


def test_bad_arguments(packing):
    with pytest.raises(ValueError, match="dphi"):
        Compressor(0.0)
    with pytest.raises(TypeError, match="dphi"):
        Compressor("a")
    with pytest.raises(ValueError, match="dphi"):
        Compressor(0.5).compress(packing)


def test_argument_types():
    with pytest.raises(TypeError, match="max_steps"):
        Compressor(1e-3, max_steps=float("nan"))
    with pytest.raises(ValueError, match="max_steps"):
        Compressor(1e-3, max_steps=0)
    with pytest.raises(TypeError, match="packing"):
        Compressor(1e-3).compress(3)
