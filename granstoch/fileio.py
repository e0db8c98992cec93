"""Shared HDF5 conventions: schema attributes, checksums, atomic writes, clear errors.

Every granstoch object stored in HDF5 lives in one group carrying the attributes
``schema`` (e.g. ``"granstoch.packing"``), ``schema_version`` (int), ``granstoch_version``,
``complete`` and ``checksum``.

Writes are atomic:

* a whole file is written to a temporary file in the same directory (created with the
  user's umask, unlike :func:`tempfile.mkstemp`'s 0600), flushed to disk and renamed over
  the target (``os.replace`` is atomic on POSIX), then the directory entry is synced;
* a group inside an existing file is written under a temporary name and moved to its final
  name only after it is sealed, so a reader never sees a half-written group under the
  final name.

Integrity:

* when a block of :func:`atomic_group` (or :func:`atomic_file`) ends, the group is
  *sealed*: ``complete = True`` is set and ``checksum`` = ``"sha256:<hex>"`` of every
  attribute and every dataset (name, dtype, shape and bytes) of the group and of its
  subgroups, in sorted order (:func:`group_digest`);
* files are written with HDF5's 1.10 file format (``libver=("v110", "latest")``), whose
  superblock, object headers and B-trees carry HDF5's own metadata checksums, so a damaged
  attribute or header fails to open rather than reading differently;
* :func:`check_schema` recomputes the digest and raises :class:`FileFormatError` naming the
  file when it differs.  A group without a ``checksum`` attribute (written by granstoch
  before 0.1.0's checksums, or by hand) is still read, unverified;
  :func:`verify_checksum` tells which case a group is.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from typing import Any, Iterator, Optional, Union

import h5py
import numpy as np

from .errors import FileFormatError

__all__ = ["atomic_group", "atomic_file", "open_group", "check_schema", "write_schema",
           "atomic_write_text", "granstoch_version", "group_digest", "seal_group",
           "verify_checksum", "CHECKSUM_ATTR", "LIBVER"]

#: Attribute holding a sealed group's digest (``"sha256:<64 hex digits>"``).
CHECKSUM_ATTR = "checksum"
#: HDF5 format bounds of every file granstoch writes (checksummed metadata).
LIBVER = ("v110", "latest")
#: Exceptions h5py / numpy raise on a damaged file (turned into FileFormatError).
_DAMAGE = (OSError, KeyError, ValueError, TypeError, RuntimeError, MemoryError,
           UnicodeDecodeError, AttributeError)

PathLike = Union[str, "os.PathLike[str]"]


def granstoch_version() -> str:
    """The installed granstoch version (written into every file).

    Returns
    -------
    str
        ``granstoch.__version__``.
    """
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


def _fsync_path(path: str, directory: bool = False) -> None:
    """Flush a file's (or a directory entry's) bytes to disk; best effort for folders."""
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        if directory:
            return
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not directory:
            raise
    finally:
        os.close(fd)


def _replace(tmp: str, path: str, overwrite: bool) -> None:
    if not overwrite and os.path.exists(path):
        raise FileExistsError(f"{path!r} exists and overwrite=False")
    os.replace(tmp, path)
    _fsync_path(os.path.dirname(os.path.abspath(path)), directory=True)


def atomic_write_text(path: PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder + rename).

    Parameters
    ----------
    path : str or os.PathLike
        Target file; its folder must exist.  The file gets the user's umask.
    text : str
        The whole content.

    Raises
    ------
    FileNotFoundError
        The folder of ``path`` does not exist (the message names ``path``).
    """
    path = os.fspath(path)
    tmp = _temporary(path)
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        _replace(tmp, path, True)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_schema(group: h5py.Group, schema: str, version: int) -> None:
    """Write the ``schema``, ``schema_version`` and ``granstoch_version`` attributes.

    Parameters
    ----------
    group : h5py.Group
        The group of the object being written.
    schema : str
        Name of the format, e.g. ``"granstoch.packing"``.
    version : int
        The writer's version of that format (>= 1).
    """
    group.attrs["schema"] = schema
    group.attrs["schema_version"] = int(version)
    group.attrs["granstoch_version"] = granstoch_version()


# ------------------------------------------------------------------------- checksums
def _value_bytes(value: Any) -> bytes:
    """Canonical bytes of an attribute or dataset value (type, shape and content)."""
    if isinstance(value, str):
        return b"U:" + value.encode("utf-8", "surrogatepass")
    if isinstance(value, bytes):
        return b"S:" + value
    arr = np.asarray(value)
    if arr.dtype.kind == "O":
        return b"O:" + repr(arr.shape).encode() + repr(arr.tolist()).encode()
    return (arr.dtype.str.encode() + b":" + repr(arr.shape).encode() + b":"
            + np.ascontiguousarray(arr).tobytes())


