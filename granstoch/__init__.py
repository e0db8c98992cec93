"""granstoch: 2D soft-particle packings and the stochastic description of their
force-chain restructuring under quasi-static compression."""

__version__ = "0.1.0"

from .errors import (ConvergenceError, FileFormatError, GranstochError, NotJammedError,
                     TriangulationError, UnstableTimeStepError)
from .scene import PRESETS, Scene
from .packing import Contacts, Packing

__all__ = [
    "__version__", "Scene", "PRESETS", "Packing", "Contacts",
    "GranstochError", "ConvergenceError", "NotJammedError", "UnstableTimeStepError",
    "TriangulationError", "FileFormatError",
]
