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
* pipeline: :class:`Store`, :func:`run_sweep`, :class:`SaitohDesign`, :func:`run_design`,
  :func:`analyse_store`, :func:`write_table2`.
"""

__version__ = "0.1.0"

from . import engine, errors, geometry, model, study, workflow
from .errors import *  # noqa: F401,F403
from .engine import *  # noqa: F401,F403
from .geometry import *  # noqa: F401,F403
from .model import *  # noqa: F401,F403
from .workflow import *  # noqa: F401,F403
from .study import *  # noqa: F401,F403
# old names kept importable, not exported (they meant the paper, not a random seed)
from .study import SEED_AMPLITUDES, SEED_JAMMING, SEED_Q, SeedDesign  # noqa: F401

__all__ = ["__version__", *errors.__all__, *engine.__all__, *geometry.__all__,
           *model.__all__, *workflow.__all__, *study.__all__]
