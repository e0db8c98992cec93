"""The O(M log M) Chapman-Kolmogorov transfer (granstoch.model.grid.fft_transfer) against
the dense matrix (the reference) and against Monte Carlo, and the propagator protocol."""
import numpy as np
import pytest

from granstoch.model import (ChapmanKolmogorov, MasterEquation, Propagator, TransitionKernel,
                             histogram_masses, monte_carlo_path, propagate_path, uniform_grid)
from granstoch.model.grid import dense_transfer, fft_transfer

BL = dict(q_c=1.13, q_v=1.39, V_c=0.3, V_v=1.22, A_c=0.39, B_c=0.81, B_v=1.32)


def _pdf(grid):
    x = 0.5 * (grid[1:] + grid[:-1])
    P = np.where(x > 0, np.exp(-x), 0.4 * np.exp(x / 0.7))
    P[np.abs(x) < 0.05] = 0.0                           # the gap at xi = 0
    return P / P.sum()


@pytest.mark.parametrize("q", [1.13, 1.9, 2.5])
@pytest.mark.parametrize("gamma", [0.0, 1e-9, 1e-4, 3e-3, 1e-2, 3e-2, 0.1, 1.0])
def test_fft_equals_dense_matrix(q, gamma):
    """From the deterministic limit through widths ~ the bin to widths >> the bin."""
    grid = uniform_grid(-3, 6, 300)
    k = TransitionKernel(**{**BL, "q_c": q, "q_v": q})
    bc, bv = k.branch("c", gamma), k.branch("v", gamma)
    W, lo, hi = dense_transfer(grid, bc, bv)
    delta = np.zeros(grid.size - 1)
    delta[130] = 1.0                                    # the hardest input: one bin
    for P in (_pdf(grid), delta):
        out, l2, h2 = fft_transfer(grid, bc, bv, P)
        assert np.abs(out - W @ P).sum() < 1e-8
        assert np.abs(out - W @ P).max() < 2e-9
        assert abs(l2 - lo @ P) < 1e-9 and abs(h2 - hi @ P) < 1e-9
        assert out.min() >= 0.0
        assert out.sum() + l2 + h2 == pytest.approx(1.0, abs=1e-14)   # mass conserved


@pytest.mark.parametrize("lo_hi", [(-2.995, 4.0), (-3.0, -0.5), (0.5, 6.0)])
def test_fft_handles_grids_without_a_zero_edge_and_one_branch(lo_hi):
    grid = np.linspace(*lo_hi, 251)           # 0 inside a bin, or no bin of one branch
    k = TransitionKernel(**BL)
    bc, bv = k.branch("c", 0.02), k.branch("v", 0.02)
    W, lo, hi = dense_transfer(grid, bc, bv)
    P = np.random.default_rng(0).random((250, 3))       # several PDFs at once
    out, l2, h2 = fft_transfer(grid, bc, bv, P)
    np.testing.assert_allclose(out, W @ P, atol=1e-9, rtol=0)
    np.testing.assert_allclose(l2, lo @ P, atol=1e-9, rtol=0)
    np.testing.assert_allclose(h2, hi @ P, atol=1e-9, rtol=0)


