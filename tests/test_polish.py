"""Polished: one dynamics to a hand-over tolerance, a fast relaxer on to the criterion."""

import math

import numpy as np
import pytest

from granstoch.errors import ConvergenceError
from granstoch.engine.compress import Compressor
from granstoch.engine.minimize import FIRE, DampedMD
from granstoch.engine.packing import Packing
from granstoch.engine.polish import Polished
from granstoch.engine.prepare import prepare
from granstoch.engine.scene import Scene
from granstoch.study.pipeline import make_compressor

#: the paper's relaxation dynamics: contact-law MD without background damping, its
#: velocity test loosened so the acceleration test decides
PAPER_MD = dict(background_damping=0.0, velocity_tol_factor=1e3)


def brute_max_acceleration(p):
    """max |F/m| from an all-pairs numpy sum of the harmonic normal law (frictionless)."""
    d = p.positions[None, :, :] - p.positions[:, None, :]
    d -= p.box * np.rint(d / p.box)
    dist = np.sqrt((d ** 2).sum(-1))
    np.fill_diagonal(dist, np.inf)
    x = np.clip(p.radii[:, None] + p.radii[None, :] - dist, 0, None)
    f = -(p.scene.k_n * x / dist)[:, :, None] * d
    return float(np.max(np.linalg.norm(f.sum(axis=1), axis=1) / p.masses))


@pytest.fixture(scope="module")
def static_pl():
    """A frictionless poly-dispersed packing at rest, every |a| < 1e-10."""
    return prepare(Scene.preset("PL", n=160, seed=4), x_target=5e-3, tol=1e-10)


def test_stages_reach_the_criterion_and_add_their_steps(static_pl):
    squeezed = static_pl.replace(positions=static_pl.positions * (1 - 2e-4),
                                 box=static_pl.box * (1 - 2e-4))
    a0 = squeezed.max_acceleration
    assert a0 > 1e-5                       # the affine step created an imbalance
    pol = Polished(DampedMD(**PAPER_MD), handover_tol=1e-6)
    res = pol.relax(squeezed, tol=1e-11)
    assert res.converged and res.tol == 1e-11
    # the final state checked by an independent force sum, not the relaxer's report
    assert brute_max_acceleration(res.packing) < 1e-11
    p = res.params
    assert p["first"] == "damped" and p["then"] == "fire"
    assert p["first_steps"] > 0 and p["then_steps"] > 0
    assert res.steps == p["first_steps"] + p["then_steps"]
    assert res.initial_acceleration == pytest.approx(a0, rel=1e-12)
    # the hand-over state is the first stage run alone to handover_tol
    alone = DampedMD(**PAPER_MD).relax(squeezed, tol=1e-6, require_jammed=False)
    assert alone.steps == p["first_steps"]
    md = res.packing.metadata
    assert md["relaxer"] == "damped+polish" and md["steps"] == res.steps


def test_loose_criterion_is_the_first_stage_alone(static_pl):
    squeezed = static_pl.replace(positions=static_pl.positions * (1 - 2e-4),
                                 box=static_pl.box * (1 - 2e-4))
    pol = Polished(DampedMD(**PAPER_MD), handover_tol=1e-6).relax(squeezed, tol=1e-5)
    alone = DampedMD(**PAPER_MD).relax(squeezed, tol=1e-5)
    assert pol.relaxer == "damped" and pol.steps == alone.steps
    np.testing.assert_array_equal(pol.packing.positions, alone.packing.positions)


def _squeezed(p, f=2e-4):
    return p.replace(positions=p.positions * (1 - f), box=p.box * (1 - f))


def test_relative_criterion_as_for_the_first_relaxer_alone(static_pl):
    squeezed = _squeezed(static_pl)
    res = Polished(DampedMD(**PAPER_MD), handover_tol=1e-6).relax(
        squeezed, tol=1e-3, rel_tol=1e-5)
    alone = DampedMD(**PAPER_MD).relax(squeezed, tol=1e-3, rel_tol=1e-5)
    assert res.params["then_steps"] > 0          # the second stage ran
    assert res.tol == alone.tol < 1e-6            # the same a_0, the same criterion
    assert brute_max_acceleration(res.packing) < alone.tol
    assert res.packing.metadata["rel_tol"] == 1e-5


def test_relative_criterion_in_the_one_stage_route(static_pl):
    squeezed = _squeezed(static_pl)
    res = Polished(DampedMD(**PAPER_MD), handover_tol=1e-9).relax(
        squeezed, tol=1e-3, rel_tol=1e-2)           # 1e-2 a_0 is above the hand-over
    alone = DampedMD(**PAPER_MD).relax(squeezed, tol=1e-3, rel_tol=1e-2)
    assert res.relaxer == "damped" and res.tol == alone.tol and res.steps == alone.steps


