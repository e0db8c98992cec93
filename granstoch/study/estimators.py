"""Estimators of q_s and of the gamma collapse, each saying what it measures.

For one scene and branch (s = c or v), over the kept steps in the q gamma range:

* **headline** -- per-step maximum-likelihood q-Gaussian fits of Xi_s / gamma
  (:func:`granstoch.model.fit_cpd`, ``per_step``); each independent sample is summarised
  by the median of its steps' q, and the headline is the mean over samples with a 95 %
  t interval from the spread between samples.  It measures the shape of the distribution
  one step actually has.
* **shape pool** -- ``fitfit_steps(...).shape_pooled``: every step divided by its own fitted
  scale before pooling (the shape only).
* **paper's pool** -- ``fitfit_steps(...).pooled``: Xi_s / gamma of all steps concatenated,
  the method of Saitoh, Magnanimo and Luding.  When the scales per gamma differ between
  steps, the pool is a scale mixture whose tails are fatter than any member's: its q is
  biased upwards.
* **collapse diagnostic** -- the per-step scales V_s (of Xi_s / gamma) per distance from
  jamming, averaged per sample, with t intervals, and a Kruskal-Wallis test (and a one-way
  ANOVA of ln V) of whether they are equal across distances, as Eq. 7 assumes.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np
from scipy import stats

from ..model.statistics import CPDFit, QFit, fit_cpd, fit_q_gaussian, scaled_residuals
from .config import AnalysisConfig
from .steps import StepKey, StepRecord

__all__ = ["SampleSummary", "CollapseRow", "CollapseDiagnostic", "BranchEstimates",
           "summarise_samples", "fit_steps", "per_step_fits", "collapse_diagnostic", "estimate_branch"]

_NAN = float("nan")
PerStep = Dict[StepKey, Optional[QFit]]


@dataclasses.dataclass(frozen=True)
class SampleSummary:
    """A quantity measured once per independent sample, summarised over samples.

    Attributes
    ----------
    mean : float
        Mean over samples (NaN without samples).
    ci : (float, float)
        Two-sided t interval of the mean at the configured level (NaN with < 2 samples).
    median : float
        Median over samples.
    n : int
        Number of samples with a finite value.
    values : tuple of float
        The per-sample values (sample order).
    """

    mean: float
    ci: Tuple[float, float]
    median: float
    n: int
    values: Tuple[float, ...]

    def contains(self, x: float) -> bool:
        """True if ``x`` lies inside the interval (False when there is none)."""
        return bool(np.all(np.isfinite(self.ci)) and self.ci[0] <= x <= self.ci[1])


def summarise_samples(values: Iterable[float], level: float = 0.95, *,
                      log: bool = False) -> SampleSummary:
    """Mean, t interval and median of independent per-sample values (NaNs dropped).

    Parameters
    ----------
    values : iterable of float
    level : float in (0, 1)
    log : bool
        For a positive scale: summarise ln(value) and map back, i.e. the geometric mean
        with a multiplicative t interval (never below zero).

    Returns
    -------
    SampleSummary
    """
    raw = tuple(float(v) for v in values)
    v = np.array([x for x in raw if math.isfinite(x) and (x > 0 or not log)], float)
    if v.size == 0:
        return SampleSummary(_NAN, (_NAN, _NAN), _NAN, 0, raw)
    med = float(np.median(v))
    v = np.log(v) if log else v
    back = np.exp if log else (lambda x: x)
    m = float(v.mean())
    if v.size < 2:
        return SampleSummary(float(back(m)), (_NAN, _NAN), med, 1, raw)
    h = float(stats.t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return SampleSummary(float(back(m)), (float(back(m - h)), float(back(m + h))), med,
                         int(v.size), raw)


def fit_steps(steps: Sequence[StepRecord], branch: str, config: AnalysisConfig
              ) -> Optional[CPDFit]:
    """:func:`granstoch.model.fit_cpd` over the steps' Transitions with the config's settings.

    Parameters
    ----------
    steps : sequence of StepRecord
    branch : {'c', 'v'}
    config : AnalysisConfig
        ``n_boot`` and ``min_edges`` (per-step fits need at least that many residuals).

    Returns
    -------
    CPDFit, or None when there are no steps or too few residuals to pool.
    """
    if not steps:
        return None
    try:
        return fit_cpd([s.transitions for s in steps], branch, n_boot=config.n_boot, rng=0,
                       min_samples=config.min_edges)
    except ValueError:
        return None


def per_step_fits(steps: Sequence[StepRecord], branch: str, config: AnalysisConfig) -> PerStep:
    """Per-step q-Gaussian fits (``fitfit_steps(...).per_step``) keyed by step.

    Parameters
    ----------
    steps : sequence of StepRecord
    branch : {'c', 'v'}
    config : AnalysisConfig

    Returns
    -------
    dict StepKey -> QFit or None (None: fewer than ``config.min_edges`` residuals).
    """
    cpd = fit_steps(steps, branch, config)
    if cpd is None:
        return {s.key: None for s in steps}
    return {s.key: f for s, f in zip(steps, cpd.per_step)}


def _per_sample(steps: Sequence[StepRecord], fits: PerStep, attr: str) -> Dict[int, float]:
    """sample -> median over its steps of the per-step fit's ``attr`` (q or V)."""
    by: Dict[int, List[float]] = {}
    for s in steps:
        f = fits.get(s.key)
        if f is not None:
            by.setdefault(s.key.sample, []).append(float(getattr(f, attr)))
    return {k: float(np.median(v)) for k, v in sorted(by.items())}


