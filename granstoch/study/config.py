"""The analysis configuration: every threshold of step selection and fitting, in one place.

An :class:`AnalysisConfig` is passed explicitly to :func:`granstoch.study.analyse_store`
and :func:`granstoch.study.select_steps` and written with the results (``analysis.json``),
so that a table can always be traced back to the rules that made it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Tuple

__all__ = ["AnalysisConfig"]


def _range(name: str, value: Any) -> Tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (lo, hi) of numbers, got {value!r}") from None
    if not (0 <= lo <= hi and math.isfinite(hi)):
        raise ValueError(f"{name} must satisfy 0 <= lo <= hi < inf, got {value!r}")
    return lo, hi


@dataclasses.dataclass(frozen=True)
class AnalysisConfig:
    """Thresholds of step selection and fitting (stored with every analysis).

    Parameters
    ----------
    q_gamma_range : (float, float)
        gamma range of the q-Gaussian estimates of Table 2 (Saitoh, Magnanimo and Luding's
        collapse range 1e-6 .. 5e-3).
    scaling_gamma_range : (float, float)
        gamma range of the Eq. 7 amplitude fits.
    jamming_fit_max_delta : float
        Packings with nominal phi - phi_J at most this enter the fit x_m = A (phi - phi_J).
    wide_gamma_max : float
        Upper gamma of the per-distance table and of the collapse diagnostic (every kept
        step with gamma <= this; it reaches the distances closest to jamming, whose gammas
        lie above ``q_gamma_range``).
    max_flip_fraction : float
        A step whose fraction of flipped edges exceeds this is excluded ("flips").
    max_cross_fraction : float
        A step whose fraction of CV + VC edges exceeds this is excluded ("CV/VC").
    require_positive_b_v : bool
        Exclude a step whose VV mean line moves against the affine push (b_v <= 0).
    max_displacement_ratio : float
        Linear-response rule: among the steps of one packing (same scene, sample and
        distance, different dphi), a step whose largest non-affine displacement per dphi
        exceeds this factor times the smallest one of the packing is excluded ("event:
        displacement"). Linear response gives a ratio of 1.
    max_width_ratio : float
        Linear-response rule on the widths: a step whose standard deviation per gamma
        (v_c / gamma or v_v / gamma) exceeds this factor times the smallest one among the
        steps of its packing is excluded ("event: width").
    max_sample_width_ratio : float
        Across samples: a step whose v_s / gamma exceeds this factor times the median over
        all steps of the scene at the same nominal phi - phi_J is excluded ("outlier among
        samples"; a packing whose every dphi carries the same event).
    min_edges : int
        A branch of a step with fewer residuals than this gets no per-step fit.
    n_boot : int
        Bootstrap resamples over edges inside each q fit (0: none; the reported intervals
        come from the spread between independent samples, not from these).
    level : float
        Confidence level of every interval (two-sided).
    """

    q_gamma_range: Tuple[float, float] = (1e-6, 5e-3)
    scaling_gamma_range: Tuple[float, float] = (1e-6, 5e-3)
    jamming_fit_max_delta: float = 1.3e-2
    wide_gamma_max: float = 0.1
    max_flip_fraction: float = 1e-3
    max_cross_fraction: float = 1e-2
    require_positive_b_v: bool = True
    max_displacement_ratio: float = 3.0
    max_width_ratio: float = 3.0
    max_sample_width_ratio: float = 3.0
    min_edges: int = 30
    n_boot: int = 0
    level: float = 0.95

    def __post_init__(self) -> None:
        for name in ("q_gamma_range", "scaling_gamma_range"):
            object.__setattr__(self, name, _range(name, getattr(self, name)))
        for name in ("jamming_fit_max_delta", "wide_gamma_max", "max_flip_fraction",
                     "max_cross_fraction"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and v > 0
                                           and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        for name in ("max_displacement_ratio", "max_width_ratio", "max_sample_width_ratio"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and v >= 1):
                raise ValueError(f"{name} must be a number >= 1 (inf disables the rule), "
                                 f"got {v!r}")
            object.__setattr__(self, name, float(v))
        for name, lo in (("min_edges", 10), ("n_boot", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        if not isinstance(self.require_positive_b_v, bool):
            raise ValueError(f"require_positive_b_v must be a bool, got "
                             f"{self.require_positive_b_v!r}")
        if not (isinstance(self.level, float) and 0 < self.level < 1):
            raise ValueError(f"level must be a float in (0, 1), got {self.level!r}")

    @classmethod
    def for_design(cls, design: Any, **overrides: Any) -> "AnalysisConfig":
        """The default configuration with the gamma ranges and the phi_J rule of ``design``.

        Parameters
        ----------
        design : SaitohDesign or None
            Its ``q_gamma_range``, ``scaling_gamma_range`` and ``jamming_fit_max_delta``
            are used where present.
        **overrides
            Any field of :class:`AnalysisConfig`.

        Returns
        -------
        AnalysisConfig
        """
        kw = {}
        for name in ("q_gamma_range", "scaling_gamma_range", "jamming_fit_max_delta"):
            if design is not None and hasattr(design, name):
                kw[name] = getattr(design, name)
        kw.update(overrides)
        return cls(**kw)

    def to_dict(self) -> dict:
        """JSON-able dict of every field (ranges as lists); inverse of :meth:`from_dict`."""
        d = dataclasses.asdict(self)
        for name in ("q_gamma_range", "scaling_gamma_range"):
            d[name] = list(d[name])
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "AnalysisConfig":
        """Rebuild from :meth:`to_dict` output (unknown keys raise ``ValueError``)."""
        names = {f.name for f in dataclasses.fields(cls)}
        extra = sorted(set(d) - names)
        if extra:
            raise ValueError(f"unknown AnalysisConfig fields {extra}; known: {sorted(names)}")
        return cls(**dict(d))

    def replace(self, **changes: Any) -> "AnalysisConfig":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
