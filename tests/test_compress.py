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


# ------------------------------------------- no silent under-relaxation (issue 10)
@pytest.fixture(scope="module")
def tight():
    """A relaxed N = 600 packing (residual forces 1e-13) and its dphi = 4e-6 step relaxed
    to 1e-13: the reference response."""
    p = prepare(Scene.preset("BL", n=600, seed=4), x_target=1e-3)
    p = FIRE().relax(p, tol=1e-13).packing
    ref = Compressor(4e-6, tol=1e-13).compress(p)
    return p, ref


def _nonaffine(before, after):
    d = after.positions - before.positions
    return d - before.box * np.rint(d / before.box)


def test_default_tolerance_relaxes_small_steps(tight, recwarn):
    p, ref = tight
    after, res = Compressor(4e-6).compress(p)          # the scene's tol is 1e-6
    # the affine step created an imbalance of about 4e-6 (of the order of dphi)
    assert 1e-6 < res.imbalance < 1e-5
    assert res.imbalance == pytest.approx(ref.imbalance, rel=1e-9)
    # relative criterion: relaxed 1e4 below that imbalance, recorded
    assert res.rel_tol == 1e-4 and res.tol == pytest.approx(1e-4 * res.imbalance)
    assert res.converged and res.max_acceleration < 1e-4 * res.imbalance
    assert after.metadata["tol"] == res.tol and after.metadata["rel_tol"] == 1e-4
    # independent check: the displacement field is that of the tight reference
    u, u_ref = _nonaffine(p, after), _nonaffine(p, ref.packing)
    assert np.linalg.norm(u - u_ref) < 1e-2 * np.linalg.norm(u_ref)
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)]


def test_absolute_tolerance_near_the_imbalance_warns(tight):
    p, ref = tight
    with pytest.warns(UserWarning, match=r"tolerance 1e-06 .* imbalance 3\.\d+e-06"):
        after, res = Compressor(4e-6, tol=1e-6).compress(p)
    assert res.rel_tol is None and res.tol == 1e-6
    # and it is indeed barely relaxed: the response is far from the reference
    u, u_ref = _nonaffine(p, after), _nonaffine(p, ref.packing)
    assert np.linalg.norm(u - u_ref) > 0.3 * np.linalg.norm(u_ref)
    # rel_tol=None: the scene's absolute tolerance alone warns as well
    with pytest.warns(UserWarning, match="imbalance"):
        Compressor(4e-6, rel_tol=None).compress(p)


def test_explicit_tolerance_far_below_the_imbalance_is_silent(tight, recwarn):
    p, _ = tight
    after, res = Compressor(4e-5, relaxer=FIRE(threads=1), tol=1e-6).compress(p)
    assert res.converged and res.tol == 1e-6 and res.imbalance > 1e-5
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)]


def test_results_are_frozen_and_unpack(packing):
    import dataclasses

    out = Compressor(4e-4).compress(packing)
    after, info = out
    assert after is out.packing and info is out and out.relax.packing is after
    assert out[0] is after and out[1] is out and len(out) == 2      # the former tuple
    assert out.relax_result is out.relax
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.dphi = 1.0
    with pytest.raises(ValueError, match="rel_tol"):
        Compressor(1e-4, rel_tol=2.0)


def test_any_relaxer_through_the_protocol(packing):
    # Compressor knows relaxers only through the Relaxer protocol (no type switch)
    from granstoch.engine.minimize import Relaxer

    class Counting:
        name = "counting-fire"

        def __init__(self):
            self.calls = []

        def relax(self, packing, tol=None, max_steps=None, raise_on_failure=True,
                  require_jammed=True, metadata=None, rel_tol=None):
            self.calls.append((packing.phi, tol, rel_tol, dict(metadata)))
            return FIRE().relax(packing, tol=tol, max_steps=max_steps,
                                raise_on_failure=raise_on_failure,
                                require_jammed=require_jammed, metadata=metadata,
                                rel_tol=rel_tol)

    r = Counting()
    assert isinstance(r, Relaxer)
    after, res = Compressor(4e-4, relaxer=r).compress(packing)
    ref, _ = Compressor(4e-4, relaxer=FIRE()).compress(packing)
    assert np.array_equal(after.positions, ref.positions)
    (phi, tol, rel_tol, md), = r.calls
    assert phi == pytest.approx(packing.phi + 4e-4, rel=1e-12)   # the scaled packing
    assert tol is None and rel_tol == 1e-4 and md["compression_dphi"] == 4e-4
    with pytest.raises(TypeError, match="Relaxer"):
        Compressor(1e-4, relaxer=object())
