"""Shared HDF5 conventions: schema attributes, atomic writes, clear errors on bad files.

Every granstoch object stored in HDF5 lives in one group carrying the attributes
``schema`` (e.g. ``"granstoch.packing"``), ``schema_version`` (int), ``granstoch_version``
and ``complete`` (set last).  Writes are atomic:

* a whole file is written to a temporary file in the same directory and renamed over the
  target (``os.replace`` is atomic on POSIX);
* a group inside an existing file is written under a temporary name and moved to its final
  name only after ``complete`` is set, so a reader never sees a half-written group under
  the final name.
"""

from __future__ import annotations

import contextlib
import os
import tempfile

import h5py

from .errors import FileFormatError

__all__ = ["atomic_group", "open_group", "check_schema", "write_schema", "atomic_write_text",
           "granstoch_version"]


def granstoch_version() -> str:
    """The installed granstoch version (written into every file)."""
    from . import __version__

    return __version__


def _umask_mode() -> int:
    """0o666 minus the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _temporary(path: str) -> str:
    """A new temporary file beside ``path`` with the user's umask (mkstemp gives 0600)."""
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise FileNotFoundError(f"cannot write {path!r}: no such directory {directory!r}")
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp",
                               dir=directory)
    os.close(fd)
    os.chmod(tmp, _umask_mode())
    return tmp


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder + rename)."""
    path = os.fspath(path)
    tmp = _temporary(path)
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_schema(group: h5py.Group, schema: str, version: int) -> None:
    group.attrs["schema"] = schema
    group.attrs["schema_version"] = int(version)
    group.attrs["granstoch_version"] = granstoch_version()


def check_schema(group: h5py.Group, schema: str, max_version: int) -> int:
    """Raise :class:`FileFormatError` unless ``group`` holds a complete ``schema`` object."""
    got = group.attrs.get("schema")
    if isinstance(got, bytes):
        got = got.decode()
    if got != schema:
        raise FileFormatError(
            f"group {group.name!r} in {group.file.filename!r} is not a {schema!r} "
            f"(schema attribute: {got!r})")
    raw = group.attrs.get("schema_version", -1)
    try:
        version = int(raw)
    except (TypeError, ValueError):
        raise FileFormatError(
            f"{schema} in {group.file.filename!r} has a corrupt schema_version {raw!r}"
        ) from None
    if not 1 <= version <= max_version:
        raise FileFormatError(
            f"{schema} schema_version {version} in {group.file.filename!r} is not "
            f"supported (1..{max_version})")
    if not bool(group.attrs.get("complete", False)):
        raise FileFormatError(
            f"group {group.name!r} in {group.file.filename!r} is incomplete "
            f"(an interrupted write)")
    return version


@contextlib.contextmanager
def atomic_group(path, group: str = "/", overwrite: bool = True):
    """Context manager yielding an empty h5py group that appears atomically at the end.

    Parameters
    ----------
    path : str or os.PathLike
        The HDF5 file.
    group : str
        ``"/"`` writes a whole new file (temporary file + rename).  Any other name writes
        that group into ``path`` (created if missing) under a temporary name and renames
        it when the block finishes without error.
    overwrite : bool
        Replace an existing group/file of that name.
    """
    path = os.fspath(path)
    if group in ("/", ""):
        tmp = _temporary(path)
        try:
            with h5py.File(tmp, "w") as fh:
                yield fh
                fh.attrs["complete"] = True
                fh.flush()
            if not overwrite and os.path.exists(path):
                raise FileExistsError(f"{path!r} exists and overwrite=False")
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)
        return
    name = "/" + group.strip("/")
    tmp_name = name + ".__incomplete__"
    with h5py.File(path, "a") as fh:
        if tmp_name in fh:
            del fh[tmp_name]
        if name in fh and not overwrite:
            raise FileExistsError(f"group {name!r} exists in {path!r} and overwrite=False")
        g = fh.create_group(tmp_name)
        try:
            yield g
        except BaseException:
            del fh[tmp_name]
            raise
        g.attrs["complete"] = True
        if name in fh:
            del fh[name]
        fh.move(tmp_name, name)
        fh.flush()


@contextlib.contextmanager
def open_group(path, group: str = "/"):
    """Open ``group`` of ``path`` for reading; bad files raise :class:`FileFormatError`."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such file: {path!r}")
    try:
        fh = h5py.File(path, "r")
    except OSError as exc:
        raise FileFormatError(f"{path!r} is not a readable HDF5 file: {exc}") from exc
    with fh:
        name = "/" + group.strip("/") if group not in ("/", "") else "/"
        if name not in fh:
            raise FileFormatError(f"{path!r} has no group {name!r}")
        yield fh[name]
