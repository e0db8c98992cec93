"""Study analysis: the configuration, step selection by linear response and the estimators.

Synthetic steps are built with ``Transitions.from_arrays`` from a known truth: mean lines
xi' = xi + gamma (A xi + B) plus a Student-t residual of scale ``V gamma`` (q-Gaussian of
index q), so every expected number is known without the code under test.
"""
import math

import numpy as np
import pytest

from granstoch.geometry.transitions import Transitions
from granstoch.study import (AnalysisConfig, StepRecord, estimate_branch, select_steps,
                             summarise_samples)

PHI = 0.90


def nu_of(q):
    return (3.0 - q) / (q - 1.0)


def synthetic_step(rng, *, q=1.3, V_c=0.3, V_v=3.0, delta=0.04, dphi=4e-5, sample=0,
                   n=6000, max_displacement=None, scene="SY", displacement_per_dphi=50.0):
    """One linear-response step: residuals Xi_s / gamma ~ V_s * t_nu (q-Gaussian q)."""
    phi_j = PHI - delta
    gamma = dphi / delta
    nu = nu_of(q)
    xi_c = rng.uniform(0.5, 3.0, n)
    xi_v = rng.uniform(-3.0, -0.5, n // 2)
    xa_c = xi_c + gamma * (0.8 * xi_c + 0.25) + gamma * V_c * rng.standard_t(nu, xi_c.size)
    xa_v = xi_v + gamma * 3.0 + gamma * V_v * rng.standard_t(nu, xi_v.size)
    xi, xa = np.concatenate([xi_c, xi_v]), np.concatenate([xa_c, xa_v])
    if max_displacement is None:
        max_displacement = displacement_per_dphi * dphi
    tr = Transitions.from_arrays(xi, xa, xi_affine=xi + 1.7 * gamma, x_bar=1.0, dphi=dphi,
                                 phi=PHI, phi_j=phi_j, max_displacement=max_displacement)
    return StepRecord.build(tr, scene=scene, sample=sample, delta=delta,
                            delta_measured=delta)


# ------------------------------------------------------------------ configuration
def test_config_round_trip_and_validation():
    c = AnalysisConfig(max_displacement_ratio=4.0, q_gamma_range=(1e-5, 1e-3))
    assert AnalysisConfig.from_dict(c.to_dict()) == c
    assert c.q_gamma_range == (1e-5, 1e-3)
    with pytest.raises(ValueError, match="max_width_ratio"):
        AnalysisConfig(max_width_ratio=0.5)
    with pytest.raises(ValueError, match="q_gamma_range"):
        AnalysisConfig(q_gamma_range=(1e-2, 1e-3))
    with pytest.raises(ValueError, match="unknown AnalysisConfig fields"):
        AnalysisConfig.from_dict({"seed": 1})
    with pytest.raises(TypeError, match="config"):
        select_steps([], config={"max_flip_fraction": 1})


# ------------------------------------------------------------------ step selection
def test_event_with_the_same_displacement_at_three_dphis_is_excluded():
    """An event: the largest displacement is 2.8e-3 whatever dphi (4e-4, 4e-5, 4e-6)."""
    rng = np.random.default_rng(1)
    event = [synthetic_step(rng, delta=1.2e-1, dphi=d, max_displacement=2.8e-3)
             for d in (4e-4, 4e-5, 4e-6)]
    linear = [synthetic_step(rng, delta=4e-2, dphi=d) for d in (4e-4, 4e-5, 4e-6)]
    sel = select_steps(event + linear)
    excluded = dict(sel.excluded)
    # at dphi = 4e-4 the displacement per dphi is the packing's smallest: kept; the two
    # smaller steps have 10x and 100x that ratio
    assert set(excluded) == {event[1].key, event[2].key}
    for k in excluded:
        assert "displacement" in excluded[k] and "event" in excluded[k]
    assert "10.0 x" in excluded[event[1].key] and "100.0 x" in excluded[event[2].key]
    assert [s.key for s in sel.kept] == [event[0].key] + [s.key for s in linear]
    # the same rule with a looser factor keeps the 10x step
    loose = select_steps(event + linear, AnalysisConfig(max_displacement_ratio=20.0))
    assert dict(loose.excluded).keys() == {event[2].key}
    # marked records: old dict access says "rearranging"
    assert sel.steps[2]["rearranging"] and not sel.steps[0]["rearranging"]


def test_event_seen_in_the_width_without_displacements():
    """Without displacements (NaN), an event shows as a width per gamma 4x the others."""
    rng = np.random.default_rng(2)
    steps = [synthetic_step(rng, dphi=d, max_displacement=math.nan) for d in (4e-4, 4e-5)]
    steps.append(synthetic_step(rng, dphi=4e-6, V_c=1.2, max_displacement=math.nan))
    sel = select_steps(steps)
    (key, reason), = sel.excluded
    assert key == steps[2].key and "v_c / gamma" in reason
    loose = AnalysisConfig(max_width_ratio=6.0, max_sample_width_ratio=6.0)
    assert select_steps(steps, loose).excluded == ()


def test_packing_with_the_same_event_at_every_dphi_is_an_outlier_among_samples():
    """Every step of one packing carries the event (4x the width, 10x the displacement):
    comparing its own dphi values sees nothing; the other samples at that distance do."""
    rng = np.random.default_rng(6)
    steps = [synthetic_step(rng, sample=s, dphi=d, n=1000,
                            V_c=1.2 if s == 0 else 0.3,
                            displacement_per_dphi=500.0 if s == 0 else 50.0)
             for s in range(4) for d in (4e-4, 4e-5, 4e-6)]
    sel = select_steps(steps)
    excluded = dict(sel.excluded)
    assert set(excluded) == {s.key for s in steps if s.key.sample == 0}
    assert all(r.startswith("outlier among samples: v_c / gamma") for r in excluded.values())
    assert select_steps(steps, AnalysisConfig(max_sample_width_ratio=5.0)).excluded == ()


def test_synthetic_pool_keeps_exactly_the_linear_steps():
    """A pool of 3 samples x 3 distances x 3 dphis with two planted events and one
    rearranging step: exactly those three are excluded, each with its reason."""
    rng = np.random.default_rng(3)
    steps, planted = [], {}
    for s in range(3):
        for delta in (1.2e-1, 4e-2, 1.2e-2):
            for d in (4e-4, 4e-5, 4e-6):
                kw = {}
                if (s, delta, d) == (1, 1.2e-2, 4e-6):    # discrete jump of fixed size
                    kw = {"max_displacement": 2.8e-3 * 0.5}
                if (s, delta, d) == (2, 4e-2, 4e-5):    # event that also widens
                    kw = {"max_displacement": 50.0 * 4e-4, "V_c": 2.0}
                steps.append(synthetic_step(rng, sample=s, delta=delta, dphi=d, n=600,
                                            displacement_per_dphi=40.0 + 20.0 * rng.random(),
                                            **kw))
                if kw:
                    planted[steps[-1].key] = "event"
    # a rearranging step: many contacts open (CV) in a packing of its own
    tr = steps[0].transitions
    xa = np.array(tr.xi_after)
    xa[:200] = -0.01
    bad = StepRecord.build(Transitions.from_arrays(tr.xi, xa, xi_affine=tr.xi_affine,
                                                   dphi=tr.dphi, phi=PHI, phi_j=tr.phi_j,
                                                   max_displacement=0.01),
                           scene="SY", sample=9, delta=steps[0].key.delta)
    sel = select_steps(steps + [bad])
    excluded = dict(sel.excluded)
    assert set(excluded) == set(planted) | {bad.key}
    assert "CV/VC: 200 of" in excluded[bad.key]
    assert all("event" in excluded[k] for k in planted)
    assert len(sel.kept) == len(steps) - 2


# ------------------------------------------------------------------ estimators
def test_summarise_samples_t_interval():
    s = summarise_samples([1.0, 2.0, 3.0, float("nan")])
    assert s.n == 3 and s.mean == 2.0 and s.median == 2.0
    assert s.ci[1] - 2.0 == pytest.approx(4.302653 * 1.0 / math.sqrt(3), rel=1e-6)
    assert math.isnan(summarise_samples([1.0]).ci[0])
    g = summarise_samples([0.1, 1.0, 10.0], log=True)  # a scale: geometric, never < 0
    assert g.mean == pytest.approx(1.0) and g.ci[0] > 0
    assert g.ci[0] * g.ci[1] == pytest.approx(1.0)


def _pool(rng, scales, q=1.3, samples=5):
    deltas = (1.2e-1, 4e-2, 1.2e-2)
    return [synthetic_step(rng, q=q, V_c=scales[i], V_v=10 * scales[i], delta=delta, dphi=d,
                           sample=s)
            for s in range(samples) for i, delta in enumerate(deltas) for d in (4e-5, 4e-6)]


def test_headline_recovers_q_when_scales_differ_but_the_pool_does_not():
    """One q = 1.3 everywhere, scales per gamma 1 : 2 : 4 across distances."""
    rng = np.random.default_rng(4)
    steps = _pool(rng, scales=(0.25, 0.5, 1.0))
    cfg = AnalysisConfig()
    for b in ("c", "v"):
        e = estimate_branch(steps, b, cfg)
        h = e.headline
        assert h.n == 5 and h.contains(1.3), (b, h)
        # the paper's pool is a scale mixture: fatter tails, q outside the headline's
        # interval and outside its own interval over samples
        assert e.paper_pool.q > h.ci[1] + 0.05, (b, e.paper_pool.q, h)
        assert not e.paper_pool_samples.contains(1.3)
        # dividing each step by its own scale restores the shape
        assert abs(e.shape_pool.q - 1.3) < 0.05
        # the collapse diagnostic sees the scales differ, per distance, with intervals
        d = e.collapse
        assert d.p_value < 0.01 and d.anova_log_p < 1e-6  # KW: separated groups of 5
        assert d.ratio == pytest.approx(4.0, rel=0.15) and d.holds() is False
        assert [r.delta for r in d.rows] == [1.2e-2, 4e-2, 1.2e-1]
        scale = {"c": 1.0, "v": 10.0}[b]
        for r, V in zip(d.rows, (1.0, 0.5, 0.25)):
            assert r.V.contains(scale * V) or abs(r.V.mean / (scale * V) - 1) < 0.05


def test_equal_scales_collapse_and_all_estimators_agree():
    rng = np.random.default_rng(5)
    steps = _pool(rng, scales=(0.5, 0.5, 0.5), samples=4)
    e = estimate_branch(steps, "c", AnalysisConfig())
    assert e.collapse.p_value > 0.01 and e.collapse.ratio < 1.2
    assert e.headline.contains(1.3)
    assert abs(e.paper_pool.q - 1.3) < 0.04 and abs(e.shape_pool.q - 1.3) < 0.04
