"""The state of a 2D soft-disk packing in a periodic square box, and its observables.

A :class:`Packing` is immutable: its arrays are read-only copies, derived quantities are
computed on first use and cached, and every operation that changes the state (relaxation,
compression) returns a new :class:`Packing`.
"""

from __future__ import annotations

import functools
import json
import math
import os
from typing import Optional, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from .. import fileio
from ..errors import FileFormatError
from ..validation import ReadOnlyPickle, freeze, readonly
from .core import Engine
from .scene import Scene

__all__ = ["Packing", "Contacts", "rattler_mask"]

SCHEMA = "granstoch.packing"
SCHEMA_VERSION = 1


def rattler_mask(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """Rattlers of a contact graph: fewer than 3 contacts, removed iteratively.

    Parameters
    ----------
    i, j : (K,) int arrays
        The two particles of every contact.
    n : int
        Number of particles.

    Returns
    -------
    (N,) bool array
        True for rattlers; the others form the backbone (the 3-core of the graph).
    """
    alive = np.ones(n, dtype=bool)
    while True:
        keep = alive[i] & alive[j]
        z = np.bincount(i[keep], minlength=n) + np.bincount(j[keep], minlength=n)
        drop = alive & (z < 3)
        if not drop.any():
            break
        alive &= ~drop
    return ~alive


def _float_array(name, value, shape):
    """A private float64 C-contiguous copy of ``value``, validated (shape, finite)."""
    try:
        a = np.array(value, dtype=np.float64, order="C", copy=True)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an array of real numbers, got {type(value).__name__}") \
            from None
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        idx = np.argwhere(bad)[0]
        raise ValueError(f"{name} must be finite, got {float(a[tuple(idx)])!r} at index {tuple(idx)}")
    return a


class Contacts(tuple):
    """Contact list ``(i, j, shift)``: i < j int64 (K,), image shift of j int64 (K, 2)."""

    __slots__ = ()

    def __new__(cls, i: np.ndarray, j: np.ndarray, shift: np.ndarray) -> "Contacts":
        return super().__new__(cls, (i, j, shift))

    i = property(lambda self: self[0])
    j = property(lambda self: self[1])
    shift = property(lambda self: self[2])


class Packing(ReadOnlyPickle):
    """Positions, radii and dynamic state of N disks in an L x L periodic box.

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Centres [sigma_bar]; wrapped into [0, L).
    radii : array_like, shape (N,)
        Radii [sigma_bar], > 0.
    box : float
        Side L of the periodic square box [sigma_bar].
    masses : array_like, shape (N,), optional
        Masses (default: ``scene.mass`` for every particle, or 1).
    velocities : array_like, shape (N, 2), optional
        Default zero.
    omegas : array_like, shape (N,), optional
        Angular velocities; only frictional packings carry them (None otherwise).
    history : tuple (pairs, springs), optional
        Tangential springs of the open contacts: ``pairs`` int (K, 2) with i < j and
        ``springs`` float (K, 2).  Only frictional packings carry them.
    scene : Scene, optional
        Contact law and tolerances used by relaxations (default ``Scene(n=N)``).
    metadata : dict, optional
        JSON-serialisable provenance (relaxer, tolerance, steps, seed, ...).

    Raises
    ------
    ValueError, TypeError
        On non-finite values, non-positive radii or box, N < 2, shapes that do not match,
        or an area fraction phi >= 1.
    """

    def __init__(self, positions: ArrayLike, radii: ArrayLike, box: float, *,
                 masses: Optional[ArrayLike] = None, velocities: Optional[ArrayLike] = None,
                 omegas: Optional[ArrayLike] = None,
                 history: Optional[Tuple[ArrayLike, ArrayLike]] = None,
                 scene: Optional[Scene] = None, metadata: Optional[dict] = None,
                 _trusted: frozenset = frozenset()):
        # _trusted (used by replace() only): names of arguments that are the validated,
        # read-only arrays of another Packing; immutable, so they are shared, not copied
        radii = np.asarray(radii)
        if radii.ndim != 1:
            raise ValueError(f"radii must have shape (N,), got {radii.shape}")
        n = radii.shape[0]
        if n < 2:
            raise ValueError(f"a packing needs N >= 2 particles, got N = {n}")
        if "radii" not in _trusted:
            radii = _float_array("radii", radii, (n,))
        if "radii" not in _trusted and (radii <= 0).any():
            k = int(np.argmax(radii <= 0))
            raise ValueError(f"radii must be > 0, got {float(radii[k])!r} at index {k}")
        try:
            box = float(box)
        except (TypeError, ValueError):
            raise TypeError(f"box must be a real number, got {box!r}") from None
        if not (math.isfinite(box) and box > 0):
            raise ValueError(f"box must be finite and > 0, got {box!r}")
        if 2 * radii.max() >= box:
            raise ValueError(
                f"box = {box!r} is too small: the largest diameter is {float(2 * radii.max())!r} "
                f"(a disk would overlap its own periodic image)")
        if "positions" not in _trusted:
            positions = _float_array("positions", positions, (n, 2))
            # np.mod is slow (~0.5 ms for N = 8192) and returns positions in [0, L)
            # unchanged (bit for bit; -0.0 becomes +0.0), so wrap only if needed
            if np.signbit(positions).any() or not positions.max() < box:
                positions = np.mod(positions, box)
                positions[positions >= box] = 0.0  # np.mod can round up to exactly box
        phi = float(np.pi * np.sum(radii ** 2) / box ** 2)
        if phi >= 1:
            raise ValueError(f"area fraction phi = {phi!r} is impossible (must be < 1)")
        if scene is None:
            scene = Scene(n=n)
        elif not isinstance(scene, Scene):
            raise TypeError(f"scene must be a granstoch.Scene, got {type(scene).__name__}")
        if masses is None:
            masses = np.full(n, scene.mass)
        if "masses" not in _trusted:
            masses = _float_array("masses", masses, (n,))
        if "masses" not in _trusted and (masses <= 0).any():
            k = int(np.argmax(masses <= 0))
            raise ValueError(f"masses must be > 0, got {float(masses[k])!r} at index {k}")
        if "velocities" not in _trusted:
            velocities = (np.zeros((n, 2)) if velocities is None
                          else _float_array("velocities", velocities, (n, 2)))
        if omegas is not None and "omegas" not in _trusted:
            omegas = freeze(_float_array("omegas", omegas, (n,)))
        if history is not None and "history" not in _trusted:
            pairs, springs = history
            pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
            springs = _float_array("history springs", springs, (pairs.shape[0], 2))
            if pairs.size and (pairs.min() < 0 or pairs.max() >= n
                               or (pairs[:, 0] >= pairs[:, 1]).any()):
                raise ValueError("history pairs must be particle ids with i < j < N")
            history = (readonly(pairs), freeze(springs))
        # every array below is a private copy made by _float_array (or np.mod)
        self._positions = freeze(positions)
        self._radii = freeze(radii)
        self._box = box
        self._masses = freeze(masses)
        self._velocities = freeze(velocities)
        self._omegas = omegas
        self._history = history
        self._scene = scene
        self._metadata = dict(metadata or {})
        self._phi = phi

    # ----------------------------------------------------------------- state
    positions = property(lambda self: self._positions, doc="(N, 2) centres, read-only.")
    radii = property(lambda self: self._radii, doc="(N,) radii, read-only.")
    box = property(lambda self: self._box, doc="Side L of the periodic box.")
    masses = property(lambda self: self._masses, doc="(N,) masses, read-only.")
    velocities = property(lambda self: self._velocities, doc="(N, 2) velocities.")
    omegas = property(lambda self: self._omegas,
                      doc="(N,) angular velocities, or None for frictionless packings.")
    history = property(lambda self: self._history,
                       doc="(pairs (K, 2), springs (K, 2)) tangential springs, or None.")
    scene = property(lambda self: self._scene, doc="The Scene of this packing.")
    phi = property(lambda self: self._phi, doc="Area fraction sum(pi R^2) / L^2.")

    @property
    def metadata(self) -> dict:
        """Provenance (a copy): relaxer, parameters, tolerance, steps, seed, ..."""
        return dict(self._metadata)

    @property
    def n(self) -> int:
        return self._radii.shape[0]

    def __len__(self) -> int:
        return self.n

    def __repr__(self) -> str:
        return (f"Packing(n={self.n}, box={self.box:.6g}, phi={self.phi:.6f}, "
                f"scene={self.scene.name!r}, frictional={self.history is not None})")

    def replace(self, **changes) -> "Packing":
        """A new packing with some constructor arguments changed (validated again)."""
        kw = dict(positions=self._positions, radii=self._radii, box=self._box,
                  masses=self._masses, velocities=self._velocities, omegas=self._omegas,
                  history=self._history, scene=self._scene, metadata=self._metadata)
        unknown = set(changes) - set(kw)
        if unknown:
            raise TypeError(f"replace() got unexpected arguments {sorted(unknown)}")
        # unchanged arrays are shared (they are read-only and validated); positions only
        # if the box is unchanged (else they are wrapped again), and only when N is kept
        same_n = "radii" not in changes or np.shape(changes["radii"]) == self._radii.shape
        trusted = {k for k in ("radii", "masses", "velocities", "omegas", "history")
                   if k not in changes and same_n}
        if "positions" not in changes and "box" not in changes and same_n:
            trusted.add("positions")
        kw.update(changes)
        return Packing(**kw, _trusted=frozenset(trusted))

    @classmethod
    def from_arrays(cls, positions: ArrayLike, radii: ArrayLike, box: float,
                    masses: Optional[ArrayLike] = None, **kw) -> "Packing":
        """Build a packing from plain arrays made elsewhere (validated)."""
        return cls(positions, radii, box, masses=masses, **kw)

    @classmethod
    def from_npz(cls, path: Union[str, os.PathLike],
                 scene: Optional[Scene] = None) -> "Packing":
        """Read ``positions``, ``radii``, ``box`` (and optional ``masses``) from an npz."""
        with np.load(path) as z:
            missing = {"positions", "radii", "box"} - set(z.files)
            if missing:
                raise ValueError(f"{path!r} lacks arrays {sorted(missing)}")
            masses = z["masses"] if "masses" in z.files else None
            return cls(z["positions"], z["radii"], float(z["box"]), masses=masses,
                       scene=scene)

    @classmethod
    def from_lammps_data(cls, path: Union[str, os.PathLike], scene: Optional[Scene] = None,
                         masses="lammps") -> "Packing":
        """Read a LAMMPS data file written with ``atom_style sphere`` (2D, square box).

        Parameters
        ----------
        path : str or os.PathLike
        scene : Scene, optional
        masses : "lammps", None or array_like
            ``"lammps"`` takes LAMMPS' own convention ``m = density * 4/3 pi r^3`` (what
            ``atom_style sphere`` uses even in 2D); None gives every particle
            ``scene.mass``; an array is used as given.

        Raises
        ------
        ValueError
            Missing box or Atoms section, a box that is not square, or bad values.
        """
        lo_hi = {}
        rows = []
        with open(path) as fh:
            lines = [ln.split("#")[0].strip() for ln in fh]
        k = 0
        while k < len(lines):
            ln = lines[k]
            parts = ln.split()
            if len(parts) == 4 and parts[2] in ("xlo", "ylo"):
                lo_hi[parts[2][0]] = (float(parts[0]), float(parts[1]))
            if ln == "Atoms":
                k += 1
                while k < len(lines) and lines[k] == "":
                    k += 1
                while k < len(lines) and lines[k] != "":
                    rows.append(lines[k].split())
                    k += 1
                continue
            k += 1
        if set(lo_hi) != {"x", "y"}:
            raise ValueError(f"{path!r}: no 'xlo xhi' / 'ylo yhi' box lines")
        if not rows:
            raise ValueError(f"{path!r}: no Atoms section")
        lx = lo_hi["x"][1] - lo_hi["x"][0]
        ly = lo_hi["y"][1] - lo_hi["y"][0]
        if not np.isclose(lx, ly, rtol=1e-12):
            raise ValueError(f"{path!r}: box is {lx!r} x {ly!r}, granstoch needs a square box")
        try:
            a = np.array([[float(v) for v in r[:7]] for r in rows])
        except ValueError as exc:
            raise ValueError(f"{path!r}: bad Atoms line: {exc}") from None
        if a.shape[1] < 7:
            raise ValueError(f"{path!r}: Atoms lines need 'id type diameter density x y z'")
        a = a[np.argsort(a[:, 0])]
        radii = 0.5 * a[:, 2]
        pos = a[:, 4:6] - np.array([lo_hi["x"][0], lo_hi["y"][0]])
        if isinstance(masses, str) and masses == "lammps":
            masses = a[:, 3] * 4.0 / 3.0 * np.pi * radii ** 3
        return cls(pos, radii, lx, masses=masses, scene=scene)

    # ------------------------------------------------------------ contacts
    @functools.cached_property
    def _contact_data(self):
        # A cKDTree with periodic boxsize finds every pair closer than the largest
        # possible contact distance 2 R_max; we then keep the true overlaps.
        tree = cKDTree(self._positions, boxsize=self._box)
        pairs = tree.query_pairs(2 * self._radii.max(), output_type="ndarray")
        if pairs.size == 0:
            pairs = np.zeros((0, 2), dtype=np.int64)
        pairs = np.sort(pairs.astype(np.int64), axis=1)
        i, j = pairs[:, 0], pairs[:, 1]
        d = self._positions[j] - self._positions[i]
        shift = -np.rint(d / self._box).astype(np.int64)
        d = d + shift * self._box
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        x = self._radii[i] + self._radii[j] - dist
        keep = x > 0
        order = np.lexsort((j[keep], i[keep]))
        out = [a[keep][order] for a in (i, j, shift, x, dist, d)]
        return tuple(readonly(a) for a in out)

    def contacts(self) -> Contacts:
        """Pairs in contact (overlap > 0 at the minimum-image distance).

        Returns
        -------
        Contacts
            ``(i, j, shift)``: int64 (K,), int64 (K,), int64 (K, 2); i < j, the partner
            sits at ``positions[j] + shift * box``; sorted by (i, j).
        """
        i, j, shift = self._contact_data[:3]
        return Contacts(i, j, shift)

    @property
    def overlaps(self) -> np.ndarray:
        """(K,) overlaps x = R_i + R_j - d_ij of the contacts, in the order of contacts()."""
        return self._contact_data[3]

    @property
    def n_contacts(self) -> int:
        return int(self._contact_data[3].shape[0])

    @property
    def mean_overlap(self) -> float:
        """Mean overlap x_m over the contacts (0 if there are none)."""
        x = self._contact_data[3]
        return float(x.mean()) if x.size else 0.0

    @property
    def pressure(self) -> float:
        """Static pressure p / k_n from the 2D virial, ``sum_c k_n x_c d_c / (2 L^2 k_n)``.

        Tangential forces are perpendicular to the branch vector and do not enter the
        trace of the stress.  Dimensionless in 2D.
        """
        x, dist = self._contact_data[3], self._contact_data[4]
        return float(np.sum(x * dist) / (2 * self._box ** 2))

    def contact_counts(self) -> np.ndarray:
        """(N,) number of contacts of every particle."""
        i, j = self._contact_data[0], self._contact_data[1]
        return np.bincount(i, minlength=self.n) + np.bincount(j, minlength=self.n)

    @functools.cached_property
    def rattlers(self) -> np.ndarray:
        """Boolean (N,) mask of rattlers: fewer than 3 contacts, removed iteratively."""
        i, j = self._contact_data[0], self._contact_data[1]
        return freeze(rattler_mask(i, j, self.n))

    @property
    def coordination(self) -> float:
        """Coordination number Z over non-rattlers (0 if every particle is a rattler)."""
        i, j = self._contact_data[0], self._contact_data[1]
        alive = ~self.rattlers
        n_alive = int(alive.sum())
        if n_alive == 0:
            return 0.0
        return 2.0 * int((alive[i] & alive[j]).sum()) / n_alive

    # ----------------------------------------------------------- dynamics
    def forces(self, threads: Optional[int] = None) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """Contact forces and torques of the packing as it stands.

        Returns
        -------
        (forces, torques)
            (N, 2) forces [k_n sigma_bar] and (N,) torques [k_n sigma_bar^2] (None for
            frictionless packings), read-only; the scene's full contact law at the
            packing's velocities, tangential springs projected but not advanced.
        """
        return Engine(self, threads).contact_forces()

    @functools.cached_property
    def max_acceleration(self) -> float:
        """max_i |F_i| / m_i (and R_i |torque_i| / I_i for frictional packings), in units
        of the scene's k_n sigma_bar / m (the units of ``scene.tol``)."""
        f, torque = self.forces()
        a = np.sqrt(np.einsum("ij,ij->i", f, f)) / self._masses
        amax = float(a.max())
        if torque is not None:
            inertia = 0.5 * self._masses * self._radii ** 2
            amax = max(amax, float(np.max(self._radii * np.abs(torque) / inertia)))
        return amax / self._scene.acceleration_scale

    # --------------------------------------------------------------- HDF5
    def save(self, path: Union[str, os.PathLike], group: str = "/",
             overwrite: bool = True) -> None:
        """Write the whole state to HDF5, atomically (see :mod:`granstoch.fileio`).

        Parameters
        ----------
        path : str or os.PathLike
        group : str
            ``"/"`` writes a new file; another name writes (or replaces) that group of an
            existing or new file.
        """
        with fileio.atomic_group(path, group, overwrite=overwrite) as g:
            self._write(g)

    def _write(self, g) -> None:
        fileio.write_schema(g, SCHEMA, SCHEMA_VERSION)
        g.attrs["box"] = self._box
        g.attrs["scene"] = self._scene.to_json()
        g.attrs["metadata"] = json.dumps(self._metadata, sort_keys=True, default=str)
        for name in ("positions", "radii", "masses", "velocities"):
            g.create_dataset(name, data=getattr(self, name))
        if self._omegas is not None:
            g.create_dataset("omegas", data=self._omegas)
        if self._history is not None:
            g.create_dataset("history_pairs", data=self._history[0])
            g.create_dataset("history_springs", data=self._history[1])

    @classmethod
    def load(cls, path: Union[str, os.PathLike], group: str = "/") -> "Packing":
        """Read a packing written by :meth:`save`.

        Raises
        ------
        granstoch.errors.FileFormatError
            The file is not HDF5, is truncated, or holds no complete granstoch packing.
        """
        with fileio.open_group(path, group) as g:
            return cls._read(g)

    @classmethod
    def _read(cls, g) -> "Packing":
        fileio.check_schema(g, SCHEMA, SCHEMA_VERSION)
        try:
            history = None
            if "history_pairs" in g:
                history = (g["history_pairs"][()], g["history_springs"][()])
            return cls(g["positions"][()], g["radii"][()], float(g.attrs["box"]),
                       masses=g["masses"][()], velocities=g["velocities"][()],
                       omegas=g["omegas"][()] if "omegas" in g else None,
                       history=history, scene=Scene.from_json(g.attrs["scene"]),
                       metadata=json.loads(g.attrs["metadata"]))
        except (KeyError, ValueError, TypeError, OSError) as exc:
            raise FileFormatError(f"corrupt packing in {g.file.filename!r}: {exc}") from exc
