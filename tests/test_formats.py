"""GSD and LAMMPS files: round trips through granstoch, and through the other codes.

The independent checks are the other codes' own readers: ``gsd.hoomd.open`` must see the
centred positions and diameters granstoch wrote, and LAMMPS' ``read_data`` must give the
same positions, masses and virial pressure as :attr:`Packing.pressure`; a dump that LAMMPS
writes must read back as the packing it was made from.  The tests needing ``gsd`` or
``lammps`` skip when those packages are absent.
"""

import os
import sys

import numpy as np
import pytest

from granstoch.engine.formats import (radius_types, read_gsd, read_lammps_data,
                                      read_lammps_dump, write_gsd, write_lammps_data)
from granstoch.engine.packing import Packing
from granstoch.engine.scene import Scene


def _packing(n=40, phi=0.8, frictional=False, seed=0):
    """A random overlapping packing with velocities (and spins and springs if frictional)."""
    rng = np.random.default_rng(seed)
    scene = Scene.preset("PN" if frictional else "BL", n=n, seed=seed)
    radii = scene.sample_radii(rng)
    box = float(np.sqrt(np.pi * np.sum(radii ** 2) / phi))
    kw = {}
    if frictional:
        kw["omegas"] = rng.normal(size=n)
        kw["history"] = (np.array([[0, 3], [2, 7]]), rng.normal(size=(2, 2)) * 1e-3)
    return Packing(rng.uniform(0, box, (n, 2)), radii, box, velocities=rng.normal(size=(n, 2)),
                   masses=rng.uniform(0.5, 2.0, n), scene=scene,
                   metadata={"seed": seed, "note": "test"}, **kw)


def _same(p, q, exact=True):
    cmp = np.testing.assert_array_equal if exact else (
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13))
    assert q.box == p.box if exact else np.isclose(q.box, p.box, rtol=1e-15)
    for name in ("positions", "radii", "masses", "velocities"):
        cmp(getattr(q, name), getattr(p, name))


def test_radius_types():
    typeid, type_radii = radius_types(np.array([0.7, 0.5, 0.7, 0.5 * (1 + 1e-14)]))
    assert typeid.tolist() == [1, 0, 1, 0]
    np.testing.assert_array_equal(type_radii, [0.5, 0.7])
    typeid, type_radii = radius_types(np.linspace(0.3, 0.6, 100))   # too many: one type
    assert not typeid.any() and type_radii.tolist() == [0.6]


# ---------------------------------------------------------------------------- GSD
def _gsd():
    return pytest.importorskip("gsd.hoomd")


@pytest.mark.parametrize("frictional", [False, True])
def test_gsd_round_trip_exact(tmp_path, frictional):
    _gsd()
    p = _packing(frictional=frictional)
    assert write_gsd(p, tmp_path / "p.gsd") == 1
    q = read_gsd(tmp_path / "p.gsd")
    _same(p, q)
    assert q.scene == p.scene and q.metadata == p.metadata
    if frictional:
        np.testing.assert_array_equal(q.omegas, p.omegas)
        for a, b in zip(q.history, p.history):
            np.testing.assert_array_equal(a, b)
    else:
        assert q.omegas is None and q.history is None


def test_gsd_is_what_hoomd_and_ovito_read(tmp_path):
    hoomd = _gsd()
    p = _packing(frictional=True)
    write_gsd(p, tmp_path / "p.gsd")
    with hoomd.open(str(tmp_path / "p.gsd"), "r") as traj:
        f = traj[0]
    L = p.box
    assert f.configuration.dimensions == 2
    np.testing.assert_allclose(f.configuration.box, [L, L, 0, 0, 0, 0], rtol=1e-7)
    pos = np.asarray(f.particles.position, dtype=float)
    assert pos.shape == (p.n, 3) and not pos[:, 2].any()
    assert np.all(pos[:, :2] >= -L / 2) and np.all(pos[:, :2] < L / 2)
    np.testing.assert_allclose(pos[:, :2] + L / 2, p.positions, rtol=0, atol=1e-6 * L)
    np.testing.assert_allclose(f.particles.diameter, 2 * p.radii, rtol=1e-7)
    np.testing.assert_allclose(f.particles.mass, p.masses, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(f.particles.velocity)[:, :2], p.velocities,
                               rtol=1e-6)
    # one type per radius, by increasing size
    types = np.asarray(f.particles.typeid)
    assert len(f.particles.types) == len(np.unique(p.radii))
    np.testing.assert_array_equal(np.argsort(np.unique(p.radii)), np.unique(types))


