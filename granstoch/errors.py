"""Exceptions raised by granstoch.

Every granstoch exception derives from :class:`GranstochError` and from the builtin
exception a caller would naturally catch (``ValueError``, ``RuntimeError``, ``OSError``).
"""

__all__ = [
    "GranstochError",
    "ConvergenceError",
    "UnstableTimeStepError",
    "TriangulationError",
    "FileFormatError",
    "NotJammedError",
    "StoreLockedError",
    "SweepError",
    "StoreMismatchError",
    "StoreIncompleteError",
]


class GranstochError(Exception):
    """Base class of every exception raised by granstoch."""


class ConvergenceError(GranstochError, RuntimeError):
    """A relaxation or preparation did not reach its tolerance within its step budget.

    The partially relaxed state (if any) is attached as ``result`` so nothing is lost.
    """

    def __init__(self, message, result=None, packing=None):
        super().__init__(message)
        self.result = result
        self.packing = packing


class NotJammedError(ConvergenceError):
    """The packing relaxed to a state with (almost) no contacts: it is below jamming."""


class UnstableTimeStepError(GranstochError, ValueError):
    """A user-given time step exceeds the stability limit of the contact model."""


class TriangulationError(GranstochError, RuntimeError):
    """The weighted Delaunay triangulation failed (Qhull's message is kept)."""


class FileFormatError(GranstochError, OSError):
    """A file is truncated, corrupt, or not a granstoch file of the expected kind."""


class StoreLockedError(GranstochError, RuntimeError):
    """Another live process holds the store's write lock."""


class SweepError(GranstochError, RuntimeError):
    """Some tasks of a sweep failed (see :attr:`SweepReport.failed`)."""


class StoreMismatchError(GranstochError, ValueError):
    """A store was made for a different sweep (design) than the one asked to run in it."""


class StoreIncompleteError(GranstochError, RuntimeError):
    """A store does not hold every task of its design (some missing or damaged)."""
