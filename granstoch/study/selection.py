"""Step selection: which compression steps are a linear response of the network.

A step is kept only if

1. its network did not rearrange: at most ``max_flip_fraction`` of its edges flipped, at
   most ``max_cross_fraction`` changed kind (CV + VC), and its VV mean line moved with the
   affine push (b_v > 0, if ``require_positive_b_v``);
2. its response scales with dphi like the other steps of the same packing (same scene,
   sample and distance from jamming, different dphi): its largest non-affine displacement
   per dphi is at most ``max_displacement_ratio`` times the smallest of the packing, and
   its widths per gamma (v_c / gamma, v_v / gamma) are at most ``max_width_ratio`` times
   the smallest of the packing.  A discrete event (a particle jump of fixed size) gives the
   same displacement whatever dphi, so its displacement per dphi grows as 1 / dphi;
3. its widths per gamma are at most ``max_sample_width_ratio`` times the median over all
   steps of the scene at the same phi - phi_J (all samples): this catches a packing
   whose every step carries the same event, which rule 2 cannot see.

Every threshold is a field of :class:`~granstoch.study.config.AnalysisConfig`.
:func:`select_steps` is the one rule Table 2 and the prediction figure use.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Tuple

from .config import AnalysisConfig
from .steps import StepKey, StepRecord

__all__ = ["Selection", "select_steps", "network_reasons", "linear_response_reasons",
           "sample_outlier_reasons"]


@dataclasses.dataclass(frozen=True)
class Selection:
    """Result of :func:`select_steps`.

    Attributes
    ----------
    steps : tuple of StepRecord
        Every input step, in input order, each with ``excluded`` set ("" when kept).
    kept : tuple of StepRecord
        The kept steps (input order).
    excluded : tuple of (StepKey, str)
        Every excluded step's key with its reason(s), joined by "; ".
    config : AnalysisConfig
        The thresholds used.
    """

    steps: Tuple[StepRecord, ...]
    kept: Tuple[StepRecord, ...]
    excluded: Tuple[Tuple[StepKey, str], ...]
    config: AnalysisConfig

    def in_gamma_range(self, gamma_range: Tuple[float, float]) -> Tuple[StepRecord, ...]:
        """Kept steps with lo <= gamma <= hi."""
        lo, hi = gamma_range
        return tuple(s for s in self.kept if lo <= s.gamma <= hi)

    def reason(self, key: StepKey) -> str:
        """The exclusion reason of ``key`` ("" when kept; KeyError if unknown)."""
        for s in self.steps:
            if s.key == key:
                return s.excluded
        raise KeyError(key)

    def __iter__(self):
        """``kept, excluded = select_steps(...)``."""
        return iter((self.kept, self.excluded))


def network_reasons(step: StepRecord, config: AnalysisConfig) -> List[str]:
    """Reasons (possibly none) why one step's network rearranged.

    Parameters
    ----------
    step : StepRecord
    config : AnalysisConfig

    Returns
    -------
    list of str
    """
    tr = step.transitions
    e = max(int(tr.n_edges), 1)
    c = tr.counts()
    out = []
    if tr.n_flipped / e > config.max_flip_fraction:
        out.append(f"flips: {tr.n_flipped} of {e} edges > {config.max_flip_fraction:g}")
    cross = c["CV"] + c["VC"]
    if cross / e > config.max_cross_fraction:
        out.append(f"CV/VC: {cross} of {e} edges > {config.max_cross_fraction:g}")
    b_v = float(step.mean_fit.b_v)
    if config.require_positive_b_v and not b_v > 0:
        out.append(f"b_v = {b_v:.3g} <= 0 (VV mean line against the affine push)")
    return out


def _ratio_reasons(group: Sequence[StepRecord], value: Callable[[StepRecord], float],
                   limit: float, what: str, reference: str = "smallest"
                   ) -> Dict[StepKey, str]:
    """Steps whose ``value`` exceeds ``limit`` times the group's smallest (or median)."""
    vals = [(s, value(s)) for s in group]
    finite = [v for _, v in vals if math.isfinite(v) and v > 0]
    if len(finite) < 2 or not math.isfinite(limit):
        return {}
    if reference == "smallest":
        ref, where = min(finite), "the packing's smallest"
    else:
        ref, where = statistics.median(finite), "the median at this phi - phi_J"
    return {s.key: f"{what} {v:.3g} is {v / ref:.1f} x {where} ({ref:.3g}) > {limit:g} x"
            for s, v in vals if math.isfinite(v) and v > limit * ref}


