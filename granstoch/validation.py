"""Argument validation shared by every layer: one rule per kind of argument.

Each checker names the offending argument and value in its exception, returns the
normalised value, and is the only implementation of its rule in the package.
"""

from __future__ import annotations

import math
from typing import Optional, Union

import numpy as np

__all__ = ["check_int", "check_positive", "check_open_unit", "check_threads", "as_rng",
           "readonly", "freeze", "ReadOnlyPickle", "RandomLike"]

#: What every random argument accepts (numpy's ``default_rng`` convention).
RandomLike = Union[None, int, np.random.Generator, np.random.SeedSequence]


def check_int(name: str, value, minimum: Optional[int] = None) -> int:
    """``value`` as a Python int, refusing bools, floats and anything non-integral.

    Raises
    ------
    TypeError
        ``value`` is not an integer (``2.0`` and ``True`` are refused).
    ValueError
        ``value < minimum``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def check_positive(name: str, value, allow_zero: bool = False) -> float:
    """``value`` as a finite float > 0 (>= 0 with ``allow_zero``)."""
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    return v


def check_open_unit(name: str, value) -> float:
    """``value`` as a float in the open interval (0, 1)."""
    v = check_positive(name, value)
    if not v < 1:
        raise ValueError(f"{name} must be in (0, 1), got {value!r}")
    return v


def check_threads(threads) -> int:
    """A thread count: an integer >= 1."""
    if isinstance(threads, (bool, np.bool_)) or not isinstance(threads, (int, np.integer)):
        raise TypeError(f"threads must be an int, got {threads!r}")
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    return int(threads)


def as_rng(rng: RandomLike, name: str = "rng") -> np.random.Generator:
    """A Generator from ``None``, an int >= 0, a SeedSequence or a Generator.

    A Generator is returned as it is (its state is shared with the caller), as
    :func:`numpy.random.default_rng` does.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, np.random.SeedSequence):
        return np.random.default_rng(rng)
    if isinstance(rng, (bool, np.bool_)) or not isinstance(rng, (int, np.integer)):
        raise TypeError(f"{name} must be None, an int or a numpy.random.Generator, "
                        f"got {rng!r}")
    if rng < 0:
        raise ValueError(f"{name} must be >= 0 as an integer seed, got {rng}")
    return np.random.default_rng(int(rng))


def readonly(a, dtype=None) -> np.ndarray:
    """A read-only C-contiguous copy of ``a`` (the caller's array is never frozen)."""
    out = np.array(a, dtype=dtype, copy=True, order="C")
    out.setflags(write=False)
    return out


def freeze(*arrays: np.ndarray):
    """Mark arrays that the caller owns (fresh, unshared) read-only, without copying."""
    for a in arrays:
        a.setflags(write=False)
    return arrays[0] if len(arrays) == 1 else arrays


class ReadOnlyPickle:
    """Mixin for objects whose arrays are read-only: they stay so through pickling
    (process pools, dask), which numpy does not do by itself.  Arrays directly in the
    instance dictionary, or in a tuple there, are frozen again on unpickling."""

    __slots__ = ()

    def __setstate__(self, state):
        for name, value in state.items():
            for a in (value if isinstance(value, tuple) else (value,)):
                if isinstance(a, np.ndarray):
                    a.setflags(write=False)
            object.__setattr__(self, name, value)
