"""Tests of granstoch.model.kernel: Eq. 11 <-> Student t, limits, sampling, validation, I/O."""
import dataclasses
import math

import h5py
import numpy as np
import pytest
from scipy import integrate, special, stats

from granstoch.errors import FileFormatError
from granstoch.model.kernel import TransitionKernel, nu_from_q, q_from_nu, q_gaussian
from granstoch.model.qgaussian import std_int_cdf0, std_partial_mean, std_positive_part_mean

BL = dict(q_c=1.13, q_v=1.39, V_c=0.3, V_v=1.22, A_c=0.39, B_c=0.81, B_v=1.32)


def eq11(x, q, V):
    """Seed Eq. 11 written out by hand: f(x) = [1 + x^2/(n V^2)]^(1/(1-q)) / c(q)."""
    n = (3 - q) / (q - 1)
    c = V * math.sqrt(n) * special.beta(0.5, n / 2)
    return (1 + x * x / (n * V * V)) ** (1 / (1 - q)) / c


@pytest.mark.parametrize("q", [1.05, 1.13, 1.39, 5 / 3, 2.0, 2.5, 2.95])
def test_eq11_is_student_t(q):
    x = np.linspace(-20, 20, 41)
    V = 0.7
    np.testing.assert_allclose(q_gaussian(q, V).pdf(x), eq11(x, q, V), rtol=1e-12)
    # the kernel density is (1/gamma) f(Xi/gamma) about the mean line (self-similar form)
    k = TransitionKernel(q_c=q, q_v=1.2, V_c=V, V_v=1.0, A_c=0.4, B_c=0.8, B_v=1.3)
    xi, g = 1.7, 0.03
    m = (0.4 * g + 1) * xi + 0.8 * g
    xa = m + g * x
    np.testing.assert_allclose(k.pdf(xa, xi, g), eq11(x, q, V) / g, rtol=1e-10)


def test_q_nu_maps():
    q = np.array([1.01, 1.5, 2.0, 2.9])
    np.testing.assert_allclose(q_from_nu(nu_from_q(q)), q, rtol=1e-14)
    assert nu_from_q(2.0) == 1.0  # Cauchy
    assert nu_from_q(5 / 3) == pytest.approx(2.0)


def test_gaussian_limit_is_smooth():
    x = np.linspace(-6, 6, 101)
    # one side of NU_GAUSS uses the t law, the other the normal law: no jump in between
    q_t, q_n = q_from_nu(0.9e6), q_from_nu(1.1e6)
    d_t, d_n = q_gaussian(q_t), q_gaussian(q_n)
    assert isinstance(d_n.dist, type(stats.norm))
    assert np.max(np.abs(d_t.cdf(x) - d_n.cdf(x))) < 1e-5
    np.testing.assert_allclose(q_gaussian(1 + 1e-12).pdf(x), stats.norm.pdf(x), rtol=1e-12)


def test_heavy_tail_limit_normalised():
    # q -> 3-: barely normalisable; density still integrates to one
    d = q_gaussian(2.98, 1.0)
    tot = integrate.quad(d.pdf, -np.inf, np.inf, limit=500)[0]
    assert tot == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("nu", [0.3, 1.0, 1.0 + 1e-9, 1.0 - 1e-9, 3.0, 40.0, 2e7])
def test_integrated_cdf_closed_form(nu):
    """I0(u) = int_0^u G and J(u) = int_0^u z f against quadrature (independent)."""
    G = (lambda z: stats.norm.cdf(z)) if nu > 1e6 else (lambda z: stats.t.cdf(z, nu))
    f = (lambda z: stats.norm.pdf(z)) if nu > 1e6 else (lambda z: stats.t.pdf(z, nu))
    for u in (-30.0, -2.0, -0.1, 0.0, 0.5, 3.0, 25.0):
        ref = integrate.quad(G, 0, u, limit=200, epsabs=1e-13)[0]
        assert std_int_cdf0(u, nu) == pytest.approx(ref, rel=1e-8, abs=1e-11)
        refj = integrate.quad(lambda z: z * f(z), 0, u, limit=200, epsabs=1e-13)[0]
        assert std_partial_mean(u, nu) == pytest.approx(refj, rel=1e-8, abs=1e-11)
    if nu > 1.01:
        for u in (-3.0, 0.0, 2.0):
            ref = integrate.quad(lambda z: (u + z) * f(z), -u, np.inf, limit=200)[0]
            assert std_positive_part_mean(u, nu) == pytest.approx(ref, rel=1e-7)
    else:
        if nu <= 1.0:
            with pytest.raises(ValueError):
                std_positive_part_mean(0.0, nu)


