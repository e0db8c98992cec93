"""Transitions of generalised overlaps in one compression step (Sec. 3.1 of the paper by
Saitoh, Magnanimo and Luding).

For every edge (i, j, shift) of the weighted Delaunay triangulation *before* the step:

* ``xi = x / x_bar`` with ``x = R_i + R_j - D_ij`` (Eq. 3) and ``x_bar`` the mean overlap
  over the contact edges (``x > 0``) before the step;
* ``xi_affine = (x + D dphi / (2 phi)) / x_bar`` (Eqs. 4-5, first order in dphi);
* ``xi_after = x' / x_bar`` with ``x' = R'_i + R'_j - |r'_j + shift' L' - r'_i|``: the same
  pair and the same periodic image after relaxation.

Image bookkeeping: a particle that crosses the box boundary during relaxation is wrapped
back into ``[0, L')``, which changes its image. ``shift'`` is therefore re-based per edge
as the image of j nearest to the affinely mapped old vector ``(L'/L) (r_j + shift L - r_i)``;
this is exact whenever every particle moves less than ``L'/2`` minus the edge length
relative to the affine map (always the case in a quasi-static step).

Kinds (:class:`EdgeKind`, stored as int8 codes): CC = 0 (x > 0, x' > 0), VV = 1 (x <= 0,
x' <= 0), CV = 2 (x > 0, x' <= 0), VC = 3 (x <= 0, x' > 0). An edge is ``flipped`` when
``(i, j, shift')`` is not an edge of the triangulation of the packing after the step.

:class:`Transitions` is the one record of a step's edge data: measured steps
(:meth:`Transitions.from_compression`), synthetic ones (:meth:`Transitions.from_arrays`)
and what a store task holds (:meth:`Transitions.to_tree` / :meth:`Transitions.from_tree`).
"""
from __future__ import annotations

import dataclasses
import enum
import math
import os
from typing import Optional

import h5py
import numpy as np

from .. import fileio
from ..errors import FileFormatError
from ..validation import ReadOnlyPickle
from .triangulation import Triangulation, edge_codes

__all__ = ["EdgeKind", "Transitions", "CC", "VV", "CV", "VC", "KIND_NAMES", "kind_codes"]


class EdgeKind(enum.IntEnum):
    """Kind of an edge transition: the signs of the overlap before and after the step."""

    CC = 0   #: contact -> contact (x > 0, x' > 0)
    VV = 1   #: virtual -> virtual (x <= 0, x' <= 0)
    CV = 2   #: contact opens (x > 0, x' <= 0)
    VC = 3   #: virtual closes (x <= 0, x' > 0)


CC, VV, CV, VC = EdgeKind.CC, EdgeKind.VV, EdgeKind.CV, EdgeKind.VC
KIND_NAMES = tuple(k.name for k in EdgeKind)

SCHEMA = "granstoch.transitions"
#: version 2: max_displacement, and the geometry arrays are optional (records from arrays)
SCHEMA_VERSION = 2

_EDGE_ARRAYS = ("xi", "xi_affine", "xi_after", "kind", "flipped")
_GEOMETRY_ARRAYS = ("edges", "edge_shifts", "edge_shifts_after", "lengths", "overlaps",
                    "overlaps_after")
_ARRAYS = _GEOMETRY_ARRAYS + _EDGE_ARRAYS
_SCALARS = ("n", "box", "box_after", "x_bar", "dphi", "phi", "phi_after", "phi_j", "gamma",
            "max_displacement")
_SPEC = {"edges": (np.int64, 2), "edge_shifts": (np.int64, 2),
         "edge_shifts_after": (np.int64, 2), "lengths": (np.float64, None),
         "overlaps": (np.float64, None), "overlaps_after": (np.float64, None),
         "xi": (np.float64, None), "xi_affine": (np.float64, None),
         "xi_after": (np.float64, None), "kind": (np.int8, None), "flipped": (np.bool_, None)}
#: float fields that may be NaN (unknown); xi_affine may hold NaN for records from arrays
_MAY_BE_NAN = {"dphi", "phi", "phi_after", "phi_j", "gamma", "max_displacement", "box",
               "box_after"}