def _feed(h: "hashlib._Hash", group: h5py.Group, top: bool) -> None:
    for name in sorted(group.attrs.keys()):
        if top and name == CHECKSUM_ATTR:
            continue
        h.update(b"A" + name.encode() + b"\0" + _value_bytes(group.attrs[name]) + b"\0")
    for name in sorted(group.keys()):
        item = group[name]
        if isinstance(item, h5py.Dataset):
            h.update(b"D" + name.encode() + b"\0" + _value_bytes(item[()]) + b"\0")
        else:
            h.update(b"G" + name.encode() + b"\0")
            _feed(h, item, False)
            h.update(b"E\0")


def group_digest(group: h5py.Group) -> str:
    """SHA-256 of everything a group holds (its own ``checksum`` attribute excepted).

    Parameters
    ----------
    group : h5py.Group
        Any open group (or file).

    Returns
    -------
    str
        ``"sha256:"`` followed by 64 hex digits.  Covers every attribute (name, type,
        value) and every dataset (name, dtype, shape, bytes) of the group and of its
        subgroups, in sorted order; independent of the group's own name and of the order
        in which things were written.
    """
    h = hashlib.sha256()
    _feed(h, group, True)
    return "sha256:" + h.hexdigest()


def seal_group(group: h5py.Group) -> str:
    """Mark ``group`` complete and store its digest (the last write to a group).

    Parameters
    ----------
    group : h5py.Group
        A group open for writing.

    Returns
    -------
    str
        The digest stored in ``group.attrs["checksum"]``.
    """
    group.attrs["complete"] = True
    digest = group_digest(group)
    group.attrs[CHECKSUM_ATTR] = digest
    return digest


def _where(group: h5py.Group) -> str:
    try:
        return f"{group.file.filename!r}" + ("" if group.name == "/" else
                                             f" (group {group.name!r})")
    except _DAMAGE:  # pragma: no cover - a handle too damaged to name its file
        return "an HDF5 file"


def verify_checksum(group: h5py.Group) -> Optional[bool]:
    """Check a group's stored digest.

    Parameters
    ----------
    group : h5py.Group
        The group of a granstoch object.

    Returns
    -------
    bool or None
        ``True`` when the stored digest matches; ``None`` when the group carries no
        ``checksum`` attribute (written before checksums existed: read unverified).

    Raises
    ------
    FileFormatError
        The digest differs, or the file is too damaged to compute it (the message names
        the file).
    """
    where = _where(group)
    try:
        stored = group.attrs.get(CHECKSUM_ATTR)
        if stored is None:
            return None
        if isinstance(stored, bytes):
            stored = stored.decode()
        actual = group_digest(group)
    except FileFormatError:
        raise
    except _DAMAGE as exc:
        raise FileFormatError(f"{where} is damaged (cannot read it back: {exc})") from exc
    if actual != stored:
        raise FileFormatError(
            f"{where} is damaged: its content does not match its checksum "
            f"(stored {stored[:19]}..., computed {actual[:19]}...)")
    return True


def _attr_text(group: h5py.Group, name: str) -> Any:
    value = group.attrs.get(name)
    return value.decode() if isinstance(value, bytes) else value


def check_schema(group: h5py.Group, schema: str, max_version: int) -> int:
    """Raise :class:`FileFormatError` unless ``group`` holds an intact ``schema`` object.

    Parameters
    ----------
    group : h5py.Group
        The group to check.
    schema : str
        Expected ``schema`` attribute.
    max_version : int
        Newest ``schema_version`` this reader understands (1 .. max_version accepted).

    Returns
    -------
    int
        The group's ``schema_version``.

    Raises
    ------
    FileFormatError
        Another schema, an unsupported (e.g. newer) version, an interrupted write, or
        content that does not match the stored checksum; the message names the file.
    """
    where = _where(group)
    try:
        got = _attr_text(group, "schema")
        raw = group.attrs.get("schema_version", -1)
        complete = bool(group.attrs.get("complete", False))
    except _DAMAGE as exc:
        raise FileFormatError(f"{where} is damaged (unreadable attributes: {exc})") from exc
    if got != schema:
        raise FileFormatError(f"{where} is not a {schema!r} (schema attribute: {got!r})")
    try:
        version = int(raw)
    except (TypeError, ValueError):
        raise FileFormatError(f"{schema} in {where} has a corrupt schema_version {raw!r}"
                              ) from None
    if not 1 <= version <= max_version:
        raise FileFormatError(
            f"{schema} schema_version {version} in {where} is not supported by this "
            f"granstoch {granstoch_version()} (reads 1..{max_version})")
    if not complete:
        raise FileFormatError(f"{schema} in {where} is incomplete (an interrupted write)")
    verify_checksum(group)
    return version


