"""Tests of granstoch.model.statistics on synthetic transitions sampled from known kernels."""
import numpy as np
import pytest
from scipy import stats

from granstoch.geometry.transitions import Transitions
from granstoch.model.kernel import KernelFit, TransitionKernel
from granstoch.model.statistics import (CC, CV, VC, VV, MeanLineFit, as_transitions, collapse,
                                        fit_cpd, fit_mean_lines, fit_q_gaussian, fit_scaling,
                                        scaled_residuals, synthetic_transitions)

TRUE = dict(q_c=1.2, q_v=1.4, V_c=0.3, V_v=1.2, A_c=0.4, B_c=0.8, B_v=1.3)


def _sources(rng, n, lo=0.05):
    # contacts ~ exponential (mean 1), virtual contacts ~ -exponential, no mass near 0 (gap)
    pos = lo + rng.exponential(1.0, n // 2)
    neg = -lo - rng.exponential(1.0, n - n // 2)
    return np.concatenate([pos, neg])


def test_kind_codes_and_as_transitions():
    k = TransitionKernel(**TRUE)
    rng = np.random.default_rng(0)
    tr = synthetic_transitions(k, _sources(rng, 2000), 0.3, rng)
    assert isinstance(tr, Transitions) and tr.n is None and tr.edges is None
    assert np.isnan(tr.max_displacement) and np.isnan(tr.phi_j)
    assert as_transitions(tr) is tr
    xi, xa, kind, g = tr.xi, tr.xi_after, tr.kind, tr.gamma
    assert g == 0.3
    np.testing.assert_array_equal(kind == CC, (xi > 0) & (xa > 0))
    np.testing.assert_array_equal(kind == VV, (xi <= 0) & (xa <= 0))
    np.testing.assert_array_equal(kind == CV, (xi > 0) & (xa <= 0))
    np.testing.assert_array_equal(kind == VC, (xi <= 0) & (xa > 0))
    t2 = as_transitions((xi, xa, None))
    np.testing.assert_array_equal(t2.kind, kind)
    assert np.isnan(t2.gamma)
    assert as_transitions((xi, xa, kind, 0.3)).gamma == 0.3
    with pytest.raises(TypeError, match="Transitions record"):
        as_transitions(np.zeros(3))
    with pytest.raises(ValueError, match="equal length"):
        as_transitions((xi, xa[:-1], None))


def test_mean_lines_recovered_with_calibrated_errors():
    """Repeated small fits: pulls (estimate - truth)/error have unit spread (source region)."""
    k = TransitionKernel(**TRUE)
    g = 0.01
    rng = np.random.default_rng(1)
    pulls = {c: [] for c in ("a_c", "b_c", "a_v", "b_v", "v_c")}
    truth = {"a_c": 0.4 * g, "b_c": 0.8 * g, "a_v": 0.0, "b_v": 1.3 * g,
             "v_c": 0.3 * g * np.sqrt(stats.t(5 / 0.2 - 0).var() if False else 1.0)}
    # true std of Xi_c: V_c gamma sqrt(nu/(nu-2)), nu = (3-q)/(q-1)
    nu_c = (3 - 1.2) / 0.2
    truth["v_c"] = 0.3 * g * np.sqrt(nu_c / (nu_c - 2))
    for _ in range(150):
        tr = synthetic_transitions(k, _sources(rng, 400), g, rng)
        f = fit_mean_lines(tr, region="source")
        for c in pulls:
            pulls[c].append((getattr(f, c) - truth[c]) / f.errors[c])
    for c, p in pulls.items():
        p = np.array(p)
        assert abs(p.mean()) < 0.3, c
        assert 0.75 < p.std() < 1.3, c


def test_seed_region_truncation_bias_has_expected_sign():
    """CC conditioning on xi' > 0 removes the low tail near xi = 0: b_c biased up, v_c down."""
    k = TransitionKernel(**{**TRUE, "B_c": 0.05})
    g = 0.5   # width comparable with xi so the truncation matters
    rng = np.random.default_rng(2)
    tr = synthetic_transitions(k, rng.uniform(0.01, 0.6, 40000), g, rng)
    seed = fit_mean_lines(tr, region="paper")
    old = fit_mean_lines(tr, region="seed")          # the old name of the paper's region
    assert (old.a_c, old.b_c, old.v_c, old.n_c) == (seed.a_c, seed.b_c, seed.v_c, seed.n_c)
    assert old.region == "paper"
    src = fit_mean_lines(tr, region="source")
    assert seed.b_c > src.b_c + 5 * src.errors["b_c"]
    assert seed.v_c < src.v_c
    assert seed.n_c < src.n_c
    assert abs(src.b_c - 0.05 * g) < 4 * src.errors["b_c"]


def test_mean_line_fit_small_region_is_nan():
    # 3 CC edges on the line xi' = 2 xi + 1 (hand value a_c = 1, b_c = 1), 1 VV edge
    xi = np.array([1.0, 2.0, 3.0, -1.0])
    f = fit_mean_lines((xi, np.array([3.0, 5.0, 7.0, -1.0]), None, 0.1))
    assert np.isnan(f.a_v) and f.n_v == 1
    assert f.n_c == 3 and f.a_c == pytest.approx(1.0) and f.b_c == pytest.approx(1.0)


@pytest.mark.parametrize("data", [
    (np.array([]), np.array([]), None),                                   # empty
    (np.array([1.0, -1.0]), np.array([1.0, -1.0]), None),                 # 2 points
    (np.array([1.0, 2.0, -1.0]), np.array([1.0, 2.0, -1.0]), None),       # 2 CC + 1 VV
])
def test_mean_line_fit_too_few_edges_raises(data):
    with pytest.raises(ValueError, match="too few CC/VV edges.*n_c="):
        fit_mean_lines(data)


def test_as_transitions_rejects_bad_kind_and_nan_naming_index():
    xi = np.array([1.0, 2.0, 3.0, -1.0])
    with pytest.raises(ValueError, match=r"kind codes.*got 7 at index 2"):
        fit_mean_lines((xi, xi, np.array([0, 0, 7, 1], dtype=np.int8)))
    with pytest.raises(ValueError, match=r"kind codes.*got 9 at index 0"):
        fit_mean_lines((xi, xi, np.full(4, 9, np.int8)))
    with pytest.raises(ValueError, match=r"xi_after must be finite, got nan at index 1"):
        fit_mean_lines((xi, np.array([1.0, np.nan, 3.0, -1.0]), None))


def test_fit_q_gaussian_rejects_degenerate_input():
    x = np.random.default_rng(3).standard_t(3, 50)
    with pytest.raises(ValueError, match="zero spread"):
        fit_q_gaussian(np.ones(100), n_boot=0)
    with pytest.raises(ValueError, match="loc must be finite.*nan"):
        fit_q_gaussian(x, loc=float("nan"), n_boot=0)
    with pytest.raises(TypeError, match="loc"):
        fit_q_gaussian(x, loc="a", n_boot=0)
    with pytest.raises(ValueError, match=r"samples must be finite, got inf at .*index 50"):
        fit_q_gaussian(np.r_[x, np.inf], n_boot=0)
    for bad in (float("nan"), 2.5):
        with pytest.raises(ValueError, match="n_boot must be an integer"):
            fit_q_gaussian(x, n_boot=bad)
    with pytest.raises(TypeError, match="n_boot"):
        fit_q_gaussian(x, n_boot="3")


def test_scaling_exact_and_selection():
    g = np.array([1e-4, 1e-3, 1e-2, 0.2])
    fits = [MeanLineFit(a_c=0.4 * x, b_c=0.8 * x, v_c=0.3 * x, a_v=0.0, b_v=1.3 * x, v_v=1.2 * x,
                        errors={c: 0.01 * x for c in ("a_c", "b_c", "v_c", "a_v", "b_v", "v_v")},
                        n_c=10, n_v=10, gamma=x) for x in g]
    for method in ("wls", "loglog"):
        s = fit_scaling(fits, method=method)
        for A, v in (("A_c", 0.4), ("B_c", 0.8), ("B_v", 1.3), ("V_c", 0.3), ("V_v", 1.2)):
            assert getattr(s, A) == pytest.approx(v, rel=1e-12)
            assert s.exponents[A] == pytest.approx(1.0, abs=1e-9)
    # the outlier at gamma = 0.2 (rearrangements) is excluded by the range
    bad = fits[:3] + [MeanLineFit(**{**fits[3].__dict__, "b_v": -5.0})]
    assert fit_scaling(bad, gamma_range=(1e-5, 5e-2)).B_v == pytest.approx(1.3)
    assert fit_scaling(bad, gamma_range=(1e-5, 5e-2)).n_steps == 3
    with pytest.raises(ValueError, match="no step"):
        fit_scaling(fits, gamma_range=(1.0, 2.0))
    with pytest.raises(ValueError, match="gamma"):
        fit_scaling(fits, gammas=[0.1, 0.2, -1, 0.3])


def test_scaling_from_synthetic_steps():
    k = TransitionKernel(**TRUE)
    rng = np.random.default_rng(3)
    gammas = np.geomspace(1e-4, 1e-2, 6)
    fits = [fit_mean_lines(synthetic_transitions(k, _sources(rng, 6000), g, rng), region="source") for g in gammas]
    s = fit_scaling(fits)
    for A, v in (("A_c", 0.4), ("B_c", 0.8), ("B_v", 1.3)):
        assert abs(getattr(s, A) - v) < 4 * s.errors[A], A
    nu = (3 - 1.2) / 0.2
    assert abs(s.V_c - 0.3 * np.sqrt(nu / (nu - 2))) < 4 * s.errors["V_c"]
    assert s.exponents["B_c"] == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("q, V", [(1.2, 0.5), (1.6, 2.0), (2.3, 1.0)])
def test_q_gaussian_ml_matches_scipy_t_fit(q, V):
    nu = (3 - q) / (q - 1)
    x = stats.t(nu, scale=V).rvs(size=3000, random_state=np.random.default_rng(4))
    f = fit_q_gaussian(x, n_boot=20, rng=1)
    df, _, sc = stats.t.fit(x, floc=0)   # independent ML implementation
    assert f.nu == pytest.approx(df, rel=2e-3)
    assert f.V == pytest.approx(sc, rel=2e-3)
    lo, hi = f.ci["q"]
    assert lo <= f.q <= hi
    assert lo - 0.05 < q < hi + 0.05
    assert f.delta_aic > 0
    assert f.ks < 0.03


@pytest.mark.parametrize("n", [3000, 12000])
def test_q_gaussian_ks_distance_and_pvalue(n):
    """The KS distance against the fitted law (recomputed with scipy's t cdf) and its
    p-value: exact distribution up to KS_EXACT_MAX samples, Kolmogorov's limit above."""
    from granstoch.model.qgaussian import KS_EXACT_MAX
    x = stats.t(4.0, scale=0.5).rvs(size=n, random_state=np.random.default_rng(9))
    f = fit_q_gaussian(x, n_boot=0)
    F = stats.t(f.nu, loc=f.loc, scale=f.V).cdf(np.sort(x))
    i = np.arange(1, n + 1)
    D = max(np.max(i / n - F), np.max(F - (i - 1) / n))
    assert f.ks == pytest.approx(D, rel=1e-9)
    exact = stats.kstwo.sf(D, n)
    p = exact if n <= KS_EXACT_MAX else stats.kstwobign.sf(D * np.sqrt(n))
    assert f.ks_pvalue == pytest.approx(p, rel=1e-6)
    assert f.ks_pvalue == pytest.approx(exact, rel=0.02)   # the limit is close above it
    assert (n <= KS_EXACT_MAX) == (n == 3000)


def test_q_gaussian_on_gaussian_data_and_bootstrap_seed():
    x = np.random.default_rng(6).normal(0, 0.7, 4000)
    f = fit_q_gaussian(x, n_boot=10, rng=3)
    assert f.q < 1.03
    assert f.V == pytest.approx(0.7, rel=0.05)
    assert f.loglik >= f.loglik_gauss - 1e-6          # t family contains the normal law
    assert f.delta_aic < 2
    assert fit_q_gaussian(x, n_boot=10, rng=3).ci == f.ci
    g = fit_q_gaussian(x + 3.0, loc=None, n_boot=0)
    assert g.loc == pytest.approx(3.0, abs=0.05) and g.ci == {}
    with pytest.raises(ValueError, match="at least 10"):
        fit_q_gaussian(x[:5])


def test_cpd_residuals_collapse_and_kernel_fit():
    """End to end: sample steps from a kernel, fit it back (source region, independent data)."""
    k = TransitionKernel(**TRUE)
    rng = np.random.default_rng(7)
    trs = [synthetic_transitions(k, _sources(rng, 8000), g, rng) for g in (2e-3, 5e-3, 1e-2, 2e-2)]
    r = scaled_residuals(trs[0], "c", mean_fit=k, region="source")
    assert stats.kstest(r, stats.t((3 - 1.2) / 0.2, scale=0.3).cdf).pvalue > 1e-3
    centres, dens, gam = collapse(trs, "c", region="source", bins=41)
    widths = np.diff(centres)[0]
    assert np.all(np.abs(dens.sum(axis=1) * widths - 1) < 0.03)   # 99 % inside the limit
    assert np.max(np.std(dens, axis=0)) < 0.2 * dens.max()        # collapse onto one curve
    cpd = fit_cpd(trs, "v", region="source", n_boot=0)
    assert len(cpd.per_step) == 4 and cpd.pooled.n == sum(p.n for p in cpd.per_step)
    fit = TransitionKernel.fit(trs, region="source")
    assert isinstance(fit, KernelFit)
    kf, rep = fit
    assert kf is fit.kernel and rep is fit.report
    assert kf.q_c == pytest.approx(1.2, abs=0.05)
    assert kf.q_v == pytest.approx(1.4, abs=0.05)
    assert kf.V_c == pytest.approx(0.3, rel=0.05)
    assert kf.V_v == pytest.approx(1.2, rel=0.05)
    for A, v in (("A_c", 0.4), ("B_c", 0.8), ("B_v", 1.3)):
        assert abs(getattr(kf, A) - v) < 4 * rep.scaling.errors[A], A
    assert abs(kf.a_v) < 4 * rep.scaling.errors["A_v"]


def test_pooling_over_different_scales_inflates_q_but_per_step_and_shape_pool_do_not():
    """Steps of ONE q whose widths per gamma differ 4x (the collapse of Eq. 7 fails): the
    per-step fits (median over steps) and the shape pool recover q within their intervals,
    the paper's Xi/gamma pool is a scale mixture whose q is visibly inflated."""
    q_true = 1.3
    rng = np.random.default_rng(11)
    scales = (0.25, 0.5, 1.0) * 2                            # 6 steps, scales 1x, 2x, 4x
    trs = []
    for k, V in enumerate(scales):
        kern = TransitionKernel(**{**TRUE, "q_c": q_true, "V_c": V})
        trs.append(synthetic_transitions(kern, _sources(rng, 3000), 0.01 * (1 + k), rng))
    cpd = fit_cpd(trs, "c", region="source", n_boot=10, rng=1)
    assert len(cpd.per_step) == len(scales) and cpd.gammas.shape == (len(scales),)
    q = cpd.per_step_q()
    # the per-step scales are recovered, so the steps really differ 4x
    np.testing.assert_allclose(cpd.per_step_V(), scales, rtol=0.1)
    # (a) per-step fits: the median with a 95 % interval from the spread between steps
    half = 1.96 * 1.2533 * q.std(ddof=1) / np.sqrt(q.size)
    assert abs(np.median(q) - q_true) < half + 0.01, (np.median(q), half)
    # (b) shape pool: V ~ 1 by construction, q inside its bootstrap interval
    sp = cpd.shape_pooled
    assert sp.V == pytest.approx(1.0, abs=0.05)
    assert sp.ci["q"][0] - 0.01 <= q_true <= sp.ci["q"][1] + 0.01, sp.ci
    # (c) the paper's Xi/gamma pool: q inflated far outside its own interval
    pooled = cpd.pooled
    assert pooled.ci["q"][0] > q_true + 0.05, pooled.ci
    assert pooled.q > np.max(q) and pooled.q > sp.ci["q"][1] + 0.05


def test_fit_results_are_frozen_and_fit_returns_one_type():
    import dataclasses
    k = TransitionKernel(**TRUE)
    rng = np.random.default_rng(4)
    trs = [synthetic_transitions(k, _sources(rng, 1000), g, rng) for g in (5e-3, 1e-2, 2e-2)]
    fit = TransitionKernel.fit(trs, region="source")
    with pytest.raises(dataclasses.FrozenInstanceError):
        fit.kernel = None
    with pytest.warns(DeprecationWarning, match="return_report"):
        old = TransitionKernel.fit(trs, region="source", return_report=True)
    assert isinstance(old, KernelFit) and old.kernel == fit.kernel
    assert isinstance(fit.report.mean_lines, tuple) and len(fit.report.mean_lines) == 3
    c = collapse(trs, "c", region="source", bins=21)
    centres, dens, gam = c
    assert centres is c.centres and dens.shape == (3, 21) and gam.tolist() == [5e-3, 1e-2, 2e-2]
    cpd = fit_cpd(trs, "c", region="source", n_boot=0, min_samples=10_000)
    assert cpd.per_step == (None, None, None) and cpd.shape_pooled is None
