"""The contact law, and the forces and rigidity of a packing as it stands.

Contact law (overlap x = R_i + R_j - d, normal n from i to j, t = (-n_y, n_x)):

* normal: ``f_n = k_n x - eta_n (v_j - v_i).n`` (repulsive > 0, no clipping);
* tangential (mu > 0 only): a spring y advanced by ``dt v_t`` and projected on the current
  tangent, trial force ``-k_t y - eta_t v_t``, capped at Coulomb's ``mu |f_n|`` with the
  spring reset so that spring and dashpot give exactly the capped force (the LAMMPS
  gran/hooke/history rule); the spring is removed when the contact opens;
* torques ``tau_i = tau_j = -R f_s`` with ``f_s`` the tangential force on j along t.

The compiled kernels (``granstoch/_core/engine_kernels.h``) implement it; this module
gives the public views of it.

Jamming: a relaxed packing is jammed when the contacts that carry more force than the
tolerance resolves, with rattlers (fewer than 3 such contacts) removed iteratively, leave
a non-empty backbone.  The tolerance is an acceleration in units of k_n sigma_bar / m, so
the force it resolves is ``tol k_n sigma_bar`` (m times it) and a contact counts when its
elastic force k_n x exceeds that: when its overlap exceeds ``tol`` sigma_bar, whatever
k_n and m are.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from ..validation import check_positive, check_threads
from .packing import Packing, rattler_mask

__all__ = ["evaluate_forces", "is_jammed", "jamming_overlap", "check_packing"]


def check_packing(packing, name: str = "packing") -> Packing:
    """``packing`` if it is a :class:`Packing`, else a TypeError naming ``name``."""
    if not isinstance(packing, Packing):
        raise TypeError(f"{name} must be a granstoch.Packing, got {type(packing).__name__}")
    return packing


def evaluate_forces(packing: Packing,
                    threads: Optional[int] = None) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """Contact forces and torques of ``packing`` as it stands.

    Parameters
    ----------
    packing : Packing
    threads : int or None
        OpenMP threads (None: one thread below 4096 particles, above that the usable cores, at most one per 2048 particles; the same bits for every count).

    Returns
    -------
    (forces, torques)
        (N, 2) forces [k_n sigma_bar] and (N,) torques [k_n sigma_bar^2] or None for a
        frictionless scene, read-only.  The packing's velocities enter the dashpots; a
        frictional packing's tangential springs are projected on the current tangent,
        not advanced in time, and Coulomb-capped.
    """
    check_packing(packing)
    return packing.forces(None if threads is None else check_threads(threads))


def jamming_overlap(packing: Packing, tol: Optional[float] = None) -> float:
    """The overlap [sigma_bar] above which a contact counts for rigidity.

    A contact carries force when its elastic force k_n x exceeds the force
    ``tol k_n sigma_bar`` that the acceleration tolerance ``tol`` [k_n sigma_bar / m]
    (default ``scene.tol``) resolves: ``x > tol sigma_bar`` (see the module docstring).
    """
    return packing.scene.tol if tol is None else check_positive("tol", tol)


def is_jammed(packing: Packing, tol: Optional[float] = None) -> bool:
    """True if the contacts with overlap above :func:`jamming_overlap` have a rigid
    backbone (see the module docstring)."""
    check_packing(packing)
    i, j, _ = packing.contacts()
    keep = packing.overlaps > jamming_overlap(packing, tol)
    return bool((~rattler_mask(i[keep], j[keep], packing.n)).any())