def test_failures_report_both_stages(static_pl):
    squeezed = _squeezed(static_pl)
    pol = Polished(DampedMD(**PAPER_MD), handover_tol=1e-6)
    full = pol.relax(squeezed, tol=1e-11)
    n1, n2 = full.params["first_steps"], full.params["then_steps"]
    # first stage cut short
    short = pol.relax(squeezed, tol=1e-11, max_steps=n1 // 2, raise_on_failure=False)
    assert not short.converged and short.relaxer == "damped+polish"
    assert short.tol == 1e-11 and short.steps == n1 // 2
    with pytest.raises(ConvergenceError, match=r"damped\+polish did not reach tol = 1e-11"):
        pol.relax(squeezed, tol=1e-11, max_steps=n1 // 2)
    # the budget covers both stages
    cut = pol.relax(squeezed, tol=1e-11, max_steps=n1 + n2 // 2, raise_on_failure=False)
    assert not cut.converged and cut.steps <= n1 + n2 // 2
    assert cut.params["first_steps"] == n1 and cut.params["then"] == "fire"


def test_then_fire_refused_for_a_frictional_packing():
    pk = prepare(Scene.preset("PN", n=60, seed=3), x_target=5e-3)
    with pytest.raises(ValueError, match="cannot relax the frictional packing"):
        Polished(DampedMD(**PAPER_MD), 1e-6, then=FIRE()).relax(_squeezed(pk), tol=1e-10)


def test_frictional_second_stage_is_damped_md_with_background_damping():
    sc = Scene.preset("PN", n=120, seed=2)
    pk = prepare(sc, x_target=5e-3, tol=1e-10)
    res = Compressor(4e-5, relaxer=Polished(DampedMD(**PAPER_MD), 1e-6),
                     tol=1e-10).compress(pk)
    p = res.relax.params
    assert p["then"] == "damped" and p["then_params"]["background_damping"] == 0.1
    assert p["first_params"]["background_damping"] == 0.0
    assert res.relax.max_acceleration < 1e-10


def test_make_compressor_names_the_stages():
    c = make_compressor(4e-5, {"relaxer": "damped", "relaxer_kw": PAPER_MD,
                               "tol": 1e-10, "handover_tol": 1e-6})
    assert isinstance(c.relaxer, Polished) and c.relaxer.handover_tol == 1e-6
    with pytest.raises(ValueError, match="handover_tol = 1e-06"):
        make_compressor(4e-5, {"tol": 1e-10, "handover_tol": 1e-6})


@pytest.mark.parametrize("bad, match", [
    (dict(first=None, handover_tol=1e-6), "first must be a relaxer"),
    (dict(first="fire", handover_tol=1e-6), "first must be a relaxer"),
    (dict(first=FIRE(), handover_tol=0.0), "handover_tol"),
    (dict(first=FIRE(), handover_tol=-1.0), "handover_tol"),
    (dict(first=FIRE(), handover_tol=1e-6, then=3), "then must be a relaxer"),
])
def test_bad_arguments_name_the_value(bad, match):
    with pytest.raises((TypeError, ValueError), match=match):
        Polished(**bad)


def test_rescale_tol_polishes_the_paper_run_to_tol():
    sc = Scene.preset("PL", n=120, seed=7)
    tight = prepare(sc, x_target=5e-3, method="rescale", tol=1e-10, rescale_tol=1e-6)
    md = tight.metadata
    assert md["rescale_tol"] == 1e-6 and md["tol"] == 1e-10
    assert md["polish_steps"] > 0
    assert brute_max_acceleration(tight) < 1e-10
    # the rescaling run is the paper's 1e-6 run: the same number of MD steps
    loose = prepare(sc, x_target=5e-3, method="rescale", tol=1e-6)
    assert loose.metadata["steps"] == md["steps"]
    assert abs(tight.mean_overlap / 5e-3 - 1) < 1e-2


def test_rescale_tol_belongs_to_the_rescale_method():
    sc = Scene.preset("PL", n=60, seed=1)
    with pytest.raises(ValueError, match="rescale_tol = 1e-12 must not be below tol"):
        prepare(sc, x_target=5e-3, method="rescale", tol=1e-10, rescale_tol=1e-12)
    with pytest.raises(ValueError, match="rescale_tol = 1e-06 is an argument of "
                                         "method='rescale'"):
        prepare(sc, x_target=5e-3, rescale_tol=1e-6)
    with pytest.raises(ValueError, match="rescale_tol"):
        prepare(sc, x_target=5e-3, method="rescale", rescale_tol=-1.0)


def test_brute_force_reference_by_hand():
    # the brute-force reference itself: two overlapping disks, hand calculation
    sc = Scene(n=2, diameters=(1.0,), fractions=(1.0,))
    p = Packing(np.array([[1.0, 1.0], [1.9, 1.0]]), np.array([0.5, 0.5]), 10.0, scene=sc)
    assert brute_max_acceleration(p) == pytest.approx(0.1 * sc.k_n / p.masses[0])
    assert math.isclose(brute_max_acceleration(p), p.max_acceleration, rel_tol=1e-12)
