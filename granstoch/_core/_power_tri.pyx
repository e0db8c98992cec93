# cython: language_level=3
"""nogil kernel for the periodic weighted Delaunay bookkeeping (granstoch.triangulation).

``lower_hull_triangles`` turns Qhull's facets of the lifted image set into canonical
periodic triangles and measures the image margin they require.

Status codes: 0 ok; 1 a lower facet touching the central cell has collinear vertices
(its orthocircle is undefined).
"""

from libc.math cimport sqrt, INFINITY
from libc.stdint cimport int64_t


cdef inline double _min(double a, double b) noexcept nogil:
    return a if a < b else b


def lower_hull_triangles(const int[:, ::1] simp, const double[:, ::1] equations,
                         const int64_t[::1] ids, const int64_t[:, ::1] shifts,
                         const double[:, ::1] xy, const double[::1] radii,
                         int64_t n, double box, double rmax, int64_t h,
                         int64_t[:, ::1] out_vid, int64_t[:, :, ::1] out_vsh,
                         int64_t[::1] out_count, double[::1] out_need):
    """Canonical periodic triangles from the hull facets of the lifted images.

    Parameters
    ----------
    simp : (F, 3) int32, image indices of each hull facet (images 0..n-1 are the central cell)
    equations : (F, 4) float64, Qhull's facet planes (outward normal, offset)
    ids, shifts : (I,) int64 and (I, 2) int64, particle id and image shift of every image
    xy : (I, 2) float64, image coordinates (length)
    radii : (n,) float64
    n, box, rmax : number of particles, box length, largest radius
    h : int64, bound on |shift| components (used in the vertex sort key)
    out_vid, out_vsh : (F, 3) and (F, 3, 2) int64 buffers receiving the kept triangles
        (canonical vertex first, counter-clockwise)
    out_count : (1,) int64, number of kept triangles
    out_need : (1,) float64, largest margin required by a lower facet touching the
        central cell: sqrt(w + R_max^2) - (distance of its orthocentre inside the box)

    Returns
    -------
    int status (0 ok, 1 collinear facet touching the central cell)
    """
    cdef Py_ssize_t f, k, t, nf = simp.shape[0]
    cdef int v[3]
    cdef int o[3]
    cdef int64_t key, best, m = 2 * h + 1
    cdef int first, rot, status = 0
    cdef double e1x, e1y, e2x, e2y, det, w0, b1, b2, cx, cy, w, inner, need
    cdef double need_max = -INFINITY
    cdef int64_t count = 0
    with nogil:
        for f in range(nf):
            if not equations[f, 2] < -1e-12:
                continue  # upper or vertical facet: not part of the lower hull
            v[0] = simp[f, 0]
            v[1] = simp[f, 1]
            v[2] = simp[f, 2]
            if v[0] >= n and v[1] >= n and v[2] >= n:
                continue  # no vertex in the central cell
            e1x = xy[v[1], 0] - xy[v[0], 0]
            e1y = xy[v[1], 1] - xy[v[0], 1]
            e2x = xy[v[2], 0] - xy[v[0], 0]
            e2y = xy[v[2], 1] - xy[v[0], 1]
            det = e1x * e2y - e1y * e2x
            if det == 0.0:
                status = 1
                need_max = INFINITY
                continue
            o[0] = 0
            if det > 0.0:
                o[1] = 1
                o[2] = 2
            else:
                o[1] = 2
                o[2] = 1
            # orthocentre c (relative to vertex 0): |c - e_k|^2 - R_k^2 = |c|^2 - R_0^2
            w0 = radii[ids[v[0]]] * radii[ids[v[0]]]
            b1 = 0.5 * (e1x * e1x + e1y * e1y - radii[ids[v[1]]] * radii[ids[v[1]]] + w0)
            b2 = 0.5 * (e2x * e2x + e2y * e2y - radii[ids[v[2]]] * radii[ids[v[2]]] + w0)
            cx = (b1 * e2y - b2 * e1y) / det
            cy = (e1x * b2 - e2x * b1) / det
            w = cx * cx + cy * cy - w0
            cx = cx + xy[v[0], 0]
            cy = cy + xy[v[0], 1]
            inner = _min(_min(cx, box - cx), _min(cy, box - cy))
            w = w + rmax * rmax
            need = (sqrt(w) if w > 0.0 else 0.0) - inner
            if need > need_max:
                need_max = need
            # canonical translate: smallest (id, sx, sy) vertex must have shift (0, 0)
            first = 0
            best = -1
            for k in range(3):
                key = (ids[v[o[k]]] * m + (shifts[v[o[k]], 0] + h)) * m + (shifts[v[o[k]], 1] + h)
                if best < 0 or key < best:
                    best = key
                    first = k
            if shifts[v[o[first]], 0] != 0 or shifts[v[o[first]], 1] != 0:
                continue
            for k in range(3):
                rot = o[(first + k) % 3]
                out_vid[count, k] = ids[v[rot]]
                out_vsh[count, k, 0] = shifts[v[rot], 0]
                out_vsh[count, k, 1] = shifts[v[rot], 1]
            count += 1
    out_count[0] = count
    out_need[0] = need_max
    return status