def kind_codes(xi: np.ndarray, xi_after: np.ndarray) -> np.ndarray:
    """:class:`EdgeKind` codes from the signs of the overlaps before and after.

    Parameters
    ----------
    xi, xi_after : (E,) array_like
        Scaled overlaps before and after the step.

    Returns
    -------
    (E,) int8
        CC where both > 0, VV where both <= 0, CV where only ``xi`` > 0, VC otherwise.
    """
    pos, pos2 = np.asarray(xi) > 0, np.asarray(xi_after) > 0
    return np.where(pos, np.where(pos2, int(CC), int(CV)),
                    np.where(pos2, int(VC), int(VV))).astype(np.int8)


def _state(obj, name):
    for attr in ("positions", "radii", "box"):
        if not hasattr(obj, attr):
            raise TypeError(f"{name} must have attributes positions, radii and box; "
                            f"{type(obj).__name__} has no {attr!r}")
    pos = np.asarray(obj.positions, dtype=np.float64)
    rad = np.asarray(obj.radii, dtype=np.float64)
    box = float(obj.box)
    if pos.ndim != 2 or pos.shape[1] != 2 or rad.shape != (pos.shape[0],):
        raise ValueError(f"{name}: positions must be (N, 2) and radii (N,), got "
                         f"{pos.shape} and {rad.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(rad))):
        raise ValueError(f"{name}: positions and radii must be finite")
    if not math.isfinite(box) or box <= 0.0:
        raise ValueError(f"{name}.box must be finite and > 0, got {box!r}")
    phi = getattr(obj, "phi", None)
    if phi is None or callable(phi):
        phi = float(np.pi * np.sum(rad * rad) / (box * box))
    return pos, rad, box, float(phi)


def _float_scalar(name, value):
    """float(value): finite, or NaN where the field may be unknown (``_MAY_BE_NAN``)."""
    if value is None and name in _MAY_BE_NAN:
        return math.nan
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v) and not (name in _MAY_BE_NAN and math.isnan(v)):
        raise ValueError(f"{name} must be finite{' or NaN' if name in _MAY_BE_NAN else ''}, "
                         f"got {v!r}")
    return v


def _int_scalar(name, value):
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if not (math.isfinite(v) and v.is_integer()):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(v)


def _array(name, value):
    """A read-only array of ``value`` with the field's dtype and shape, validated.

    A frozen array that owns its data (a field of another record) is shared, not copied.
    """
    dtype, cols = _SPEC[name]
    if isinstance(value, np.ndarray) and value.dtype == dtype and value.flags.owndata \
            and not value.flags.writeable:
        a = value
    else:
        try:
            raw = np.asarray(value)
            if dtype is not np.float64 and raw.dtype.kind == "f" and not \
                    np.all(np.isfinite(raw) & (raw == np.round(raw))):
                raise ValueError(f"{name} must hold integers, got a non-integral value")
            a = np.array(raw, dtype=dtype, copy=True)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be an array of {np.dtype(dtype).name}: "
                             f"{exc}") from None
    shape = "(E, 2)" if cols else "(E,)"
    if a.ndim != (2 if cols else 1) or (cols and a.shape[1] != cols):
        raise ValueError(f"{name} must have shape {shape} (E = edges), got {a.shape}")
    if dtype is np.float64:
        bad = ~np.isfinite(a)
        if name == "xi_affine":
            bad &= ~np.isnan(a)
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(f"{name} must be finite, got {float(a[k])!r} at index {k}")
    a.setflags(write=False)
    return a


