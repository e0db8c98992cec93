"""The owner lock of a store: dies with its owner, never with (or held by) a worker.

The lock is a POSIX record lock (``fcntl.lockf``) on ``<store>/.lock``:

* the kernel releases it the moment the owning process ends, however it ends (SIGKILL
  included), so a stale lock is taken over by the next owner with no clean-up;
* record locks belong to a *process*: a child forked by the owner (a worker of a process
  pool) does not hold it, even while it keeps a copy of the file descriptor (unlike
  ``flock``, whose lock lives as long as any copy of the descriptor does -- orphaned
  workers then keep a dead sweep's store locked);
* the descriptor is opened with ``O_CLOEXEC`` (not passed to programs a worker starts),
  and workers close their inherited copy (:func:`close_inherited`);
* the file records the owner's pid, host, start time and command line, so a refusal says
  who holds the store.

Because a process never conflicts with its own record locks, a second owner inside the
same process is refused by a process-local registry.
"""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import json
import os
import socket
import sys
import time
from typing import Dict, Optional, Tuple

from ..errors import StoreLockedError

__all__ = ["OwnerLock", "LockOwner", "close_inherited"]

#: realpath of a lock file -> (pid, lock) of the owner inside this process
_HELD: Dict[str, Tuple[int, "OwnerLock"]] = {}


@dataclasses.dataclass(frozen=True)
class LockOwner:
    """Who holds (or last held) a store's lock, as recorded in the lock file.

    Attributes
    ----------
    pid : int
        Process id of the owner (-1 when unknown).
    host : str
        Host name of the owner.
    started : str
        Local time the lock was taken (ISO 8601).
    command : str
        The owner's command line.
    """

    pid: int = -1
    host: str = ""
    started: str = ""
    command: str = ""

    def describe(self) -> str:
        """One human-readable phrase, e.g. ``"pid 123 on host a since 2024-..."``."""
        if self.pid < 0:
            return "an unknown process"
        return (f"pid {self.pid} on host {self.host or '?'} since {self.started or '?'}"
                + (f" ({self.command})" if self.command else ""))

    @classmethod
    def parse(cls, text: bytes) -> "LockOwner":
        """Inverse of the lock file's JSON content (anything unreadable: unknown)."""
        try:
            d = json.loads(text.decode())
            return cls(int(d.get("pid", -1)), str(d.get("host", "")),
                       str(d.get("started", "")), str(d.get("command", "")))
        except (ValueError, UnicodeDecodeError, AttributeError, TypeError):
            return cls()


class OwnerLock:
    """Exclusive, non-blocking owner lock of a file (see the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The lock file (created with the user's umask when missing).
    what : str
        What is locked, for messages (e.g. ``"store 'runs/pn'"``).
    """

    def __init__(self, path, what: str = "store"):
        self.path = os.fspath(path)
        self.what = what
        self._fd: Optional[int] = None
        self.previous: LockOwner = LockOwner()

    @property
    def held(self) -> bool:
        """Whether this object holds the lock now."""
        return self._fd is not None

    def acquire(self) -> "OwnerLock":
        """Take the lock or raise :class:`StoreLockedError` naming the holder.

        Returns
        -------
        OwnerLock
            ``self``; :attr:`previous` tells who held it before (a dead owner's record
            when the lock was taken over).
        """
        key = os.path.realpath(self.path)
        mine = _HELD.get(key)
        if mine is not None and mine[0] == os.getpid() and mine[1].held:
            raise StoreLockedError(f"{self.what} is already open for writing in this "
                                   f"process (pid {os.getpid()})")
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            owner = LockOwner.parse(os.pread(fd, 4096, 0))
            os.close(fd)
            if exc.errno in (errno.EACCES, errno.EAGAIN):
                raise StoreLockedError(f"{self.what} is being written by "
                                       f"{owner.describe()}") from None
            raise OSError(exc.errno, f"cannot lock {self.path!r}: {exc.strerror}") from None
        self.previous = LockOwner.parse(os.pread(fd, 4096, 0))
        record = {"pid": os.getpid(), "host": socket.gethostname(),
                  "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
                  "command": " ".join(sys.argv)[:500]}
        blob = json.dumps(record).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, blob, 0)
        self._fd = fd
        _HELD[key] = (os.getpid(), self)
        return self

    def release(self) -> None:
        """Release the lock (idempotent).  The file stays: deleting it would race."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        _HELD.pop(os.path.realpath(self.path), None)
        try:
            fcntl.lockf(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def handle(self) -> Optional[Tuple[int, int, int]]:
        """``(fd, st_dev, st_ino)`` of the held descriptor, for :func:`close_inherited`."""
        if self._fd is None:
            return None
        st = os.fstat(self._fd)
        return (self._fd, st.st_dev, st.st_ino)


def close_inherited(handles) -> None:
    """Close descriptors a forked worker inherited from its owner (worker side).

    Parameters
    ----------
    handles : iterable of (int, int, int)
        ``(fd, st_dev, st_ino)`` triples from :meth:`OwnerLock.handle`; a descriptor is
        closed only if it still refers to that file (a spawned worker's descriptor of the
        same number is something else and is left alone).
    """
    for fd, dev, ino in handles or ():
        try:
            st = os.fstat(fd)
        except OSError:
            continue
        if (st.st_dev, st.st_ino) == (dev, ino):
            os.close(fd)
