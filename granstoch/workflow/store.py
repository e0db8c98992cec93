"""A crash-proof result store for sweeps: one directory, one small HDF5 file per task.

Why not one big HDF5 file?  HDF5 keeps its metadata in caches that are written back
lazily; a process killed (SIGKILL, power loss) while a file is open for writing can leave
the whole file unreadable, not only the group being written.  The store therefore never
keeps a file open for writing across tasks:

* every finished task is written to ``<store>/tasks/<key>.h5.<random>.tmp`` and renamed to
  ``<store>/tasks/<key>.h5`` with :func:`os.replace` (atomic on POSIX: a reader sees the
  old state or the complete new file, never a part);
* the directory listing *is* the index: a task is complete if and only if its file exists
  (and carries ``complete = True``, set last);
* temporary files left by a killed writer are ignored by readers and removed when the
  owner opens the store again;
* only one process, the owner, writes: :class:`Store` takes an exclusive ``flock`` on
  ``<store>/.lock`` when opened for writing (a second writer gets :class:`StoreLockedError`).
  Workers never touch the store; they return results to the owner.

:meth:`Store.export` consolidates everything into a single HDF5 file for sharing.

Result trees
------------
A task result is a nested ``dict``: values may be numpy arrays (datasets), numbers,
strings and booleans (attributes), ``None`` (omitted), nested dicts (groups) or
:class:`granstoch.packing.Packing` objects (stored with :meth:`Packing.save`, read back as
packings).  The reserved group ``_meta`` holds the task description, timings and versions.
"""

from __future__ import annotations

import fcntl
import json
import os
import platform
import re
import tempfile
import time
from typing import Any, Dict, Iterator, Optional

import h5py
import numpy as np

from ..errors import FileFormatError, StoreLockedError

__all__ = ["Store", "SCHEMA", "write_tree", "read_tree"]

SCHEMA = "granstoch.sweep_task"
SCHEMA_VERSION = 1
STORE_FORMAT = "granstoch.store"
_KEY_RE = re.compile(r"^[A-Za-z0-9._+-]+$")


def _version() -> str:
    from .. import __version__

    return __version__


def versions() -> dict:
    """Versions of everything a result depends on (stored with every task)."""
    import scipy

    return {"granstoch": _version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "h5py": h5py.__version__, "python": platform.python_version()}


# ----------------------------------------------------------------- tree (de)serialising
def _is_packing(obj) -> bool:
    from ..engine.packing import Packing

    return isinstance(obj, Packing)


def write_tree(group: h5py.Group, tree: Dict[str, Any], packings: dict, prefix: str = ""):
    """Write a result tree into ``group``; packings are collected into ``packings``
    (name -> Packing) to be written after the h5py handle is closed."""
    for name, value in tree.items():
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"result keys must be non-empty str without '/', got {name!r}")
        path = f"{prefix}/{name}"
        if value is None:
            continue
        if isinstance(value, dict):
            write_tree(group.create_group(name), value, packings, path)
        elif _is_packing(value):
            group.create_group(name).attrs["__packing__"] = True
            packings[path] = value
        elif isinstance(value, (str, bool, np.bool_)):
            group.attrs[name] = value
        elif isinstance(value, (int, float, np.integer, np.floating)):
            group.attrs[name] = value
        elif isinstance(value, (list, tuple, np.ndarray)):
            arr = np.asarray(value)
            if arr.dtype == object:
                raise TypeError(f"result {path!r}: cannot store an object array")
            if arr.dtype.kind == "U":
                group.attrs[name] = json.dumps(arr.tolist())
                group.attrs[name + "__json__"] = True
            else:
                group.create_dataset(name, data=arr)
        else:
            raise TypeError(f"result {path!r}: cannot store a {type(value).__name__}")


class _PackingRef(str):
    """Placeholder for a packing group found while the file is open."""


