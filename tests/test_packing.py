import h5py
import numpy as np
import pytest

from granstoch import FileFormatError, Packing, Scene


def _brute_contacts(pos, rad, box):
    out = []
    n = len(rad)
    for i in range(n):
        for j in range(i + 1, n):
            d = pos[j] - pos[i]
            d -= box * np.round(d / box)
            x = rad[i] + rad[j] - np.hypot(*d)
            if x > 0:
                out.append((i, j, x, np.hypot(*d)))
    return out


def _random(n=60, phi=0.8, seed=0):
    rng = np.random.default_rng(seed)
    rad = rng.uniform(0.3, 0.7, n)
    box = np.sqrt(np.pi * np.sum(rad ** 2) / phi)
    return rng.random((n, 2)) * box, rad, box


def test_contacts_overlaps_pressure_against_brute_force():
    pos, rad, box = _random()
    p = Packing(pos, rad, box)
    ref = _brute_contacts(pos, rad, box)
    c = p.contacts()
    assert [(a, b) for a, b, *_ in ref] == list(zip(c.i.tolist(), c.j.tolist()))
    np.testing.assert_allclose(p.overlaps, [r[2] for r in ref], rtol=1e-12)
    assert p.mean_overlap == pytest.approx(np.mean([r[2] for r in ref]))
    # 2D virial with k_n = 1
    p_ref = sum(r[2] * r[3] for r in ref) / (2 * box ** 2)
    assert p.pressure == pytest.approx(p_ref, rel=1e-12)
    # the image shift reproduces the minimum-image partner
    d = p.positions[c.j] + c.shift * box - p.positions[c.i]
    np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]),
                               rad[c.i] + rad[c.j] - p.overlaps, rtol=1e-12)


def test_rattlers_removed_iteratively():
    # a chain 0-1-2 and a triangle 3-4-5: nobody has 3 contacts, all are rattlers
    box = 100.0
    pos = np.array([[10, 10], [10.9, 10], [11.8, 10], [30, 30], [30.9, 30], [30.45, 30.8]])
    p = Packing(pos, np.full(6, 0.5), box)
    assert p.contact_counts().tolist() == [1, 2, 1, 2, 2, 2]
    assert p.rattlers.all() and p.coordination == 0.0
    # a hexagonal patch: the centre touches 6, each ring disk 3 (centre + 2 on the
    # ring), and a lone disk far away is the only rattler
    ang = np.arange(6) * np.pi / 3
    ring = np.column_stack([50 + 0.98 * np.cos(ang), 50 + 0.98 * np.sin(ang)])
    pos = np.vstack([[50, 50], ring, [80, 80]])
    p = Packing(pos, np.full(8, 0.5), box)
    z = p.contact_counts()
    assert z[0] == 6 and (z[1:7] == 3).all() and z[7] == 0
    assert p.rattlers.tolist() == [False] * 7 + [True]
    assert p.coordination == pytest.approx(2 * 12 / 7)


def test_arrays_are_read_only_copies():
    pos, rad, box = _random()
    p = Packing(pos, rad, box)
    pos[0, 0] = 123.0
    assert p.positions[0, 0] != 123.0
    with pytest.raises(ValueError):
        p.positions[0, 0] = 1.0
    with pytest.raises(ValueError):
        p.radii[0] = 1.0


def test_positions_wrapped_into_box():
    pos, rad, box = _random()
    p = Packing(pos + np.array([3 * box, -2 * box]), rad, box)
    np.testing.assert_allclose(p.positions, pos, atol=1e-9)
    assert (p.positions >= 0).all() and (p.positions < box).all()


@pytest.mark.parametrize("mutate, match", [
    (lambda pos, rad, box: (pos, -rad, box), "radii must be > 0, got -"),
    (lambda pos, rad, box: (pos, rad * 0, box), "radii must be > 0, got 0.0"),
    (lambda pos, rad, box: (np.where(np.arange(len(pos))[:, None] == 3, np.nan, pos), rad, box),
     "positions must be finite, got nan at index"),
    (lambda pos, rad, box: (pos[:1], rad[:1], box), "N >= 2"),
    (lambda pos, rad, box: (pos, rad, box / 3), "phi = .* is impossible"),
    (lambda pos, rad, box: (pos, rad, -box), "box must be finite and > 0"),
    (lambda pos, rad, box: (pos[:, :1], rad, box), r"positions must have shape \(60, 2\)"),
    (lambda pos, rad, box: (pos[:2], np.array([0.5, 3.0]), 5.0), "box = 5.0 is too small"),
])
def test_bad_input_named(mutate, match):
    with pytest.raises(ValueError, match=match):
        Packing(*mutate(*_random()))


