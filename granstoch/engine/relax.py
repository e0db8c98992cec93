"""Former home of the relaxers, forces and MD (kept so that old imports still work).

The engine is now split by what each part is: :mod:`granstoch.engine.core` (the compiled
core behind a typed boundary), :mod:`granstoch.engine.forces` (contact law, forces,
jamming), :mod:`granstoch.engine.minimize` (FIRE, DampedMD, RelaxResult, the Relaxer
protocol) and :mod:`granstoch.engine.md` (run_nve).  This module re-exports their public
names.
"""

from __future__ import annotations

from .core import DEFAULT_SKIN, Engine, make_engine, spatial_order
from .forces import evaluate_forces, is_jammed
from .md import NVEResult, run_nve
from .minimize import (DEFAULT_BACKGROUND_DAMPING, DampedMD, FIRE, RelaxResult, Relaxer,
                       default_relaxer)

__all__ = ["FIRE", "DampedMD", "RelaxResult", "Relaxer", "evaluate_forces", "run_nve",
           "NVEResult", "default_relaxer", "is_jammed", "make_engine", "Engine",
           "spatial_order", "DEFAULT_SKIN", "DEFAULT_BACKGROUND_DAMPING"]
