"""Tests of the periodic weighted Delaunay triangulation.

Independent references: brute-force power distances over a 5x5 tiling of images, Euler's
formula on the torus, scipy.spatial.Delaunay of a 5x5 tiling for equal radii (a complete
reference: an empty circle has radius < L/sqrt(2), so every triangle touching the central
cell has all its vertices inside the tiling), and brute-force minimum-image contacts.
"""

import math
import types

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial import Delaunay

import granstoch.geometry.triangulation as gtri
from granstoch.errors import TriangulationError
from granstoch.geometry.triangulation import Triangulation

SHIFTS = np.array([(a, b) for a in range(-2, 3) for b in range(-2, 3)])


def random_config(seed, n, ratio, phi):
    """Random centres, radii log-uniform in [1, ratio] (relative), area fraction phi."""
    rng = np.random.default_rng(seed)
    r = np.exp(rng.uniform(0.0, math.log(ratio), n)) if ratio > 1 else np.ones(n)
    r *= 0.5 / r.mean()
    box = math.sqrt(math.pi * np.sum(r * r) / phi)
    # keep the box larger than the largest diameter (required)
    box = max(box, 2.5 * r.max())
    return rng.random((n, 2)) * box, r, box


configs = st.builds(random_config, st.integers(0, 2**31 - 1), st.integers(3, 150),
                    st.sampled_from([1.0, 1.4, 3.0, 10.0]), st.floats(0.2, 0.95))


def canonical_edge(a, sa, b, sb):
    d = (sb[0] - sa[0], sb[1] - sa[1])
    if a < b or (a == b and d > (0, 0)):
        return (a, b, d)
    return (b, a, (-d[0], -d[1]))


def edge_set(tri):
    return {(int(i), int(j), (int(s[0]), int(s[1])))
            for (i, j), s in zip(tri.edges, tri.edge_shifts)}


def orthocircles(tri):
    """Orthocentres (T, 2) and power radii w (T,) of every triangle (direct 3x3 solve)."""
    p = tri.positions[tri.simplices] + tri.simplex_shifts * tri.box
    r2 = tri.radii[tri.simplices] ** 2
    # |c - p_k|^2 - r_k^2 = w  <=>  2 p_k.c + w = |p_k|^2 - r_k^2  (unknowns c, w - |c|^2)
    a = np.concatenate([2 * p, np.ones(p.shape[:2] + (1,))], axis=2)
    rhs = np.einsum("tkd,tkd->tk", p, p) - r2
    sol = np.linalg.solve(a, rhs[..., None])[..., 0]
    c = sol[:, :2]
    w = sol[:, 2] + np.einsum("td,td->t", c, c)
    return c, w


def min_power_margin(tri):
    """min over triangles and all images (5x5) of power distance minus w, scaled by a^2."""
    c, w = orthocircles(tri)
    pts = (tri.positions[None, :, :] + SHIFTS[:, None, :] * tri.box).reshape(-1, 2)
    r2 = np.tile(tri.radii ** 2, len(SHIFTS))
    worst = np.inf
    for k in range(0, len(c), 256):
        d = c[k:k + 256, None, :] - pts[None, :, :]
        pw = np.einsum("tpd,tpd->tp", d, d) - r2[None, :] - w[k:k + 256, None]
        worst = min(worst, float(pw.min()))
    return worst / (tri.box ** 2 / tri.n)


def scale_of(tri):
    return (tri.box / math.sqrt(tri.n)) ** 2


