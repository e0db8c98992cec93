import math

import numpy as np
import pytest

from granstoch import Scene, UnstableTimeStepError


def test_presets_match_the_paper():
    bl, bn, pl, pn = (Scene.preset(k) for k in ("BL", "BN", "PL", "PN"))
    assert bl.n == bn.n == 8192 and bl.counts == (4096, 4096)
    assert bl.diameters[1] / bl.diameters[0] == pytest.approx(1.4)
    assert bl.mu == 0 and bn.mu == 0.5 and pl.mu == 0 and pn.mu == 0.5
    assert pl.n == 1872 and pl.counts == (807, 434, 414, 217)
    assert pl.diameters == (0.3, 0.6, 0.8, 1.0)
    assert not bl.frictional and pn.frictional
    assert bl.relaxer_eff == "fire" and bn.relaxer_eff == "damped"


def test_contact_law_defaults_by_hand():
    s = Scene(k_n=2.0, mass=1.0, restitution=0.3)
    assert s.k_t_eff == 1.0
    assert s.eta_t_eff == pytest.approx(s.eta_n_eff / 4)
    # damped oscillator of the reduced mass m/2: restitution exp(-eta/(2 m_r) t_c)
    mr = 0.5
    t_c = math.pi / math.sqrt(s.k_n / mr - (s.eta_n_eff / (2 * mr)) ** 2)
    assert s.t_contact == pytest.approx(t_c)
    assert math.exp(-s.eta_n_eff / (2 * mr) * t_c) == pytest.approx(0.3, rel=1e-12)
    assert s.dt_eff == pytest.approx(t_c / 50)
    assert s.dt_eff < s.dt_max


def test_peer_values_of_the_contact_law():
    # engine-facts note: LAMMPS gamma_n = 1.01217 (times m_eff = 1/2) gives e = 0.3, t_c = 2.379
    s = Scene()
    assert 2 * s.eta_n_eff == pytest.approx(1.01217, abs=1e-5)
    assert s.t_contact == pytest.approx(2.379, abs=1e-3)


@pytest.mark.parametrize("n", [2, 7, 100, 1001])
def test_counts_sum_and_radii_mean_diameter(n):
    s = Scene.preset("PL", n=n)
    assert sum(s.counts) == n
    r = s.sample_radii(np.random.default_rng(1))
    assert r.shape == (n,)
    assert 2 * r.mean() == pytest.approx(1.0)


def test_sample_radii_reproducible():
    s = Scene.preset("BL", n=64)
    a = s.sample_radii(np.random.default_rng(5))
    b = s.sample_radii(np.random.default_rng(5))
    assert np.array_equal(a, b)


@pytest.mark.parametrize("kw, match", [
    (dict(n=1), "n must be >= 2, got 1"),
    (dict(mu=-0.1), "mu must be finite and >= 0, got -0.1"),
    (dict(k_n=-1.0), "k_n must be finite and > 0, got -1.0"),
    (dict(k_n=float("nan")), "k_n"),
    (dict(tol=0.0), "tol"),
    (dict(diameters=(1.0, -1.0)), "diameters"),
    (dict(fractions=(0.5, 0.6)), "sum to 1"),
    (dict(restitution=1.5), "restitution"),
    (dict(relaxer="magic"), "relaxer"),
])
def test_bad_scene_values_are_named(kw, match):
    with pytest.raises(ValueError, match=match):
        Scene(**kw)


def test_unstable_dt_raises():
    s = Scene()
    with pytest.raises(UnstableTimeStepError, match="dt = 1.0 exceeds"):
        Scene(dt=1.0)
    assert isinstance(UnstableTimeStepError("x"), ValueError)
    Scene(dt=0.9 * s.dt_max)  # below the limit is fine


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset 'XX'"):
        Scene.preset("XX")


def test_dict_and_json_round_trip():
    s = Scene.preset("PN", n=100, seed=7, dt=0.01)
    assert Scene.from_dict(s.to_dict()) == s
    assert Scene.from_json(s.to_json()) == s
    with pytest.raises(ValueError, match="unknown Scene fields"):
        Scene.from_dict({"bogus": 1})