def test_hdf5_round_trip_is_lossless(tmp_path):
    pos, rad, box = _random()
    rng = np.random.default_rng(3)
    hist = (np.array([[0, 5], [2, 9]]), rng.normal(size=(2, 2)))
    p = Packing(pos, rad, box, velocities=rng.normal(size=(60, 2)),
                omegas=rng.normal(size=60), history=hist,
                scene=Scene.preset("PN", n=60, seed=11), metadata={"relaxer": "damped"})
    f = tmp_path / "p.h5"
    p.save(f)
    q = Packing.load(f)
    for name in ("positions", "radii", "masses", "velocities", "omegas"):
        assert np.array_equal(getattr(p, name), getattr(q, name)), name
    assert q.box == p.box and q.scene == p.scene and q.metadata == p.metadata
    assert np.array_equal(q.history[0], hist[0]) and np.array_equal(q.history[1], hist[1])
    # groups in a shared file
    p.save(f, group="a/b")
    p.replace(metadata={"k": 1}).save(f, group="c")
    assert Packing.load(f, group="a/b").metadata == p.metadata
    assert Packing.load(f, group="c").metadata == {"k": 1}


def test_hdf5_bad_files(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not an hdf5 file at all" * 10)
    with pytest.raises(FileFormatError, match="not a readable HDF5"):
        Packing.load(junk)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as fh:
        fh.create_dataset("x", data=[1, 2])
    with pytest.raises(FileFormatError, match="is not a 'granstoch.packing'"):
        Packing.load(foreign)
    good = tmp_path / "good.h5"
    Packing(*_random()).save(good)
    data = good.read_bytes()
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(FileFormatError):
        Packing.load(trunc)
    with pytest.raises(FileNotFoundError):
        Packing.load(tmp_path / "missing.h5")


def test_interrupted_group_write_leaves_no_valid_group(tmp_path):
    from granstoch import fileio

    f = tmp_path / "s.h5"
    with pytest.raises(RuntimeError):
        with fileio.atomic_group(f, "g") as g:
            g.attrs["schema"] = "granstoch.packing"
            raise RuntimeError("killed")
    with h5py.File(f, "r") as fh:
        assert list(fh) == []
    # an incomplete group (as after SIGKILL before the flag is set) does not load
    with h5py.File(f, "a") as fh:
        g = fh.create_group("h")
        g.attrs["schema"] = "granstoch.packing"
        g.attrs["schema_version"] = 1
    with pytest.raises(FileFormatError, match="incomplete"):
        Packing.load(f, group="h")
    with h5py.File(f, "a") as fh:
        fh["h"].attrs["schema_version"] = "x"
    with pytest.raises(FileFormatError, match="corrupt schema_version 'x'"):
        Packing.load(f, group="h")


def test_from_npz_and_lammps_data(tmp_path):
    pos, rad, box = _random(n=10, phi=0.5)
    np.savez(tmp_path / "c.npz", positions=pos, radii=rad, box=box)
    p = Packing.from_npz(tmp_path / "c.npz")
    assert np.array_equal(p.radii, rad) and p.box == box
    # a hand-written LAMMPS data file (atom_style sphere: id type diameter density x y z),
    # atoms listed out of order and the box not starting at 0
    dens = 1.0 / (4.0 / 3.0 * np.pi * rad ** 3)   # the notes' recipe for m = 1
    lines = ["LAMMPS data file", "", "10 atoms", "1 atom types", "",
             f"-1.0 {box - 1.0} xlo xhi", f"2.0 {box + 2.0} ylo yhi", "-0.5 0.5 zlo zhi", "",
             "Atoms # sphere", ""]
    for k in reversed(range(10)):
        lines.append(f"{k + 1} 1 {float(2 * rad[k])!r} {float(dens[k])!r} {float(pos[k, 0] - 1.0)!r} "
                     f"{float(pos[k, 1] + 2.0)!r} 0.0")
    (tmp_path / "d.data").write_text("\n".join(lines) + "\n")
    q = Packing.from_lammps_data(tmp_path / "d.data")
    np.testing.assert_allclose(q.positions, pos, atol=1e-12)
    np.testing.assert_allclose(q.radii, rad, rtol=1e-15)
    np.testing.assert_allclose(q.masses, 1.0, rtol=1e-12)
    (tmp_path / "e.data").write_text("\n".join(lines[:5] + lines[8:]) + "\n")
    with pytest.raises(ValueError, match="box lines"):
        Packing.from_lammps_data(tmp_path / "e.data")


def test_arrays_stay_read_only_through_pickling():
    """A packing sent to a worker process (pickled) is as read-only as the original;
    numpy alone gives writeable arrays back."""
    import pickle
    rng = np.random.default_rng(0)
    p = Packing(rng.uniform(0, 10, (20, 2)), np.full(20, 0.5), 10.0,
                scene=Scene.preset("PN", n=20), omegas=np.zeros(20),
                history=(np.array([[0, 1]]), np.array([[1e-3, 0.0]])))
    q = pickle.loads(pickle.dumps(p))
    bare = np.zeros(2)
    bare.setflags(write=False)
    assert pickle.loads(pickle.dumps(bare)).flags.writeable    # what the mixin mends
    for a, b in zip((p.positions, p.radii, p.velocities, p.omegas, *p.history),
                    (q.positions, q.radii, q.velocities, q.omegas, *q.history)):
        assert np.array_equal(a, b) and not b.flags.writeable