# ----------------------------------------------------------------------- atomic writes
@contextlib.contextmanager
def atomic_file(path: PathLike, overwrite: bool = True) -> Iterator[str]:
    """Build a new HDF5 file in steps under a temporary name; seal and rename at the end.

    Parameters
    ----------
    path : str or os.PathLike
        The final file; its folder must exist.
    overwrite : bool
        Replace an existing file.

    Yields
    ------
    str
        Path of an empty HDF5 file (HDF5 1.10 format, the user's umask) to fill with any
        number of writers (``h5py.File(tmp, "a", libver=LIBVER)``, ``Packing.save(tmp,
        group=...)``).  When the block ends without error the root group is sealed
        (:func:`seal_group`), the bytes are synced and the file is renamed to ``path``; on
        error the temporary file is removed and ``path`` is untouched.
    """
    path = os.fspath(path)
    tmp = _temporary(path)
    try:
        with h5py.File(tmp, "w", libver=LIBVER):
            pass
        yield tmp
        with h5py.File(tmp, "a", libver=LIBVER) as fh:
            seal_group(fh)
        _fsync_path(tmp)
        _replace(tmp, path, overwrite)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


@contextlib.contextmanager
def atomic_group(path: PathLike, group: str = "/", overwrite: bool = True
                 ) -> Iterator[h5py.Group]:
    """Context manager yielding an empty h5py group that appears, sealed, at the end.

    Parameters
    ----------
    path : str or os.PathLike
        The HDF5 file.
    group : str
        ``"/"`` writes a whole new file (temporary file + rename, see
        :func:`atomic_file`).  Any other name writes that group into ``path`` (created if
        missing) under a temporary name and renames it when the block finishes without
        error.
    overwrite : bool
        Replace an existing group/file of that name.

    Yields
    ------
    h5py.Group
        The group to fill; it is sealed (``complete`` and ``checksum``) when the block ends.
    """
    path = os.fspath(path)
    if group in ("/", ""):
        with atomic_file(path, overwrite=overwrite) as tmp:
            with h5py.File(tmp, "a", libver=LIBVER) as fh:
                yield fh
        return
    name = "/" + group.strip("/")
    tmp_name = name + ".__incomplete__"
    if not os.path.isdir(os.path.dirname(os.path.abspath(path))):
        raise FileNotFoundError(f"cannot write {path!r}: its folder does not exist")
    new = not os.path.exists(path)
    with h5py.File(path, "a", libver=LIBVER) as fh:
        if new:
            os.chmod(path, _umask_mode())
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
        seal_group(g)
        if name in fh:
            del fh[name]
        fh.move(tmp_name, name)
        fh.flush()


@contextlib.contextmanager
def open_group(path: PathLike, group: str = "/") -> Iterator[h5py.Group]:
    """Open ``group`` of ``path`` for reading; bad files raise :class:`FileFormatError`.

    Parameters
    ----------
    path : str or os.PathLike
        An HDF5 file.
    group : str
        Group inside it (``"/"``: the root).

    Yields
    ------
    h5py.Group
        The open group (the file closes when the block ends).  Callers check its schema
        and checksum with :func:`check_schema`.

    Raises
    ------
    FileNotFoundError
        No such file.
    FileFormatError
        Not a readable HDF5 file (truncated, damaged headers) or no such group.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such file: {path!r}")
    try:
        fh = h5py.File(path, "r")
    except _DAMAGE as exc:
        raise FileFormatError(f"{path!r} is not a readable HDF5 file (truncated or "
                              f"damaged): {exc}") from exc
    with fh:
        name = "/" + group.strip("/") if group not in ("/", "") else "/"
        try:
            present = name in fh
        except _DAMAGE as exc:
            raise FileFormatError(f"{path!r} is damaged: {exc}") from exc
        if not present:
            raise FileFormatError(f"{path!r} has no group {name!r}")
        try:
            yield fh[name]
        except (FileFormatError, FileNotFoundError, PermissionError):
            raise
        except OSError as exc:  # h5py's read errors inside the block: a damaged file
            raise FileFormatError(f"{path!r} is damaged: {exc}") from exc
