"""Periodic weighted (radical, power) Delaunay triangulation of a disk packing.

The weighted Delaunay triangulation (DT) is the dual of the radical (power, Laguerre)
tessellation: disks i and j are joined by an edge when their power cells share a side.
It is computed by the lifting map: every disk centre ``p`` with radius ``R`` (and each of
its periodic images) is lifted to ``(p, |p - o|^2 - R^2)`` and the lower convex hull of the
lifted points, computed by Qhull (:class:`scipy.spatial.ConvexHull`), projects onto the DT.

Completeness (no fixed image margin)
------------------------------------
Images are added for every point falling in ``[-m, L + m)^2``. A hull triangle is a true
triangle of the infinite periodic DT when no point outside that region can lie inside its
orthocircle (centre ``c``, power radius ``w = |c - p_k|^2 - R_k^2``): every such point has
``|c - q|^2 - R_q^2 >= d(c)^2 - R_max^2`` where ``d(c)`` is the distance from ``c`` to the
outside of the region, so ``d(c) >= sqrt(w + R_max^2)`` is sufficient. Every hull triangle
with a vertex in the central cell is checked; if one fails, the margin is grown to the
value that would have satisfied it (plus 10 %) and the hull is recomputed. The triangles
kept (one translate per periodic orbit) must then form a closed surface -- every edge in
exactly two triangles with opposite orientations -- with Euler characteristic 0 (torus);
a closed set of true triangles of the connected periodic DT is all of it, so the result
is provably complete.

Canonical form
--------------
A vertex is ``(id, shift)``: the image of particle ``id`` at ``r_id + shift * L``. A
triangle is stored as the translate whose lexicographically smallest vertex key
``(id, sx, sy)`` has shift ``(0, 0)``; that vertex is listed first and the others follow
counter-clockwise. An edge is ``(i, j, shift)`` with ``i < j`` and the shift of ``j``
relative to ``i``; an edge joining a particle to its own image (tiny systems only) has
``i == j`` and the lexicographically positive one of ``shift`` and ``-shift``. Triangles
and edges are sorted lexicographically, so the same packing always gives the same order.

Degenerate input (documented tie rule)
--------------------------------------
Cocircular configurations (e.g. a square lattice of equal disks) have several valid
triangulations. The first attempt uses the exact weights. If the kept triangles do not
form a closed, consistent surface (Qhull triangulated coplanar facets differently in
different images), the weights are perturbed symbolically by a fixed per-id amount,
``R_i^2 -> R_i^2 - eps * delta_i`` with ``delta_i`` in [0, 1) drawn from a generator
with a fixed seed (so identical for all images of ``i``, and reproducible), and
``eps = 1e-10 a^2`` (``a = L / sqrt(N)``), growing by factors of 100 up to ``1e-6 a^2``
until the result is consistent. The result is then the exact weighted DT of the perturbed
weights: the empty power-circle property holds to within ``eps`` (``tie_break`` reports
the ``eps`` used, 0.0 when none was needed). Only the choice of edges is affected;
lengths and overlaps always use the true radii. Points exactly on the box boundary are
wrapped into ``[0, L)`` (``x == L`` becomes 0).

Hidden points
-------------
A disk whose power cell is empty (a small disk deep inside large ones) is not a vertex of
the lower hull. It has no edges and is listed in :attr:`Triangulation.hidden`.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from scipy.spatial import ConvexHull

from .._core._power_tri import lower_hull_triangles
from ..errors import TriangulationError

__all__ = ["Triangulation", "edge_codes"]

#: Qhull options: "Qbb" rescales the lifted coordinate (better conditioning); "Qt"
#: (always on in scipy) triangulates merged facets.
QHULL_OPTIONS = "Qbb Qt"

_TIE_SEED = 0x5EED_7125
_EPS_START = 1e-10
_EPS_STOP = 1e-6
_MAX_MARGIN_ROUNDS = 12


def _readonly(a):
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _validate(positions, radii, box):
    """Check and normalise (positions, radii, box); return wrapped float64 copies."""
    try:
        pos = np.array(positions, dtype=np.float64, order="C", copy=True)
    except (TypeError, ValueError):
        raise TypeError(f"positions must be an (N, 2) array of real numbers, got "
                        f"{type(positions).__name__}") from None
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {pos.shape}")
    n = pos.shape[0]
    if n < 3:
        raise ValueError(f"a triangulation needs at least 3 particles, got N={n}")
    try:
        rad = np.array(radii, dtype=np.float64, order="C", copy=True)
    except (TypeError, ValueError):
        raise TypeError(f"radii must be an (N,) array of real numbers, got "
                        f"{type(radii).__name__}") from None
    if rad.shape != (n,):
        raise ValueError(f"radii must have shape ({n},), got {rad.shape}")
    try:
        box = float(box)
    except (TypeError, ValueError):
        raise TypeError(f"box must be a real number, got {box!r}") from None
    if not math.isfinite(box) or box <= 0.0:
        raise ValueError(f"box must be finite and > 0, got {box!r}")
    bad = ~np.isfinite(pos)
    if bad.any():
        k = tuple(int(v) for v in np.argwhere(bad)[0])
        raise ValueError(f"positions must be finite, got {float(pos[k])!r} at index {k}")
    bad = ~np.isfinite(rad) | (rad <= 0.0)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"radii must be finite and > 0, got {float(rad[k])!r} at index {k}")
    rmax = float(rad.max())
    if box <= 2.0 * rmax:
        raise ValueError(f"box must exceed the largest diameter 2*R_max={2.0 * rmax!r}, "
                         f"got box={box!r}")
    pos = np.mod(pos, box)
    # np.mod can round a tiny negative coordinate up to exactly L: fold it back to 0
    pos[pos >= box] = 0.0
    # coincident centres (same point after wrapping) lift to one vertical line: Qhull keeps
    # at most one of them and the others would silently vanish, so refuse them
    _, first, inv, cnt = np.unique(pos, axis=0, return_index=True, return_inverse=True,
                                   return_counts=True)
    inv = inv.reshape(-1)
    if np.any(cnt > 1):
        dup = np.flatnonzero(cnt[inv] > 1)
        grp = dup[inv[dup] == inv[dup[0]]]
        raise TriangulationError(
            f"coincident particle centres: ids {grp[:10].tolist()}"
            f"{' ...' if grp.size > 10 else ''} are all at {pos[grp[0]].tolist()} "
            f"({int(np.sum(cnt[cnt > 1]))} particles in {int(np.sum(cnt > 1))} coincident groups)")
    return pos, rad, box


def edge_codes(i, j, shifts, n: int, h: int) -> np.ndarray:
    """Encode canonical edges ``(i, j, shift)`` as unique int64 codes.

    Parameters
    ----------
    i, j : (E,) int
    shifts : (E, 2) int, each component in ``[-h, h]``
    n : int, number of particles
    h : int, bound on the absolute shift components

    Returns
    -------
    (E,) int64

    Raises
    ------
    ValueError
        h not an integer >= 1, or a shift component outside ``[-h, h]`` (codes would collide).
    """
    if isinstance(h, (bool, np.bool_)) or not isinstance(h, (int, np.integer)):
        raise TypeError(f"h must be an integer >= 1, got {h!r}")
    if h < 1:
        raise ValueError(f"h must be >= 1 (bound on |shift|), got {h!r}")
    h = int(h)
    m = 2 * h + 1
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    s = np.asarray(shifts, dtype=np.int64)
    smax = int(np.abs(s).max(initial=0))
    if smax > h:
        raise ValueError(f"shift components must lie in [-h, h] = [-{h}, {h}], got |shift| = {smax}")
    return ((i * n + j) * m + (s[:, 0] + h)) * m + (s[:, 1] + h)


def _canonical_edges(a, sa, b, sb):
    """Directed edges a->b (ids, shifts) -> canonical (i, j, shift, forward flag)."""
    d = sb - sa
    swap = (a > b) | ((a == b) & ((d[:, 0] < 0) | ((d[:, 0] == 0) & (d[:, 1] < 0))))
    i = np.where(swap, b, a)
    j = np.where(swap, a, b)
    shift = np.where(swap[:, None], -d, d)
    return i, j, shift, ~swap


class Triangulation:
    """Periodic weighted (radical) Delaunay triangulation of disks in a square box.

    Parameters
    ----------
    packing : object with ``positions`` (N, 2), ``radii`` (N,) and ``box`` (float)
        A :class:`granstoch.Packing` or anything with those attributes.
    margin : float, optional
        Initial image margin (length). Default ``2.5 L / sqrt(N) + 2 R_max``; it is grown
        automatically until the result is provably complete (module docstring).

    Attributes
    ----------
    n : int
        Number of particles N.
    positions : (N, 2) float64
        Centres wrapped into ``[0, L)``.
    radii : (N,) float64
    box : float
        Box length L.
    simplices : (T, 3) int64
        Vertex ids of each triangle (canonical first vertex, then counter-clockwise).
    simplex_shifts : (T, 3, 2) int64
        Image shift of each vertex; the first vertex has shift (0, 0).
    edges : (E, 2) int64
        ``(i, j)`` with ``i <= j`` (``i == j`` only for a particle touching its own image).
    edge_shifts : (E, 2) int64
        Image shift of ``j``: the partner is at ``r_j + shift * L``.
    lengths : (E,) float64
        Edge lengths D_ij (length units).
    overlaps : (E,) float64
        Generalised overlaps x_ij = R_i + R_j - D_ij (negative: virtual contact).
    contact_mask : (E,) bool
        ``overlaps > 0``.
    neighbour_counts : (N,) int64
        Number of edges of each particle (a self-image edge counts twice).
    hidden : (H,) int64
        Ids of hidden (redundant) particles: empty power cell, no edges.
    margin : float
        Image margin finally used. ``n_images`` : number of lifted points.
    tie_break : float
        Weight perturbation ``eps`` used to break cocircular ties, 0.0 if none.

    Raises
    ------
    TypeError, ValueError
        Bad input (non-finite positions, non-positive radii, N < 3, box <= 2 R_max).
    granstoch.errors.TriangulationError
        Qhull failed (its message is kept) or no consistent triangulation was found.
    """

    def __init__(self, packing, *, margin: Optional[float] = None):
        for name in ("positions", "radii", "box"):
            if not hasattr(packing, name):
                raise TypeError(f"packing must have attributes positions, radii and box; "
                                f"{type(packing).__name__} has no {name!r}")
        pos, rad, box = _validate(packing.positions, packing.radii, packing.box)
        self._init(pos, rad, box, margin)

    @classmethod
    def from_arrays(cls, positions, radii, box: float, *,
                    margin: Optional[float] = None) -> "Triangulation":
        """Triangulate from arrays.

        Parameters
        ----------
        positions : (N, 2) array_like
            Centres [sigma_bar].
        radii : (N,) array_like
            Radii [sigma_bar].
        box : float
            Side L of the periodic square box [sigma_bar].
        margin : float, optional
            Width of the periodic image layer (as for the constructor).

        Returns
        -------
        Triangulation
        """
        self = cls.__new__(cls)
        pos, rad, box = _validate(positions, radii, box)
        self._init(pos, rad, box, margin)
        return self

    # ------------------------------------------------------------------ construction
    def _init(self, pos, rad, box, margin):
        n = pos.shape[0]
        self.n = n
        self.positions = _readonly(pos)
        self.radii = _readonly(rad)
        self.box = box
        spacing = box / math.sqrt(n)
        rmax = float(rad.max())
        if margin is None:
            margin = 2.5 * spacing + 2.0 * rmax
        else:
            margin = float(margin)
            if not math.isfinite(margin) or margin <= 0.0:
                raise ValueError(f"margin must be finite and > 0, got {margin!r}")
        eps = 0.0
        rounds = 0
        while True:
            rounds += 1
            if rounds > _MAX_MARGIN_ROUNDS + 6:
                raise TriangulationError(
                    f"no consistent periodic triangulation after {rounds - 1} attempts "
                    f"(margin {margin!r}, tie-break eps {eps!r})")
            res = self._attempt(pos, rad, box, margin, eps, spacing, rmax)
            if res[0] == "margin":
                margin = res[1]
                continue
            if res[0] == "inconsistent":
                # degenerate (cocircular) input: break ties by the fixed weight
                # perturbation; also grow the margin in case a true triangle was cut off
                eps = _EPS_START * spacing ** 2 if eps == 0.0 else eps * 100.0
                margin = 1.5 * margin
                if eps > _EPS_STOP * spacing ** 2 * 1.0001:
                    raise TriangulationError(
                        f"degenerate input: no consistent periodic triangulation even with "
                        f"tie-break eps {eps / 100.0!r} ({res[1]})")
                continue
            break
        _, simp, sshift, n_images, codes, h = res
        self.margin = margin
        self.tie_break = eps
        self.n_images = n_images
        self._finish(simp, sshift, codes, h)

    def _images(self, pos, box, margin):
        """Ids and integer shifts of every image with coordinates in [-m, L + m)^2."""
        k = int(math.ceil(margin / box))
        x, y = pos[:, 0], pos[:, 1]
        lo, hi = -margin, box + margin
        ids = [np.arange(pos.shape[0])]
        shifts = [np.zeros((pos.shape[0], 2), dtype=np.int64)]
        rng = range(-k, k + 1)
        mx = {a: np.flatnonzero((x + a * box >= lo) & (x + a * box < hi)) for a in rng}
        my = {b: (y + b * box >= lo) & (y + b * box < hi) for b in rng}
        for a in rng:
            for b in rng:
                if a == 0 and b == 0:
                    continue
                sel = mx[a][my[b][mx[a]]]
                if sel.size:
                    ids.append(sel)
                    sh = np.empty((sel.size, 2), dtype=np.int64)
                    sh[:, 0] = a
                    sh[:, 1] = b
                    shifts.append(sh)
        return (np.ascontiguousarray(np.concatenate(ids), dtype=np.int64),
                np.ascontiguousarray(np.concatenate(shifts), dtype=np.int64))

    def _attempt(self, pos, rad, box, margin, eps, spacing, rmax):
        n = pos.shape[0]
        ids, shifts = self._images(pos, box, margin)
        xy = pos[ids] + shifts * box
        # lift relative to the box centre: better conditioned than the raw coordinates
        rel = xy - 0.5 * box
        z = np.einsum("ij,ij->i", rel, rel) - rad[ids] ** 2
        if eps > 0.0:
            delta = np.random.Generator(np.random.PCG64(_TIE_SEED)).random(n)
            z += eps * delta[ids]
        lifted = np.column_stack([rel, z])
        try:
            hull = ConvexHull(lifted, qhull_options=QHULL_OPTIONS)
        except Exception as exc:  # scipy.spatial.QhullError and friends
            raise TriangulationError(f"Qhull failed: {exc}") from exc
        simp = np.ascontiguousarray(hull.simplices, dtype=np.intc)
        nf = simp.shape[0]
        # vertex shifts are bounded by k = ceil(m / L); edge shifts (differences) by 2k
        h = 2 * int(math.ceil(margin / box)) + 1
        vid = np.empty((nf, 3), dtype=np.int64)
        vsh = np.empty((nf, 3, 2), dtype=np.int64)
        count = np.zeros(1, dtype=np.int64)
        need = np.zeros(1, dtype=np.float64)
        status = lower_hull_triangles(
            simp, np.ascontiguousarray(hull.equations), ids, shifts, xy, rad, n, box, rmax,
            h, vid, vsh, count, need)
        if status != 0:
            return ("inconsistent", "collinear lower facet touching the box", margin)
        need_max = float(need[0])
        # a small slack so that round-off in w cannot validate a marginal triangle
        if not need_max * (1.0 + 1e-9) + 1e-12 * box < margin:
            if not math.isfinite(need_max) or need_max > 50.0 * box + 100.0 * spacing:
                raise TriangulationError(
                    f"degenerate weighted hull: required image margin {need_max!r}")
            # artefact triangles at the image-region edge can demand a huge margin:
            # grow by a bounded factor instead of trusting them
            return ("margin", min(max(1.1 * need_max, 1.25 * margin), 2.0 * margin))
        t = int(count[0])
        vid = vid[:t]
        vsh = vsh[:t]
        checked = self._check_closed(vid, vsh, n, h)
        if isinstance(checked, str):
            return ("inconsistent", checked, margin)
        return ("ok", vid, vsh, lifted.shape[0], checked, h)

    @staticmethod
    def _check_closed(vid, vsh, n, h):
        """Sorted edge codes if the triangles form a closed oriented torus, else a reason.

        Every edge must occur exactly once as a forward and once as a backward half-edge
        (closed, consistently oriented, no duplicate triangle), and V - E + T = 0.
        """
        t = vid.shape[0]
        nxt = np.array([1, 2, 0])
        i, j, s, fwd = _canonical_edges(vid.reshape(-1), vsh.reshape(-1, 2),
                                        vid[:, nxt].reshape(-1), vsh[:, nxt].reshape(-1, 2))
        codes = edge_codes(i, j, s, n, h)
        cf = np.sort(codes[fwd])
        cb = np.sort(codes[~fwd])
        if cf.size != cb.size or not np.array_equal(cf, cb):
            return "edges not shared by exactly two oppositely oriented triangles"
        if cf.size > 1 and not np.all(cf[1:] > cf[:-1]):
            return "an edge is shared by more than two triangles"
        v = int(np.count_nonzero(np.bincount(vid.reshape(-1), minlength=n)))
        if v - cf.size + t != 0:
            return f"Euler characteristic {v - cf.size + t} != 0"
        return cf

    def _finish(self, vid, vsh, codes, h):
        n, box = self.n, self.box
        m = 2 * h + 1
        # canonical triangle order: (v0, v1, v2, shift1, shift2); v0 has shift 0
        s1 = (vsh[:, 1, 0] + h) * m + (vsh[:, 1, 1] + h)
        s2 = (vsh[:, 2, 0] + h) * m + (vsh[:, 2, 1] + h)
        if float(n) ** 3 * m ** 4 < 2.0 ** 62:
            o = np.argsort(((vid[:, 0] * n + vid[:, 1]) * n + vid[:, 2]) * (m * m * m * m)
                           + s1 * (m * m) + s2, kind="stable")
        else:
            o = np.lexsort([s2, s1, vid[:, 2], vid[:, 1], vid[:, 0]])
        vid = np.ascontiguousarray(vid[o])
        vsh = np.ascontiguousarray(vsh[o])
        # edges: decode the sorted codes (their order is lexicographic in (i, j, sx, sy))
        sy = codes % m - h
        rest = codes // m
        sx = rest % m - h
        rest //= m
        j = rest % n
        i = rest // n
        s = np.column_stack([sx, sy])
        pos, rad = self.positions, self.radii
        d = pos[j] + s * box - pos[i]
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        self.simplices = _readonly(vid)
        self.simplex_shifts = _readonly(vsh)
        self.edges = _readonly(np.column_stack([i, j]))
        self.edge_shifts = _readonly(s)
        self.lengths = _readonly(length)
        self.overlaps = _readonly(rad[i] + rad[j] - length)
        self.contact_mask = _readonly(self.overlaps > 0.0)
        counts = np.bincount(i, minlength=n) + np.bincount(j, minlength=n)
        self.neighbour_counts = _readonly(counts.astype(np.int64))
        self.hidden = _readonly(np.flatnonzero(counts == 0).astype(np.int64))

    # ------------------------------------------------------------------ observables
    @property
    def n_edges(self) -> int:
        """Number of edges E."""
        return int(self.edges.shape[0])

    @property
    def n_triangles(self) -> int:
        """Number of triangles."""
        return int(self.simplices.shape[0])

    @property
    def n_contacts(self) -> int:
        """Number of edges with x > 0."""
        return int(np.count_nonzero(self.contact_mask))

    @property
    def coordination(self) -> float:
        """Z = 2 (#contact edges) / N (all particles counted, rattlers included).

        With no hidden points E = 3N, so Z = 6 x (fraction of edges with x > 0).
        """
        return 2.0 * self.n_contacts / self.n

    @property
    def coordination_from_edges(self) -> float:
        """Alias of :attr:`coordination` (the DESIGN.md name)."""
        return self.coordination

    def edge_codes(self, h: Optional[int] = None) -> np.ndarray:
        """Unique int64 code of every edge (see :func:`edge_codes`); ``h`` >= max |shift|."""
        if h is None:
            h = int(np.abs(self.edge_shifts).max(initial=0)) + 1
        return edge_codes(self.edges[:, 0], self.edges[:, 1], self.edge_shifts, self.n, h)

    def __repr__(self):
        return (f"Triangulation(n={self.n}, triangles={self.n_triangles}, "
                f"edges={self.n_edges}, contacts={self.n_contacts}, "
                f"hidden={self.hidden.size}, box={self.box!r})")