@dataclasses.dataclass(frozen=True)
class CollapseRow:
    """Per-step scales of one distance from jamming.

    Attributes
    ----------
    delta, delta_measured : float
        Nominal and measured (mean over steps) phi - phi_J.
    gammas : tuple of float
        The gammas of the steps (rounded to 3 digits).
    n_steps : int
    V : SampleSummary
        Per-sample median of the per-step scales V_s (Xi_s / gamma units), summarised as
        a geometric mean with a multiplicative interval (``log=True``).
    q : SampleSummary
        Per-sample median of the per-step q_s.
    """

    delta: float
    delta_measured: float
    gammas: Tuple[float, ...]
    n_steps: int
    V: SampleSummary
    q: SampleSummary


@dataclasses.dataclass(frozen=True)
class CollapseDiagnostic:
    """Does the per-step scale per gamma depend on phi - phi_J? (Eq. 7 says it does not.)

    Attributes
    ----------
    rows : tuple of CollapseRow
        One per distance from jamming (increasing).
    test : str
        Name of the test ("Kruskal-Wallis over distances").
    statistic, p_value : float
        Its statistic and p-value (NaN with fewer than two distances).
    anova_log_p : float
        p-value of a one-way ANOVA of ln V (NaN unless every distance has >= 2 samples).
    ratio : float
        Largest over smallest (geometric) mean scale among the distances.
    """

    rows: Tuple[CollapseRow, ...]
    test: str
    statistic: float
    p_value: float
    anova_log_p: float
    ratio: float

    def holds(self, alpha: float = 0.05) -> Optional[bool]:
        """False if equality is rejected at ``alpha``, True if not, None if untested."""
        return None if not math.isfinite(self.p_value) else bool(self.p_value >= alpha)


def collapse_diagnostic(steps: Sequence[StepRecord], fits: PerStep,
                        config: AnalysisConfig) -> CollapseDiagnostic:
    """Per-step scales per distance from jamming and a test of their equality.

    Parameters
    ----------
    steps : sequence of StepRecord
        Kept steps (one scene).
    fits : dict StepKey -> QFit or None
        Their per-step fits of one branch.
    config : AnalysisConfig

    Returns
    -------
    CollapseDiagnostic
    """
    rows, groups = [], []
    for d in sorted({s.key.delta for s in steps}):
        sel = [s for s in steps if s.key.delta == d]
        V = summarise_samples(_per_sample(sel, fits, "V").values(), config.level, log=True)
        q = summarise_samples(_per_sample(sel, fits, "q").values(), config.level)
        rows.append(CollapseRow(
            delta=d, delta_measured=float(np.mean([s.delta_measured for s in sel])),
            gammas=tuple(sorted({float(f"{s.gamma:.2e}") for s in sel})), n_steps=len(sel),
            V=V, q=q))
        if V.n:
            groups.append(np.array([v for v in V.values if math.isfinite(v)]))
    stat = p = p_anova = _NAN
    if len(groups) >= 2 and np.ptp(np.concatenate(groups)) > 0:
        stat, p = (float(x) for x in stats.kruskal(*groups))
        if all(g.size >= 2 for g in groups):
            p_anova = float(stats.f_oneway(*[np.log(g) for g in groups]).pvalue)
    means = [r.V.mean for r in rows if math.isfinite(r.V.mean)]
    ratio = max(means) / min(means) if means and min(means) > 0 else _NAN
    return CollapseDiagnostic(rows=tuple(rows), test="Kruskal-Wallis over distances",
                              statistic=stat, p_value=p, anova_log_p=p_anova, ratio=ratio)


