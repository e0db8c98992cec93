"""Tests of the before/after bookkeeping of a compression step.

"Before/after" states are built here (the engine is not needed): exact affine deformations
(radii scaled with positions fixed; or the box and positions scaled), a uniform dilation
of everything (an exact symmetry of the triangulation), and small random displacements
across the box boundary compared with brute-force unwrapped distances.
"""

import math
import types

import h5py
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial import Delaunay

import _configs  # noqa: E402  (shared with test_triangulation)
from granstoch.errors import FileFormatError
from granstoch.geometry.transitions import CC, CV, VC, VV, Transitions
from granstoch.geometry.triangulation import Triangulation


def state(pos, r, box, **extra):
    return types.SimpleNamespace(positions=np.asarray(pos), radii=np.asarray(r), box=box,
                                 **extra)


def dense_config(seed, n=150, ratio=1.4, phi=0.86):
    """Random centres with radii giving area fraction phi (many contacts and virtuals)."""
    rng = np.random.default_rng(seed)
    r = 0.5 * np.where(rng.random(n) < 0.5, 1.0, ratio)
    box = math.sqrt(math.pi * np.sum(r * r) / phi)
    return rng.random((n, 2)) * box, r, box


def packing_like(seed, n=120, ratio=1.4, phi=0.45, inflate=1.1):
    """Non-overlapping disks by random sequential addition, radii then inflated: small
    overlaps and gaps, as in a real packing."""
    return _configs.packing_like(seed, n=n, ratio=ratio, phi=phi, inflate=inflate)


def phi_of(r, box):
    return math.pi * np.sum(r * r) / box ** 2


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([1e-6, 1e-4, 1e-2]))
def test_radius_scaling_is_affine_up_to_neglected_terms(seed, dphi):
    pos, r, box = packing_like(seed % 1000) if seed % 2 else dense_config(seed)
    phi = phi_of(r, box)
    u = dphi / phi
    after = state(pos, r * math.sqrt(1.0 + u), box)
    tr = Transitions.from_compression(state(pos, r, box), after, dphi=dphi)
    x = tr.overlaps
    # x' - x_aff = (x + D)(s - 1 - u/2) + x u/2 with 0 >= s - 1 - u/2 >= -u^2/8
    bound = (np.abs(x) * u / 2 + (x + tr.lengths) * u * u / 8 + 1e-13 * tr.lengths) / tr.x_bar
    dev = np.abs(tr.xi_after - tr.xi_affine)
    assert np.all(dev <= bound)
    # where |x| << D (as in a packing) the neglected terms are far below the affine shift,
    # so the test resolves it
    shift = tr.lengths * dphi / (2 * phi) / tr.x_bar
    small = np.abs(x) < 0.02 * tr.lengths
    if seed % 2:
        # the packing-like configurations must give the check something to resolve
        # (the fewest over all 500 seeds of packing_like is 9 such edges)
        assert small.sum() >= 5
    assert np.all(bound[small] < 0.05 * shift[small])
    np.testing.assert_allclose(tr.xi_affine - tr.xi, shift, rtol=1e-9, atol=1e-12)
    # default dphi is phi_after - phi_before (here identical up to round-off)
    tr2 = Transitions.from_compression(state(pos, r, box), after)
    assert math.isclose(tr2.dphi, dphi, rel_tol=1e-9)


def test_box_scaling_is_affine_up_to_second_order():
    pos, r, box = dense_config(5)
    phi = phi_of(r, box)
    dphi = 1e-3
    lam = (1.0 + dphi / phi) ** -0.5
    after = state(pos * lam, r, box * lam)
    tr = Transitions.from_compression(state(pos, r, box), after)
    assert math.isclose(tr.dphi, dphi, rel_tol=1e-9)
    u = dphi / phi
    # x' - x_aff = D (1 - lam - u/2), |1 - lam - u/2| <= 3 u^2 / 8
    bound = (3 * u * u / 8 * tr.lengths + 1e-12 * tr.lengths) / tr.x_bar
    assert np.all(np.abs(tr.xi_after - tr.xi_affine) <= bound)
    assert np.array_equal(tr.edge_shifts_after, tr.edge_shifts)


