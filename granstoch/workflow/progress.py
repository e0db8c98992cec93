"""Progress of long operations: a tqdm bar on a terminal, plain periodic lines in a log.

On a terminal (``stream.isatty()``) a :mod:`tqdm` bar shows the stage name, counts per
task kind and an ETA.  When the stream is a file or a pipe (a batch job's log) carriage
returns would make a mess, so one plain line is printed when a stage starts, every
``interval`` seconds, and at the end::

    [sweep] run: 12/72 tasks (prepare 12/12, compress 0/60), 1m05s elapsed, ETA 5m10s
"""

from __future__ import annotations

import sys
import time
from typing import Dict, Optional, TextIO

from tqdm.auto import tqdm

__all__ = ["Progress", "format_seconds"]


def format_seconds(seconds: float) -> str:
    """``"1h02m"``, ``"3m05s"`` or ``"12s"`` (``"?"`` for nan/inf)."""
    if not seconds == seconds or seconds in (float("inf"), float("-inf")):
        return "?"
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600}h{(s % 3600) // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


class Progress:
    """Counts finished units per kind and reports them (see the module docstring).

    Parameters
    ----------
    total : int
        Number of units (tasks).
    initial : int
        Units already done (resumed).
    desc : str
        Name of the operation (e.g. ``"sweep"``).
    enabled : bool
        False: report nothing.
    stream : file, optional
        Where to report (default ``sys.stderr``).
    interval : float
        Seconds between plain lines when ``stream`` is not a terminal.
    kinds : dict, optional
        kind -> total units of that kind (shown as ``kind done/total``).
    """

    def __init__(self, total: int, initial: int = 0, desc: str = "tasks",
                 enabled: bool = True, stream: Optional[TextIO] = None,
                 interval: float = 15.0, kinds: Optional[Dict[str, int]] = None):
        self.total, self.done, self.desc = int(total), int(initial), desc
        self.enabled, self.interval = enabled, float(interval)
        self.stream = stream if stream is not None else sys.stderr
        self.kinds = dict(kinds or {})
        self.kind_done: Dict[str, int] = {k: 0 for k in self.kinds}
        self.stage = ""
        self._t0 = time.monotonic()
        self._initial = self.done
        self._last = 0.0
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self._bar = None
        if enabled and self.tty:
            self._bar = tqdm(total=self.total, initial=self.done, desc=desc, unit="task",
                             dynamic_ncols=True, file=self.stream)

    def set_done(self, kind: str, n: int) -> None:
        """Count ``n`` units of ``kind`` as done before this run (resumed)."""
        self.kind_done[kind] = self.kind_done.get(kind, 0) + n

    def set_stage(self, name: str) -> None:
        """Start a named stage (shown in the bar, or as a plain line)."""
        self.stage = name
        if self._bar is not None:
            self._bar.set_description(f"{self.desc}: {name}")
        elif self.enabled:
            self._line()

    def update(self, kind: Optional[str] = None, n: int = 1) -> None:
        """``n`` more units done (of ``kind``)."""
        self.done += n
        if kind is not None:
            self.kind_done[kind] = self.kind_done.get(kind, 0) + n
        if self._bar is not None:
            self._bar.set_postfix_str(self._kinds_text(), refresh=False)
            self._bar.update(n)
        elif self.enabled and time.monotonic() - self._last >= self.interval:
            self._line()

    def write(self, line: str) -> None:
        """Print a message without breaking the bar."""
        if self._bar is not None:
            self._bar.write(line, file=self.stream)
        else:
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        """Final report (a last plain line, or close the bar)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.enabled:
            self._line()
            self.enabled = False

    def _kinds_text(self) -> str:
        return ", ".join(f"{k} {self.kind_done.get(k, 0)}/{v}" for k, v in self.kinds.items())

    def _line(self) -> None:
        self._last = time.monotonic()
        elapsed = self._last - self._t0
        new = self.done - self._initial
        left = self.total - self.done
        eta = elapsed / new * left if new > 0 else float("nan")
        kinds = self._kinds_text()
        print(f"[{self.desc}] {self.stage + ': ' if self.stage else ''}"
              f"{self.done}/{self.total} tasks" + (f" ({kinds})" if kinds else "")
              + f", {format_seconds(elapsed)} elapsed"
              + (f", ETA {format_seconds(eta)}" if left and new else ""),
              file=self.stream, flush=True)