def _gamma_of(dphi, phi, phi_j):
    """dphi / (phi - phi_j), NaN when any is unknown; phi_j >= phi is refused."""
    if math.isnan(phi_j):
        return math.nan
    if math.isfinite(phi) and not phi_j < phi:
        raise ValueError(f"phi_j must be finite and < phi={phi!r}, got {phi_j!r}")
    return dphi / (phi - phi_j)


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True, repr=False)
class Transitions(ReadOnlyPickle):
    """Per-edge overlaps before/after one compression step and their classification.

    Build with :meth:`from_compression` (a measured step), :meth:`from_arrays` (synthetic or
    reduced data) or :meth:`from_tree`; the record is frozen and its arrays are read-only.

    Attributes
    ----------
    xi, xi_affine, xi_after : (E,) float64
        Scaled overlaps before, affinely predicted and after (dimensionless, divided by
        ``x_bar``); ``xi_affine`` is NaN where unknown (records from arrays).
    kind : (E,) int8
        :class:`EdgeKind` codes CC = 0, VV = 1, CV = 2, VC = 3.
    flipped : (E,) bool
        Edge absent from the triangulation after the step. ``n_flipped`` counts them.
    x_bar : float
        Mean overlap of contact edges before [sigma_bar].
    dphi, phi, phi_after : float
        Area-fraction increment and area fractions before/after (NaN if unknown).
    phi_j : float
        Jamming area fraction (NaN if unknown).
    gamma : float
        Scaled strain increment ``dphi / (phi - phi_j)`` (NaN if ``phi_j`` is unknown).
    max_displacement : float
        Largest particle displacement relative to the affine map during the step, minimum
        image [sigma_bar] (NaN if unknown, e.g. synthetic data).
    n : int or None
        Number of particles (None for records built from arrays).
    edges, edge_shifts : (E, 2) int64 or None
        Edges of the triangulation before the step (``i <= j``, image shift of ``j``).
    edge_shifts_after : (E, 2) int64 or None
        The same image re-based after wrapping (module docstring).
    lengths, overlaps, overlaps_after : (E,) float64 or None
        D, x and x' [sigma_bar].
    box, box_after : float
        Box lengths before/after [sigma_bar] (NaN if unknown).
    """

    xi: np.ndarray
    xi_affine: np.ndarray
    xi_after: np.ndarray
    kind: np.ndarray
    flipped: np.ndarray
    x_bar: float = 1.0
    dphi: float = math.nan
    phi: float = math.nan
    phi_after: float = math.nan
    phi_j: float = math.nan
    gamma: float = math.nan
    max_displacement: float = math.nan
    n: Optional[int] = None
    edges: Optional[np.ndarray] = None
    edge_shifts: Optional[np.ndarray] = None
    edge_shifts_after: Optional[np.ndarray] = None
    lengths: Optional[np.ndarray] = None
    overlaps: Optional[np.ndarray] = None
    overlaps_after: Optional[np.ndarray] = None
    box: float = math.nan
    box_after: float = math.nan

    def __post_init__(self):
        put = object.__setattr__
        e = None
        for name in _ARRAYS:
            value = getattr(self, name)
            if value is None:
                if name in _EDGE_ARRAYS:
                    raise ValueError(f"{name} is required")
                continue
            a = _array(name, value)
            if e is None:
                e = a.shape[0]
            elif a.shape[0] != e:
                raise ValueError(f"{name} has {a.shape[0]} rows, expected E={e}")
            put(self, name, a)
        bad = (self.kind < int(CC)) | (self.kind > int(VC))
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(f"kind codes must be in {{0, 1, 2, 3}} (CC, VV, CV, VC), got "
                             f"{int(self.kind[k])} at index {k}")
        for name in _SCALARS:
            if name == "n":
                continue
            put(self, name, _float_scalar(name, getattr(self, name)))
        if not self.x_bar > 0:
            raise ValueError(f"x_bar must be > 0 (mean contact overlap), got {self.x_bar!r}")
        for name in ("box", "box_after"):
            if not (getattr(self, name) > 0 or math.isnan(getattr(self, name))):
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        self._check_geometry()

    def _check_geometry(self):
        if self.n is not None:
            n = _int_scalar("n", self.n)
            if n < 1:
                raise ValueError(f"n must be >= 1, got {n}")
            object.__setattr__(self, "n", n)
        if self.edges is None:
            return
        if self.n is None:
            raise ValueError("n is required when edges are given")
        bad = (self.edges < 0) | (self.edges >= self.n)
        if bad.any():
            k = tuple(int(v) for v in np.argwhere(bad)[0])
            raise ValueError(f"edges must hold particle ids in [0, n={self.n}), got "
                             f"{int(self.edges[k])} at index {k}")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(cls, xi, xi_after, kind=None, *, xi_affine=None, flipped=None,
                    x_bar: float = 1.0, dphi: float = math.nan, phi: float = math.nan,
                    phi_j: float = math.nan, gamma: Optional[float] = None,
                    max_displacement: float = math.nan) -> "Transitions":
        """A record from per-edge arrays only (synthetic data, reduced store records).

        Parameters
        ----------
        xi, xi_after : (E,) array_like
            Scaled overlaps before and after the step (finite).
        kind : (E,) array_like of EdgeKind codes, optional
            Derived from the signs of ``xi`` and ``xi_after`` when None.
        xi_affine : (E,) array_like, optional
            Affine prediction; NaN (unknown) when None.
        flipped : (E,) array_like of bool, optional
            Default: no edge flipped.
        x_bar : float
            Mean contact overlap [sigma_bar] the overlaps are scaled by (default 1).
        dphi, phi, phi_j : float
            Area-fraction increment, area fraction before and jamming area fraction (NaN:
            unknown).
        gamma : float, optional
            Scaled strain increment; overrides ``dphi / (phi - phi_j)`` when given.
        max_displacement : float
            Largest non-affine displacement [sigma_bar] (NaN: unknown).

        Returns
        -------
        Transitions
            With the geometry fields (edges, lengths, ...) None.
        """
        xi = np.asarray(xi, dtype=np.float64)
        xa = np.asarray(xi_after, dtype=np.float64)
        if xi.ndim != 1 or xi.shape != xa.shape:
            raise ValueError(f"xi and xi_after must be 1-d of equal length, got shapes "
                             f"{xi.shape} and {xa.shape}")
        for name, a in (("xi", xi), ("xi_after", xa)):
            bad = ~np.isfinite(a)
            if bad.any():
                k = int(np.argmax(bad))
                raise ValueError(f"{name} must be finite, got {float(a[k])!r} at index {k}")
        if kind is None:
            kind = kind_codes(xi, xa)
        elif np.shape(kind) != xi.shape:
            raise ValueError(f"kind must have shape {xi.shape}, got {np.shape(kind)}")
        dphi, phi = _float_scalar("dphi", dphi), _float_scalar("phi", phi)
        phi_j = _float_scalar("phi_j", phi_j)
        if gamma is None:
            gamma = _gamma_of(dphi, phi, phi_j)
        return cls(xi=xi, xi_after=xa, kind=kind,
                   xi_affine=np.full(xi.shape, np.nan) if xi_affine is None else xi_affine,
                   flipped=np.zeros(xi.shape, bool) if flipped is None else flipped,
                   x_bar=x_bar, dphi=dphi, phi=phi, phi_j=phi_j, gamma=gamma,
                   max_displacement=max_displacement)

    @classmethod
    def from_compression(cls, before, after, dphi: Optional[float] = None,
                         phi_j: Optional[float] = None,
                         triangulation: Optional[Triangulation] = None) -> "Transitions":
        """Transitions of every Delaunay edge of ``before`` into the state ``after``.

        Parameters
        ----------
        before, after : Packing or objects with positions (N, 2), radii (N,), box
            The relaxed packings before and after the step, same particle ids [sigma_bar].
            ``phi`` is taken from a ``phi`` attribute if present, else ``sum(pi R^2) / L^2``.
        dphi : float, optional
            Area-fraction increment of the step; default ``phi_after - phi_before``.
        phi_j : float, optional
            Jamming area fraction; sets ``gamma = dphi / (phi - phi_j)`` (needs phi > phi_j).
        triangulation : Triangulation, optional
            Triangulation of ``before`` (computed if omitted; must match ``before``).

        Returns
        -------
        Transitions
            With every geometry field and ``max_displacement`` set.

        Raises
        ------
        TypeError, ValueError
            Mismatched states, no contacts before (x_bar undefined), phi <= phi_j.
        """
        pos, rad, box, phi = _state(before, "before")
        pos2, rad2, box2, phi2 = _state(after, "after")
        n = pos.shape[0]
        if pos2.shape[0] != n:
            raise ValueError(f"after has N={pos2.shape[0]} particles, before has N={n}")
        dphi = _float_scalar("dphi", phi2 - phi if dphi is None else dphi)
        if math.isnan(dphi):
            raise ValueError(f"dphi must be finite, got {dphi!r}")
        phi_j = math.nan if phi_j is None else _float_scalar("phi_j", phi_j)
        gamma = _gamma_of(dphi, phi, phi_j)
        tri = _checked_triangulation(triangulation, before, pos, rad, box)
        i, j = tri.edges[:, 0], tri.edges[:, 1]
        s = tri.edge_shifts
        x = tri.overlaps
        d_len = tri.lengths
        contact = x > 0.0
        if not contact.any():
            raise ValueError("before has no contact edges (x > 0): x_bar is undefined")
        x_bar = float(np.mean(x[contact]))
        # the same pair and image after; re-base the image for boundary crossings
        p0 = tri.positions
        old = p0[j] + s * box - p0[i]
        p2 = np.mod(pos2, box2)
        raw = p2[j] - p2[i]
        s2 = np.rint((old * (box2 / box) - raw) / box2).astype(np.int64)
        new = p2[j] + s2 * box2 - p2[i]  # same operation order as the triangulation
        length2 = np.sqrt(np.einsum("ij,ij->i", new, new))
        x2 = rad2[i] + rad2[j] - length2
        return cls(n=n, edges=tri.edges, edge_shifts=s, edge_shifts_after=s2,
                   lengths=d_len, overlaps=x, overlaps_after=x2, xi=x / x_bar,
                   xi_affine=(x + d_len * dphi / (2.0 * phi)) / x_bar, xi_after=x2 / x_bar,
                   kind=kind_codes(x, x2), flipped=_flipped(i, j, s2, p2, rad2, box2, n),
                   x_bar=x_bar, dphi=dphi, phi=phi, phi_after=phi2, phi_j=phi_j,
                   gamma=gamma, box=box, box_after=box2,
                   max_displacement=_max_displacement(p0, box, p2, box2))

    def with_phi_j(self, phi_j: float) -> "Transitions":
        """The same edges with a new jamming point and ``gamma = dphi / (phi - phi_j)``.

        Parameters
        ----------
        phi_j : float
            Jamming area fraction (< phi; NaN makes gamma unknown).

        Returns
        -------
        Transitions
        """
        phi_j = _float_scalar("phi_j", phi_j)
        return dataclasses.replace(self, phi_j=phi_j,
                                   gamma=_gamma_of(self.dphi, self.phi, phi_j))

    def to_tree(self) -> dict:
        """The record as a dict of numpy arrays and Python scalars (None fields left out).

        Returns
        -------
        dict
            Field name -> value; :meth:`from_tree` is its exact inverse.
        """
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None:
                continue
            out[f.name] = np.array(v) if isinstance(v, np.ndarray) else v
        return out

    @classmethod
    def from_tree(cls, tree: dict) -> "Transitions":
        """Inverse of :meth:`to_tree` (unknown keys raise ValueError).

        Parameters
        ----------
        tree : dict
            Field name -> array or scalar, as written by :meth:`to_tree`.

        Returns
        -------
        Transitions
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(tree) - names
        if unknown:
            raise ValueError(f"unknown Transitions fields: {sorted(unknown)}")
        return cls(**tree)

    # ------------------------------------------------------------------ views
    @property
    def n_edges(self) -> int:
        """Number of edges E."""
        return int(self.xi.shape[0])

    @property
    def n_flipped(self) -> int:
        """Number of flipped edges."""
        return int(np.count_nonzero(self.flipped))

    def counts(self) -> dict:
        """Number of edges of each kind, ``{"CC": ..., "VV": ..., "CV": ..., "VC": ...}``."""
        c = np.bincount(self.kind, minlength=4)
        return {k.name: int(c[k]) for k in EdgeKind}

    def select(self, mask) -> "Transitions":
        """A new record restricted to the edges where ``mask`` (E,) bool is True."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n_edges,):
            raise ValueError(f"mask must have shape ({self.n_edges},), got {mask.shape}")
        kw = {name: getattr(self, name)[mask] for name in _ARRAYS
              if getattr(self, name) is not None}
        return dataclasses.replace(self, **kw)

    def without_flips(self) -> "Transitions":
        """Only the edges that are still edges after the step."""
        return self.select(~self.flipped)

    def __repr__(self):
        c = self.counts()
        return (f"Transitions(edges={self.n_edges}, CC={c['CC']}, VV={c['VV']}, "
                f"CV={c['CV']}, VC={c['VC']}, flipped={self.n_flipped}, "
                f"x_bar={self.x_bar:.3g}, dphi={self.dphi:.3g}, gamma={self.gamma:.3g})")

    # ------------------------------------------------------------------ HDF5
    def save(self, target, group: str = "/transitions", overwrite: bool = True) -> None:
        """Write to HDF5 (schema ``granstoch.transitions``, version 2).

        Parameters
        ----------
        target : h5py.Group or str or os.PathLike
            An open, empty (or previously written transitions) group to write into, or a
            file path: then ``group`` of that file is written atomically (``"/"`` writes a
            whole new file).
        group : str
            Group name inside the file when ``target`` is a path.
        overwrite : bool
            Replace what is there.
        """
        if isinstance(target, h5py.Group):
            for key in list(target.keys()):
                if key in _ARRAYS and overwrite:
                    del target[key]
                else:
                    raise ValueError(f"group {target.name!r} is not empty (holds {key!r})")
            target.attrs["complete"] = False
            self._write(target)
            target.attrs["complete"] = True
            return
        with fileio.atomic_group(os.fspath(target), group, overwrite=overwrite) as g:
            self._write(g)

    def _write(self, g) -> None:
        fileio.write_schema(g, SCHEMA, SCHEMA_VERSION)
        for name in _SCALARS:
            value = getattr(self, name)
            if value is not None:
                g.attrs[name] = value
        for name in _ARRAYS:
            if getattr(self, name) is not None:
                g.create_dataset(name, data=getattr(self, name))

    @classmethod
    def load(cls, source, group: str = "/transitions") -> "Transitions":
        """Read transitions written by :meth:`save` (an h5py group, or a path and group).

        Raises
        ------
        granstoch.errors.FileFormatError
            Not a complete ``granstoch.transitions`` group, or missing/corrupt data.
        """
        if isinstance(source, h5py.Group):
            return _read(cls, source)
        with fileio.open_group(source, group) as g:
            return _read(cls, g)