# ---------------------------------------------------------------- review fixes
def _amplification_radius(omega, zeta, dt):
    """Spectral radius of one velocity-Verlet step of x'' = -omega^2 x - 2 zeta omega v
    with the dashpot evaluated at the half-step velocity (the kernel's scheme), written
    out by hand on the state (x, v, a)."""
    c, h = 2 * zeta * omega, dt / 2
    m = np.zeros((3, 3))
    for k in range(3):
        x, v, a = np.eye(3)[k]
        vh = v + h * a
        x2 = x + dt * vh
        a2 = -omega ** 2 * x2 - c * vh
        m[:, k] = [x2, vh + h * a2, a2]
    return np.abs(np.linalg.eigvals(m)).max()


@pytest.mark.parametrize("kw", [dict(restitution=1.0), dict(), dict(restitution=0.05),
                                dict(eta_n=1.1, mass=0.7)])
def test_dt_max_is_the_verlet_threshold_of_the_fastest_damped_mode(kw):
    s = Scene(**kw)
    # fastest mode of the Gershgorin bound (Z = 8), damping ratio from C = (eta/k) K
    omega = math.sqrt(2 * 8 * s.k_n / s.mass)
    zeta = s.eta_n_eff * omega / (2 * s.k_n)
    assert _amplification_radius(omega, zeta, 0.995 * s.dt_max) <= 1 + 1e-12
    assert _amplification_radius(omega, zeta, 1.005 * s.dt_max) > 1 + 1e-4
    # damping lowers the limit; a lighter particle too (dt ~ sqrt(m) without damping)
    assert s.dt_max <= Scene(restitution=1.0, mass=s.mass).dt_max
    und = Scene(restitution=1.0)
    assert und.dt_limit(0.25) == pytest.approx(0.5 * und.dt_limit(1.0), rel=1e-12)
    assert s.dt_limit(damped=False) == pytest.approx(2 / omega, rel=1e-12)


def test_damped_dt_check_at_construction():
    s = Scene()
    assert s.dt_max < s.dt_limit(damped=False)
    with pytest.raises(UnstableTimeStepError, match="dt"):
        Scene(dt=0.5 * (s.dt_max + s.dt_limit(damped=False)))   # was accepted before


def test_default_dt_stays_below_the_limit_near_critical_damping():
    s = Scene(eta_n=1.4)         # t_c / 50 = 0.31 would exceed dt_max = 0.087
    assert s.t_contact / 50 > s.dt_max
    assert s.dt_eff == pytest.approx(0.5 * s.dt_max, rel=1e-12)
    assert Scene().dt_eff == pytest.approx(Scene().t_contact / 50, rel=1e-12)


def test_seed_and_overdamping_rejected():
    with pytest.raises(ValueError, match="seed must be >= 0, got -1"):
        Scene(seed=-1)
    crit = 2 * math.sqrt(1.0 * 0.5)       # 2 sqrt(k_n m_r), m_r = m / 2
    Scene(eta_n=0.99 * crit)
    for eta in (crit, 10.0):
        with pytest.raises(ValueError, match="eta_n"):
            Scene(eta_n=eta)


def test_sample_radii_random_argument():
    # None, an int seed or a Generator (numpy's default_rng convention); nothing else
    with pytest.raises(TypeError, match="rng"):
        Scene(n=4).sample_radii("3")
    s = Scene(n=40, seed=1)
    assert np.array_equal(s.sample_radii(3), s.sample_radii(np.random.default_rng(3)))


def test_reduced_scene():
    # the same system with k_n = m = 1: stiffness ratios, restitution, time in sqrt(m/k_n)
    s = Scene(k_n=1e3, mass=0.3, mu=0.5, k_t=200.0, eta_t=0.05)
    r = s.reduced()
    assert (r.k_n, r.mass, r.mu, r.tol, r.restitution) == (1.0, 1.0, 0.5, s.tol, 0.3)
    assert r.k_t_eff == pytest.approx(0.2, rel=1e-15)
    assert r.eta_t_eff == pytest.approx(0.05 / math.sqrt(300.0), rel=1e-15)
    assert r.eta_n_eff == pytest.approx(s.eta_n_eff / math.sqrt(300.0), rel=1e-12)
    assert r.t_contact == pytest.approx(s.t_contact / s.time_scale, rel=1e-12)
    assert Scene().reduced() == Scene()
    # a time step at the stability limit stays valid in reduced units
    t = Scene(k_n=1e3, mass=0.3)
    assert Scene(k_n=1e3, mass=0.3, dt=t.dt_max).reduced().dt <= t.reduced().dt_max
