"""Tests of granstoch.model.propagators: exactness, conservation, limits, ME vs CK, path, comparison."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import integrate, stats

from granstoch.errors import GranstochError
from granstoch.model.kernel import TransitionKernel
from granstoch.model import (ChapmanKolmogorov, MasterEquation, Propagated, compare_pdfs,
                             histogram_masses, mass_above, monte_carlo_path, positive_moment,
                             predict_step, propagate_path, rescale_matrix, uniform_grid)
from granstoch.model.statistics import synthetic_transitions

BL = dict(q_c=1.13, q_v=1.39, V_c=0.3, V_v=1.22, A_c=0.39, B_c=0.81, B_v=1.32)
SETTINGS = settings(max_examples=25, deadline=None)


def gap_pdf(grid, gap=0.2):
    """Bin masses of an exp-like PDF with a gap (-gap, gap) at xi = 0 (seed Fig. 5)."""
    c = 0.5 * (grid[1:] + grid[:-1])
    p = np.where(c > gap, c * np.exp(-c), 0.0) + np.where(c < -gap, 0.5 * np.exp(1.5 * c), 0.0)
    return p / p.sum()


def bruteforce_entry(kernel, grid, i, j, gamma):
    """(1/h) int_{bin i} [F(e_{j+1}|x) - F(e_j|x)] dx by adaptive quadrature (independent)."""
    a, b = grid[i], grid[i + 1]
    f = lambda x: (kernel.cdf(grid[j + 1], x, gamma) - kernel.cdf(grid[j], x, gamma))
    pts = [0.0] if a < 0 < b else None
    return integrate.quad(f, a, b, points=pts, limit=200, epsabs=1e-13)[0] / (b - a)


@pytest.mark.parametrize("q", [1.13, 5 / 3, 2.0, 2.6])
def test_ck_entries_match_quadrature(q):
    k = TransitionKernel(**{**BL, "q_c": q, "q_v": q})
    grid = np.linspace(-1.05, 1.95, 16)          # 0 inside bin 5: the branch split is exercised
    ck = ChapmanKolmogorov(k, grid)
    for gamma in (0.02, 0.3):
        W, lo, hi = ck.matrix(gamma)
        for i, j in [(5, 5), (5, 6), (2, 9), (12, 3), (0, 0), (14, 14)]:
            assert W[j, i] == pytest.approx(bruteforce_entry(k, grid, i, j, gamma), abs=2e-10)
        lo_ref = integrate.quad(lambda x: k.cdf(grid[0], x, gamma), grid[3], grid[4])[0] / (grid[4] - grid[3])
        assert lo[3] == pytest.approx(lo_ref, abs=1e-10)
        np.testing.assert_allclose(W.sum(axis=0) + lo + hi, 1.0, atol=1e-14)


kernels = st.builds(
    lambda qc, qv, vc, vv, ac, bc, bv: TransitionKernel(qc, qv, vc, vv, ac, bc, bv),
    st.floats(1.001, 2.99), st.floats(1.001, 2.99), st.floats(0.0, 3.0), st.floats(0.0, 3.0),
    st.floats(-0.5, 1.0), st.floats(-1.0, 2.0), st.floats(-1.0, 2.0))


@SETTINGS
@given(k=kernels, gamma=st.floats(0.0, 1.0), m=st.integers(3, 40), seed=st.integers(0, 2 ** 16))
def test_mass_conservation_nonnegativity_linearity(k, gamma, m, seed):
    rng = np.random.default_rng(seed)
    grid = np.linspace(-2.0, 3.0, m + 1)
    P1, P2 = rng.random(m), rng.random(m)
    P1 /= P1.sum()
    P2 /= P2.sum()
    ck = ChapmanKolmogorov(k, grid)
    o1, o2 = ck.step(P1, gamma), ck.step(P2, gamma)
    assert np.all(o1.P >= 0) and o1.lost_low >= 0 and o1.lost_high >= 0
    assert o1.total == pytest.approx(1.0, abs=1e-13)
    o12 = ck.step(0.3 * P1 + 0.7 * P2, gamma)
    np.testing.assert_allclose(o12.P, 0.3 * o1.P + 0.7 * o2.P, atol=1e-14)
    both = ck.step(np.column_stack([P1, P2]), gamma)
    np.testing.assert_allclose(both.P[:, 1], o2.P, atol=1e-15)


def shifted_masses(P, grid, d):
    """Bin masses of the piecewise-uniform PDF shifted by d, by hand: F(e - d) at the edges."""
    F = np.concatenate([[0.0], np.cumsum(P)])
    Fs = np.interp(grid - d, grid, F, left=0.0, right=1.0)
    return np.diff(Fs), Fs[0], 1.0 - Fs[-1]


@SETTINGS
@given(B=st.floats(-3.0, 3.0), gamma=st.floats(1e-6, 0.5), m=st.integers(2, 50), seed=st.integers(0, 999))
def test_affine_kernel_shifts_exactly(B, gamma, m, seed):
    grid = np.linspace(-2.0, 2.0, m + 1)
    P = np.random.default_rng(seed).random(m)
    P /= P.sum()
    out = ChapmanKolmogorov(TransitionKernel.affine(B), grid).step(P, gamma)
    ref, lo, hi = shifted_masses(P, grid, B * gamma)
    np.testing.assert_allclose(out.P, ref, atol=1e-13)
    assert out.lost_low == pytest.approx(lo, abs=1e-13) and out.lost_high == pytest.approx(hi, abs=1e-13)


def test_affine_shift_by_whole_bins_is_a_permutation():
    grid = uniform_grid(-2, 2, 40)
    P = gap_pdf(grid)
    h = grid[1] - grid[0]
    out = ChapmanKolmogorov(TransitionKernel.affine(3 * h / 0.01), grid).step(P, 0.01)
    np.testing.assert_allclose(out.P[3:], P[:-3], atol=1e-15)
    assert out.lost_high == pytest.approx(P[-3:].sum(), abs=1e-15)


def test_gamma_to_zero_is_identity_without_smearing():
    k = TransitionKernel(**BL)
    grid = uniform_grid(-3, 6, 180)
    P = gap_pdf(grid)
    ck = ChapmanKolmogorov(k, grid)
    assert np.array_equal(ck.step(P, 0.0).P, P)
    dist = [np.abs(ck.step(P, g).P - P).sum() for g in (1e-3, 1e-5, 1e-7, 1e-9)]
    # the change is O(gamma): no grid-scale smearing survives as gamma -> 0
    assert dist[-1] < 1e-7
    for a, b in zip(dist, dist[1:]):
        assert b < 0.02 * a
    # no mass appears inside the gap beyond the bins the drift reaches
    out = ck.step(P, 1e-7)
    c = 0.5 * (grid[1:] + grid[:-1])
    assert out.P[np.abs(c) < 0.15].sum() < 1e-8


def test_narrow_kernel_equals_mean_line_shift():
    """Width << bin width: CK step -> deterministic map of the piecewise-uniform PDF by m(xi)."""
    k = TransitionKernel(**{**BL, "V_c": 1e-6, "V_v": 1e-6})
    grid = uniform_grid(-3, 6, 90)           # h = 0.1 >> width 1e-6 * gamma
    P = gap_pdf(grid)
    g = 0.05
    out = ChapmanKolmogorov(k, grid).step(P, g)
    det = TransitionKernel(**{**BL, "V_c": 0.0, "V_v": 0.0})
    ref = ChapmanKolmogorov(det, grid).step(P, g)
    assert np.abs(out.P - ref.P).sum() < 1e-5
    # deterministic piecewise-linear map by hand: Prob(xi' <= e) = F(min((e - b_v)/s_v, 0))
    # + max(F((e - b_c)/s_c) - F(0), 0), F the piecewise-linear source cdf
    F = lambda x: np.interp(x, grid, np.concatenate([[0.0], np.cumsum(P)]), left=0.0, right=1.0)
    sv, bv, sc, bc = 1.0, 1.32 * g, 1 + 0.39 * g, 0.81 * g
    Fe = F(np.minimum((grid - bv) / sv, 0.0)) + np.maximum(F((grid - bc) / sc) - F(0.0), 0.0)
    np.testing.assert_allclose(ref.P, np.diff(Fe), atol=1e-14)
    assert ref.lost_high == pytest.approx(1 - Fe[-1], abs=1e-14)


def test_gaussian_and_heavy_tail_limits():
    grid = uniform_grid(-3, 6, 90)
    P = gap_pdf(grid)
    g = 0.2
    kg = TransitionKernel(**{**BL, "q_c": 1 + 1e-9, "q_v": 1 + 1e-9})
    out = ChapmanKolmogorov(kg, grid).step(P, g)
    # reference with the normal law written out (independent of the kernel's t/normal switch)
    i, j = 40, 42
    x = np.linspace(grid[i], grid[i + 1], 2001)
    m = (1 + 0.39 * g) * x + 0.81 * g
    s = 0.3 * g
    ref = np.trapezoid(stats.norm.cdf(grid[j + 1], m, s) - stats.norm.cdf(grid[j], m, s), x) / (grid[i + 1] - grid[i])
    W, _, _ = ChapmanKolmogorov(kg, grid).matrix(g)
    assert W[j, i] == pytest.approx(ref, abs=1e-6)
    assert out.total == pytest.approx(1.0, abs=1e-13)
    kh = TransitionKernel(**{**BL, "q_c": 2.99, "q_v": 2.99})
    out = ChapmanKolmogorov(kh, grid).step(P, g)
    assert np.all(out.P >= 0)
    assert out.lost_low > 1e-3 and out.lost_high > 1e-3       # barely normalisable tails leave
    assert out.total == pytest.approx(1.0, abs=1e-13)
    with pytest.raises(GranstochError, match="left the grid"):
        ChapmanKolmogorov(kh, grid).step(P, g, max_loss=1e-3)


def test_large_gamma_and_validation():
    grid = uniform_grid(-3, 6, 90)
    P = gap_pdf(grid)
    ck = ChapmanKolmogorov(TransitionKernel(**BL), grid)
    out = ck.step(P, 5.0)                      # width 6 >> grid: most mass leaves, recorded
    assert out.lost_low + out.lost_high > 0.3
    assert out.total == pytest.approx(1.0, abs=1e-13) and np.all(out.P >= 0)
    with pytest.raises(ValueError, match="non-negative"):
        ck.step(-P, 0.1)
    with pytest.raises(ValueError, match="shape"):
        ck.step(P[:-1], 0.1)
    with pytest.raises(ValueError, match="gamma"):
        ck.step(P, -0.1)
    with pytest.raises(ValueError, match="increasing"):
        ChapmanKolmogorov(TransitionKernel(**BL), grid[::-1])
    with pytest.raises(TypeError, match="kernel"):
        ChapmanKolmogorov({"q_c": 1.1}, grid)


def test_ck_against_monte_carlo_with_gap():
    k = TransitionKernel(**BL)
    grid = uniform_grid(-3, 6, 180)
    P = gap_pdf(grid)
    rng = np.random.default_rng(11)
    n = 200_000
    idx = rng.choice(P.size, size=n, p=P)
    x = grid[idx] + rng.random(n) * np.diff(grid)[idx]     # uniform inside bins, like the CK model
    y = k.sample(x, 0.05, rng)
    out = ChapmanKolmogorov(k, grid).step(P, 0.05)
    cmp = compare_pdfs(out, y, grid, kind="samples")
    assert cmp.ks < 4 / math.sqrt(n)


# ---- master equation -------------------------------------------------------------------
def test_generator_is_derivative_of_ck_matrix():
    k = TransitionKernel(**BL)
    grid = uniform_grid(-3, 6, 60)
    ck, me = ChapmanKolmogorov(k, grid), MasterEquation(k, grid)
    G = me.generator.toarray()
    M = ck.M
    for d in (1e-5,):
        W, lo, hi = ck.matrix(d)
        fd = (W - np.eye(M)) / d
        assert np.max(np.abs(fd - G[:M, :M])) < 1e-3 * np.max(np.abs(G))
        assert np.max(np.abs(lo / d - G[M, :M])) < 1e-3 * np.max(np.abs(G))
    np.testing.assert_allclose(G.sum(axis=0), 0.0, atol=1e-10)     # probability conserved
    assert np.all(G - np.diag(np.diag(G)) >= 0)


def test_ck_step_agrees_with_me_as_dphi_to_zero_and_composition():
    k = TransitionKernel(**BL)
    grid = uniform_grid(-3, 6, 90)
    P = gap_pdf(grid)
    ck, me = ChapmanKolmogorov(k, grid), MasterEquation(k, grid)
    rel = []
    for d in (1e-3, 1e-4, 1e-5):
        a = ck.step(P, d).P
        b = me.integrate(P, d).P
        rel.append(np.abs(a - b).sum() / np.abs(a - P).sum())
        two = ck.step(ck.step(P, d / 2).P, d / 2).P
        assert np.abs(two - me.integrate(P, d).P).sum() < 2 * rel[-1] * np.abs(a - P).sum() + 1e-14
    assert rel[1] < 0.2 * rel[0] and rel[2] < 0.2 * rel[1]      # O(dphi^2) agreement


def test_me_long_vs_short_steps_and_integrators():
    k = TransitionKernel(**BL)
    grid = uniform_grid(-3, 6, 90)
    P = gap_pdf(grid)
    me = MasterEquation(k, grid)
    one = me.integrate(P, 0.1)
    many = me.integrate(P, 0.1, n_steps=10)
    np.testing.assert_allclose(many.P, one.P, atol=1e-12)
    ivp = me.integrate(P, 0.1, method="ivp", rtol=1e-10, atol=1e-14)
    assert np.abs(ivp.P - one.P).sum() < 1e-7
    for o in (one, many, ivp):
        assert o.total == pytest.approx(1.0, abs=1e-10) and np.all(o.P >= 0)
    MasterEquation(TransitionKernel(**{**BL, "q_v": 1.9}), grid)       # 5/3 < q < 2: finite E|Z|
    with pytest.raises(ValueError, match=">= 2"):
        MasterEquation(TransitionKernel(**{**BL, "q_v": 2.0}), grid)


def test_me_with_reference_step_is_poissonised_ck_chain():
    k = TransitionKernel(**{**BL, "q_v": 2.2})          # q > 2 needs a reference step
    grid = uniform_grid(-3, 6, 60)
    P = gap_pdf(grid)
    h, Gam = 0.02, 0.05
    me = MasterEquation(k, grid, h=h)
    out = me.integrate(P, Gam)
    ck = ChapmanKolmogorov(k, grid)
    W, lo, hi = ck.matrix(h)
    lam = Gam / h
    acc, cur = np.zeros_like(P), P.copy()
    acc_lost = 0.0
    for n in range(60):                                  # sum_n Poisson(n; lam) W^n P by hand
        w = stats.poisson.pmf(n, lam)
        acc += w * cur
        acc_lost += w * (1 - cur.sum())
        cur = W @ cur
    np.testing.assert_allclose(out.P, acc, atol=1e-12)
    assert out.lost_low + out.lost_high == pytest.approx(acc_lost, abs=1e-12)


@SETTINGS
@given(gamma=st.floats(1e-4, 0.3), seed=st.integers(0, 999))
def test_me_conserves_and_is_linear(gamma, seed):
    grid = uniform_grid(-2, 3, 25)
    rng = np.random.default_rng(seed)
    P1, P2 = rng.random(grid.size - 1), rng.random(grid.size - 1)
    me = MasterEquation(TransitionKernel(**BL), grid)
    a, b = me.integrate(P1, gamma), me.integrate(P2, gamma)
    ab = me.integrate(P1 + 2 * P2, gamma)
    np.testing.assert_allclose(ab.P, a.P + 2 * b.P, atol=1e-12)
    assert a.total == pytest.approx(P1.sum(), rel=1e-12) and np.all(a.P >= 0)


# ---- paths and comparisons ----------------------------------------------------------------
def test_rescale_matrix_is_exact_linear_map():
    grid = uniform_grid(-2, 4, 60)
    P = gap_pdf(grid)
    W, lo, hi = rescale_matrix(grid, 1 / 1.1)
    F = np.concatenate([[0.0], np.cumsum(P)])
    ref = np.diff(np.interp(grid * 1.1, grid, F, left=0.0, right=1.0))   # F(1.1 e) by hand
    np.testing.assert_allclose(W @ P, ref, atol=1e-14)
    # first moment: exact up to the re-binning (the image is uniform per target bin again),
    # an O(h^2) effect: bound by h^2 times the total mass
    h = grid[1] - grid[0]
    assert abs(positive_moment(W @ P, grid) - positive_moment(P, grid) / 1.1) < h * h


def test_path_prediction_against_monte_carlo():
    k = TransitionKernel(**BL)
    grid = uniform_grid(-4, 8, 240)
    P = gap_pdf(grid)
    phi_j = 0.84
    phis = phi_j + np.array([0.01, 0.0105, 0.011, 0.0116, 0.0122])
    pred = propagate_path(ChapmanKolmogorov(k, grid), P, phis, phi_j, A=0.5)
    rng = np.random.default_rng(3)
    n = 100_000
    idx = rng.choice(P.size, size=n, p=P)
    x = grid[idx] + rng.random(n) * np.diff(grid)[idx]
    mc = monte_carlo_path(k, x, phis, phi_j, rng)
    for s, p in zip(mc, pred.P):
        assert compare_pdfs(Propagated(p, 0.0, 0.0), s, grid, kind="samples").ks < 5 / math.sqrt(n)
    Z_mc = np.array([6 * np.mean(s > 0) for s in mc])
    np.testing.assert_allclose(pred.Z, Z_mc, atol=6 * 4 * 0.5 / math.sqrt(n))
    mom_mc = np.array([np.mean(np.clip(s, 0, None)) for s in mc])
    np.testing.assert_allclose(pred.positive_moment, mom_mc, rtol=0.01)
    np.testing.assert_allclose(pred.pressure_moment, 0.5 * (phis - phi_j) * pred.positive_moment)
    assert pred.Z[-1] > pred.Z[0]                # compression closes contacts
    me_pred = propagate_path(MasterEquation(k, grid), P, phis, phi_j)
    tot = me_pred.P.sum(axis=1) + me_pred.lost_low + me_pred.lost_high
    np.testing.assert_allclose(tot, 1.0, atol=1e-10)
    # both propagators lose the same top tail (drift ~ 3.9 at xi = 8 over gamma ~ 0.05)
    np.testing.assert_allclose(me_pred.lost_high, pred.lost_high, rtol=0.2)


def test_compare_pdfs_by_hand():
    grid = np.array([0.0, 1.0, 2.0, 3.0])
    p = np.array([0.5, 0.5, 0.0])
    m = np.array([0.0, 0.5, 0.5])
    c = compare_pdfs(p, m, grid)
    assert c.l1 == pytest.approx(1.0) and c.ks == pytest.approx(0.5)
    assert compare_pdfs(p, p, grid).l1 == 0.0
    x = np.random.default_rng(0).uniform(0, 2, 500)
    F = lambda v: np.interp(v, grid, [0, 0.5, 1, 1])
    ref = stats.kstest(x, F).statistic
    assert compare_pdfs(p, x, grid, kind="samples").ks == pytest.approx(ref, abs=1e-12)
    assert mass_above(p, grid, 0.5) == pytest.approx(0.75)
    m2, lo, hi = histogram_masses([-1.0, 0.5, 2.5, 9.0], grid)
    assert (lo, hi) == (0.25, 0.25) and m2.tolist() == [0.25, 0.0, 0.25]


def test_leave_one_out_prediction():
    k = TransitionKernel(**BL)
    rng = np.random.default_rng(8)
    xi = np.concatenate([0.1 + rng.exponential(1.0, 20000), -0.1 - rng.exponential(0.7, 20000)])
    trs = [synthetic_transitions(k, xi, g, rng) for g in (0.005, 0.01, 0.02, 0.04)]
    grid = uniform_grid(-8, 12, 400)
    cmp, out, kf = predict_step(trs, 2, grid, region="source")
    assert cmp.ks < 0.015
    assert kf.q_c == pytest.approx(1.13, abs=0.08)


# ---- review fixes ---------------------------------------------------------------------
def _small():
    k = TransitionKernel(**BL)
    grid = uniform_grid(-3, 5, 40)
    P0 = np.zeros(grid.size - 1)
    P0[20] = 1.0
    return k, grid, P0


def test_cached_matrices_and_generator_are_read_only():
    k, grid, P0 = _small()
    ck = ChapmanKolmogorov(k, grid)
    for g in (0.1, 0.0):
        W, lo, hi = ck.matrix(g)
        for a in (W, lo, hi):
            with pytest.raises(ValueError, match="read-only"):
                a[...] = 0.0
    # conservation law still holds on the cached matrix after the attempted write
    out = ck.step(P0, 0.1)
    assert out.total == pytest.approx(1.0, abs=1e-12)
    dense = ChapmanKolmogorov(k, grid, method="dense")
    r = dense.rescale(P0, 0.9)
    W, _, _ = dense._rescale_cache[next(iter(dense._rescale_cache))]
    with pytest.raises(ValueError, match="read-only"):
        W[0, 0] = 1.0
    assert r.total == pytest.approx(1.0, abs=1e-12)
    for me in (MasterEquation(k, grid), MasterEquation(k, grid, h=0.05)):
        with pytest.raises(ValueError, match="read-only"):
            me.generator.data[...] = 0.0
        assert me.integrate(P0, 0.05).total == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("size, exc", [(0, ValueError), (-1, ValueError), (1.5, TypeError),
                                       ("a", TypeError)])
def test_cache_size_validated(size, exc):
    k, grid, _ = _small()
    with pytest.raises(exc, match="cache_size"):
        ChapmanKolmogorov(k, grid, cache_size=size)


def test_cache_size_one_works():
    k, grid, P0 = _small()
    ck = ChapmanKolmogorov(k, grid, method="dense", cache_size=1)
    a = ck.step(P0, 0.1).P
    ck.step(P0, 0.2)
    np.testing.assert_array_equal(ck.step(P0, 0.1).P, a)
    assert len(ck._cache) == 1


def test_messages_name_index_and_value():
    k, grid, P0 = _small()
    g = np.array(grid)
    g[3] = np.nan
    with pytest.raises(ValueError, match=r"grid edges must be finite, got nan at index 3"):
        ChapmanKolmogorov(k, g)
    ck = ChapmanKolmogorov(k, grid)
    P = P0.copy()
    P[5] = np.inf
    with pytest.raises(ValueError, match=r"P must be finite.*got inf at index 5"):
        ck.step(P, 0.1)
    P[5] = -0.25
    with pytest.raises(ValueError, match=r"P must be .*non-negative.*got -0\.25 at index 5"):
        ck.step(P, 0.1)


def test_max_loss_and_n_steps_validated():
    k, grid, P0 = _small()
    ck = ChapmanKolmogorov(k, grid)
    me = MasterEquation(k, grid)
    for bad in (float("nan"), -1.0):
        with pytest.raises(ValueError, match="max_loss"):
            ck.step(P0, 0.1, max_loss=bad)
        with pytest.raises(ValueError, match="max_loss"):
            me.integrate(P0, 0.1, max_loss=bad)
    # one rule for integers (granstoch.validation.check_int): floats, even 2.0, are refused
    for bad, exc in ((1.7, TypeError), (0, ValueError), (float("nan"), TypeError),
                     ("2", TypeError), (2.0, TypeError)):
        with pytest.raises(exc, match="n_steps"):
            me.integrate(P0, 0.1, n_steps=bad)


def test_compare_pdfs_rejects_bad_prediction():
    k, grid, P0 = _small()
    p = P0.copy()
    p[7] = np.nan
    with pytest.raises(ValueError, match=r"predicted must be finite.*nan at index 7"):
        compare_pdfs(p, P0, grid)
    p[7] = -0.5
    with pytest.raises(ValueError, match=r"predicted .*non-negative.*-0\.5 at index 7"):
        compare_pdfs(p, P0, grid)
    with pytest.raises(ValueError, match="predicted.lost_low"):
        compare_pdfs(Propagated(P0, float("nan"), 0.0), P0, grid)
    m = P0.copy()
    m[2] = np.nan
    with pytest.raises(ValueError, match=r"measured must be finite.*index 2"):
        compare_pdfs(P0, m, grid)
    with pytest.raises(ValueError, match="measured samples must be finite"):
        compare_pdfs(P0, [0.1, np.nan], grid, kind="samples")


def test_monte_carlo_path_rejects_nan_samples():
    k, _, _ = _small()
    with pytest.raises(ValueError, match=r"samples must be finite, got nan at index 1"):
        monte_carlo_path(k, [0.2, np.nan], [0.85, 0.86], 0.84, np.random.default_rng(0))
