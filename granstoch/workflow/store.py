"""A crash-proof result store for sweeps: one directory, one small HDF5 file per task.

Layout::

    <store>/store.json        manifest: format, versions, the sweep's config (JSON)
    <store>/.lock             owner lock (see :mod:`granstoch.workflow.lock`)
    <store>/tasks/<key>.h5    one finished task each

Why not one big HDF5 file?  HDF5 keeps its metadata in caches that are written back
lazily; a process killed (SIGKILL, power loss) while a file is open for writing can leave
the whole file unreadable, not only the group being written.  The store therefore never
keeps a file open for writing across tasks:

* every finished task is written with :func:`granstoch.fileio.atomic_file` (a temporary
  file beside the target, sealed with a checksum of its whole content, synced, renamed);
* the directory listing *is* the index: a task is present if and only if its file exists;
  whether it is *intact* is decided by its checksum (:meth:`Store.verify`,
  :meth:`Store.inventory`): a truncated, bit-flipped or foreign-schema file is reported by
  name and, by a sweep, moved aside (``<key>.h5.damaged``) and recomputed;
* temporary files left by a killed writer are ignored by readers and removed when the
  owner opens the store again;
* only one process, the owner, writes: ``Store(path, mode="w")`` takes the owner lock (a
  second writer gets :class:`StoreLockedError` naming the holder; a dead holder's lock is
  released by the kernel).  Workers never touch the store; they return results to the
  owner.

:meth:`Store.export` consolidates everything into a single HDF5 file for sharing.

Result trees
------------
A task result is a nested ``dict``: values may be numpy arrays (datasets), numbers,
strings and booleans (attributes), ``None`` (omitted), nested dicts (groups) or
:class:`granstoch.engine.packing.Packing` objects (stored with :meth:`Packing.save`, read
back as packings).  The reserved group ``_meta`` holds the task description, timings and
versions.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import re
import time
from typing import Any, Dict, Iterable, Iterator, Mapping, Optional, Tuple

import h5py
import numpy as np
import scipy

from .. import fileio
from ..engine.packing import Packing
from ..errors import FileFormatError, StoreMismatchError
from .lock import OwnerLock

__all__ = ["Store", "StoreInventory", "SCHEMA", "SCHEMA_VERSION", "write_tree",
           "read_tree", "versions"]

SCHEMA = "granstoch.sweep_task"
SCHEMA_VERSION = 1
STORE_FORMAT = "granstoch.store"
_KEY_RE = re.compile(r"^[A-Za-z0-9._+-]+$")
_ROOT_ATTRS = ("schema", "schema_version", "granstoch_version", "complete",
               fileio.CHECKSUM_ATTR, "key")


def versions() -> Dict[str, str]:
    """Versions of everything a result depends on (stored with every task).

    Returns
    -------
    dict
        ``{"granstoch", "numpy", "scipy", "h5py", "python"} -> version string``.
    """
    return {"granstoch": fileio.granstoch_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "h5py": h5py.__version__,
            "python": platform.python_version()}


# ----------------------------------------------------------------- tree (de)serialising
def write_tree(group: h5py.Group, tree: Mapping[str, Any], packings: Dict[str, Packing],
               prefix: str = "") -> None:
    """Write a result tree into ``group``.

    Parameters
    ----------
    group : h5py.Group
        Where to write.
    tree : mapping
        The result (see the module docstring for the value types).
    packings : dict
        Receives ``group path -> Packing`` for every packing found; the caller writes them
        (with :meth:`Packing.save`) after the h5py handle is closed.
    prefix : str
        Path of ``group`` inside the file (for messages and ``packings``).

    Raises
    ------
    ValueError, TypeError
        A key that is not a non-empty name, or a value that cannot be stored.
    """
    for name, value in tree.items():
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"result keys must be non-empty str without '/', got {name!r}")
        path = f"{prefix}/{name}"
        if value is None:
            continue
        if isinstance(value, Mapping):
            write_tree(group.create_group(name), value, packings, path)
        elif isinstance(value, Packing):
            group.create_group(name).attrs["__packing__"] = True
            packings[path] = value
        elif isinstance(value, (str, bool, np.bool_, int, float, np.integer, np.floating)):
            group.attrs[name] = value
        elif isinstance(value, (list, tuple, np.ndarray)):
            _write_array(group, name, path, np.asarray(value))
        else:
            raise TypeError(f"result {path!r}: cannot store a {type(value).__name__}")


def _write_array(group: h5py.Group, name: str, path: str, arr: np.ndarray) -> None:
    if arr.dtype == object:
        raise TypeError(f"result {path!r}: cannot store an object array")
    if arr.dtype.kind == "U":
        group.attrs[name] = json.dumps(arr.tolist())
        group.attrs[name + "__json__"] = True
    else:
        group.create_dataset(name, data=arr)


class _PackingRef(str):
    """Placeholder for a packing group found while the file is open."""


def _attr_value(group: h5py.Group, name: str, value: Any) -> Any:
    if group.attrs.get(name + "__json__", False):
        return json.loads(value)
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_tree(group: h5py.Group, prefix: str = "") -> Dict[str, Any]:
    """Read a tree written by :func:`write_tree`.

    Parameters
    ----------
    group : h5py.Group
        The group written by :func:`write_tree`.
    prefix : str
        Path of ``group`` inside the file.

    Returns
    -------
    dict
        The tree; packings come back as placeholders (their group path, a ``str``
        subclass), resolved into :class:`Packing` objects by :meth:`Store.read`.
    """
    out: Dict[str, Any] = {}
    for name, value in group.attrs.items():
        if (not prefix and name in _ROOT_ATTRS) or name.endswith("__json__") \
                or name == "__packing__":
            continue
        out[name] = _attr_value(group, name, value)
    for name, item in group.items():
        sub = f"{prefix}/{name}"
        if isinstance(item, h5py.Dataset):
            out[name] = item[()]
        elif item.attrs.get("__packing__", False):
            out[name] = _PackingRef(sub)
        else:
            out[name] = read_tree(item, sub)
    return out


def _resolve_packings(tree: Dict[str, Any], path: str) -> None:
    for name, value in tree.items():
        if isinstance(value, dict):
            _resolve_packings(value, path)
        elif isinstance(value, _PackingRef):
            tree[name] = Packing.load(path, str(value) + "/packing")


def _jsonable_meta(meta: Mapping[str, Any]) -> Dict[str, Any]:
    out: Dict[str, Any] = {}
    for k, v in meta.items():
        if isinstance(v, Mapping):
            out[k] = _jsonable_meta(v)
        elif isinstance(v, (str, bool, int, float, np.integer, np.floating)):
            out[k] = v
        elif v is not None:
            out[k] = json.dumps(v, default=str)
    return out


def _canonical_json(value: Any) -> Any:
    """JSON round trip (tuples -> lists, numpy scalars -> numbers) for comparisons."""
    return json.loads(json.dumps(value, default=str, sort_keys=True))


# ------------------------------------------------------------------------- inventory
@dataclasses.dataclass(frozen=True)
class StoreInventory:
    """Which of a list of task keys a store holds intact (see :meth:`Store.inventory`).

    Attributes
    ----------
    expected : int
        Number of distinct keys asked about.
    complete : tuple of str
        Keys whose file exists and passes its checksum and schema check.
    missing : tuple of str
        Keys with no file.
    damaged : mapping of str to str
        Key -> reason (truncated, checksum mismatch, foreign schema version, ...).
    """

    expected: int
    complete: Tuple[str, ...]
    missing: Tuple[str, ...]
    damaged: Mapping[str, str]

    @property
    def ok(self) -> bool:
        """True when every expected key is complete."""
        return len(self.complete) == self.expected

    def describe(self) -> str:
        """One line, e.g. ``"20/72 tasks complete, 51 missing, 1 damaged"``."""
        text = f"{len(self.complete)}/{self.expected} tasks complete"
        if self.missing:
            text += f", {len(self.missing)} missing"
        if self.damaged:
            text += f", {len(self.damaged)} damaged ({', '.join(sorted(self.damaged)[:3])}" \
                    + (", ..." if len(self.damaged) > 3 else "") + ")"
        return text


# ------------------------------------------------------------------------------ store
class Store:
    """Directory of completed sweep tasks.

    Parameters
    ----------
    path : str or os.PathLike
        The store directory (created when ``mode="w"``).
    mode : {"r", "w", "a"}
        ``"w"`` (or ``"a"``, the same: existing results are always kept) makes this
        process the owner: it takes the lock, removes stale temporary files and may
        :meth:`write`.  ``"r"`` only reads (any number of readers).
    config : dict, optional
        JSON-serialisable description of the sweep, kept in ``store.json`` (first writer
        wins; compare and change it with :meth:`bind` and :meth:`update_config`).

    Raises
    ------
    StoreLockedError
        ``mode="w"`` while another live process owns the store (the message names it).
    FileNotFoundError
        ``mode="r"`` on a folder that holds no store.
    """

    def __init__(self, path, mode: str = "r", config: Optional[dict] = None):
        if mode not in ("r", "w", "a"):
            raise ValueError(f"mode must be 'r' or 'w' (or its alias 'a'), got {mode!r}")
        mode = "w" if mode == "a" else mode
        self.path = os.fspath(path)
        self.mode = mode
        self.task_dir = os.path.join(self.path, "tasks")
        self._lock: Optional[OwnerLock] = None
        self._damaged: Dict[str, str] = {}
        if mode == "r":
            if not os.path.isdir(self.task_dir):
                raise FileNotFoundError(f"no granstoch store at {self.path!r}")
            return
        os.makedirs(self.task_dir, exist_ok=True)
        self._lock = OwnerLock(os.path.join(self.path, ".lock"),
                               f"store {self.path!r}").acquire()
        for name in os.listdir(self.task_dir):
            if name.endswith(".tmp"):  # left by a killed writer: never a result
                os.remove(os.path.join(self.task_dir, name))
        if not os.path.exists(self._manifest_path):
            self._write_manifest({"format": STORE_FORMAT, "format_version": 1,
                                  "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                  "versions": versions(), "config": config or {}})

    # -------------------------------------------------------------- housekeeping
    def close(self) -> None:
        """Release the owner lock (idempotent); the store stays readable."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    @property
    def is_owner(self) -> bool:
        """Whether this object holds the owner lock (may write)."""
        return self._lock is not None and self._lock.held

    def inherited_handles(self) -> Tuple[Tuple[int, int, int], ...]:
        """Descriptors a forked worker must close (see :func:`lock.close_inherited`)."""
        handle = self._lock.handle() if self._lock is not None else None
        return (handle,) if handle else ()

    @property
    def _manifest_path(self) -> str:
        return os.path.join(self.path, "store.json")

    def _write_manifest(self, obj: dict) -> None:
        fileio.atomic_write_text(self._manifest_path,
                                 json.dumps(obj, indent=1, sort_keys=True, default=str))

    @property
    def manifest(self) -> dict:
        """The parsed ``store.json``.

        Raises
        ------
        FileFormatError
            The manifest is missing, truncated or not JSON (the message names the file).
        """
        try:
            with open(self._manifest_path) as fh:
                data = json.load(fh)
        except FileNotFoundError:
            raise FileFormatError(f"{self._manifest_path!r} is missing: not a complete "
                                  f"granstoch store") from None
        except (ValueError, UnicodeDecodeError) as exc:
            raise FileFormatError(f"{self._manifest_path!r} is damaged (not JSON: {exc})"
                                  ) from None
        if not isinstance(data, dict) or not isinstance(data.get("config", {}), dict):
            raise FileFormatError(f"{self._manifest_path!r} is not a granstoch store "
                                  f"manifest")
        data.setdefault("config", {})
        return data

    def update_config(self, **entries: Any) -> None:
        """Add or replace entries of the stored sweep config (owner only)."""
        self.check_owner()
        m = self.manifest
        m["config"].update(entries)
        self._write_manifest(m)

    def bind(self, name: str, value: Any, *, extend: bool = False) -> bool:
        """Tie the store to a config entry (e.g. the sweep's design); owner only.

        Parameters
        ----------
        name : str
            Config entry.
        value : JSON-able
            What this run uses.
        extend : bool
            Allow replacing a different stored value; the old one is appended to
            ``config["previous_" + name + "s"]``.

        Returns
        -------
        bool
            True when the entry was written or replaced, False when it already matched.

        Raises
        ------
        StoreMismatchError
            The store holds a different value and ``extend`` is False.
        """
        self.check_owner()
        m = self.manifest
        stored = m["config"].get(name)
        new = _canonical_json(value)
        if stored is not None and _canonical_json(stored) == new:
            return False
        if stored is not None and not extend:
            raise StoreMismatchError(
                f"store {self.path!r} was made for a different {name} "
                f"({_difference(stored, new)}); pass extend (--extend) to add this "
                f"{name}'s tasks to it, or use another store")
        if stored is not None:
            m["config"].setdefault(f"previous_{name}s", []).append(stored)
        m["config"][name] = new
        self._write_manifest(m)
        return True

    def check_owner(self) -> None:
        """Raise :class:`PermissionError` unless this object owns the store."""
        if not self.is_owner:
            raise PermissionError(f"store {self.path!r} is open read-only")

    _check_owner = check_owner  # old name

    def file(self, key: str) -> str:
        """Path of the task file of ``key`` (validated: file-name-safe)."""
        if not isinstance(key, str) or not _KEY_RE.match(key):
            raise ValueError(f"task key must match {_KEY_RE.pattern}, got {key!r}")
        return os.path.join(self.task_dir, key + ".h5")

    _file = file

    # --------------------------------------------------------------------- access
    def keys(self) -> list:
        """Keys of all present task files, sorted (those found damaged excluded)."""
        return sorted(n[:-3] for n in os.listdir(self.task_dir)
                      if n.endswith(".h5") and n[:-3] not in self._damaged)

    def __contains__(self, key) -> bool:
        return key not in self._damaged and os.path.exists(self.file(key))

    def __len__(self) -> int:
        return len(self.keys())

    def write(self, key: str, result: Mapping[str, Any], meta: Optional[dict] = None
              ) -> None:
        """Write one task's result atomically (owner only).

        Parameters
        ----------
        key : str
            The task key (file-name-safe).
        result : mapping
            The result tree (``"_meta"`` is reserved).
        meta : dict, optional
            Task description, timings; stored under ``_meta`` with :func:`versions`.
        """
        self.check_owner()
        final = self.file(key)
        if "_meta" in result:
            raise ValueError("'_meta' is a reserved result key")
        with fileio.atomic_file(final) as tmp:
            packings: Dict[str, Packing] = {}
            with h5py.File(tmp, "a", libver=fileio.LIBVER) as fh:
                fileio.write_schema(fh, SCHEMA, SCHEMA_VERSION)
                fh.attrs["key"] = key
                write_tree(fh, result, packings)
                m = dict(meta or {})
                m["versions"] = versions()
                write_tree(fh.create_group("_meta"), _jsonable_meta(m), {})
            for gpath, packing in packings.items():
                packing.save(tmp, group=gpath + "/packing")
        self._damaged.pop(key, None)

    def verify(self, key: str) -> None:
        """Check one task file: readable, this schema, a supported version, intact.

        Raises
        ------
        KeyError
            No file for ``key``.
        FileFormatError
            The file is damaged or foreign (the message names it); the key is then left
            out of :meth:`keys` by this object.
        """
        self._load(key, read=False)

    def _load(self, key: str, read: bool) -> Optional[Dict[str, Any]]:
        """Open and verify the task file of ``key`` (recording it as damaged if it is
        not intact); with ``read``, its result tree with the packings resolved."""
        path = self.file(key)
        if not os.path.exists(path):
            raise KeyError(f"task {key!r} is not in store {self.path!r}")
        tree = None
        try:
            with fileio.open_group(path) as g:
                fileio.check_schema(g, SCHEMA, SCHEMA_VERSION)
                if read:
                    tree = read_tree(g)
            if read:
                _resolve_packings(tree, path)
        except FileFormatError as exc:
            self._damaged[key] = str(exc)
            raise
        return tree

    def inventory(self, keys: Iterable[str]) -> StoreInventory:
        """Verify the files of ``keys``: which are complete, missing or damaged.

        Parameters
        ----------
        keys : iterable of str
            E.g. the keys of every task of a design.

        Returns
        -------
        StoreInventory
        """
        wanted = list(dict.fromkeys(keys))
        complete, missing, damaged = [], [], {}
        for key in wanted:
            if not os.path.exists(self.file(key)):
                missing.append(key)
                continue
            try:
                self.verify(key)
            except FileFormatError as exc:
                damaged[key] = str(exc)
                continue
            complete.append(key)
        return StoreInventory(len(wanted), tuple(complete), tuple(missing), damaged)

    def quarantine(self, key: str) -> str:
        """Move a damaged task file aside to ``<key>.h5.damaged`` (owner only).

        Returns
        -------
        str
            The new path (kept for inspection; it is no longer a result).
        """
        self.check_owner()
        path = self.file(key)
        target = path + ".damaged"
        os.replace(path, target)
        self._damaged.pop(key, None)
        return target

    def read(self, key: str) -> Dict[str, Any]:
        """The result tree of a task (``_meta`` included), checksum verified.

        Raises
        ------
        KeyError
            No such task.
        FileFormatError
            The file is damaged or foreign (the message names it).
        """
        return self._load(key, read=True)

    def records(self, kind: Optional[str] = None) -> Iterator[Dict[str, Any]]:
        """Iterate over the result trees (optionally of one task kind)."""
        for key in self.keys():
            if kind is not None and not key.startswith(kind + "-"):
                continue
            yield self.read(key)

    def export(self, path) -> None:
        """Copy every task into one HDF5 file (atomically written), one group per key."""
        with fileio.atomic_file(path) as tmp:
            with h5py.File(tmp, "a", libver=fileio.LIBVER) as out:
                out.attrs["schema"] = "granstoch.store_export"
                out.attrs["config"] = json.dumps(self.manifest, default=str)
                for key in self.keys():
                    with fileio.open_group(self.file(key)) as src:
                        fileio.check_schema(src, SCHEMA, SCHEMA_VERSION)
                        g = out.create_group(key)
                        for name, v in src.attrs.items():
                            g.attrs[name] = v
                        for name in src:
                            src.copy(src[name], g, name=name)


def _difference(old: Any, new: Any) -> str:
    """A short description of how two JSON values differ (first differing entries)."""
    if isinstance(old, dict) and isinstance(new, dict):
        diffs = [f"{k}: {old.get(k)!r} in the store, {new.get(k)!r} now"
                 for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
        text = "; ".join(diffs[:3]) + ("; ..." if len(diffs) > 3 else "")
        return text[:600]
    return f"{old!r} in the store, {new!r} now"[:600]
