"""Packings in the file formats of other simulation codes: GSD (HOOMD-blue, OVITO) and LAMMPS.

===================================  ==========================================================
function                             what
===================================  ==========================================================
:func:`write_gsd` / :func:`read_gsd`  HOOMD-blue's GSD trajectory format (``gsd.hoomd``), which
                                     OVITO and HOOMD open; one frame per packing
:func:`write_lammps_data`            a LAMMPS data file (``atom_style sphere``) for ``read_data``
:func:`read_lammps_data`             read such a file back (positions, radii, masses,
                                     velocities, spins, and the scene when granstoch wrote it)
:func:`read_lammps_dump`             one frame of a LAMMPS text dump (``dump custom``)
===================================  ==========================================================

Conventions (granstoch's units: lengths in sigma_bar, masses in m, time in sqrt(m/k_n)):

GSD
    Positions are written centred, in ``[-L/2, L/2)`` with ``z = 0``, the box as HOOMD's 2D
    box ``[L, L, 0, 0, 0, 0]`` with ``dimensions = 2``; ``diameter = 2 R``, ``mass``,
    ``velocity`` (z = 0), ``moment_inertia = (0, 0, m R^2 / 2)`` and one particle type per
    distinct radius (``typeid``).  GSD stores these as float32, so a reader that only looks
    at them (HOOMD, OVITO) sees positions to about 1e-7 L.  granstoch adds exact float64
    copies and everything else a :class:`~granstoch.Packing` holds in ``log`` chunks under
    ``granstoch/`` (``position``, ``radius``, ``mass``, ``velocity``, ``omega``,
    ``history_pairs``, ``history_springs``, ``scene`` and ``metadata`` as JSON strings), and
    :func:`read_gsd` prefers them: a granstoch GSD round trip is exact.

LAMMPS data
    ``atom_style sphere`` lines ``id type diameter density x y z`` in a box ``[0, L)^2``
    (``-0.5 <= z < 0.5``).  LAMMPS sets the mass of a sphere atom to ``density 4/3 pi r^3``
    even in 2D, so the density written is ``m / (4/3 pi r^3)``: LAMMPS then has the same
    masses as granstoch.  Velocities (and spins ``omega_z`` of frictional packings) go to the
    ``Velocities`` section.  Atom types number the distinct radii, so ``pair_style
    harmonic/cut`` can take one ``pair_coeff`` per pair of types with ``K = k_n / 2`` (LAMMPS'
    energy is ``K (r_c - r)^2``) and ``r_c = R_a + R_b``; ``pair_style="harmonic/cut"``
    writes those coefficients into the file (``PairIJ Coeffs``; LAMMPS then needs the
    ``pair_style`` command before ``read_data``).  The scene is written as JSON on the title
    line, which LAMMPS ignores.  In LAMMPS use ``units lj``, ``dimension 2``, ``boundary p p
    p``, ``fix nve/sphere disc`` (I = m r^2 / 2) and ``fix enforce2d``; the gran styles
    multiply their damping by the effective mass ``m_i m_j / (m_i + m_j)``, so
    ``gamma_n = eta_n / m_eff``.

LAMMPS dump
    ``dump custom`` text frames with at least ``id``, ``x y`` (or ``xs ys``, ``xu yu``,
    ``xsu ysu``) and ``radius`` (or ``diameter``); ``vx vy``, ``mass`` and ``omegaz`` are
    used when present.  A square periodic box is required.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from typing import Union

import numpy as np

from .. import fileio
from .packing import Packing
from .scene import Scene

__all__ = [
    "read_gsd",
    "read_lammps_data",
    "read_lammps_dump",
    "write_gsd",
    "write_lammps_data",
]

PathLike = Union[str, "os.PathLike[str]"]

#: Prefix of granstoch's own log chunks in a GSD frame.
GSD_PREFIX = "granstoch/"
#: Title-line marker of a LAMMPS data file written by granstoch (the scene JSON follows).
LAMMPS_TITLE = "granstoch packing; scene = "
#: Most particle types written; packings with more distinct radii get a single type.
MAX_TYPES = 64


def radius_types(radii: np.ndarray):
    """Number the distinct radii (relative tolerance 1e-12) of a packing.

    Parameters
    ----------
    radii : ndarray, shape (N,)
        Radii [sigma_bar].

    Returns
    -------
    typeid : ndarray of int64, shape (N,)
        0-based type of every particle, by increasing radius; all zero when there are more
        than :data:`MAX_TYPES` distinct radii.
    type_radii : ndarray, shape (T,)
        The radius of each type (for a single merged type: the largest radius).
    """
    r = np.asarray(radii, dtype=float)
    key = np.round(r / r.max(), 12)
    uniq, typeid = np.unique(key, return_inverse=True)
    if len(uniq) > MAX_TYPES:
        return np.zeros(r.shape[0], dtype=np.int64), np.array([r.max()])
    type_radii = np.array([r[typeid == t][0] for t in range(len(uniq))])
    return typeid.astype(np.int64), type_radii


def _import_gsd():
    try:
        import gsd.hoomd
    except ImportError as exc:  # pragma: no cover - gsd is a dependency
        raise ImportError("writing and reading GSD files needs the 'gsd' package "
                          "(python -m pip install gsd)") from exc
    return gsd.hoomd


def _check_packing(packing) -> Packing:
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a granstoch.Packing, got {type(packing).__name__}")
    return packing


# ---------------------------------------------------------------------------- GSD
def _gsd_frame(hoomd, packing: Packing, step: int):
    n, L = packing.n, packing.box
    typeid, type_radii = radius_types(packing.radii)
    f = hoomd.Frame()
    f.configuration.step = int(step)
    f.configuration.dimensions = 2
    f.configuration.box = [L, L, 0.0, 0.0, 0.0, 0.0]
    f.particles.N = n
    f.particles.types = [f"R{r:.6g}" for r in type_radii]
    f.particles.typeid = typeid.astype(np.uint32)
    pos = np.zeros((n, 3))
    pos[:, :2] = packing.positions - 0.5 * L
    f.particles.position = pos
    f.particles.diameter = 2.0 * packing.radii
    f.particles.mass = packing.masses
    vel = np.zeros((n, 3))
    vel[:, :2] = packing.velocities
    f.particles.velocity = vel
    inertia = np.zeros((n, 3))
    inertia[:, 2] = 0.5 * packing.masses * packing.radii ** 2
    f.particles.moment_inertia = inertia
    log = {"position": np.array(packing.positions), "radius": np.array(packing.radii),
           "mass": np.array(packing.masses), "velocity": np.array(packing.velocities),
           "box": np.array([L]), "scene": packing.scene.to_json(),
           "metadata": json.dumps(packing.metadata, sort_keys=True, default=str)}
    if packing.omegas is not None:
        log["omega"] = np.array(packing.omegas)
    if packing.history is not None:
        log["history_pairs"] = np.array(packing.history[0], dtype=np.int64).reshape(-1, 2)
        log["history_springs"] = np.array(packing.history[1]).reshape(-1, 2)
    f.log = {GSD_PREFIX + k: v for k, v in log.items()}
    return f


def write_gsd(packings: Packing | Iterable[Packing], path: PathLike, *,
              append: bool = False) -> int:
    """Write one packing, or a sequence of them as a trajectory, to a GSD file.

    Parameters
    ----------
    packings : Packing or iterable of Packing
        One frame per packing, in order.
    path : str or os.PathLike
        The ``.gsd`` file.
    append : bool
        Add the frames to an existing file instead of replacing it.

    Returns
    -------
    int
        Number of frames in the file afterwards.

    Notes
    -----
    See the module docstring for the layout (centred positions, HOOMD's 2D box, float64
    copies and the scene in ``granstoch/`` log chunks).  ``configuration.step`` is the
    frame's index in the file.

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np
    >>> import granstoch as gs
    >>> p = gs.Packing(np.random.default_rng(0).uniform(0, 10, (20, 2)), np.full(20, 0.5), 10.0)
    >>> path = os.path.join(tempfile.mkdtemp(), "packing.gsd")
    >>> gs.write_gsd([p, p], path)
    2
    >>> q = gs.read_gsd(path, frame=-1)
    >>> bool(np.array_equal(q.positions, p.positions)), q.box
    (True, 10.0)
    """
    hoomd = _import_gsd()
    items = [packings] if isinstance(packings, Packing) else list(packings)
    if not items:
        raise ValueError("packings is empty: nothing to write")
    for p in items:
        _check_packing(p)
    if append and not os.path.exists(os.fspath(path)):
        append = False
    with hoomd.open(os.fspath(path), mode="a" if append else "w") as traj:
        start = len(traj)
        for k, p in enumerate(items):
            traj.append(_gsd_frame(hoomd, p, start + k))
    return start + len(items)


def _frame_index(frame: int, n_frames: int, path) -> int:
    if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)):
        raise TypeError(f"frame must be an int, got {frame!r}")
    if n_frames == 0:
        raise ValueError(f"{os.fspath(path)!r} holds no frame")
    k = int(frame) + n_frames if frame < 0 else int(frame)
    if not 0 <= k < n_frames:
        raise IndexError(f"frame = {frame} is out of range: {os.fspath(path)!r} holds "
                         f"{n_frames} frames")
    return k


def read_gsd(path: PathLike, frame: int = -1, scene: Scene | None = None) -> Packing:
    """Read one frame of a GSD file as a packing.

    Parameters
    ----------
    path : str or os.PathLike
        A GSD file written by :func:`write_gsd`, HOOMD-blue or OVITO.
    frame : int
        Frame index; negative counts from the end (default: the last frame).
    scene : Scene, optional
        Overrides the scene stored by granstoch (files from other codes carry none:
        default ``Scene(n=N)``).

    Returns
    -------
    Packing
        Exact when granstoch wrote the file (float64 ``granstoch/`` log chunks); otherwise
        from the float32 particle data: positions shifted from the centred box to
        ``[0, L)``, radii ``diameter / 2``, masses, velocities (x, y).

    Raises
    ------
    ValueError
        A box that is not square and 2D-periodic (tilts must be 0), or an empty file.
    IndexError
        ``frame`` out of range.
    """
    hoomd = _import_gsd()
    with hoomd.open(os.fspath(path), mode="r") as traj:
        f = traj[_frame_index(frame, len(traj), path)]
    log = {k[len(GSD_PREFIX):]: v for k, v in (f.log or {}).items()
           if k.startswith(GSD_PREFIX)}
    box = np.asarray(f.configuration.box, dtype=float)
    if not np.isclose(box[0], box[1], rtol=1e-6) or np.any(box[3:] != 0):
        raise ValueError(f"{os.fspath(path)!r}: box {box.tolist()} is not a square "
                         f"untilted box")
    if scene is None and "scene" in log:
        scene = Scene.from_json(str(log["scene"]))
    if "position" in log:
        history = None
        if "history_pairs" in log:
            history = (log["history_pairs"], log["history_springs"])
        return Packing(log["position"], log["radius"], float(log["box"][0]),
                       masses=log["mass"], velocities=log["velocity"],
                       omegas=log.get("omega"), history=history, scene=scene,
                       metadata=json.loads(str(log.get("metadata", "{}"))))
    L = float(box[0])
    pos = np.asarray(f.particles.position, dtype=float)[:, :2] + 0.5 * L
    vel = np.asarray(f.particles.velocity, dtype=float)[:, :2]
    return Packing(pos, 0.5 * np.asarray(f.particles.diameter, dtype=float), L,
                   masses=np.asarray(f.particles.mass, dtype=float), velocities=vel,
                   scene=scene, metadata={"source": f"gsd:{os.fspath(path)}"})


# ------------------------------------------------------------------- LAMMPS data
def _pair_coeff_lines(type_radii, k_n: float) -> list[str]:
    out = ["", "PairIJ Coeffs # harmonic/cut", ""]
    for a in range(len(type_radii)):
        for b in range(a, len(type_radii)):
            rc = float(type_radii[a] + type_radii[b])
            out.append(f"{a + 1} {b + 1} {0.5 * k_n!r} {rc!r}")
    return out


def write_lammps_data(packing: Packing, path: PathLike, *,
                      pair_style: str | None = None) -> None:
    """Write a packing as a LAMMPS data file (``atom_style sphere``, 2D periodic box).

    Parameters
    ----------
    packing : Packing
        The state to write; masses are kept exactly through the density (see the module
        docstring), velocities and spins go to the ``Velocities`` section.
    path : str or os.PathLike
        The data file, written atomically.
    pair_style : {None, "harmonic/cut"}
        ``"harmonic/cut"`` also writes ``PairIJ Coeffs`` with ``K = k_n / 2`` and
        ``r_c = R_a + R_b`` (k_n of the packing's scene): the frictionless contact law.

    Notes
    -----
    The file is read by LAMMPS with ``units lj``, ``dimension 2``, ``boundary p p p``,
    ``atom_style sphere`` and ``read_data``; LAMMPS' virial pressure of the frictionless
    contacts then equals :attr:`Packing.pressure` (times k_n).

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np
    >>> import granstoch as gs
    >>> radii = np.where(np.arange(20) % 2, 0.5, 0.7)
    >>> p = gs.Packing(np.random.default_rng(1).uniform(0, 8, (20, 2)), radii, 8.0)
    >>> path = os.path.join(tempfile.mkdtemp(), "packing.data")
    >>> gs.write_lammps_data(p, path, pair_style="harmonic/cut")
    >>> print(open(path).read().splitlines()[2:4])
    ['20 atoms', '2 atom types']
    >>> q = gs.read_lammps_data(path)
    >>> bool(np.allclose(q.masses, 1.0)), bool(np.isclose(q.pressure, p.pressure))
    (True, True)
    """
    p = _check_packing(packing)
    if pair_style not in (None, "harmonic/cut"):
        raise ValueError(f"pair_style must be None or 'harmonic/cut', got {pair_style!r}")
    typeid, type_radii = radius_types(p.radii)
    if pair_style is not None and len(type_radii) == 1 and np.ptp(p.radii) > 0:
        raise ValueError(f"pair_style='harmonic/cut' needs one type per radius, but the "
                         f"packing has more than {MAX_TYPES} distinct radii")
    L, n = p.box, p.n
    r = p.radii
    density = p.masses / (4.0 / 3.0 * math.pi * r ** 3)
    lines = [LAMMPS_TITLE + p.scene.to_json(), "", f"{n} atoms",
             f"{len(type_radii)} atom types", "",
             f"0.0 {L!r} xlo xhi", f"0.0 {L!r} ylo yhi", "-0.5 0.5 zlo zhi"]
    if pair_style is not None:
        lines += _pair_coeff_lines(type_radii, p.scene.k_n)
    lines += ["", "Atoms # sphere", ""]
    x, v = p.positions, p.velocities
    w = np.zeros(n) if p.omegas is None else p.omegas
    lines += [f"{k + 1} {typeid[k] + 1} {float(2 * r[k])!r} {float(density[k])!r} "
              f"{float(x[k, 0])!r} {float(x[k, 1])!r} 0.0" for k in range(n)]
    lines += ["", "Velocities", ""]
    lines += [f"{k + 1} {float(v[k, 0])!r} {float(v[k, 1])!r} 0.0 0.0 0.0 {float(w[k])!r}"
              for k in range(n)]
    fileio.atomic_write_text(path, "\n".join(lines) + "\n")


def _data_sections(path):
    """Header lines and named sections ``{name: [split rows]}`` of a LAMMPS data file."""
    with open(path) as fh:
        raw = fh.read().splitlines()
    title = raw[0] if raw else ""
    lines = [ln.split("#")[0].strip() for ln in raw[1:]]
    header, sections, current = [], {}, None
    for ln in lines:
        if not ln:
            continue
        parts = ln.split()
        if parts[0][0].isalpha():
            current = ln.split()[0] if ln not in ("PairIJ Coeffs", "Pair Coeffs") else ln
            sections[current] = []
        elif current is None:
            header.append(parts)
        else:
            sections[current].append(parts)
    return title, header, sections


def read_lammps_data(path: PathLike, scene: Scene | None = None) -> Packing:
    """Read a LAMMPS data file with ``atom_style sphere`` atoms in a square 2D box.

    Parameters
    ----------
    path : str or os.PathLike
        A data file (from :func:`write_lammps_data`, LAMMPS' ``write_data`` or by hand).
    scene : Scene, optional
        Overrides the scene granstoch wrote on the title line (default there, else
        ``Scene(n=N)``).

    Returns
    -------
    Packing
        Positions shifted to ``[0, L)``, radii ``diameter / 2``, masses
        ``density 4/3 pi r^3`` (LAMMPS' own rule), velocities and spins ``omega_z`` from
        the ``Velocities`` section (spins only for a frictional scene or when some is
        non-zero); atoms ordered by id.  Tangential springs are not in a data file: a
        frictional packing comes back with ``history=None``.

    Raises
    ------
    ValueError
        No box lines or Atoms section, a box that is not square, or bad rows.
    """
    title, header, sec = _data_sections(path)
    lo = {}
    for parts in header:
        if len(parts) >= 4 and parts[2] in ("xlo", "ylo"):
            lo[parts[2][0]] = (float(parts[0]), float(parts[1]))
    if set(lo) != {"x", "y"}:
        raise ValueError(f"{os.fspath(path)!r}: no 'xlo xhi' / 'ylo yhi' box lines")
    if not sec.get("Atoms"):
        raise ValueError(f"{os.fspath(path)!r}: no Atoms section")
    lx, ly = lo["x"][1] - lo["x"][0], lo["y"][1] - lo["y"][0]
    if not np.isclose(lx, ly, rtol=1e-12):
        raise ValueError(f"{os.fspath(path)!r}: box is {lx!r} x {ly!r}, granstoch needs "
                         f"a square box")
    try:
        a = np.array([[float(v) for v in row[:7]] for row in sec["Atoms"]])
    except ValueError as exc:
        raise ValueError(f"{os.fspath(path)!r}: bad Atoms line: {exc}") from None
    if a.ndim != 2 or a.shape[1] < 7:
        raise ValueError(f"{os.fspath(path)!r}: Atoms lines need 'id type diameter density "
                         f"x y z'")
    a = a[np.argsort(a[:, 0])]
    radii = 0.5 * a[:, 2]
    velocities, omegas = None, None
    if sec.get("Velocities"):
        v = np.array([[float(x) for x in row[:7]] for row in sec["Velocities"]])
        v = v[np.argsort(v[:, 0])]
        if not np.array_equal(v[:, 0], a[:, 0]):
            raise ValueError(f"{os.fspath(path)!r}: Velocities ids differ from Atoms ids")
        velocities = v[:, 1:3]
        if v.shape[1] >= 7:
            omegas = v[:, 6]
    if scene is None and title.startswith(LAMMPS_TITLE):
        scene = Scene.from_json(title[len(LAMMPS_TITLE):])
    if omegas is not None and not np.any(omegas) and not (scene is not None
                                                          and scene.frictional):
        omegas = None  # a frictionless packing carries no spins
    return Packing(a[:, 4:6] - np.array([lo["x"][0], lo["y"][0]]), radii, lx,
                   masses=a[:, 3] * 4.0 / 3.0 * np.pi * radii ** 3, velocities=velocities,
                   omegas=omegas, scene=scene,
                   metadata={"source": f"lammps-data:{os.fspath(path)}"})


# ------------------------------------------------------------------- LAMMPS dump
def _dump_frames(path):
    """Start line of every ``ITEM: TIMESTEP`` of a dump, and its lines."""
    with open(path) as fh:
        lines = fh.read().splitlines()
    starts = [k for k, ln in enumerate(lines) if ln.startswith("ITEM: TIMESTEP")]
    return lines, starts


def _dump_positions(cols, data, lo, L):
    for xs, scaled in (("x", False), ("xu", False), ("xs", True), ("xsu", True)):
        ys = "y" + xs[1:]
        if xs in cols and ys in cols:
            xy = data[:, [cols.index(xs), cols.index(ys)]]
            return xy * L if scaled else xy - lo
    raise ValueError("the dump has no x y (or xs ys, xu yu, xsu ysu) columns")


def read_lammps_dump(path: PathLike, frame: int = -1,
                     scene: Scene | None = None) -> Packing:
    """Read one frame of a LAMMPS text dump written by ``dump custom`` (id, x, y, radius).

    Parameters
    ----------
    path : str or os.PathLike
        The dump file (several frames allowed).
    frame : int
        Frame index; negative counts from the end (default: the last frame).
    scene : Scene, optional
        The scene of the packing (default ``Scene(n=N)``).

    Returns
    -------
    Packing
        Atoms ordered by id; radii from ``radius`` or ``diameter / 2``; masses from
        ``mass`` (else ``scene.mass``), velocities from ``vx vy``, spins from ``omegaz``;
        ``metadata["timestep"]`` is the frame's time step.

    Raises
    ------
    ValueError
        A frame without id, positions or radii, or a box that is not square.
    IndexError
        ``frame`` out of range.
    """
    lines, starts = _dump_frames(path)
    k = starts[_frame_index(frame, len(starts), path)]
    timestep = int(lines[k + 1].split()[0])
    n = int(lines[k + 3].split()[0])
    if not lines[k + 4].startswith("ITEM: BOX BOUNDS"):
        raise ValueError(f"{os.fspath(path)!r}: expected 'ITEM: BOX BOUNDS' at line {k + 5}")
    bounds = np.array([[float(v) for v in lines[k + 5 + d].split()[:2]] for d in range(2)])
    lx, ly = bounds[:, 1] - bounds[:, 0]
    if not np.isclose(lx, ly, rtol=1e-12):
        raise ValueError(f"{os.fspath(path)!r}: box is {lx!r} x {ly!r}, granstoch needs a "
                         f"square box")
    cols = lines[k + 8].split()[2:]
    data = np.array([[float(v) for v in ln.split()] for ln in lines[k + 9:k + 9 + n]])
    if data.shape != (n, len(cols)):
        raise ValueError(f"{os.fspath(path)!r}: frame {frame} has {data.shape[0]} atom rows "
                         f"of {data.shape[1] if data.ndim == 2 else 0} columns, expected "
                         f"{n} of {len(cols)}")
    if "id" not in cols:
        raise ValueError(f"{os.fspath(path)!r}: the dump has no id column")
    data = data[np.argsort(data[:, cols.index("id")])]
    col = {c: data[:, i] for i, c in enumerate(cols)}
    if "radius" in col:
        radii = col["radius"]
    elif "diameter" in col:
        radii = 0.5 * col["diameter"]
    else:
        raise ValueError(f"{os.fspath(path)!r}: the dump has no radius or diameter column")
    pos = _dump_positions(cols, data, bounds[:, 0], lx)
    vel = np.stack([col["vx"], col["vy"]], axis=1) if "vx" in col and "vy" in col else None
    return Packing(pos, radii, lx, masses=col.get("mass"), velocities=vel,
                   omegas=col.get("omegaz"), scene=scene,
                   metadata={"source": f"lammps-dump:{os.fspath(path)}",
                             "timestep": timestep})
