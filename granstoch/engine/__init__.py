"""Engine layer: the system (Scene), its state (Packing), and everything that moves it --
contact forces, relaxers, MD, the preparation protocol, compression and phi_J."""

from .scene import PRESETS, Scene
from .packing import Contacts, Packing
from .relax import DampedMD, FIRE, RelaxResult, default_relaxer, evaluate_forces, run_nve
from .prepare import prepare, random_placement
from .compress import CompressionResult, Compressor
from .jamming import JammingFit, estimate_phi_j, jamming_point
from .formats import (read_gsd, read_lammps_data, read_lammps_dump, write_gsd,
                      write_lammps_data)

__all__ = ["PRESETS", "Scene", "Contacts", "Packing", "DampedMD", "FIRE", "RelaxResult",
           "default_relaxer", "evaluate_forces", "run_nve", "prepare", "random_placement",
           "CompressionResult", "Compressor", "JammingFit", "estimate_phi_j", "jamming_point",
           "write_gsd", "read_gsd", "write_lammps_data", "read_lammps_data", "read_lammps_dump"]