def test_fft_step_agrees_with_monte_carlo():
    """Independent check: samples drawn from the kernel, histogrammed on the grid."""
    k = TransitionKernel(**BL)
    grid = uniform_grid(-4, 7, 2200)
    rng = np.random.default_rng(5)
    xi = np.concatenate([0.05 + rng.exponential(1.0, 200_000), -0.05 - rng.exponential(0.7, 200_000)])
    P0, _, _ = histogram_masses(xi, grid)
    P0 /= P0.sum()
    ck = ChapmanKolmogorov(k, grid)
    assert ck.method == "fft"
    out = ck.step(P0, 0.05)
    # MC from the piecewise-uniform P0 itself: uniform positions inside each sampled bin
    n = 400_000
    b = rng.choice(P0.size, n, p=P0)
    x0 = grid[b] + rng.random(n) * np.diff(grid)[b]
    mc, _, _ = histogram_masses(k.sample(x0, 0.05, rng), grid)
    coarse = lambda p: p[: p.size // 20 * 20].reshape(-1, 20).sum(axis=1)   # noqa: E731
    # within the sampling noise: E L1 = sum sqrt(2 p / (pi n)); KS at the 99 % level
    noise = np.sum(np.sqrt(2 * coarse(out.P) / (np.pi * n)))
    assert np.abs(coarse(out.P) - coarse(mc)).sum() < 1.3 * noise
    assert np.abs(np.cumsum(out.P) - np.cumsum(mc)).max() < 1.63 / np.sqrt(n)
    # and the check can fail: a 20 % larger step is outside the noise
    wrong = ck.step(P0, 0.06)
    assert np.abs(np.cumsum(wrong.P) - np.cumsum(mc)).max() > 2 * 1.63 / np.sqrt(n)


def test_propagators_share_one_protocol():
    k = TransitionKernel(**BL)
    grid = uniform_grid(-3, 6, 120)
    P = _pdf(grid)
    ck, me = ChapmanKolmogorov(k, grid), MasterEquation(k, grid)
    dense = ChapmanKolmogorov(k, grid, method="dense")
    for prop in (ck, me, dense):
        assert isinstance(prop, Propagator)
        out = prop.propagate(P, [0.01, 0.02], rescale=True)
        ref = prop.rescale(prop.step(prop.rescale(prop.step(P, 0.01).P, 1 / 1.01).P, 0.02).P,
                           1 / 1.02)
        np.testing.assert_allclose(out.P, ref.P, atol=1e-14)
        assert out.total == pytest.approx(1.0, abs=1e-12) and out.info["n_steps"] == 2
    np.testing.assert_allclose(ck.step(P, 0.01).P, dense.step(P, 0.01).P, atol=1e-10)
    np.testing.assert_allclose(ck.rescale(P, 0.9).P, dense.rescale(P, 0.9).P, atol=1e-14)
    with pytest.raises(ValueError, match="uniform grid"):
        ChapmanKolmogorov(k, np.r_[grid[:-1], grid[-1] + 0.5], method="fft")
    with pytest.raises(ValueError, match="method"):
        ChapmanKolmogorov(k, grid, method="fast")


def test_grid_path_prediction_agrees_with_monte_carlo():
    """A compression path on a fine grid (M ~ 4000, dense would be 16 M entries) against the
    grid-free Monte Carlo propagation with the same kernel."""
    k = TransitionKernel(**BL)
    grid = uniform_grid(-5, 8, 4000)
    rng = np.random.default_rng(2)
    xi = np.concatenate([0.05 + rng.exponential(1.0, 100_000), -0.05 - rng.exponential(0.7, 100_000)])
    phis = 0.86 + 1e-3 * np.arange(6)
    pred = propagate_path(ChapmanKolmogorov(k, grid), histogram_masses(xi, grid)[0], phis, 0.84)
    mc = monte_carlo_path(k, xi, phis, 0.84, rng=3)
    for P, x in zip(pred.P, mc):
        Pm = histogram_masses(x, grid)[0]
        assert np.abs(np.cumsum(P) - np.cumsum(Pm)).max() < 6e-3
    z_mc = 6.0 * np.mean(mc[-1] > 0)
    assert pred.Z[-1] == pytest.approx(z_mc, abs=0.01)


def test_master_equation_poisson_series_equals_expm_of_the_generator():
    """ME with reference step h: the Poisson sum of O(M log M) CK steps = expm_multiply of
    the dense generator (M(h) - I)/h."""
    k = TransitionKernel(**{**BL, "q_v": 2.2})           # q > 2: only the h-generator exists
    grid = uniform_grid(-3, 6, 150)
    P = _pdf(grid)
    ref = MasterEquation(k, grid, h=0.02).integrate(P, 0.05)
    me = MasterEquation(k, grid, h=0.02, method="poisson")
    assert me._generator is None                        # no dense generator was built
    out = me.step(P, 0.05)
    np.testing.assert_allclose(out.P, ref.P, atol=1e-10, rtol=0)
    assert out.lost_low == pytest.approx(ref.lost_low, abs=1e-10)
    assert out.lost_high == pytest.approx(ref.lost_high, abs=1e-10)
    assert out.total == pytest.approx(1.0, abs=1e-13) and out.info["nfev"] > 2
    with pytest.raises(ValueError, match="needs a reference step"):
        MasterEquation(k, grid, method="poisson")
