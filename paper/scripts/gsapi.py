"""The granstoch names the paper scripts use, from the top-level package when exported.

Only public names are used (no underscore modules).  Names not yet exported from
``granstoch/__init__.py`` are taken from their public submodule, so the scripts run while
the package's export list catches up.
"""
import importlib

import granstoch

#: public name -> public submodule that defines it
NAMES = {
    "Scene": "granstoch.scene", "Packing": "granstoch.packing",
    "Triangulation": "granstoch.triangulation",
    "Store": "granstoch.store", "SeedDesign": "granstoch.sweep",
    "run_design": "granstoch.sweep", "analyse_store": "granstoch.sweep",
    "write_table2": "granstoch.sweep", "table2_checks": "granstoch.sweep",
    "SEED_Q": "granstoch.sweep", "SEED_AMPLITUDES": "granstoch.sweep",
    "estimate_phi_j": "granstoch.jamming",
    "fit_q_gaussian": "granstoch.statistics", "scaled_residuals": "granstoch.statistics",
    "fit_kernel": "granstoch.statistics",
    "TransitionKernel": "granstoch.kernel", "q_gaussian": "granstoch.kernel",
    "ChapmanKolmogorov": "granstoch.propagators", "MasterEquation": "granstoch.propagators",
    "compare_pdfs": "granstoch.propagators", "uniform_grid": "granstoch.propagators",
    "histogram_masses": "granstoch.propagators", "propagate_path": "granstoch.propagators",
    "pressure_from_moment": "granstoch.propagators", "mass_above": "granstoch.propagators",
}


class _Namespace:
    def __getattr__(self, name):
        if hasattr(granstoch, name):
            return getattr(granstoch, name)
        if name in NAMES:
            return getattr(importlib.import_module(NAMES[name]), name)
        raise AttributeError(f"granstoch has no public name {name!r}")


gs = _Namespace()