@settings(max_examples=30, deadline=None)
@given(configs)
def test_empty_power_circles_and_euler(cfg):
    pos, r, box = cfg
    tri = Triangulation.from_arrays(pos, r, box)
    # empty power circle: no image has negative power distance to any orthocircle
    assert min_power_margin(tri) > -1e-9
    v = tri.n - tri.hidden.size
    assert tri.n_triangles == 2 * v
    assert tri.n_edges == 3 * v
    assert tri.neighbour_counts.sum() == 2 * tri.n_edges
    assert np.all(tri.neighbour_counts[tri.hidden] == 0)
    # each vertex of every triangle is in the table and D, x agree with the geometry
    d = tri.positions[tri.edges[:, 1]] + tri.edge_shifts * box - tri.positions[tri.edges[:, 0]]
    np.testing.assert_allclose(tri.lengths, np.hypot(d[:, 0], d[:, 1]), rtol=1e-14)
    np.testing.assert_allclose(
        tri.overlaps, r[tri.edges[:, 0]] + r[tri.edges[:, 1]] - tri.lengths, atol=1e-13)
    assert np.array_equal(tri.contact_mask, tri.overlaps > 0)
    # counter-clockwise, non-degenerate triangles; first vertex in the central cell
    p = tri.positions[tri.simplices] + tri.simplex_shifts * box
    cross = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
             - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
    assert np.all(cross > 0)
    assert np.all(tri.simplex_shifts[:, 0] == 0)
    # the triangles tile the torus: their areas add up to L^2
    assert math.isclose(0.5 * cross.sum(), box * box, rel_tol=1e-9)


def periodic_delaunay_reference(pos, box):
    """Edge set of the ordinary periodic Delaunay triangulation via a 5x5 tiling."""
    n = pos.shape[0]
    pts = (pos[None] + SHIFTS[:, None, :] * box).reshape(-1, 2)
    ids = np.tile(np.arange(n), len(SHIFTS))
    sh = np.repeat(SHIFTS, n, axis=0)
    central = np.repeat(np.all(SHIFTS == 0, axis=1), n)
    dt = Delaunay(pts)
    out = set()
    for simplex in dt.simplices:
        if not central[simplex].any():
            continue
        for a, b in ((0, 1), (1, 2), (2, 0)):
            u, v = simplex[a], simplex[b]
            if central[u] or central[v]:
                out.add(canonical_edge(ids[u], tuple(sh[u]), ids[v], tuple(sh[v])))
    return out


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(3, 150), st.floats(0.05, 0.9))
def test_equal_radii_is_ordinary_periodic_delaunay(seed, n, phi):
    pos, r, box = random_config(seed, n, 1.0, phi)
    tri = Triangulation.from_arrays(pos, r, box)
    assert tri.hidden.size == 0
    assert tri.n_triangles == 2 * n and tri.n_edges == 3 * n
    assert edge_set(tri) == periodic_delaunay_reference(tri.positions, box)