def _checked_triangulation(tri, before, pos, rad, box) -> Triangulation:
    if tri is None:
        return Triangulation(before)
    if not isinstance(tri, Triangulation):
        raise TypeError(f"triangulation must be a Triangulation, got {type(tri).__name__}")
    if tri.n != pos.shape[0] or tri.box != box or not np.array_equal(tri.radii, rad) or \
            not np.array_equal(tri.positions, np.where(np.mod(pos, box) >= box, 0.0,
                                                       np.mod(pos, box))):
        raise ValueError("triangulation does not belong to the packing 'before'")
    return tri


def _flipped(i, j, s2, p2, rad2, box2, n) -> np.ndarray:
    """Is (i, j, shift') an edge of the triangulation after the step?  (E,) bool."""
    tri2 = Triangulation.from_arrays(p2, rad2, box2)
    # i == j edges need the canonical (lexicographically positive) shift sign
    self_neg = (i == j) & ((s2[:, 0] < 0) | ((s2[:, 0] == 0) & (s2[:, 1] < 0)))
    s2c = np.where(self_neg[:, None], -s2, s2)
    h = int(max(np.abs(s2c).max(initial=0), np.abs(tri2.edge_shifts).max(initial=0))) + 1
    return ~np.isin(edge_codes(i, j, s2c, n, h), tri2.edge_codes(h))


def _max_displacement(p0, box, p2, box2) -> float:
    """max_i |r'_i - (L'/L) r_i| over particles, minimum image in the box after [sigma_bar]."""
    d = p2 - p0 * (box2 / box)
    d -= box2 * np.rint(d / box2)
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", d, d), initial=0.0)))


def _read(cls, g) -> Transitions:
    version = fileio.check_schema(g, SCHEMA, SCHEMA_VERSION)
    where = f"{g.name!r} in {g.file.filename!r}"
    required = _ARRAYS if version == 1 else _EDGE_ARRAYS
    try:
        kw = {name: g[name][()] for name in required}
        kw.update({name: g[name][()] for name in _ARRAYS if name not in kw and name in g})
        kw.update({name: g.attrs[name] for name in _SCALARS
                   if name in g.attrs or version == 1 and name != "max_displacement"})
    except KeyError as exc:
        raise FileFormatError(f"truncated transitions group {where}: {exc}") from exc
    except OSError as exc:
        raise FileFormatError(f"unreadable transitions group {where}: {exc}") from exc
    try:
        # conversions inside the wrapper: a corrupt attribute is a FileFormatError too
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise FileFormatError(f"corrupt transitions group {where}: {exc}") from exc