def linear_response_reasons(group: Sequence[StepRecord],
                            config: AnalysisConfig) -> Dict[StepKey, List[str]]:
    """Steps of one packing whose response does not scale with dphi, with the reasons.

    Parameters
    ----------
    group : sequence of StepRecord
        The steps of one packing (same ``key.packing``), different dphi.
    config : AnalysisConfig
        ``max_displacement_ratio`` and ``max_width_ratio``.

    Returns
    -------
    dict StepKey -> list of str
        Only the steps with at least one reason.  A packing with one step, or without
        finite values, gives none (nothing to compare with).
    """
    out: Dict[StepKey, List[str]] = {}
    rules = [(StepRecord.displacement_per_dphi, config.max_displacement_ratio,
              "largest displacement / dphi"),
             (lambda s: s.width_per_gamma("c"), config.max_width_ratio, "v_c / gamma"),
             (lambda s: s.width_per_gamma("v"), config.max_width_ratio, "v_v / gamma")]
    for value, limit, what in rules:
        for key, text in _ratio_reasons(group, value, limit, what).items():
            out.setdefault(key, []).append("event: " + text)
    return out


def sample_outlier_reasons(group: Sequence[StepRecord],
                           config: AnalysisConfig) -> Dict[StepKey, List[str]]:
    """Steps whose width per gamma is far above the others at the same distance.

    Catches a packing whose every step carries the same event (so that the comparison
    across its own dphi values sees nothing): its v_s / gamma is compared with the median
    over all steps of the scene at the same nominal phi - phi_J (all samples, all dphi).

    Parameters
    ----------
    group : sequence of StepRecord
        The steps of one scene at one distance from jamming.
    config : AnalysisConfig
        ``max_sample_width_ratio``.

    Returns
    -------
    dict StepKey -> list of str
    """
    out: Dict[StepKey, List[str]] = {}
    for b in ("c", "v"):
        for key, text in _ratio_reasons(group, lambda s: s.width_per_gamma(b),
                                        config.max_sample_width_ratio, f"v_{b} / gamma",
                                        reference="median").items():
            out.setdefault(key, []).append("outlier among samples: " + text)
    return out


def select_steps(steps: Iterable[StepRecord],
                 config: Optional[AnalysisConfig] = None) -> Selection:
    """Keep the steps that are a linear response of an unchanged network.

    Parameters
    ----------
    steps : iterable of StepRecord
        Steps of one or several packings (grouped here by ``key.packing``).
    config : AnalysisConfig, optional
        Thresholds (default ``AnalysisConfig()``).

    Returns
    -------
    Selection
        ``kept``, ``excluded`` (key, reason) and every step marked with its reason.
    """
    config = AnalysisConfig() if config is None else config
    if not isinstance(config, AnalysisConfig):
        raise TypeError(f"config must be an AnalysisConfig, got {type(config).__name__}")
    steps = tuple(steps)
    for s in steps:
        if not isinstance(s, StepRecord):
            raise TypeError(f"steps must hold StepRecord objects, got {type(s).__name__}")
    if len({s.key for s in steps}) != len(steps):
        raise ValueError("steps must have distinct keys (scene, sample, delta, dphi)")
    reasons: Dict[StepKey, List[str]] = {s.key: network_reasons(s, config) for s in steps}
    groups: Dict[tuple, List[StepRecord]] = {}
    for s in steps:
        groups.setdefault(s.key.packing, []).append(s)
    distances: Dict[tuple, List[StepRecord]] = {}
    for s in steps:
        distances.setdefault((s.key.scene, s.key.delta), []).append(s)
    for group in groups.values():
        for key, texts in linear_response_reasons(group, config).items():
            reasons[key].extend(texts)
    for group in distances.values():
        for key, texts in sample_outlier_reasons(group, config).items():
            reasons[key].extend(texts)
    marked = tuple(s.with_exclusion("; ".join(reasons[s.key])) for s in steps)
    return Selection(steps=marked, kept=tuple(s for s in marked if s.kept),
                     excluded=tuple((s.key, s.excluded) for s in marked if not s.kept),
                     config=config)
