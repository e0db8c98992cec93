"""granstoch: 2D soft-particle packings and the stochastic description of their
force-chain restructuring under quasi-static compression.

The public API, by concept:

* systems and states: :class:`Scene` (presets BL, BN, PL, PN), :class:`Packing`;
* engine: :func:`prepare`, :class:`Compressor`, relaxers :class:`FIRE` and
  :class:`DampedMD`, :func:`evaluate_forces`, :func:`run_nve`, :func:`estimate_phi_j`;
* geometry: :class:`Triangulation` (periodic weighted Delaunay), :class:`Transitions`
  (CC, VV, CV, VC of a compression step);
* stochastic model: :func:`fit_mean_lines`, :func:`fit_scaling`, :func:`fit_q_gaussian`,
  :func:`fit_kernel`, :class:`TransitionKernel`, :class:`ChapmanKolmogorov`,
  :class:`MasterEquation`, :func:`propagate_path`, :func:`compare_pdfs`;
* pipeline: :class:`Store`, :func:`run_sweep`, :class:`SeedDesign`, :func:`run_design`,
  :func:`analyse_store`, :func:`write_table2`.
"""

__version__ = "0.1.0"

import os as _os

# OpenMP threads of the force loop meet at a barrier every step.  With the default
# spin-waiting, a machine whose cores are busy with other work makes a 2-thread run
# 40x slower than 1 thread (measured: 2650 vs 69 ns/particle-step, N = 8192, load 3 on
# 2 cores); passive waiting costs little when cores are free (64 ns there).  Must be set
# before libgomp is loaded; a user's own setting wins.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


from .errors import (ConvergenceError, FileFormatError, GranstochError, NotJammedError,
                     TriangulationError, UnstableTimeStepError)
from .scene import PRESETS, Scene
from .packing import Contacts, Packing
from .relax import (DampedMD, FIRE, RelaxResult, default_relaxer, evaluate_forces,
                    run_nve)
from .prepare import prepare, random_placement
from .compress import CompressionResult, Compressor
from .jamming import JammingFit, estimate_phi_j, jamming_point
from .triangulation import Triangulation
from .transitions import CC, CV, KIND_NAMES, VC, VV, Transitions
from .kernel import TransitionKernel, nu_from_q, q_from_nu, q_gaussian
from .statistics import (CPDFit, KernelFitReport, MeanLineFit, QFit, ScalingFit, collapse,
                         fit_cpd, fit_kernel, fit_mean_lines, fit_q_gaussian, fit_scaling,
                         scaled_residuals, synthetic_transitions)
from .propagators import (ChapmanKolmogorov, MasterEquation, PathPrediction, PdfComparison,
                          Propagated, compare_pdfs, histogram_masses, mass_above,
                          monte_carlo_path, positive_moment, predict_step,
                          pressure_from_moment, propagate_path, to_density, uniform_grid)
from .store import Store, StoreLockedError
from .sweep import (DELTAS, DPHIS, SEED_AMPLITUDES, SEED_Q, SeedDesign, SweepError,
                    SweepReport, Task, analyse_store, run_design, run_sweep, table2_checks,
                    write_table2)

__all__ = [
    "__version__", "ConvergenceError", "FileFormatError", "GranstochError",
    "NotJammedError", "TriangulationError", "UnstableTimeStepError", "PRESETS", "Scene",
    "Contacts", "Packing", "DampedMD", "FIRE", "RelaxResult", "default_relaxer",
    "evaluate_forces", "run_nve", "prepare", "random_placement", "CompressionResult",
    "Compressor", "JammingFit", "estimate_phi_j", "jamming_point", "Triangulation", "CC",
    "CV", "KIND_NAMES", "VC", "VV", "Transitions", "TransitionKernel", "nu_from_q",
    "q_from_nu", "q_gaussian", "CPDFit", "KernelFitReport", "MeanLineFit", "QFit",
    "ScalingFit", "collapse", "fit_cpd", "fit_kernel", "fit_mean_lines", "fit_q_gaussian",
    "fit_scaling", "scaled_residuals", "synthetic_transitions", "ChapmanKolmogorov",
    "MasterEquation", "PathPrediction", "PdfComparison", "Propagated", "compare_pdfs",
    "histogram_masses", "mass_above", "monte_carlo_path", "positive_moment", "predict_step",
    "pressure_from_moment", "propagate_path", "to_density", "uniform_grid", "Store",
    "StoreLockedError", "DELTAS", "DPHIS", "SEED_AMPLITUDES", "SEED_Q", "SeedDesign",
    "SweepError", "SweepReport", "Task", "analyse_store", "run_design", "run_sweep",
    "table2_checks", "write_table2",
]