def read_tree(group: h5py.Group, prefix: str = "") -> dict:
    """Read a tree written by :func:`write_tree`; packings come back as ``_PackingRef``
    placeholders (group paths), resolved by :meth:`Store.read`."""
    out: Dict[str, Any] = {}
    for name, value in group.attrs.items():
        if not prefix and name in ("schema", "schema_version", "granstoch_version",
                                   "complete"):
            continue
        if name.endswith("__json__") or name == "__packing__":
            continue
        if group.attrs.get(name + "__json__", False):
            value = json.loads(value)
        elif isinstance(value, bytes):
            value = value.decode()
        elif isinstance(value, np.generic):
            value = value.item()
        out[name] = value
    for name, item in group.items():
        sub = f"{prefix}/{name}"
        if isinstance(item, h5py.Dataset):
            out[name] = item[()]
        elif item.attrs.get("__packing__", False):
            out[name] = _PackingRef(sub)
        else:
            out[name] = read_tree(item, sub)
    return out


def _resolve_packings(tree: dict, path: str) -> None:
    from ..engine.packing import Packing

    for name, value in tree.items():
        if isinstance(value, dict):
            _resolve_packings(value, path)
        elif isinstance(value, _PackingRef):
            tree[name] = Packing.load(path, str(value) + "/packing")


