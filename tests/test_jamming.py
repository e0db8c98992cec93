import numpy as np
import pytest

from granstoch.engine.jamming import estimate_phi_j


def test_exact_line_recovered():
    phi = np.array([0.85, 0.86, 0.9, 0.95])
    fit = estimate_phi_j(phi=phi, x_m=0.25 * (phi - 0.8458))
    assert fit.phi_j == pytest.approx(0.8458, abs=1e-12)
    assert fit.A == pytest.approx(0.25, rel=1e-12)
    assert fit.phi_j_err < 1e-10


def test_noisy_line_error_covers_truth():
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(200):
        phi = np.linspace(0.846, 0.9, 8)
        x = 0.25 * (phi - 0.8458) + rng.normal(0, 2e-4, phi.size)
        fit = estimate_phi_j(phi=phi, x_m=x)
        hits += abs(fit.phi_j - 0.8458) < fit.phi_j_err
    # a 1-sigma interval covers the truth about 68 % of the time (t with 6 dof: ~64 %)
    assert 0.55 < hits / 200 < 0.8


def test_gamma_and_error_propagation():
    fit = estimate_phi_j(phi=[0.85, 0.87, 0.9], x_m=[0.001, 0.006, 0.0135])
    g, err = fit.gamma(fit.phi_j + 4e-4, 4e-5)
    assert g == pytest.approx(0.1)
    assert err == pytest.approx(0.1 * fit.phi_j_err / 4e-4)
    with pytest.raises(ValueError, match="not above phi_J"):
        fit.gamma(fit.phi_j - 0.01, 1e-4)


def test_bad_data():
    with pytest.raises(ValueError, match="at least 2"):
        estimate_phi_j(phi=[0.85], x_m=[0.001])
    with pytest.raises(ValueError, match="does not grow"):
        estimate_phi_j(phi=[0.80, 0.82], x_m=[0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        estimate_phi_j(phi=[0.85, np.nan], x_m=[0.001, 0.002])


def test_bl_jamming_point_in_the_known_range():
    # bi-dispersed 1:1.4 disks jam near phi_J = 0.842 (O'Hern et al. 2003); the issue asks
    # for [0.835, 0.855].  Small N and 2 samples per target keep this to seconds.
    from granstoch import Scene, jamming_point

    fit = jamming_point(Scene.preset("BL", n=400, seed=3), x_targets=(2e-4, 5e-4, 1e-3, 2e-3),
                        samples=2)
    assert 0.835 <= fit.phi_j <= 0.855
    assert fit.phi_j_err < 5e-3
    # x_m is linear in phi: the amplitude is of order 0.1 to 1 sigma_bar
    assert 0.1 < fit.A < 1.0
