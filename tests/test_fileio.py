"""granstoch.fileio: checksums that catch damage, atomic writes with the user's umask."""
import os

import h5py
import numpy as np
import pytest

from granstoch import fileio
from granstoch.engine.packing import Packing
from granstoch.errors import FileFormatError


def _packing(n=40, seed=0):
    rng = np.random.default_rng(seed)
    return Packing(rng.random((n, 2)) * 8.0, rng.uniform(0.4, 0.6, n), 8.0,
                   metadata={"note": "x"})


def test_fifty_random_byte_flips_never_load_silently(tmp_path):
    """50 random byte flips: an error naming the file, never different radii/positions."""
    p = _packing()
    good = tmp_path / "packing.h5"
    p.save(good)
    raw = good.read_bytes()
    outcomes = {"error": 0, "same": 0}
    for trial in range(40):
        rng = np.random.default_rng(trial)
        data = bytearray(raw)
        for i in rng.integers(0, len(data), 50):
            data[i] ^= 1 << int(rng.integers(8))
        bad = tmp_path / f"flipped{trial}.h5"
        bad.write_bytes(bytes(data))
        try:
            q = Packing.load(bad)
        except FileFormatError as exc:
            assert str(bad) in str(exc)
            outcomes["error"] += 1
            continue
        # only flips that hit unused bytes may load, and then nothing changed
        assert np.array_equal(q.radii, p.radii) and np.array_equal(q.positions, p.positions)
        outcomes["same"] += 1
    assert outcomes["error"] >= 35, outcomes


def test_one_flipped_data_byte_is_a_checksum_error(tmp_path):
    path = tmp_path / "p.h5"
    _packing().save(path)
    with h5py.File(path, "r") as fh:
        offset = fh["radii"].id.get_offset()
    data = bytearray(path.read_bytes())
    data[offset + 5] ^= 0x01   # a tiny change of one radius: valid HDF5, wrong content
    path.write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match="does not match its checksum") as exc:
        Packing.load(path)
    assert str(path) in str(exc.value)


def test_checksum_covers_nested_groups_and_ignores_write_order(tmp_path):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    with fileio.atomic_group(a) as g:
        g.attrs["x"] = 1.5
        g.create_dataset("d", data=np.arange(4))
        g.create_group("sub").create_dataset("e", data=np.ones(3))
    with fileio.atomic_group(b) as g:
        g.create_group("sub").create_dataset("e", data=np.ones(3))
        g.create_dataset("d", data=np.arange(4))
        g.attrs["x"] = 1.5
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert fa.attrs["checksum"] == fb.attrs["checksum"]
        assert fa.attrs["checksum"].startswith("sha256:")
        assert fileio.verify_checksum(fa) is True
    with h5py.File(b, "a") as fb:
        fb["sub/e"][1] = 2.0
    with h5py.File(b, "r") as fb, pytest.raises(FileFormatError, match="b.h5"):
        fileio.verify_checksum(fb)


def test_files_without_a_checksum_still_load_unverified(tmp_path):
    """Files written before checksums existed (no attribute): read, not verified."""
    path = tmp_path / "old.h5"
    p = _packing()
    p.save(path)
    with h5py.File(path, "a") as fh:
        del fh.attrs["checksum"]
        assert fileio.verify_checksum(fh) is None
    q = Packing.load(path)
    assert np.array_equal(q.radii, p.radii)


def test_foreign_schema_version_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "p.h5"
    _packing().save(path)
    with h5py.File(path, "a") as fh:
        fh.attrs["schema_version"] = 99
    with pytest.raises(FileFormatError, match="schema_version 99") as exc:
        Packing.load(path)
    assert str(path) in str(exc.value)


def test_truncated_file_names_the_file(tmp_path):
    path = tmp_path / "p.h5"
    _packing().save(path)
    with open(path, "r+b") as fh:
        fh.truncate(os.path.getsize(path) // 3)
    with pytest.raises(FileFormatError, match="truncated or damaged") as exc:
        Packing.load(path)
    assert str(path) in str(exc.value)


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_get_the_users_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        fileio.atomic_write_text(tmp_path / "t.txt", "hello\n")
        _packing().save(tmp_path / "p.h5")
        _packing().save(tmp_path / "g.h5", group="one/packing")
        with fileio.atomic_file(tmp_path / "f.h5"):
            pass
    finally:
        os.umask(old)
    for name in ("t.txt", "p.h5", "g.h5", "f.h5"):
        assert os.stat(tmp_path / name).st_mode & 0o777 == mode, name
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]


def test_missing_folder_names_the_users_path_not_a_temporary(tmp_path):
    target = tmp_path / "nope" / "x.h5"
    for write in (lambda: fileio.atomic_write_text(target, "x"),
                  lambda: _packing().save(target),
                  lambda: _packing().save(target, group="g")):
        with pytest.raises(FileNotFoundError) as exc:
            write()
        assert str(target) in str(exc.value) and ".tmp" not in str(exc.value)


def test_failed_block_leaves_no_file_and_keeps_the_old_one(tmp_path):
    path = tmp_path / "x.h5"
    with fileio.atomic_group(path) as g:
        g.attrs["v"] = 1
    with pytest.raises(RuntimeError):
        with fileio.atomic_group(path) as g:
            g.attrs["v"] = 2
            raise RuntimeError("boom")
    with h5py.File(path, "r") as fh:
        assert fh.attrs["v"] == 1
    assert os.listdir(tmp_path) == ["x.h5"]


def test_transitions_and_kernel_files_are_checksummed_too(tmp_path):
    from granstoch.geometry.transitions import Transitions
    from granstoch.model.kernel import TransitionKernel

    rng = np.random.default_rng(3)
    tr = Transitions.from_arrays(rng.normal(size=50), rng.normal(size=50), dphi=1e-4,
                                 phi=0.85, phi_j=0.84)
    tr.save(tmp_path / "t.h5")
    k = TransitionKernel(q_c=1.2, q_v=1.1, V_c=0.3, V_v=1.0, A_c=0.4, B_c=0.8, B_v=1.3)
    k.save(tmp_path / "k.h5")
    assert np.array_equal(Transitions.load(tmp_path / "t.h5").xi, tr.xi)
    assert TransitionKernel.load(tmp_path / "k.h5") == k
    with h5py.File(tmp_path / "t.h5", "a") as fh:
        g = fh["transitions"] if "transitions" in fh else fh
        g["xi"][0] += 1e-12
    with h5py.File(tmp_path / "k.h5", "a") as fh:
        fh.attrs["B_c"] = 0.81
    for load, name in ((Transitions.load, "t.h5"), (TransitionKernel.load, "k.h5")):
        with pytest.raises(FileFormatError, match="checksum") as exc:
            load(tmp_path / name)
        assert name in str(exc.value)