def test_mean_width_branches():
    k = TransitionKernel(**BL, a_v=0.1)
    g = 0.01
    xi = np.array([-2.0, 0.0, 1e-9, 3.0])
    exp_mean = np.array([(1 + 0.1 * g) * -2 + 1.32 * g, 1.32 * g, (1 + 0.39 * g) * 1e-9 + 0.81 * g,
                         (1 + 0.39 * g) * 3 + 0.81 * g])
    np.testing.assert_allclose(k.mean(xi, g), exp_mean, rtol=1e-15)
    np.testing.assert_allclose(k.width(xi, g), [1.22 * g, 1.22 * g, 0.3 * g, 0.3 * g])


def test_cdf_matches_integrated_pdf():
    k = TransitionKernel(**BL)
    for xi in (-1.0, 0.8):
        for xa in (-1.5, 0.7, 0.9):
            ref = integrate.quad(lambda y: k.pdf(y, xi, 0.05), -np.inf, xa, limit=200)[0]
            assert k.cdf(xa, xi, 0.05) == pytest.approx(ref, abs=1e-9)


def test_sampling_follows_cdf_and_is_reproducible():
    k = TransitionKernel(**BL)
    g = 0.02
    for xi in (-0.7, 1.3):
        x = np.full(20000, xi)
        y = k.sample(x, g, np.random.default_rng(5))
        res = stats.kstest(y, lambda v: k.cdf(v, xi, g))
        assert res.pvalue > 1e-3
        np.testing.assert_array_equal(y, k.sample(x, g, np.random.default_rng(5)))


def test_affine_kernel_is_exact_shift():
    k = TransitionKernel.affine(1.3)
    assert k.is_affine
    xi = np.linspace(-3, 3, 13)
    np.testing.assert_array_equal(k.sample(xi, 0.01, np.random.default_rng(0)), xi + 1.3 * 0.01)
    assert k.cdf(0.5 + 0.013 - 1e-12, 0.5, 0.01) == 0.0
    assert k.cdf(0.5 + 0.013, 0.5, 0.01) == 1.0
    with pytest.raises(ValueError, match="delta"):
        k.pdf(0.5, 0.5, 0.01)


@pytest.mark.parametrize("kw, match", [
    (dict(q_c=1.0), "q_c must be in \\(1, 3\\)"),
    (dict(q_v=3.0), "q_v must be in"),
    (dict(V_c=-0.1), "V_c must be >= 0"),
    (dict(B_v=float("nan")), "B_v must be finite"),
])
def test_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        TransitionKernel(**{**BL, **kw})


def test_validation_types_and_gamma():
    with pytest.raises(TypeError, match="A_c"):
        TransitionKernel(**{**BL, "A_c": "x"})
    k = TransitionKernel(**BL)
    with pytest.raises(ValueError, match="gamma must be > 0"):
        k.pdf(1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="gamma"):
        k.cdf(1.0, 1.0, -1.0)
    with pytest.raises(TypeError, match="rng"):
        k.sample([1.0], 0.1, "3")
    # an int seed is accepted (numpy's default_rng convention) and reproducible
    assert k.sample([1.0, -1.0], 0.1, 3).tolist() == k.sample([1.0, -1.0], 0.1, 3).tolist()
    neg = TransitionKernel(**{**BL, "A_c": -2.0})
    with pytest.raises(ValueError, match="slope"):
        neg.branch("c", 0.6)


def test_kernel_is_frozen_and_hashable():
    k = TransitionKernel(**BL, a_v=-0.02)
    with pytest.raises(dataclasses.FrozenInstanceError):
        k.q_c = 1.5
    k2 = TransitionKernel(**BL, a_v=-0.02)
    assert k == k2 and hash(k) == hash(k2) and len({k, k2}) == 1
    assert TransitionKernel(**BL, a_v=0.01) != k
    assert {k: 1}[dataclasses.replace(k)] == 1


def test_legacy_version_1_kernel_file_is_read(tmp_path):
    k = TransitionKernel(**BL)
    path = tmp_path / "old.h5"
    with h5py.File(path, "w") as fh:      # what granstoch wrote before fileio existed
        fh.attrs["schema"] = "granstoch.kernel"
        fh.attrs["schema_version"] = 1
        for name, v in k.to_dict().items():
            fh.attrs[name] = v
    assert TransitionKernel.load(path) == k