def test_uniform_dilation_changes_nothing_but_scale():
    # scaling positions, radii and box together maps the power diagram onto itself
    pos, r, box = dense_config(6)
    lam = 1.3
    tr = Transitions.from_compression(state(pos, r, box), state(pos * lam, r * lam, box * lam))
    assert tr.n_flipped == 0
    np.testing.assert_allclose(tr.overlaps_after, lam * tr.overlaps, rtol=1e-9, atol=1e-12)
    assert np.array_equal(tr.kind, np.where(tr.overlaps > 0, CC, VV))
    assert tr.dphi == pytest.approx(0.0, abs=1e-14)


def test_identity_step():
    pos, r, box = dense_config(1)
    tri = Triangulation.from_arrays(pos, r, box)
    tr = Transitions.from_compression(state(pos, r, box), state(pos, r, box),
                                      triangulation=tri)
    assert tr.n_flipped == 0
    np.testing.assert_array_equal(tr.xi_after, tr.xi)
    np.testing.assert_array_equal(tr.xi_affine, tr.xi)
    assert math.isclose(tr.x_bar, np.mean(tri.overlaps[tri.overlaps > 0]), rel_tol=1e-15)
    assert math.isclose(np.mean(tr.xi[tr.xi > 0]), 1.0, rel_tol=1e-12)


def periodic_delaunay_edges(pos, box):
    shifts = np.array([(a, b) for a in range(-2, 3) for b in range(-2, 3)])
    n = len(pos)
    pts = (pos[None] + shifts[:, None, :] * box).reshape(-1, 2)
    ids = np.tile(np.arange(n), len(shifts))
    sh = np.repeat(shifts, n, axis=0)
    central = np.repeat(np.all(shifts == 0, axis=1), n)
    out = set()
    for simplex in Delaunay(pts).simplices:
        for a, b in ((0, 1), (1, 2), (2, 0)):
            u, v = simplex[a], simplex[b]
            if central[u] or central[v]:
                i, j = ids[u], ids[v]
                d = tuple(int(t) for t in sh[v] - sh[u])
                out.add((i, j, d) if i < j else (j, i, (-d[0], -d[1])))
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_random_displacements_across_the_boundary(seed):
    rng = np.random.default_rng(seed)
    n = 120
    r = np.full(n, 0.5)  # equal radii: ordinary Delaunay is the independent reference
    box = math.sqrt(math.pi * np.sum(r * r) / 0.85)
    pos = rng.random((n, 2)) * box
    pos[:10, 0] = rng.uniform(0.0, 0.02, 10)  # these will cross x = 0
    disp = rng.normal(0.0, 0.05, (n, 2))
    disp[:10, 0] = -0.05
    after_pos = np.mod(pos + disp, box)
    r2 = r * 1.001
    tr = Transitions.from_compression(state(pos, r, box), state(after_pos, r2, box),
                                      phi_j=0.84)
    i, j = tr.edges[:, 0], tr.edges[:, 1]
    # brute force with the unwrapped displacement
    d = pos[j] + disp[j] + tr.edge_shifts * box - pos[i] - disp[i]
    expect = r2[i] + r2[j] - np.hypot(d[:, 0], d[:, 1])
    np.testing.assert_allclose(tr.overlaps_after, expect, atol=1e-11)
    np.testing.assert_allclose(tr.xi_after, expect / tr.x_bar, rtol=1e-9, atol=1e-9)
    crossed = np.isin(i, np.arange(10)) ^ np.isin(j, np.arange(10))
    assert np.any(np.any(tr.edge_shifts_after != tr.edge_shifts, axis=1) & crossed)
    # kinds from the signs
    c0, c1 = tr.overlaps > 0, expect > 0
    assert np.array_equal(tr.kind == CC, c0 & c1)
    assert np.array_equal(tr.kind == VV, ~c0 & ~c1)
    assert np.array_equal(tr.kind == CV, c0 & ~c1)
    assert np.array_equal(tr.kind == VC, ~c0 & c1)
    # flips against scipy's Delaunay of the wrapped final configuration
    ref = periodic_delaunay_edges(np.mod(after_pos, box), box)
    keys = [(int(a), int(b), (int(s[0]), int(s[1])))
            for (a, b), s in zip(tr.edges, tr.edge_shifts_after)]
    assert np.array_equal(tr.flipped, np.array([k not in ref for k in keys]))
    assert 0 < tr.n_flipped < tr.n_edges
    # gamma and phi bookkeeping
    phi = phi_of(r, box)
    assert math.isclose(tr.phi, phi) and math.isclose(tr.phi_after, phi_of(r2, box))
    assert math.isclose(tr.gamma, (phi_of(r2, box) - phi) / (phi - 0.84), rel_tol=1e-12)
    kept = tr.without_flips()
    assert kept.n_edges == tr.n_edges - tr.n_flipped and kept.n_flipped == 0
    assert sum(tr.counts().values()) == tr.n_edges