# ------------------------------------------------------------------------------ store
class Store:
    """Directory of completed sweep tasks.

    Parameters
    ----------
    path : str or os.PathLike
        The store directory (created when ``mode="w"``).
    mode : {"r", "w"}
        ``"w"`` makes this process the owner: it takes the lock, removes stale temporary
        files and may :meth:`write`.  ``"r"`` only reads (any number of readers).
    config : dict, optional
        JSON-serialisable description of the sweep, kept in ``store.json`` (first writer
        wins; later owners may add keys with :meth:`update_config`).
    """

    def __init__(self, path, mode: str = "r", config: Optional[dict] = None):
        if mode not in ("r", "w"):
            raise ValueError(f"mode must be 'r' or 'w', got {mode!r}")
        self.path = os.fspath(path)
        self.mode = mode
        self.task_dir = os.path.join(self.path, "tasks")
        self._lock_fh = None
        if mode == "r":
            if not os.path.isdir(self.task_dir):
                raise FileNotFoundError(f"no granstoch store at {self.path!r}")
        else:
            os.makedirs(self.task_dir, exist_ok=True)
            self._lock_fh = open(os.path.join(self.path, ".lock"), "a+")
            try:
                fcntl.flock(self._lock_fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                self._lock_fh.close()
                self._lock_fh = None
                raise StoreLockedError(
                    f"store {self.path!r} is being written by another process") from None
            for name in os.listdir(self.task_dir):
                if name.endswith(".tmp"):  # left by a killed writer: never a result
                    os.remove(os.path.join(self.task_dir, name))
            manifest = os.path.join(self.path, "store.json")
            if not os.path.exists(manifest):
                self._write_json(manifest, {"format": STORE_FORMAT, "format_version": 1,
                                            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                            "versions": versions(),
                                            "config": config or {}})

    # -------------------------------------------------------------- housekeeping
    def close(self):
        if self._lock_fh is not None:
            fcntl.flock(self._lock_fh, fcntl.LOCK_UN)
            self._lock_fh.close()
            self._lock_fh = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    @staticmethod
    def _write_json(path, obj):
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, indent=1, sort_keys=True, default=str)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)

    @property
    def manifest(self) -> dict:
        with open(os.path.join(self.path, "store.json")) as fh:
            return json.load(fh)

    def update_config(self, **entries):
        """Add entries to the stored sweep config (owner only)."""
        self._check_owner()
        m = self.manifest
        m["config"].update(entries)
        self._write_json(os.path.join(self.path, "store.json"), m)

    def _check_owner(self):
        if self._lock_fh is None:
            raise PermissionError(f"store {self.path!r} is open read-only")

    def _file(self, key: str) -> str:
        if not isinstance(key, str) or not _KEY_RE.match(key):
            raise ValueError(f"task key must match {_KEY_RE.pattern}, got {key!r}")
        return os.path.join(self.task_dir, key + ".h5")

    # --------------------------------------------------------------------- access
    def keys(self) -> list:
        """Keys of all complete tasks, sorted."""
        return sorted(n[:-3] for n in os.listdir(self.task_dir) if n.endswith(".h5"))

    def __contains__(self, key) -> bool:
        return os.path.exists(self._file(key))

    def __len__(self):
        return len(self.keys())

    def write(self, key: str, result: dict, meta: Optional[dict] = None) -> None:
        """Write one task's result atomically (owner only).

        ``meta`` (task description, timings) is stored under ``_meta`` together with
        :func:`versions`.
        """
        self._check_owner()
        final = self._file(key)
        if "_meta" in result:
            raise ValueError("'_meta' is a reserved result key")
        fd, tmp = tempfile.mkstemp(prefix=key + ".h5.", suffix=".tmp", dir=self.task_dir)
        os.close(fd)
        try:
            packings: dict = {}
            with h5py.File(tmp, "w") as fh:
                fh.attrs["schema"] = SCHEMA
                fh.attrs["schema_version"] = SCHEMA_VERSION
                fh.attrs["granstoch_version"] = _version()
                fh.attrs["key"] = key
                write_tree(fh, result, packings)
                m = dict(meta or {})
                m["versions"] = versions()
                write_tree(fh.create_group("_meta"), _jsonable_meta(m), {})
            for gpath, packing in packings.items():
                packing.save(tmp, group=gpath + "/packing")
            with h5py.File(tmp, "a") as fh:
                fh.attrs["complete"] = True  # set last: a file without it is not a result
            with open(tmp, "rb") as fh:  # make the bytes durable before the rename
                os.fsync(fh.fileno())
            os.replace(tmp, final)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)

    def read(self, key: str) -> dict:
        """The result tree of a complete task (``_meta`` included)."""
        path = self._file(key)
        if not os.path.exists(path):
            raise KeyError(f"task {key!r} is not in store {self.path!r}")
        try:
            with h5py.File(path, "r") as fh:
                if fh.attrs.get("schema") != SCHEMA or not fh.attrs.get("complete", False):
                    raise FileFormatError(f"{path!r} is not a complete granstoch task result")
        except OSError as exc:
            raise FileFormatError(f"{path!r} is not readable HDF5: {exc}") from exc
        with h5py.File(path, "r") as fh:
            tree = read_tree(fh)
        _resolve_packings(tree, path)
        return tree

    def records(self, kind: Optional[str] = None) -> Iterator[dict]:
        """Iterate over the result trees (optionally of one task kind)."""
        for key in self.keys():
            if kind is not None and not key.startswith(kind + "-"):
                continue
            yield self.read(key)

    def export(self, path) -> None:
        """Copy every task into one HDF5 file (atomically written), one group per key."""
        directory = os.path.dirname(os.path.abspath(os.fspath(path)))
        fd, tmp = tempfile.mkstemp(suffix=".tmp", dir=directory)
        os.close(fd)
        try:
            with h5py.File(tmp, "w") as out:
                out.attrs["schema"] = "granstoch.store_export"
                out.attrs["config"] = json.dumps(self.manifest, default=str)
                for key in self.keys():
                    with h5py.File(self._file(key), "r") as src:
                        g = out.create_group(key)
                        for name, v in src.attrs.items():
                            g.attrs[name] = v
                        for name in src:
                            src.copy(src[name], g, name=name)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)


def _jsonable_meta(meta: dict) -> dict:
    out = {}
    for k, v in meta.items():
        if isinstance(v, dict):
            out[k] = _jsonable_meta(v)
        elif isinstance(v, (str, bool, int, float, np.integer, np.floating)):
            out[k] = v
        elif v is None:
            continue
        else:
            out[k] = json.dumps(v, default=str)
    return out