@settings(max_examples=20, deadline=None)
@given(configs, st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_translation_invariance(cfg, tx, ty):
    pos, r, box = cfg
    tri = Triangulation.from_arrays(pos, r, box)
    t = np.array([tx, ty]) * box
    tri2 = Triangulation.from_arrays(pos + t, r, box)
    # wrap offsets w: new = old + t - w L, so an old shift s becomes s + w_j - w_i
    w = np.rint((tri.positions + t - tri2.positions) / box).astype(int)
    mapped = set()
    for (i, j), s in zip(tri.edges, tri.edge_shifts):
        s2 = tuple(int(v) for v in s + w[j] - w[i])
        mapped.add(canonical_edge(int(i), (0, 0), int(j), s2))
    assert mapped == edge_set(tri2)
    assert np.array_equal(tri.hidden, tri2.hidden)
    np.testing.assert_allclose(np.sort(tri.lengths), np.sort(tri2.lengths), rtol=1e-9)


@settings(max_examples=20, deadline=None)
@given(configs, st.integers(0, 2**31 - 1))
def test_permutation_invariance(cfg, seed):
    pos, r, box = cfg
    perm = np.random.default_rng(seed).permutation(len(r))
    tri = Triangulation.from_arrays(pos, r, box)
    tri2 = Triangulation.from_arrays(pos[perm], r[perm], box)
    inv = np.argsort(perm)  # old id k is new id inv[k]
    mapped = {canonical_edge(int(inv[i]), (0, 0), int(inv[j]), tuple(int(v) for v in s))
              for (i, j), s in zip(tri.edges, tri.edge_shifts)}
    assert mapped == edge_set(tri2)
    assert np.array_equal(np.sort(inv[tri.hidden]), tri2.hidden)


def brute_contacts(pos, r, box):
    """Minimum-image contacts (i < j, shift of j) by brute force."""
    out = []
    n = len(r)
    for i in range(n):
        for j in range(i + 1, n):
            d = pos[j] - pos[i]
            s = -np.rint(d / box)
            dd = d + s * box
            if r[i] + r[j] - math.hypot(*dd) > 0:
                out.append((i, j, (int(s[0]), int(s[1]))))
    return out


def radical_point_free(pos, r, box, i, j, s):
    """True when the radical point of i, j on their centre line has strictly lower power
    for i and j than for every other disk image: a sufficient condition for an edge."""
    pi = pos[i]
    pj = pos[j] + np.array(s) * box
    d = np.linalg.norm(pj - pi)
    t = (d * d + r[i] ** 2 - r[j] ** 2) / (2 * d * d)
    q = pi + t * (pj - pi)
    own = np.sum((q - pi) ** 2) - r[i] ** 2
    pts = (pos[None] + SHIFTS[:, None, :] * box).reshape(-1, 2)
    pw = np.sum((pts - q) ** 2, axis=1) - np.tile(r ** 2, len(SHIFTS))
    ids = np.tile(np.arange(len(r)), len(SHIFTS))
    sh = np.repeat(SHIFTS, len(r), axis=0)
    me = ((ids == i) & np.all(sh == 0, axis=1)) | ((ids == j) & np.all(sh == s, axis=1))
    return bool(np.all(pw[~me] > own + 1e-9 * d * d))


@settings(max_examples=25, deadline=None)
@given(configs)
def test_contacts_with_free_radical_point_are_edges(cfg):
    pos, r, box = cfg
    tri = Triangulation.from_arrays(pos, r, box)
    edges = edge_set(tri)
    for i, j, s in brute_contacts(tri.positions, r, box):
        if radical_point_free(tri.positions, r, box, i, j, s):
            assert (i, j, s) in edges


from _configs import packing_like  # noqa: E402  (shared with test_transitions)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_contact_of_a_packing_is_an_edge(seed):
    pos, r, box = packing_like(seed, phi=0.45, inflate=1.1)
    tri = Triangulation.from_arrays(pos, r, box)
    contacts = brute_contacts(tri.positions, r, box)
    assert len(contacts) > 20
    assert set(contacts) <= edge_set(tri)
    assert tri.n_contacts == len(contacts)
    # no hidden points: Z = 2 N_c / N = 6 x fraction of contact edges
    assert tri.hidden.size == 0
    assert math.isclose(tri.coordination, 6.0 * np.mean(tri.contact_mask), rel_tol=1e-12)
    assert math.isclose(tri.coordination, 2.0 * len(contacts) / len(r), rel_tol=1e-12)
    assert tri.coordination_from_edges == tri.coordination


def test_packing_duck_type_and_determinism():
    pos, r, box = random_config(7, 60, 3.0, 0.8)
    obj = types.SimpleNamespace(positions=pos, radii=r, box=box)
    a = Triangulation(obj)
    b = Triangulation.from_arrays(pos.copy(), r.copy(), box)
    for name in ("simplices", "simplex_shifts", "edges", "edge_shifts", "lengths", "hidden"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    # canonical order: edges sorted by (i, j, sx, sy), i <= j
    key = np.column_stack([a.edges, a.edge_shifts])
    assert np.all(a.edges[:, 0] <= a.edges[:, 1])
    assert all(tuple(key[k]) < tuple(key[k + 1]) for k in range(len(key) - 1))
    assert not a.edges.flags.writeable


def test_granstoch_packing_is_accepted():
    packing = pytest.importorskip("granstoch.engine.packing")
    pos, r, box = packing_like(3, n=50, phi=0.4)
    p = packing.Packing(pos, r, box)
    tri = Triangulation(p)
    assert tri.n == 50 and tri.hidden.size == 0
    assert set(brute_contacts(tri.positions, r, box)) <= edge_set(tri)


def test_hidden_point_is_reported():
    # a tiny disk at the centre of a large one has an empty power cell
    pos, r, box = packing_like(4, n=40, phi=0.4, inflate=1.0)
    big = int(np.argmax(r))
    pos = np.vstack([pos, pos[big] + 0.01])
    r = np.append(r, 0.05)
    tri = Triangulation.from_arrays(pos, r, box)
    assert list(tri.hidden) == [40]
    assert tri.neighbour_counts[40] == 0
    v = tri.n - 1
    assert tri.n_triangles == 2 * v and tri.n_edges == 3 * v
    assert min_power_margin(tri) > -1e-9


@pytest.mark.parametrize("shape", [(8, 8), (5, 7)])
def test_square_lattice_is_deterministic_and_valid(shape):
    # cocircular everywhere; points on the box boundary (x = 0 and, as given, x = L)
    nx, ny = shape
    a = 1.0
    box = nx * a
    if nx != ny:  # rectangular lattice cells in a square box: still 4-cocircular
        a_y = box / ny
    else:
        a_y = a
    gx, gy = np.meshgrid(np.arange(nx) * a, np.arange(ny) * a_y, indexing="ij")
    pos = np.column_stack([gx.ravel(), gy.ravel()])
    pos[pos[:, 0] == 0, 0] = box  # exactly on the boundary: must wrap to 0
    r = np.full(len(pos), 0.45 * min(a, a_y))
    t1 = Triangulation.from_arrays(pos, r, box)
    t2 = Triangulation.from_arrays(pos, r, box)
    assert np.array_equal(t1.edges, t2.edges) and np.array_equal(t1.edge_shifts,
                                                                  t2.edge_shifts)
    n = len(pos)
    assert t1.hidden.size == 0
    assert t1.n_triangles == 2 * n and t1.n_edges == 3 * n
    assert np.all(t1.positions[:, 0] < box)
    # 2N lattice sides and N diagonals (one per cell)
    sides = np.isclose(t1.lengths, a) | np.isclose(t1.lengths, a_y)
    diag = np.isclose(t1.lengths, math.hypot(a, a_y))
    assert sides.sum() == 2 * n and diag.sum() == n
    # valid up to the documented tie-break perturbation
    assert min_power_margin(t1) * scale_of(t1) > -10 * t1.tie_break - 1e-9 * scale_of(t1)


def test_hexagonal_lattice():
    # equal disks on a triangular lattice: unique triangulation, all distances equal
    nx, ny = 6, 4
    a = 1.0
    box = nx * a  # ny rows of height sqrt(3)/2 a do not fit a square box exactly,
    # so use a lattice that is commensurate: scale y so ny * h = box
    h = box / ny
    pts = [((k + 0.5 * (row % 2)) * a, row * h) for row in range(ny) for k in range(nx)]
    pos = np.array(pts)
    tri = Triangulation.from_arrays(pos, np.full(len(pos), 0.3), box)
    assert tri.n_triangles == 2 * len(pos)
    assert min_power_margin(tri) > -1e-9


def test_small_systems_with_self_images():
    # N = 3 in a large box: orthocircles larger than the box, self-image edges possible
    pos = np.array([[0.1, 0.2], [0.5, 0.9], [0.8, 0.4]]) * 5.0
    r = np.array([0.3, 0.2, 0.1])
    tri = Triangulation.from_arrays(pos, r, 5.0)
    assert tri.n_triangles == 6 and tri.n_edges == 9
    assert min_power_margin(tri) > -1e-9
    # one big disk and two tiny ones inside it: only self-image edges remain
    pos = np.array([[1.0, 1.0], [1.05, 1.0], [1.0, 1.05]])
    tri = Triangulation.from_arrays(pos, np.array([0.9, 0.01, 0.01]), 2.0)
    assert list(tri.hidden) == [1, 2]
    assert tri.n_triangles == 2 and tri.n_edges == 3
    assert np.all(tri.edges == 0)
    assert tri.neighbour_counts[0] == 6


def test_margin_grows_from_a_tiny_start():
    pos, r, box = random_config(11, 80, 3.0, 0.6)
    ref = Triangulation.from_arrays(pos, r, box)
    tiny = Triangulation.from_arrays(pos, r, box, margin=1e-3)
    assert tiny.margin > 1e-3
    assert edge_set(tiny) == edge_set(ref)


@pytest.mark.parametrize("kwargs, match", [
    (dict(positions=[[0, 0], [1, 1], [np.nan, 2]]), "positions must be finite, got nan"),
    (dict(positions=[[0, 0], [1, 1], [np.inf, 2]]), "positions must be finite, got inf"),
    (dict(radii=[0.1, 0.0, 0.1]), r"radii must be finite and > 0, got 0\.0 at index 1"),
    (dict(radii=[0.1, -1.0, 0.1]), r"got -1\.0"),
    (dict(radii=[0.1, np.nan, 0.1]), "radii must be finite"),
    (dict(positions=[[0, 0], [1, 1]], radii=[0.1, 0.1]), "at least 3 particles, got N=2"),
    (dict(box=0.5), r"box must exceed the largest diameter 2\*R_max=0\.6"),
    (dict(box=-1.0), r"box must be finite and > 0, got -1\.0"),
    (dict(box=np.inf), "box must be finite"),
    (dict(positions=[[0, 0, 0], [1, 1, 1], [2, 2, 2]]), r"shape \(N, 2\)"),
    (dict(radii=[0.1, 0.1]), r"radii must have shape \(3,\)"),
])
def test_bad_input(kwargs, match):
    args = dict(positions=[[0.0, 0.0], [1.0, 1.0], [2.0, 0.5]], radii=[0.1, 0.3, 0.2], box=3.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        Triangulation.from_arrays(**args)


def test_bad_types():
    with pytest.raises(TypeError, match="positions"):
        Triangulation.from_arrays("abc", [1, 1, 1], 3.0)
    with pytest.raises(TypeError, match="has no 'radii'"):
        Triangulation(types.SimpleNamespace(positions=np.zeros((3, 2)), box=1.0))
    with pytest.raises(ValueError, match="margin"):
        Triangulation.from_arrays([[0, 0], [1, 1], [2, 0.5]], [0.1] * 3, 3.0, margin=-1)


def test_qhull_failure_becomes_triangulation_error(monkeypatch):
    # an option Qhull rejects makes it fail for real; its message must survive
    monkeypatch.setattr(gtri, "QHULL_OPTIONS", "Qt Qbb Q0 Qxyz")
    pos, r, box = random_config(0, 20, 1.0, 0.5)
    with pytest.raises(TriangulationError) as info:
        Triangulation.from_arrays(pos, r, box)
    assert "QH" in str(info.value)
    assert isinstance(info.value, RuntimeError)


# ---- review fixes ---------------------------------------------------------------------
def test_coincident_points_raise_naming_ids():
    rng = np.random.default_rng(5)
    pos = rng.random((32, 2)) * 8.0
    r = np.full(32, 0.3)
    with pytest.raises(TriangulationError, match=r"coincident particle centres: ids \[0, 1, 2"):
        Triangulation.from_arrays(np.zeros((32, 2)), r, 8.0)
    dup = np.vstack([pos, pos[7:8]])
    with pytest.raises(TriangulationError, match=r"ids \[7, 32\]"):
        Triangulation.from_arrays(dup, np.r_[r, 0.2], 8.0)
    # coincident through the periodic wrap (x and x + L are the same point)
    wrapped = pos.copy()
    wrapped[3] = pos[11] + np.array([8.0, -8.0])
    with pytest.raises(TriangulationError, match=r"ids \[3, 11\]"):
        Triangulation.from_arrays(wrapped, r, 8.0)


def test_edge_codes_validates_h():
    pos = np.random.default_rng(1).random((20, 2)) * 5.0
    t = Triangulation.from_arrays(pos, np.full(20, 0.2), 5.0)
    for h in (0, -1):
        with pytest.raises(ValueError, match="h must be >= 1"):
            t.edge_codes(h)
    with pytest.raises(TypeError, match="h must be an integer"):
        t.edge_codes(1.5)
    with pytest.raises(ValueError, match=r"shift components must lie in \[-h, h\]"):
        gtri.edge_codes([0], [1], [[3, 0]], 4, 2)
    # codes are unique (the canonical edges are distinct) for any valid h
    for h in (None, 1, 4):
        c = t.edge_codes(h)
        assert np.unique(c).size == t.n_edges