def test_phi_attribute_is_used():
    pos, r, box = dense_config(2)
    before = state(pos, r, box, phi=0.9)
    after = state(pos, r * 1.01, box, phi=0.91)
    tr = Transitions.from_compression(before, after, phi_j=0.8)
    assert tr.phi == 0.9 and math.isclose(tr.dphi, 0.01)
    assert math.isclose(tr.gamma, 0.01 / 0.1)


def test_bad_inputs():
    pos, r, box = dense_config(3)
    before = state(pos, r, box)
    with pytest.raises(ValueError, match="N=149"):
        Transitions.from_compression(before, state(pos[:-1], r[:-1], box))
    with pytest.raises(ValueError, match=r"phi_j must be finite and < phi"):
        Transitions.from_compression(before, before, phi_j=0.99)
    with pytest.raises(TypeError, match="no 'box'"):
        Transitions.from_compression(before, types.SimpleNamespace(positions=pos, radii=r))
    other = Triangulation.from_arrays(pos + 0.1, r, box)
    with pytest.raises(ValueError, match="does not belong"):
        Transitions.from_compression(before, before, triangulation=other)
    g = np.arange(6.0)
    sparse = state(np.column_stack([np.repeat(g, 6), np.tile(g, 6)]), np.full(36, 0.1), 6.0)
    with pytest.raises(ValueError, match="no contact edges"):
        Transitions.from_compression(sparse, sparse)


def make_transitions(phi_j=0.8):
    pos, r, box = dense_config(4, n=80)
    rng = np.random.default_rng(0)
    after = state(np.mod(pos + rng.normal(0, 0.03, pos.shape), box), r * 1.001, box)
    return Transitions.from_compression(state(pos, r, box), after, phi_j=phi_j)


@pytest.mark.parametrize("phi_j", [0.8, None])
def test_hdf5_roundtrip(tmp_path, phi_j):
    tr = make_transitions(phi_j)
    path = tmp_path / "t.h5"
    tr.save(path, group="/steps/0")
    with h5py.File(path, "a") as fh:
        g = fh.create_group("other")
        tr.save(g)
        assert g.attrs["schema"] == "granstoch.transitions"
        assert int(g.attrs["schema_version"]) == 2
    for back in (Transitions.load(path, group="/steps/0"),):
        with h5py.File(path, "r") as fh:
            for t2 in (back, Transitions.load(fh["other"])):
                for name in ("edges", "edge_shifts", "edge_shifts_after", "xi", "xi_affine",
                             "xi_after", "kind", "flipped", "lengths", "overlaps"):
                    assert np.array_equal(getattr(t2, name), getattr(tr, name)), name
                assert t2.kind.dtype == np.int8
                np.testing.assert_equal(
                    (t2.x_bar, t2.dphi, t2.phi, t2.phi_j, t2.gamma, t2.n, t2.max_displacement),
                    (tr.x_bar, tr.dphi, tr.phi, tr.phi_j, tr.gamma, tr.n, tr.max_displacement))


def test_load_rejects_foreign_and_truncated_groups(tmp_path):
    tr = make_transitions()
    path = tmp_path / "t.h5"
    tr.save(path, group="good")
    with h5py.File(path, "a") as fh:
        foreign = fh.create_group("foreign")
        foreign.attrs["schema"] = "granstoch.packing"
        foreign.attrs["schema_version"] = 1
        foreign.attrs["complete"] = True
        fh.copy("good", "truncated")
        del fh["truncated"]["xi_after"]
        fh.copy("good", "incomplete")
        fh["incomplete"].attrs["complete"] = False
        fh.copy("good", "badshape")
        del fh["badshape"]["kind"]
        fh["badshape"].create_dataset("kind", data=np.zeros(3, dtype=np.int8))
    for name in ("foreign", "truncated", "incomplete", "badshape", "missing"):
        with pytest.raises(FileFormatError):
            Transitions.load(path, group=name)
    with pytest.raises(FileFormatError):
        Transitions.load(tmp_path / "t.h5", group="/")
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(FileFormatError):
        Transitions.load(tmp_path / "junk.h5")


