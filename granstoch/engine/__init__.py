"""Engine layer: the system (Scene), its state (Packing), and everything that moves it.

====================  ==================================================================
module                what it holds
====================  ==================================================================
``scene``             :class:`Scene`: size distribution, contact law, mass, tolerances
``packing``           :class:`Packing`: positions, radii, velocities, springs, observables
``core``              the typed boundary over the compiled core: :class:`Engine`,
                      :class:`Mode`, :class:`FireState`, spatial ordering, time step
``forces``            the contact law: :func:`evaluate_forces`, :func:`is_jammed`
``minimize``          relaxers: :class:`FIRE`, :class:`DampedMD`, :class:`RelaxResult`,
                      the :class:`Relaxer` protocol
``polish``            :class:`Polished`: one dynamics to a hand-over tolerance, a fast
                      relaxer to the end
``md``                :func:`run_nve`
``prepare``           :func:`prepare` (FIRE search or the paper's radius rescaling)
``compress``          :class:`Compressor`, :class:`CompressionResult`
``jamming``           phi_J from x_m = A (phi - phi_J)
====================  ==================================================================
"""

from .scene import PRESETS, Scene
from .packing import Contacts, Packing
# the typed boundary over the compiled core (Engine, Mode, Status, FireParams, FireState)
# is public in granstoch.engine.core; it is not re-exported at the top level
from .forces import evaluate_forces, is_jammed
from .minimize import DampedMD, FIRE, RelaxResult, Relaxer, default_relaxer
from .polish import Polished
from .md import NVEResult, run_nve
from .prepare import prepare, random_placement
from .compress import CompressionResult, Compressor
from .jamming import JammingFit, estimate_phi_j, jamming_point
from .formats import (read_gsd, read_lammps_data, read_lammps_dump, write_gsd,
                      write_lammps_data)

__all__ = ["PRESETS", "Scene", "Contacts", "Packing", "evaluate_forces", "is_jammed",
           "DampedMD", "FIRE", "Polished", "RelaxResult", "Relaxer", "default_relaxer",
           "NVEResult",
           "run_nve", "prepare", "random_placement", "CompressionResult", "Compressor",
           "JammingFit", "estimate_phi_j", "jamming_point", "write_gsd", "read_gsd",
           "write_lammps_data", "read_lammps_data", "read_lammps_dump"]