@dataclasses.dataclass(frozen=True)
class BranchEstimates:
    """Every estimate of q_s for one scene and branch (see the module docstring).

    Attributes
    ----------
    branch : str
        'c' (CC) or 'v' (VV).
    headline : SampleSummary
        q_s: per-sample median of per-step q, summarised over samples.
    headline_V : SampleSummary
        The same for the per-step scale V_s (geometric mean over samples).
    shape_pool, paper_pool : QFit or None
        ``fitfit_steps(...).shape_pooled`` and ``.pooled`` over all samples' steps.
    shape_pool_samples, paper_pool_samples : SampleSummary
        The same two pools fitted per sample (for their intervals).
    collapse : CollapseDiagnostic
        Over the same steps as the headline.
    n_steps, n_edges : int
        Steps with a per-step fit, and residuals in the paper's pool.
    """

    branch: str
    headline: SampleSummary
    headline_V: SampleSummary
    shape_pool: Optional[QFit]
    paper_pool: Optional[QFit]
    shape_pool_samples: SampleSummary
    paper_pool_samples: SampleSummary
    collapse: CollapseDiagnostic
    n_steps: int
    n_edges: int


def _sample_pools(steps: Sequence[StepRecord], fits: PerStep, branch: str,
                  config: AnalysisConfig) -> Tuple[SampleSummary, SampleSummary]:
    """q of the paper's pool and of the shape pool fitted per sample (their intervals).

    The pools are built exactly as :func:`granstoch.model.fit_cpd` builds ``pooled`` and
    ``shape_pooled``, reusing the per-step fits instead of repeating them.
    """
    paper, shape = [], []
    for k in sorted({s.key.sample for s in steps}):
        sel = [s for s in steps if s.key.sample == k]
        res = [scaled_residuals(s.transitions, branch, mean_fit=s.mean_fit) for s in sel]
        scaled = [r / fits[s.key].V for s, r in zip(sel, res) if fits.get(s.key) is not None]
        for out, parts in ((paper, res), (shape, scaled)):
            r = np.concatenate(parts) if parts else np.empty(0)
            out.append(fit_q_gaussian(r, n_boot=0).q if r.size >= config.min_edges else _NAN)
    return (summarise_samples(paper, config.level), summarise_samples(shape, config.level))


def estimate_branch(steps: Sequence[StepRecord], branch: str, config: AnalysisConfig,
                    cpd: Optional[CPDFit] = None) -> BranchEstimates:
    """Headline, shape pool, the paper's pool and the collapse diagnostic of one branch.

    Parameters
    ----------
    steps : sequence of StepRecord
        The kept steps of one scene in the q gamma range (several samples).
    branch : {'c', 'v'}
    config : AnalysisConfig
    cpd : CPDFit, optional
        ``fit_cpd`` of exactly these steps and branch, if already made (default: fitted
        here with :func:`fit_steps`).

    Returns
    -------
    BranchEstimates
    """
    steps = list(steps)
    cpd = fit_steps(steps, branch, config) if cpd is None else cpd
    if cpd is not None and len(cpd.per_step) != len(steps):
        raise ValueError(f"cpd has {len(cpd.per_step)} per-step fits for {len(steps)} steps")
    fits = {s.key: (cpd.per_step[i] if cpd else None) for i, s in enumerate(steps)}
    paper_s, shape_s = _sample_pools(steps, fits, branch, config)
    lvl = config.level
    return BranchEstimates(
        branch=branch,
        headline=summarise_samples(_per_sample(steps, fits, "q").values(), lvl),
        headline_V=summarise_samples(_per_sample(steps, fits, "V").values(), lvl, log=True),
        shape_pool=cpd.shape_pooled if cpd else None,
        paper_pool=cpd.pooled if cpd else None,
        shape_pool_samples=shape_s, paper_pool_samples=paper_s,
        collapse=collapse_diagnostic(steps, fits, config),
        n_steps=sum(1 for f in fits.values() if f is not None),
        n_edges=int(cpd.pooled.n) if cpd else 0)