# ---- review fixes: validation on construction and load -------------------------------
def _kw(tr):
    from granstoch.geometry.transitions import _ARRAYS, _SCALARS
    kw = {name: np.array(getattr(tr, name)) for name in _ARRAYS}
    kw.pop("max_displacement", None)
    kw.update({name: getattr(tr, name) for name in _SCALARS})
    return kw


def _corrupt(kw, name, k, value):
    a = kw[name].copy()
    a[k] = value
    return {**kw, name: a}


def test_constructor_validates_arrays_and_scalars():
    tr = make_transitions()
    kw = _kw(tr)
    assert Transitions(**kw).n_edges == tr.n_edges          # the unmodified record is fine
    for name in ("xi", "xi_after", "overlaps", "overlaps_after", "lengths"):
        with pytest.raises(ValueError, match=rf"{name} must be finite, got nan at index 4"):
            Transitions(**_corrupt(kw, name, 4, np.nan))
    # xi_affine may be unknown (NaN), never infinite
    Transitions(**_corrupt(kw, "xi_affine", 4, np.nan))
    with pytest.raises(ValueError, match=r"xi_affine must be finite, got inf at index 4"):
        Transitions(**_corrupt(kw, "xi_affine", 4, np.inf))
    with pytest.raises(ValueError, match=r"kind codes .*got 9 at index 2"):
        Transitions(**_corrupt(kw, "kind", 2, 9))
    with pytest.raises(ValueError, match=rf"edges must hold particle ids in \[0, n={tr.n}\)"):
        Transitions(**_corrupt(kw, "edges", (1, 1), tr.n))
    with pytest.raises(ValueError, match="edges must hold particle ids"):
        Transitions(**_corrupt(kw, "edges", (0, 0), -1))
    with pytest.raises(ValueError, match="edges must hold integers"):
        Transitions(**{**kw, "edges": kw["edges"] + 0.5})
    for bad in (-1.0, 0.0, np.nan):
        with pytest.raises(ValueError, match="x_bar"):
            Transitions(**{**kw, "x_bar": bad})
    with pytest.raises(ValueError, match="x_bar must be a real number"):
        Transitions(**{**kw, "x_bar": "a"})
    with pytest.raises(ValueError, match="box"):
        Transitions(**{**kw, "box": -2.0})
    with pytest.raises(ValueError, match="gamma"):
        Transitions(**{**kw, "gamma": np.inf})


@pytest.mark.parametrize("what", ["xi_nan", "kind_9", "x_bar_neg", "ids_out", "x_bar_str",
                                  "n_str", "gamma_str"])
def test_load_rejects_corrupt_content(tmp_path, what):
    tr = make_transitions()
    path = tmp_path / "t.h5"
    tr.save(path, group="g")
    with h5py.File(path, "a") as fh:
        g = fh["g"]
        if what == "xi_nan":
            g["xi"][...] = np.nan
        elif what == "kind_9":
            g["kind"][...] = 9
        elif what == "x_bar_neg":
            g.attrs["x_bar"] = -1.0
        elif what == "ids_out":
            g["edges"][0, 1] = tr.n + 5
        elif what == "x_bar_str":
            g.attrs["x_bar"] = "a"
        elif what == "n_str":
            g.attrs["n"] = "many"
        else:
            g.attrs["gamma"] = "x"
        del g.attrs["checksum"]  # unverified (pre-checksum) file: content checks still bite
    with pytest.raises(FileFormatError, match="corrupt transitions group"):
        Transitions.load(path, group="g")


# ---- the one edge-data record: EdgeKind, from_arrays, trees, phi_j, displacement ---------
def test_edge_kind_is_one_enum():
    from granstoch.geometry import EdgeKind, KIND_NAMES
    from granstoch.model import statistics
    assert [int(k) for k in (CC, VV, CV, VC)] == [0, 1, 2, 3]
    assert CC is EdgeKind.CC and statistics.CV is EdgeKind.CV
    assert KIND_NAMES == ("CC", "VV", "CV", "VC")


