"""The one way the engine's frozen results stay compatible with the former tuples."""

from __future__ import annotations

from typing import Any, Iterator, Tuple

__all__ = ["PairResult"]


class PairResult:
    """Mixin of a frozen result that replaced a 2-tuple returned by an operation.

    ``a, b = op(...)``, ``op(...)[0]`` and ``len(op(...))`` keep working; a subclass says
    what the pair was in :meth:`as_pair`.
    """

    __slots__ = ()

    def as_pair(self) -> Tuple[Any, Any]:
        """The items of the former tuple."""
        raise NotImplementedError

    def __iter__(self) -> Iterator:
        return iter(self.as_pair())

    def __len__(self) -> int:
        return 2

    def __getitem__(self, k):
        """``result[0]``, ``result[1]``: the items of the former tuple."""
        return self.as_pair()[k]
