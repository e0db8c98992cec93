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