def test_from_arrays_derives_kind_and_gamma():
    xi = np.array([1.0, 0.5, -0.2, -1.0, 0.3])
    xa = np.array([1.1, -0.1, 0.2, -0.9, 0.4])
    tr = Transitions.from_arrays(xi, xa, dphi=1e-3, phi=0.86, phi_j=0.84)
    assert tr.kind.tolist() == [0, 2, 3, 1, 0] and tr.kind.dtype == np.int8
    assert tr.gamma == pytest.approx(1e-3 / 0.02, rel=1e-12)
    assert tr.counts() == {"CC": 2, "VV": 1, "CV": 1, "VC": 1}
    assert tr.n is None and tr.edges is None and not tr.flipped.any()
    assert np.isnan(tr.xi_affine).all() and np.isnan(tr.max_displacement)
    assert Transitions.from_arrays(xi, xa, gamma=0.25, phi_j=0.84, phi=0.86).gamma == 0.25
    assert np.isnan(Transitions.from_arrays(xi, xa).gamma)
    with pytest.raises(ValueError, match="phi_j must be finite and < phi"):
        Transitions.from_arrays(xi, xa, dphi=1e-3, phi=0.8, phi_j=0.84)
    with pytest.raises(ValueError, match=r"xi must be finite, got inf at index 1"):
        Transitions.from_arrays([0.0, np.inf], [0.0, 1.0])
    with pytest.raises(ValueError, match="frozen|cannot assign|read-only"):
        tr.xi[0] = 3.0
    with pytest.raises(AttributeError):
        tr.gamma = 1.0


def test_tree_roundtrip_is_exact_and_with_phi_j_recomputes_gamma():
    tr = make_transitions(phi_j=None)
    assert np.isnan(tr.gamma) and np.isnan(tr.phi_j)
    tree = tr.to_tree()
    assert all(isinstance(v, (np.ndarray, int, float)) for v in tree.values())
    back = Transitions.from_tree(tree)
    for name, v in tree.items():
        np.testing.assert_array_equal(getattr(back, name), v)
        assert type(getattr(back, name)) is type(v)
    with pytest.raises(ValueError, match="unknown Transitions fields"):
        Transitions.from_tree({**tree, "zz": 1})
    tj = tr.with_phi_j(0.8)
    assert tj.gamma == tr.dphi / (tr.phi - 0.8) and tj.phi_j == 0.8
    assert tj.xi is tr.xi                     # same (read-only) edge arrays
    syn = Transitions.from_arrays([1.0, -1.0], [1.0, -1.0], gamma=0.1)
    np.testing.assert_equal(Transitions.from_tree(syn.to_tree()).to_tree(), syn.to_tree())


def test_max_displacement_is_the_largest_non_affine_move():
    pos, r, box = dense_config(4, n=80)
    s = 1.002
    after_pos = pos * s
    after_pos[7] += [0.03, -0.04]            # one particle moves 0.05 off the affine map
    after_pos[11, 0] = after_pos[11, 0] + 0.01 - box * s   # re-wrapped across the boundary
    after = state(np.mod(after_pos, box * s), r * s, box * s)
    tr = Transitions.from_compression(state(pos, r, box), after)
    assert tr.max_displacement == pytest.approx(0.05, rel=1e-9)
    affine = Transitions.from_compression(state(pos, r, box), state(pos * s, r * s, box * s))
    assert affine.max_displacement < 1e-12


def test_records_from_arrays_save_and_load(tmp_path):
    syn = Transitions.from_arrays([1.0, -1.0, 0.5], [1.2, -0.8, -0.1], gamma=0.1, x_bar=2.0,
                                  max_displacement=0.3)
    syn.save(tmp_path / "s.h5", group="/")
    back = Transitions.load(tmp_path / "s.h5", group="/")
    np.testing.assert_equal(back.to_tree(), syn.to_tree())
    assert back.edges is None and back.max_displacement == 0.3


def test_record_stays_read_only_through_pickling():
    import pickle
    t = Transitions.from_arrays(np.array([0.1, -0.2, 0.3]), np.array([0.2, -0.1, 0.1]))
    u = pickle.loads(pickle.dumps(t))
    for name in ("xi", "xi_after", "kind", "flipped"):
        assert np.array_equal(getattr(u, name), getattr(t, name))
        assert not getattr(u, name).flags.writeable, name