def test_gsd_from_another_code_uses_the_particle_data(tmp_path):
    """A file without granstoch's log chunks (as HOOMD writes it): float32 data is used."""
    hoomd = _gsd()
    p = _packing()
    f = hoomd.Frame()
    f.configuration.box = [p.box, p.box, 0, 0, 0, 0]
    f.configuration.dimensions = 2
    f.particles.N = p.n
    pos = np.zeros((p.n, 3))
    pos[:, :2] = p.positions - p.box / 2
    f.particles.position = pos
    f.particles.diameter = 2 * p.radii
    f.particles.mass = p.masses
    with hoomd.open(str(tmp_path / "h.gsd"), "w") as traj:
        traj.append(f)
    q = read_gsd(tmp_path / "h.gsd")
    np.testing.assert_allclose(q.positions, p.positions, atol=1e-5)
    np.testing.assert_allclose(q.radii, p.radii, rtol=1e-7)
    assert not q.velocities.any() and q.scene.name == "custom"


def test_gsd_trajectory_frames_and_append(tmp_path):
    _gsd()
    a, b, c = (_packing(seed=s) for s in (1, 2, 3))
    assert write_gsd([a, b], tmp_path / "t.gsd") == 2
    assert write_gsd(c, tmp_path / "t.gsd", append=True) == 3
    _same(a, read_gsd(tmp_path / "t.gsd", frame=0))
    _same(b, read_gsd(tmp_path / "t.gsd", frame=-2))
    _same(c, read_gsd(tmp_path / "t.gsd"))
    with pytest.raises(IndexError, match="frame = 3"):
        read_gsd(tmp_path / "t.gsd", frame=3)
    with pytest.raises(TypeError, match="frame must be an int"):
        read_gsd(tmp_path / "t.gsd", frame=1.0)
    with pytest.raises(ValueError, match="packings is empty"):
        write_gsd([], tmp_path / "e.gsd")
    with pytest.raises(TypeError, match="granstoch.Packing"):
        write_gsd(["x"], tmp_path / "e.gsd")


# ------------------------------------------------------------------- LAMMPS data
@pytest.mark.parametrize("frictional", [False, True])
def test_lammps_data_round_trip(tmp_path, frictional):
    p = _packing(frictional=frictional)
    write_lammps_data(p, tmp_path / "p.data", pair_style="harmonic/cut")
    q = read_lammps_data(tmp_path / "p.data")
    _same(p, q, exact=False)
    np.testing.assert_array_equal(q.positions, p.positions)   # box from 0: exact
    assert q.scene == p.scene
    if frictional:
        np.testing.assert_array_equal(q.omegas, p.omegas)
        assert q.history is None            # tangential springs are not in a data file
    else:
        assert q.omegas is None
    np.testing.assert_allclose(q.pressure, p.pressure, rtol=1e-13)
    # the old reader of Packing reads it too
    r = Packing.from_lammps_data(tmp_path / "p.data")
    np.testing.assert_allclose(r.masses, p.masses, rtol=1e-13)


def test_lammps_data_bad_input(tmp_path):
    p = _packing()
    with pytest.raises(ValueError, match="pair_style must be"):
        write_lammps_data(p, tmp_path / "p.data", pair_style="lj/cut")
    with pytest.raises(TypeError, match="granstoch.Packing"):
        write_lammps_data(p.positions, tmp_path / "p.data")
    (tmp_path / "bad.data").write_text("title\n\n2 atoms\n\n0 1 xlo xhi\n0 2 ylo yhi\n"
                                       "\nAtoms\n\n1 1 0.1 1 0.5 0.5 0\n2 1 0.1 1 0.2 0.2 0\n")
    with pytest.raises(ValueError, match="square box"):
        read_lammps_data(tmp_path / "bad.data")