def test_dict_and_hdf5_roundtrip(tmp_path):
    k = TransitionKernel(**BL, a_v=-0.02)
    assert TransitionKernel.from_dict(k.to_dict()) == k
    assert "q_c=1.13" in repr(k) and "a_v=-0.02" in repr(k)
    with pytest.raises(ValueError, match="unknown"):
        TransitionKernel.from_dict({**k.to_dict(), "zz": 1})
    path = tmp_path / "k.h5"
    with h5py.File(path, "w") as fh:
        k.save(fh.create_group("model"))
        fh.create_group("foreign").attrs["schema"] = "granstoch.packing"
        g = fh.create_group("future")
        k.save(g)
        g.attrs["schema_version"] = 99
    with h5py.File(path, "r") as fh:
        assert TransitionKernel.load(fh["model"]) == k
        with pytest.raises(FileFormatError, match="not a .granstoch.kernel"):
            TransitionKernel.load(fh["foreign"])
        with pytest.raises(FileFormatError, match="schema_version"):
            TransitionKernel.load(fh["future"])
    p2 = tmp_path / "k2.h5"
    k.save(p2)
    assert TransitionKernel.load(p2) == k
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(FileFormatError):
        TransitionKernel.load(tmp_path / "junk.h5")


# ---- review fixes: validation of arguments and of stored files ---------------------------
@pytest.mark.parametrize("bad", ["a", None, [1.2, 1.3]])
def test_q_must_be_a_number_named(bad):
    with pytest.raises(TypeError, match="q_c"):
        TransitionKernel(**{**BL, "q_c": bad})


@pytest.mark.parametrize("q", [1.0, 3.0, 0.5, float("nan")])
def test_nu_from_q_outside_range_raises(q):
    with pytest.raises(ValueError, match=r"q must be in \(1, 3\)"):
        nu_from_q(q)
    with pytest.raises(ValueError, match=r"q must be in \(1, 3\)"):
        nu_from_q([1.5, q])
    # hand values inside the range: nu(5/3) = 2, nu(2) = 1
    np.testing.assert_allclose(nu_from_q([5 / 3, 2.0]), [2.0, 1.0])


def test_non_increasing_mean_line_raises_everywhere():
    # A_c = -1, gamma = 2: slope 1 + A_c gamma = -1 <= 0 (hand value)
    k = TransitionKernel(**{**BL, "A_c": -1.0})
    rng = np.random.default_rng(0)
    for call in (lambda: k.pdf(1.0, 0.5, 2.0), lambda: k.cdf(1.0, 0.5, 2.0),
                 lambda: k.sample([0.5, -0.5], 2.0, rng), lambda: k.mean(0.5, 2.0),
                 lambda: k.mean([-0.5, 0.5], [0.1, 2.0])):
        with pytest.raises(ValueError, match=r"gamma=2\.0 makes the c-branch.*slope -1\.0"):
            call()
    # the v branch is untouched by A_c: a source xi <= 0 is fine at the same gamma
    assert k.mean(-0.5, 2.0) == pytest.approx(-0.5 + BL["B_v"] * 2.0)
    kv = TransitionKernel(**BL, a_v=-1.0)
    with pytest.raises(ValueError, match="v-branch"):
        kv.cdf(0.0, -0.5, 2.0)


def test_non_finite_xi_raises_naming_index():
    k = TransitionKernel(**BL)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"xi must be finite, got nan"):
        k.pdf(0.3, np.nan, 0.1)
    with pytest.raises(ValueError, match=r"xi must be finite, got nan at index 0"):
        k.sample([np.nan, 1.0], 0.1, rng)
    with pytest.raises(ValueError, match=r"xi must be finite, got inf at index 2"):
        k.sample([0.1, 1.0, np.inf], 0.1, rng)
    with pytest.raises(ValueError, match=r"xi_after must be finite, got nan at index 1"):
        k.cdf([0.1, np.nan], 0.5, 0.1)
    from granstoch.model.statistics import synthetic_transitions
    with pytest.raises(ValueError, match=r"xi must be finite, got nan at index 3"):
        synthetic_transitions(k, [0.1, 0.2, -0.1, np.nan], 0.05, rng)


@pytest.mark.parametrize("attr, value", [("q_c", "abc"), ("V_c", "x"), ("schema_version", "x"),
                                         ("q_v", 7.0)])
def test_load_corrupt_attributes_is_file_format_error(tmp_path, attr, value):
    path = tmp_path / "k.h5"
    with h5py.File(path, "w") as fh:
        TransitionKernel(**BL).save(fh)
        fh.attrs[attr] = value
    with h5py.File(path, "r") as fh:
        with pytest.raises(FileFormatError):
            TransitionKernel.load(fh)
    with pytest.raises(FileFormatError):
        TransitionKernel.load(path)
