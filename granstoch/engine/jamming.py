"""The jamming point phi_J from the critical scaling of the mean overlap.

Near jamming the mean overlap of a static packing of soft disks vanishes linearly,
``x_m = A (phi - phi_J)`` (the paper's Fig. 2(a); O'Hern et al. 2003).  Given a few static
packings above jamming, a straight-line fit of x_m against phi gives phi_J (the root) and
A (the slope).  Uncertainties come from the covariance of the least-squares fit and are
propagated to the root with the delta method; with samples from independent packings the
scatter between them enters through the residuals.
"""

from __future__ import annotations

import dataclasses
from typing import Iterable, Optional, Sequence, Tuple

import numpy as np

from .packing import Packing
from .prepare import prepare
from .scene import Scene

__all__ = ["JammingFit", "estimate_phi_j", "jamming_point"]


@dataclasses.dataclass(frozen=True)
class JammingFit:
    """Result of :func:`estimate_phi_j`.

    Attributes
    ----------
    phi_j, phi_j_err : float
        Jamming area fraction and its standard error.
    A, A_err : float
        Critical amplitude of ``x_m = A (phi - phi_J)`` [sigma_bar] and its standard error.
    n_points : int
        Number of packings used.
    phi, x_m : ndarray
        The data the fit used.
    """

    phi_j: float
    phi_j_err: float
    A: float
    A_err: float
    n_points: int
    phi: np.ndarray
    x_m: np.ndarray

    def gamma(self, phi: float, dphi: float) -> Tuple[float, float]:
        """Scaled strain increment ``dphi / (phi - phi_J)`` and its propagated error."""
        dist = phi - self.phi_j
        if dist <= 0:
            raise ValueError(f"phi = {phi!r} is not above phi_J = {self.phi_j!r}")
        g = dphi / dist
        return g, g * self.phi_j_err / dist

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["phi"] = [float(v) for v in self.phi]
        d["x_m"] = [float(v) for v in self.x_m]
        return d


def estimate_phi_j(packings: Optional[Iterable] = None, *, phi: Optional[Sequence] = None,
                   x_m: Optional[Sequence] = None) -> JammingFit:
    """Fit ``x_m = A (phi - phi_J)`` to static packings.

    Parameters
    ----------
    packings : iterable of Packing, optional
        Static packings above jamming (their ``phi`` and ``mean_overlap`` are used).
    phi, x_m : sequence of float, optional
        The same data as plain numbers (instead of ``packings``).

    Returns
    -------
    JammingFit

    Raises
    ------
    ValueError
        Fewer than two points, non-finite values, or data with no positive slope
        (e.g. packings below jamming, whose mean overlap is zero).
    """
    if packings is not None:
        try:
            packings = list(packings)
        except TypeError:
            raise TypeError(f"packings must be an iterable of granstoch.Packing, got "
                            f"{packings!r}") from None
        for k, p in enumerate(packings):
            if not isinstance(p, Packing):
                raise TypeError(f"packings must contain granstoch.Packing objects, got "
                                f"{type(p).__name__} {p!r} at index {k}")
        phi = [p.phi for p in packings]
        x_m = [p.mean_overlap for p in packings]
    if phi is None or x_m is None:
        raise TypeError("give either packings or both phi and x_m")
    phi = np.asarray(phi, dtype=float).ravel()
    x_m = np.asarray(x_m, dtype=float).ravel()
    if phi.shape != x_m.shape:
        raise ValueError(f"phi and x_m must have the same length, got {phi.size} and {x_m.size}")
    if phi.size < 2:
        raise ValueError(f"need at least 2 packings to fit phi_J, got {phi.size}")
    if not (np.isfinite(phi).all() and np.isfinite(x_m).all()):
        raise ValueError("phi and x_m must be finite")
    if np.ptp(phi) == 0:
        raise ValueError(f"all packings have the same phi = {phi[0]!r}: phi_J is undetermined")
    design = np.column_stack([phi, np.ones_like(phi)])
    coef, *_ = np.linalg.lstsq(design, x_m, rcond=None)
    slope, intercept = coef
    if not slope > 0:
        raise ValueError(
            f"mean overlap does not grow with phi (slope {slope!r}): are the packings "
            f"above jamming?")
    dof = phi.size - 2
    resid = x_m - design @ coef
    if dof > 0:
        s2 = float(resid @ resid) / dof
        cov = s2 * np.linalg.inv(design.T @ design)
    else:
        cov = np.zeros((2, 2))
    phi_j = -intercept / slope
    # delta method for phi_J = -b / a
    grad = np.array([intercept / slope ** 2, -1.0 / slope])
    phi_j_err = float(np.sqrt(max(grad @ cov @ grad, 0.0)))
    return JammingFit(phi_j=float(phi_j), phi_j_err=phi_j_err, A=float(slope),
                      A_err=float(np.sqrt(max(cov[0, 0], 0.0))), n_points=int(phi.size),
                      phi=phi, x_m=x_m)


def jamming_point(scene: Scene, x_targets: Sequence[float] = (1e-4, 3e-4, 1e-3, 3e-3),
                  samples: int = 1, **prepare_kw) -> JammingFit:
    """Estimate phi_J of a scene by preparing packings at several mean overlaps.

    Parameters
    ----------
    scene : Scene
    x_targets : sequence of float
        Target mean overlaps [sigma_bar], all small enough to be in the linear regime.
    samples : int
        Independent packings (seeds ``scene.seed + k``) per target.
    **prepare_kw
        Passed to :func:`granstoch.engine.prepare.prepare`.

    Returns
    -------
    JammingFit
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    packings = [prepare(scene.replace(seed=scene.seed + k), x_target=x, **prepare_kw)
                for k in range(samples) for x in x_targets]
    return estimate_phi_j(packings)
