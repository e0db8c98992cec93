"""Transitions of generalised overlaps in one compression step (Sec. 3.1 of the seed paper).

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

Kinds (codes exported as module constants): CC = 0 (x > 0, x' > 0), VV = 1 (x <= 0,
x' <= 0), CV = 2 (x > 0, x' <= 0), VC = 3 (x <= 0, x' > 0). An edge is ``flipped`` when
``(i, j, shift')`` is not an edge of the triangulation of the packing after the step.
"""

from __future__ import annotations

import math
import os
from typing import Optional

import h5py
import numpy as np

from .. import fileio
from ..errors import FileFormatError
from .triangulation import Triangulation, edge_codes

__all__ = ["Transitions", "CC", "VV", "CV", "VC", "KIND_NAMES"]

CC, VV, CV, VC = 0, 1, 2, 3
KIND_NAMES = ("CC", "VV", "CV", "VC")

SCHEMA = "granstoch.transitions"
SCHEMA_VERSION = 1

_ARRAYS = ("edges", "edge_shifts", "edge_shifts_after", "lengths", "overlaps",
           "overlaps_after", "xi", "xi_affine", "xi_after", "kind", "flipped")
_SCALARS = ("n", "box", "box_after", "x_bar", "dphi", "phi", "phi_after", "phi_j", "gamma")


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
    """float(value), finite (NaN allowed only where the caller handles it: phi_j)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v) and not (name == "phi_j" and math.isnan(v)):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


def _int_scalar(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if not (math.isfinite(v) and v.is_integer()):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(v)


class Transitions:
    """Per-edge overlaps before/after one compression step and their classification.

    Build with :meth:`from_compression`; the constructor takes the finished arrays.

    Attributes
    ----------
    n : int
        Number of particles.
    edges, edge_shifts : (E, 2) int64
        Edges of the triangulation before the step (``i <= j``, image shift of ``j``).
    edge_shifts_after : (E, 2) int64
        The same image re-based after wrapping (module docstring).
    lengths, overlaps : (E,) float64
        D and x before (length units); ``overlaps_after`` : x' (length units).
    xi, xi_affine, xi_after : (E,) float64
        Scaled overlaps (dimensionless, divided by ``x_bar``).
    kind : (E,) int8
        CC = 0, VV = 1, CV = 2, VC = 3.
    flipped : (E,) bool
        Edge absent from the triangulation after the step. ``n_flipped`` counts them.
    x_bar : float
        Mean overlap of contact edges before (length units).
    dphi, phi, phi_after : float
        Area-fraction increment and area fractions before/after.
    phi_j : float or None
        Jamming area fraction, if given; ``gamma = dphi / (phi - phi_j)`` (None without).
    box, box_after : float
        Box lengths before/after.
    """

    def __init__(self, *, n, edges, edge_shifts, edge_shifts_after, lengths, overlaps,
                 overlaps_after, xi, xi_affine, xi_after, kind, flipped, x_bar, dphi, phi,
                 phi_after, phi_j, gamma, box, box_after):
        self.n = _int_scalar("n", n)
        if self.n < 1:
            raise ValueError(f"n must be >= 1, got {self.n}")
        arrays = dict(edges=(edges, np.int64, (-1, 2)),
                      edge_shifts=(edge_shifts, np.int64, (-1, 2)),
                      edge_shifts_after=(edge_shifts_after, np.int64, (-1, 2)),
                      lengths=(lengths, np.float64, (-1,)),
                      overlaps=(overlaps, np.float64, (-1,)),
                      overlaps_after=(overlaps_after, np.float64, (-1,)),
                      xi=(xi, np.float64, (-1,)), xi_affine=(xi_affine, np.float64, (-1,)),
                      xi_after=(xi_after, np.float64, (-1,)), kind=(kind, np.int8, (-1,)),
                      flipped=(flipped, np.bool_, (-1,)))
        e = None
        for name, (value, dtype, shape) in arrays.items():
            try:
                raw = np.asarray(value)
                if dtype is not np.float64 and raw.dtype.kind == "f" and not \
                        np.all(np.isfinite(raw) & (raw == np.round(raw))):
                    raise ValueError(f"{name} must hold integers, got a non-integral value")
                a = np.array(raw, dtype=dtype, copy=True)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{name} must be an array of {np.dtype(dtype).name}: {exc}") from None
            if a.ndim != len(shape) or (len(shape) == 2 and a.shape[1] != shape[1]):
                raise ValueError(f"{name} must have shape {shape} (E = edges), got {a.shape}")
            if e is None:
                e = a.shape[0]
            elif a.shape[0] != e:
                raise ValueError(f"{name} has {a.shape[0]} rows, expected E={e}")
            if dtype is np.float64:
                bad = ~np.isfinite(a)
                if bad.any():
                    k = int(np.argmax(bad))
                    raise ValueError(f"{name} must be finite, got {float(a[k])!r} at index {k}")
            a.setflags(write=False)
            setattr(self, name, a)
        bad = (self.edges < 0) | (self.edges >= self.n)
        if bad.any():
            k = tuple(int(v) for v in np.argwhere(bad)[0])
            raise ValueError(f"edges must hold particle ids in [0, n={self.n}), got "
                             f"{int(self.edges[k])} at index {k}")
        bad = (self.kind < CC) | (self.kind > VC)
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(f"kind codes must be in {{0, 1, 2, 3}} (CC, VV, CV, VC), got "
                             f"{int(self.kind[k])} at index {k}")
        self.x_bar = _float_scalar("x_bar", x_bar)
        if not self.x_bar > 0:
            raise ValueError(f"x_bar must be > 0 (mean contact overlap), got {self.x_bar!r}")
        self.dphi = _float_scalar("dphi", dphi)
        self.phi = _float_scalar("phi", phi)
        self.phi_after = _float_scalar("phi_after", phi_after)
        # phi_j None or NaN (the HDF5 encoding of None): no jamming point, no gamma
        phi_j = None if phi_j is None else _float_scalar("phi_j", phi_j)
        self.phi_j = None if phi_j is None or math.isnan(phi_j) else phi_j
        self.gamma = None if self.phi_j is None else _float_scalar("gamma", gamma)
        self.box = _float_scalar("box", box)
        self.box_after = _float_scalar("box_after", box_after)
        for name in ("box", "box_after"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_compression(cls, before, after, dphi: Optional[float] = None,
                         phi_j: Optional[float] = None,
                         triangulation: Optional[Triangulation] = None) -> "Transitions":
        """Transitions of every Delaunay edge of ``before`` into the state ``after``.

        Parameters
        ----------
        before, after : Packing or objects with positions (N, 2), radii (N,), box
            The relaxed packings before and after the step, same particle ids. ``phi`` is
            taken from a ``phi`` attribute if present, else ``sum(pi R^2) / L^2``.
        dphi : float, optional
            Area-fraction increment of the step; default ``phi_after - phi_before``.
        phi_j : float, optional
            Jamming area fraction; sets ``gamma = dphi / (phi - phi_j)`` (needs phi > phi_j).
        triangulation : Triangulation, optional
            Triangulation of ``before`` (computed if omitted; must match ``before``).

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
        if dphi is None:
            dphi = phi2 - phi
        dphi = float(dphi)
        if not math.isfinite(dphi):
            raise ValueError(f"dphi must be finite, got {dphi!r}")
        gamma = None
        if phi_j is not None:
            phi_j = float(phi_j)
            if not math.isfinite(phi_j) or not phi_j < phi:
                raise ValueError(f"phi_j must be finite and < phi={phi!r}, got {phi_j!r}")
            gamma = dphi / (phi - phi_j)
        if triangulation is None:
            triangulation = Triangulation(before)
        elif not isinstance(triangulation, Triangulation):
            raise TypeError(f"triangulation must be a Triangulation, got "
                            f"{type(triangulation).__name__}")
        tri = triangulation
        if tri.n != n or tri.box != box or not np.array_equal(tri.radii, rad) or \
                not np.array_equal(tri.positions, np.where(np.mod(pos, box) >= box, 0.0,
                                                           np.mod(pos, box))):
            raise ValueError("triangulation does not belong to the packing 'before'")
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
        after_contact = x2 > 0.0
        kind = np.where(contact, np.where(after_contact, CC, CV),
                        np.where(after_contact, VC, VV)).astype(np.int8)
        # flips: is (i, j, shift') an edge of the triangulation after?
        tri2 = Triangulation.from_arrays(p2, rad2, box2)
        # i == j edges need the canonical (lexicographically positive) shift sign
        self_neg = (i == j) & ((s2[:, 0] < 0) | ((s2[:, 0] == 0) & (s2[:, 1] < 0)))
        s2c = np.where(self_neg[:, None], -s2, s2)
        h = int(max(np.abs(s2c).max(initial=0), np.abs(tri2.edge_shifts).max(initial=0))) + 1
        flipped = ~np.isin(edge_codes(i, j, s2c, n, h), tri2.edge_codes(h))
        return cls(n=n, edges=tri.edges, edge_shifts=s, edge_shifts_after=s2,
                   lengths=d_len, overlaps=x, overlaps_after=x2, xi=x / x_bar,
                   xi_affine=(x + d_len * dphi / (2.0 * phi)) / x_bar, xi_after=x2 / x_bar,
                   kind=kind, flipped=flipped, x_bar=x_bar, dphi=dphi, phi=phi,
                   phi_after=phi2, phi_j=phi_j, gamma=gamma, box=box, box_after=box2)

    # ------------------------------------------------------------------ views
    @property
    def n_edges(self) -> int:
        return int(self.xi.shape[0])

    @property
    def n_flipped(self) -> int:
        return int(np.count_nonzero(self.flipped))

    def counts(self) -> dict:
        """Number of edges of each kind, ``{"CC": ..., "VV": ..., "CV": ..., "VC": ...}``."""
        c = np.bincount(self.kind, minlength=4)
        return {name: int(c[k]) for k, name in enumerate(KIND_NAMES)}

    def select(self, mask) -> "Transitions":
        """A new Transitions restricted to the edges where ``mask`` (E,) bool is True."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n_edges,):
            raise ValueError(f"mask must have shape ({self.n_edges},), got {mask.shape}")
        kw = {name: getattr(self, name)[mask] for name in _ARRAYS}
        kw.update({name: getattr(self, name) for name in _SCALARS})
        return Transitions(**kw)

    def without_flips(self) -> "Transitions":
        """Only the edges that are still edges after the step."""
        return self.select(~self.flipped)

    def __repr__(self):
        c = self.counts()
        return (f"Transitions(edges={self.n_edges}, CC={c['CC']}, VV={c['VV']}, "
                f"CV={c['CV']}, VC={c['VC']}, flipped={self.n_flipped}, "
                f"x_bar={self.x_bar:.3g}, dphi={self.dphi:.3g}, gamma={self.gamma})")

    # ------------------------------------------------------------------ HDF5
    def save(self, target, group: str = "/transitions", overwrite: bool = True) -> None:
        """Write to HDF5 (schema ``granstoch.transitions``, version 1).

        Parameters
        ----------
        target : h5py.Group or str or os.PathLike
            An open, empty (or previously written transitions) group to write into, or a
            file path: then ``group`` of that file is written atomically (``"/"`` writes a
            whole new file).
        group : str
            Group name inside the file when ``target`` is a path.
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
            g.attrs[name] = np.nan if value is None else value
        for name in _ARRAYS:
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
            return cls._read(source)
        with fileio.open_group(source, group) as g:
            return cls._read(g)

    @classmethod
    def _read(cls, g) -> "Transitions":
        fileio.check_schema(g, SCHEMA, SCHEMA_VERSION)
        where = f"{g.name!r} in {g.file.filename!r}"
        try:
            kw = {name: g[name][()] for name in _ARRAYS}
            kw.update({name: g.attrs[name] for name in _SCALARS})
        except KeyError as exc:
            raise FileFormatError(f"truncated transitions group {where}: {exc}") from exc
        except OSError as exc:
            raise FileFormatError(f"unreadable transitions group {where}: {exc}") from exc
        try:
            # conversions inside the wrapper: a corrupt attribute is a FileFormatError too
            phi_j = _float_scalar("phi_j", kw["phi_j"])
            kw["phi_j"] = None if math.isnan(phi_j) else phi_j
            if kw["phi_j"] is None:
                kw["gamma"] = None
            return cls(**kw)
        except (TypeError, ValueError) as exc:
            raise FileFormatError(f"corrupt transitions group {where}: {exc}") from exc
