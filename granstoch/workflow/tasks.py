"""Tasks of a sweep: what defines a unit of work, and its deterministic key and seed."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from typing import Any, Tuple

import numpy as np

from ..engine.scene import Scene

__all__ = ["Task", "task_seed", "canonical"]


def canonical(value: Any) -> Any:
    """Canonical JSON-able form of a value (floats as ``repr`` so keys are exact).

    Parameters
    ----------
    value : any
        Nested lists, tuples, dicts, numbers (numpy scalars included) and strings.

    Returns
    -------
    any
        The same structure with floats as their ``repr`` strings, numpy integers as
        ints and dicts with sorted string keys.
    """
    if isinstance(value, float):
        return repr(float(value))
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if isinstance(value, dict):
        return {str(k): canonical(v) for k, v in sorted(value.items())}
    if isinstance(value, (np.floating,)):
        return repr(float(value))
    if isinstance(value, (np.integer,)):
        return int(value)
    return value


@dataclasses.dataclass(frozen=True)
class Task:
    """One unit of a sweep.

    Parameters
    ----------
    kind : str
        What the task does (e.g. ``"prepare"``, ``"compress"``); first part of the key.
    scene : Scene
        The system.
    delta : float
        Nominal distance from jamming ``phi - phi_J`` (a label: the measured value is
        computed from the stored packings and the fitted phi_J).
    dphi : float
        Compression step (0 for tasks that do not compress).
    sample : int
        Independent sample number (sets the random seed, see :func:`task_seed`).
    params : tuple of (str, value) pairs
        Extra JSON-able parameters (tolerances, step counts, ...), sorted by name.
    requires : tuple of str
        Keys of the tasks whose results this task needs.
    """

    kind: str
    scene: Scene
    delta: float = 0.0
    dphi: float = 0.0
    sample: int = 0
    params: Tuple[Tuple[str, Any], ...] = ()
    requires: Tuple[str, ...] = ()

    def __post_init__(self):
        if not isinstance(self.kind, str) or not re.match(r"^[A-Za-z0-9]+$", self.kind):
            raise ValueError(f"kind must be alphanumeric, got {self.kind!r}")
        if not isinstance(self.scene, Scene):
            raise TypeError(f"scene must be a granstoch.Scene, got {type(self.scene).__name__}")
        for name in ("delta", "dphi"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if isinstance(self.sample, bool) or not isinstance(self.sample, (int, np.integer)) \
                or self.sample < 0:
            raise ValueError(f"sample must be an int >= 0, got {self.sample!r}")
        object.__setattr__(self, "sample", int(self.sample))
        params = self.params.items() if isinstance(self.params, dict) else self.params
        object.__setattr__(self, "params", tuple(sorted((str(k), v) for k, v in params)))
        object.__setattr__(self, "requires", tuple(self.requires))

    @property
    def param(self) -> dict:
        """The extra parameters as a dict (``name -> value``)."""
        return dict(self.params)

    def describe(self) -> dict:
        """JSON-able description of the task (what :attr:`key` hashes).

        Returns
        -------
        dict
            ``kind``, ``scene`` (``Scene.to_dict()``), ``delta``, ``dphi``, ``sample``,
            ``params`` and ``requires``.
        """
        return {"kind": self.kind, "scene": self.scene.to_dict(), "delta": self.delta,
                "dphi": self.dphi, "sample": self.sample, "params": dict(self.params),
                "requires": list(self.requires)}

    @property
    def key(self) -> str:
        """Deterministic, file-name-safe key: a readable prefix (kind, scene, N, delta,
        dphi, sample) and 12 hex digits of the SHA-256 of :meth:`describe`."""
        blob = json.dumps(canonical(self.describe()), sort_keys=True).encode()
        digest = hashlib.sha256(blob).hexdigest()[:12]
        name = re.sub(r"[^A-Za-z0-9]+", "", self.scene.name) or "scene"
        return (f"{self.kind}-{name}-n{self.scene.n}-d{self.delta:.1e}-s{self.dphi:.0e}"
                f"-k{self.sample}-{digest}").replace("+", "")

    @property
    def seed(self) -> int:
        """Random seed of this task (:func:`task_seed` of the scene's seed and sample)."""
        return task_seed(self.scene.seed, self.sample)


def task_seed(scene_seed: int, sample: int) -> int:
    """Seed of independent sample ``sample`` of a scene.

    Parameters
    ----------
    scene_seed : int
        The scene's random seed.
    sample : int
        Sample number (>= 0).

    Returns
    -------
    int
        A seed in ``[0, 2**31)`` spread by :class:`numpy.random.SeedSequence`, so that
        neighbouring samples get unrelated streams.
    """
    ss = np.random.SeedSequence([int(scene_seed), int(sample), 0x67736E])
    return int(ss.generate_state(1, dtype=np.uint32)[0] >> 1)