# ------------------------------------------------------------------- LAMMPS dump
def _dump_text(p, timestep, cols, lo=(-1.0, 2.0)):
    L = p.box
    head = ["ITEM: TIMESTEP", str(timestep), "ITEM: NUMBER OF ATOMS", str(p.n),
            "ITEM: BOX BOUNDS pp pp pp", f"{lo[0]!r} {lo[0] + L!r}", f"{lo[1]!r} {lo[1] + L!r}",
            "-0.5 0.5", "ITEM: ATOMS " + " ".join(cols)]
    val = {"id": np.arange(1, p.n + 1), "type": np.ones(p.n), "x": p.positions[:, 0] + lo[0],
           "y": p.positions[:, 1] + lo[1], "xs": p.positions[:, 0] / L,
           "ys": p.positions[:, 1] / L, "radius": p.radii, "diameter": 2 * p.radii,
           "vx": p.velocities[:, 0], "vy": p.velocities[:, 1], "mass": p.masses}
    order = np.random.default_rng(timestep).permutation(p.n)    # LAMMPS' order is arbitrary
    rows = [" ".join(repr(float(val[c][k])) for c in cols) for k in order]
    return head + rows


def test_lammps_dump_frames(tmp_path):
    a, b = _packing(seed=1), _packing(seed=2)
    text = (_dump_text(a, 0, ["id", "type", "x", "y", "radius", "vx", "vy", "mass"])
            + _dump_text(b, 100, ["id", "xs", "ys", "diameter", "vx", "vy", "mass"]))
    (tmp_path / "d.dump").write_text("\n".join(text) + "\n")
    qa = read_lammps_dump(tmp_path / "d.dump", frame=0)
    qb = read_lammps_dump(tmp_path / "d.dump")
    _same(a, qa, exact=False)
    np.testing.assert_allclose(qb.positions, b.positions, atol=1e-12)
    np.testing.assert_allclose(qb.radii, b.radii, rtol=1e-15)
    assert qa.metadata["timestep"] == 0 and qb.metadata["timestep"] == 100
    with pytest.raises(IndexError):
        read_lammps_dump(tmp_path / "d.dump", frame=2)
    (tmp_path / "n.dump").write_text("\n".join(_dump_text(a, 0, ["id", "x", "y"])) + "\n")
    with pytest.raises(ValueError, match="radius or diameter"):
        read_lammps_dump(tmp_path / "n.dump")


# ------------------------------------------------------------ through LAMMPS itself
def _lammps():
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(
        __file__))), "benchmarks"))
    ls = pytest.importorskip("_lammps_setup")
    if not ls.lammps_available():
        pytest.skip("lammps (optional extra [bench]) is not usable")
    return ls.import_lammps()


def test_lammps_reads_our_data_file(tmp_path):
    """read_data gives our positions and masses; its virial pressure is ours."""
    lammps = _lammps()
    p = _packing(n=200, phi=0.86)
    p = p.replace(masses=np.ones(p.n), velocities=np.zeros((p.n, 2)))
    assert p.n_contacts > 100
    write_lammps_data(p, tmp_path / "p.data", pair_style="harmonic/cut")
    lmp = lammps.lammps(cmdargs=["-nocite", "-log", "none", "-screen", "none"])
    try:
        for c in ["units lj", "dimension 2", "boundary p p p", "atom_style sphere",
                  "atom_modify map array", "pair_style harmonic/cut",
                  f"read_data {tmp_path / 'p.data'}", "compute pv all pressure NULL virial",
                  "thermo_style custom step c_pv pe", f"dump d all custom 1 "
                  f"{tmp_path / 'p.dump'} id type x y radius vx vy mass",
                  "dump_modify d format float %.17g", "run 0"]:
            lmp.command(c)
        assert lmp.get_natoms() == p.n
        x = np.ctypeslib.as_array(lmp.gather_atoms("x", 1, 3)).reshape(p.n, 3)
        m = np.ctypeslib.as_array(lmp.gather_atoms("rmass", 1, 1))
        pressure = lmp.extract_compute("pv", 0, 0)
        energy = lmp.get_thermo("pe") * p.n          # thermo normalises by N in lj units
    finally:
        lmp.close()
    np.testing.assert_allclose(x[:, :2], p.positions, rtol=0, atol=1e-14)
    np.testing.assert_allclose(m, 1.0, rtol=1e-14)
    np.testing.assert_allclose(pressure, p.pressure, rtol=1e-12)
    np.testing.assert_allclose(energy, 0.5 * np.sum(p.overlaps ** 2), rtol=1e-12)
    q = read_lammps_dump(tmp_path / "p.dump")
    _same(p, q, exact=False)
