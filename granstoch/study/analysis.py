"""Analysis of a study store: phi_J, gamma, step selection, Eq. 7 scaling and q estimates.

:func:`analyse_store` reads every task of a :class:`~granstoch.study.design.SaitohDesign`
from a store and returns one frozen :class:`StudyAnalysis`:

* phi_J and A per sample path: least-squares fit of x_m = A (phi - phi_J) over the packings
  with nominal delta <= ``config.jamming_fit_max_delta``; the scene's value is the mean
  over samples with the t interval of the sample spread;
* one :class:`~granstoch.study.steps.StepRecord` per compression step, its Transitions
  built once with the phi_J of its own sample path (gamma = dphi / (phi - phi_J));
* step selection by :func:`~granstoch.study.selection.select_steps` (network rules and
  linear response in dphi); excluded steps are listed with their reasons;
* Eq. 7 amplitudes (:func:`granstoch.model.fit_scaling`) over the kept steps in
  ``config.scaling_gamma_range``, intervals from the spread of per-sample fits;
* q estimates per scene and branch (:mod:`granstoch.study.estimators`): the headline
  (per-step fits summarised over samples), the shape-only pool, the paper's pool and the
  collapse diagnostic.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import multiprocessing
import os
import time
import types
from typing import Any, Dict, List, Mapping, Optional, Tuple

import numpy as np

from ..engine.jamming import estimate_phi_j
from ..model.statistics import fit_scaling
from ..validation import check_int
from ..workflow.store import Store
from ..workflow.workers import worker_init
from .config import AnalysisConfig
from .design import SaitohDesign
from .estimators import (BranchEstimates, CollapseDiagnostic, collapse_diagnostic,
                         estimate_branch, fit_steps, per_step_fits,
                         summarise_samples)
from .selection import Selection, select_steps
from .steps import StepRecord, step_from_record

__all__ = ["SceneAnalysis", "StudyAnalysis", "analyse_store", "fit_jamming",
           "fit_eq7", "estimate_scene"]

_NAN = float("nan")
#: Old module constants, kept as aliases of the defaults of :class:`AnalysisConfig` (the
#: analysis itself reads only the config it is given).
WIDE_Q_GAMMA_MAX = AnalysisConfig.wide_gamma_max
REARRANGE_FLIP_FRACTION = AnalysisConfig.max_flip_fraction
REARRANGE_CROSS_FRACTION = AnalysisConfig.max_cross_fraction
EQ7 = ("A_c", "B_c", "B_v", "V_c", "V_v", "A_v")
BRANCHES = ("c", "v")


# ----------------------------------------------------------------------- jamming point
def _packing_rows(preps: List[tuple]) -> List[dict]:
    rows = [{"sample": t["sample"], "delta": float(t["delta"]), "phi": rec["phi"],
             "x_m": rec["x_m"], "pressure": rec["pressure"], "Z": rec["Z"]}
            for t, rec in preps]
    return sorted(rows, key=lambda r: (r["sample"], r["delta"]))


def fit_jamming(preps: List[tuple], config: AnalysisConfig) -> Tuple[dict, list, dict, list]:
    """phi_J and A of one scene, per sample path and summarised over samples.

    Parameters
    ----------
    preps : list of (task dict, store record)
        The scene's ``prepare`` tasks.
    config : AnalysisConfig
        ``jamming_fit_max_delta`` and ``level``.

    Returns
    -------
    (jamming, per_sample_rows, fits, packings)
        ``jamming``: scene summary (phi_j, phi_j_ci, A, A_ci, n_samples, phi_j_sd and the
        fit of all samples pooled); ``fits``: sample -> JammingFit; ``packings``: one row
        per packing with ``delta_measured``.
    """
    packs = _packing_rows(preps)
    near = [r for r in packs if r["delta"] <= config.jamming_fit_max_delta * (1 + 1e-9)]
    fits, rows = {}, []
    for s in sorted({r["sample"] for r in packs}):
        pts = [r for r in near if r["sample"] == s]
        try:
            jf = estimate_phi_j(phi=[r["phi"] for r in pts], x_m=[r["x_m"] for r in pts])
        except ValueError as exc:
            rows.append({"sample": s, "error": str(exc)})
            continue
        fits[s] = jf
        rows.append({"sample": s, "phi_j": jf.phi_j, "phi_j_err": jf.phi_j_err, "A": jf.A,
                     "A_err": jf.A_err, "n_points": jf.n_points})
    pj = summarise_samples([r.get("phi_j", _NAN) for r in rows], config.level)
    aa = summarise_samples([r.get("A", _NAN) for r in rows], config.level)
    try:
        pooled = estimate_phi_j(phi=[r["phi"] for r in near], x_m=[r["x_m"] for r in near])
    except ValueError:
        pooled = None
    sd = np.nanstd([r.get("phi_j", _NAN) for r in rows], ddof=1) if pj.n > 1 else _NAN
    jamming = {"phi_j": pj.mean, "phi_j_ci": pj.ci, "A": aa.mean, "A_ci": aa.ci,
               "n_samples": pj.n, "phi_j_sd": float(sd),
               "pooled_phi_j": pooled.phi_j if pooled else _NAN,
               "pooled_phi_j_err": pooled.phi_j_err if pooled else _NAN,
               "pooled_A": pooled.A if pooled else _NAN}
    for r in packs:
        jf = fits.get(r["sample"])
        r["delta_measured"] = r["phi"] - jf.phi_j if jf else _NAN
    return jamming, rows, fits, packs


# ----------------------------------------------------------------------------- steps
def _build_steps(comps: List[tuple], jam_fits: dict) -> List[StepRecord]:
    steps = []
    for t, rec in comps:
        jf = jam_fits.get(t["sample"])
        if jf is None:
            continue
        step = step_from_record(t, rec, jf.phi_j, jf.phi_j_err)
        if step is not None:
            steps.append(step)
    steps.sort(key=lambda s: (s.key.sample, s.key.delta, -s.key.dphi))
    return steps


def fit_eq7(steps: List[StepRecord], config: AnalysisConfig) -> Tuple[dict, list]:
    """Eq. 7 amplitudes over kept steps in ``config.scaling_gamma_range``.

    Parameters
    ----------
    steps : list of StepRecord
        Kept steps of one scene.
    config : AnalysisConfig

    Returns
    -------
    (scaling, per_sample)
        ``scaling``: per name in A_c, B_c, B_v, V_c, V_v, A_v the pooled amplitude, its
        error and log-log exponent, the mean of per-sample fits and its t interval
        (``<name>_ci``); B_a (affine VV offset per gamma) likewise; ``n_steps``.
        ``per_sample``: one row of amplitudes per sample.
    """
    lo, hi = config.scaling_gamma_range
    sel = [s for s in steps if lo <= s.gamma <= hi and np.isfinite(s.mean_fit.v_c)]

    def scale(group):
        if not group:
            return None
        return fit_scaling([s.mean_fit for s in group], [s.gamma for s in group],
                           gamma_range=(lo, hi))

    pooled = scale(sel)
    per_s = []
    for k in sorted({s.key.sample for s in sel}):
        f = scale([s for s in sel if s.key.sample == k])
        per_s.append({"sample": k, **{n: getattr(f, n) for n in EQ7}, "n_steps": f.n_steps})
    scaling: Dict[str, Any] = {"n_steps": pooled.n_steps if pooled else 0}
    for n in EQ7:
        summ = summarise_samples([r[n] for r in per_s], config.level)
        scaling[n] = getattr(pooled, n) if pooled else _NAN
        scaling[n + "_err"] = pooled.errors[n] if pooled else _NAN
        scaling[n + "_exponent"] = pooled.exponents[n] if pooled else _NAN
        scaling[n + "_sample_mean"], scaling[n + "_ci"] = summ.mean, summ.ci
    ba = [s.B_a for s in sel]
    ba_s = summarise_samples([np.nanmean([s.B_a for s in sel if s.key.sample == k])
                              for k in sorted({s.key.sample for s in sel})], config.level)
    scaling["B_a"] = float(np.nanmean(ba)) if ba else _NAN
    scaling["B_a_sample_mean"], scaling["B_a_ci"] = ba_s.mean, ba_s.ci
    return scaling, per_s


def _max_abs(values: List[float]) -> float:
    v = np.array([x for x in values if np.isfinite(x)], float)
    return float(np.max(np.abs(v))) if v.size else _NAN


def _measurement_checks(steps: List[StepRecord], selection: Selection) -> dict:
    ge = [s.gamma_err / s.gamma for s in steps]
    return {"affine_shift_rel_err_max": _max_abs([(s.affine_shift - s.B_a) / s.B_a
                                                  for s in steps]),
            "x_bar_vs_x_m_before_rel_err_max": _max_abs(
                [(s.transitions.x_bar - s.x_m_before) / s.x_m_before for s in steps]),
            "gamma_rel_err_from_phi_j_max": _max_abs(ge),
            "gamma_rel_err_from_phi_j_median": float(np.median(ge)) if ge else _NAN,
            "n_excluded": len(selection.excluded), "n_rearranging": len(selection.excluded),
            "n_steps": len(steps)}


# ------------------------------------------------------------------------- estimates
def estimate_scene(selection: Selection, config: AnalysisConfig
                   ) -> Tuple[Dict[str, BranchEstimates], Dict[str, CollapseDiagnostic]]:
    """q estimates of one scene from its step selection (each step fitted once).

    Parameters
    ----------
    selection : Selection
        The scene's steps after :func:`select_steps`.
    config : AnalysisConfig

    Returns
    -------
    (estimates, per_distance)
        ``estimates``: branch -> BranchEstimates over the kept steps in
        ``config.q_gamma_range``; ``per_distance``: branch -> CollapseDiagnostic over every
        kept step with gamma <= ``config.wide_gamma_max``.
    """
    q_steps = list(selection.in_gamma_range(config.q_gamma_range))
    in_q = {s.key for s in q_steps}
    others = [s for s in selection.kept if s.gamma <= config.wide_gamma_max
              and s.key not in in_q]
    wide_steps = [s for s in selection.kept if s.gamma <= config.wide_gamma_max
                  or s.key in in_q]
    estimates, per_distance = {}, {}
    for b in BRANCHES:
        cpd = fit_steps(q_steps, b, config)
        fits = per_step_fits(others, b, config)
        fits.update({s.key: (cpd.per_step[i] if cpd else None) for i, s in enumerate(q_steps)})
        per_distance[b] = collapse_diagnostic(wide_steps, fits, config)
        estimates[b] = estimate_branch(q_steps, b, config, cpd=cpd)
    return estimates, per_distance


# -------------------------------------------------------------------- result objects
@dataclasses.dataclass(frozen=True)
class SceneAnalysis:
    """Everything measured for one scene (see :func:`analyse_store`).

    Attributes
    ----------
    name : str
    scene : dict
        The scene's parameters.
    jamming : dict
        phi_J and A (see :func:`fit_jamming`); ``jamming_per_sample`` one row per sample.
    packings : tuple of dict
        One row per packing (phi, x_m, pressure, Z, delta_measured).
    steps : tuple of StepRecord
        Every step, each marked with its exclusion reason ("" when kept).
    selection : Selection
        The step selection (kept and excluded with reasons).
    scaling : dict
        Eq. 7 amplitudes (:func:`fit_eq7`); ``scaling_per_sample`` per sample.
    estimates : mapping branch -> BranchEstimates
        q estimates over the kept steps in the q gamma range ('c', 'v').
    per_distance : mapping branch -> CollapseDiagnostic
        Per-step scales and q per distance over every kept step with gamma <=
        ``config.wide_gamma_max``.
    checks : dict
        Consistency checks of the measurement.
    """

    name: str
    scene: dict
    jamming: dict
    jamming_per_sample: tuple
    packings: tuple
    steps: Tuple[StepRecord, ...]
    selection: Selection
    scaling: dict
    scaling_per_sample: tuple
    estimates: Mapping[str, BranchEstimates]
    per_distance: Mapping[str, CollapseDiagnostic]
    checks: dict

    @property
    def q(self) -> dict:
        """Flat dict of the q estimates (old access ``sa.q["q_c"]``).

        ``q_<s>``, ``q_<s>_ci``, ``V_<s>``: the headline; ``q_<s>_paper``,
        ``q_<s>_paper_ci``, ``V_<s>_paper``, ``n_<s>``, ``fit_<s>``: the paper's pool;
        ``q_<s>_shape``, ``q_<s>_shape_ci``: the shape pool; ``collapse_p_<s>``.
        """
        out: Dict[str, Any] = {}
        for b, e in self.estimates.items():
            pp, sp = e.paper_pool, e.shape_pool
            out.update({
                "q_" + b: e.headline.mean, f"q_{b}_ci": e.headline.ci,
                f"q_{b}_median": e.headline.median, f"q_{b}_sample_mean": e.headline.mean,
                "V_" + b: e.headline_V.mean, f"V_{b}_ci": e.headline_V.ci,
                f"q_{b}_paper": pp.q if pp else _NAN, f"q_{b}_paper_ci": e.paper_pool_samples.ci,
                f"V_{b}_paper": pp.V if pp else _NAN, "n_" + b: e.n_edges, "fit_" + b: pp,
                "delta_aic_" + b: pp.delta_aic if pp else _NAN,
                "ks_" + b: pp.ks if pp else _NAN,
                f"q_{b}_shape": sp.q if sp else _NAN, f"q_{b}_shape_ci": e.shape_pool_samples.ci,
                "collapse_p_" + b: e.collapse.p_value, "n_steps_" + b: e.n_steps})
            out["n_samples"] = e.headline.n
        return out

    @property
    def q_per_sample(self) -> List[dict]:
        """One row per sample: its headline q and V per branch (median of its steps)."""
        rows: Dict[int, dict] = {}
        samples = sorted({s.key.sample for s in self.selection.kept})
        for b, e in self.estimates.items():
            for k, (q, v) in zip(samples, zip(e.headline.values, e.headline_V.values)):
                rows.setdefault(k, {"sample": k}).update({"q_" + b: q, "V_" + b: v})
        return [rows[k] for k in sorted(rows)]

    @property
    def q_per_delta(self) -> List[dict]:
        """One row per distance: median per-step q and V over samples (both branches)."""
        out = []
        for i, r in enumerate(self.per_distance["c"].rows):
            row = {"delta": r.delta, "delta_measured": r.delta_measured,
                   "gammas": list(r.gammas), "n_steps": r.n_steps}
            for b in BRANCHES:
                rb = self.per_distance[b].rows[i]
                row.update({"q_" + b: rb.q.mean, "V_" + b: rb.V.mean,
                            f"V_{b}_ci": rb.V.ci, "n_" + b: rb.V.n})
            out.append(row)
        return out

    @property
    def rearranging(self) -> List[dict]:
        """The excluded steps: key fields, counts, flips, b_v, v_v and the reason."""
        return [{**{k: s.summary()[k] for k in ("sample", "delta", "dphi", "gamma",
                                                 "counts", "n_flipped", "b_v", "v_v",
                                                 "max_displacement")},
                 "reason": s.excluded} for s in self.steps if s.excluded]

    def summary(self) -> dict:
        """JSON-able summary (no arrays)."""
        return {"name": self.name, "scene": self.scene, "jamming": self.jamming,
                "jamming_per_sample": list(self.jamming_per_sample),
                "packings": list(self.packings), "steps": [s.summary() for s in self.steps],
                "excluded": [{"step": str(k), "reason": r} for k, r in self.selection.excluded],
                "scaling": self.scaling, "scaling_per_sample": list(self.scaling_per_sample),
                "q": {k: v for k, v in self.q.items() if not k.startswith("fit_")},
                "estimates": {b: dataclasses.asdict(e) for b, e in self.estimates.items()},
                "per_distance": {b: dataclasses.asdict(d) for b, d in self.per_distance.items()},
                "q_per_sample": self.q_per_sample, "checks": self.checks}


@dataclasses.dataclass(frozen=True)
class StudyAnalysis:
    """Result of :func:`analyse_store`.

    Attributes
    ----------
    design : SaitohDesign
    config : AnalysisConfig
        The thresholds used (written to analysis.json).
    label : str
        The design's label (e.g. "QUICK").
    scenes : mapping name -> SceneAnalysis
    timing : dict
        Seconds per stage summed over tasks (prepare_s, compress_s, triangulate_s) and the
        analysis' own fit_s.
    task_wall_s : dict
        Task wall time by kind.
    completeness : dict
        ``complete`` (bool), ``expected``, ``present`` and ``missing`` (kind -> count) of
        the design's tasks in the store.

    ``analysis["scenes"]`` etc. still work (old dict access).
    """

    design: SaitohDesign
    config: AnalysisConfig
    label: str
    scenes: Mapping[str, SceneAnalysis]
    timing: dict
    task_wall_s: dict
    completeness: dict

    def __getitem__(self, name: str) -> Any:
        if name == "fit_s":
            return self.timing.get("fit_s", _NAN)
        if name in {f.name for f in dataclasses.fields(self)}:
            return getattr(self, name)
        raise KeyError(name)

    def get(self, name: str, default: Any = None) -> Any:
        """Dict-like ``get``."""
        try:
            return self[name]
        except KeyError:
            return default


# ------------------------------------------------------------------------ the driver
def _read_keys(st: Store, keys: List[str]) -> List[Tuple[dict, dict]]:
    """(task, record) of each key, in the order given."""
    return [(json.loads(rec["_meta"]["task"]), rec) for rec in map(st.read, keys)]


def _totals(rows: List[Tuple[dict, dict, float]]) -> Tuple[dict, dict]:
    """Stage seconds and task wall seconds summed over (task, timing, wall) rows, in
    their order (so a parallel read sums the same floats in the same order)."""
    timing = {"prepare_s": 0.0, "compress_s": 0.0, "triangulate_s": 0.0}
    task_wall: Dict[str, float] = {}
    for t, stages, wall in rows:
        for k, v in stages.items():
            timing[k] = timing.get(k, 0.0) + float(v)
        task_wall[t["kind"]] = task_wall.get(t["kind"], 0.0) + wall
    return timing, task_wall


def _by_scene(records: List[Tuple[dict, dict]]) -> Tuple[dict, dict]:
    preps: Dict[str, list] = {}
    comps: Dict[str, list] = {}
    for t, rec in records:
        (preps if t["kind"] == "prepare" else comps).setdefault(t["scene"]["name"], []).append(
            (t, rec))
    return preps, comps


def _timing_row(t: dict, rec: dict) -> Tuple[dict, dict, float]:
    return t, dict(rec.get("timing", {})), float(rec["_meta"]["wall_s"])


def _completeness(wanted: Dict[str, str], present: List[str]) -> dict:
    missing: Dict[str, int] = {}
    for k in set(wanted) - set(present):
        missing[wanted[k]] = missing.get(wanted[k], 0) + 1
    return {"complete": not missing, "expected": len(wanted), "present": len(present),
            "missing": missing}


def _analyse_scene(scene: Any, preps: list, comps: list, config: AnalysisConfig
                   ) -> SceneAnalysis:
    jamming, jam_rows, jam_fits, packs = fit_jamming(preps, config)
    steps = _build_steps(comps, jam_fits)
    selection = select_steps(steps, config)
    scaling, per_s = fit_eq7(list(selection.kept), config)
    estimates, per_distance = estimate_scene(selection, config)
    return SceneAnalysis(
        name=scene.name, scene=scene.to_dict(), jamming=jamming,
        jamming_per_sample=tuple(jam_rows), packings=tuple(packs), steps=selection.steps,
        selection=selection, scaling=scaling, scaling_per_sample=tuple(per_s),
        estimates=types.MappingProxyType(estimates),
        per_distance=types.MappingProxyType(per_distance),
        checks=_measurement_checks(list(selection.steps), selection))


def _scene_worker(path: str, keys: List[str], scene: Any, config: AnalysisConfig
                  ) -> Tuple[list, Optional[dict]]:
    """In a worker process: read one scene's task files and analyse it.  Returns the
    timing rows of ``keys`` and the SceneAnalysis fields (plain dicts for its two
    mappings, which do not pickle), or None if the scene has no preparations."""
    with Store(path, mode="r") as st:
        records = _read_keys(st, keys)
    rows = [_timing_row(t, rec) for t, rec in records]
    preps, comps = _by_scene(records)
    if scene.name not in preps:
        return rows, None
    sa = _analyse_scene(scene, preps[scene.name], comps.get(scene.name, []), config)
    fields = {f.name: getattr(sa, f.name) for f in dataclasses.fields(sa)}
    fields.update(estimates=dict(sa.estimates), per_distance=dict(sa.per_distance))
    return rows, fields


def _analyse_parallel(st: Store, design: SaitohDesign, config: AnalysisConfig,
                      present: List[str], workers: int) -> Tuple[dict, list]:
    """Scenes analysed in ``workers`` processes, each reading its own task files; the
    largest scenes (particles x task files) are started first.  The workers are the
    sweep's (:func:`~granstoch.workflow.workers.worker_init`: they die with this
    process and do not hold the store's lock); the first failure cancels the rest."""
    scene_of = {t.key: t.scene.name for t in design.tasks()}
    keys: Dict[str, List[str]] = {sc.name: [] for sc in design.scenes}
    for k in present:
        keys.setdefault(scene_of[k], []).append(k)
    order = sorted((sc for sc in design.scenes if keys[sc.name]),
                   key=lambda sc: -sc.n * len(keys[sc.name]))
    ctx = multiprocessing.get_context()
    parent = None if ctx.get_start_method() == "forkserver" else os.getpid()
    ex = cf.ProcessPoolExecutor(max_workers=min(workers, len(order)), mp_context=ctx,
                                initializer=worker_init,
                                initargs=(parent, st.inherited_handles(), 0.5, None))
    try:
        futures = {sc.name: ex.submit(_scene_worker, st.path, keys[sc.name], sc, config)
                   for sc in order}
        done = {name: f.result() for name, f in futures.items()}
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown(wait=True)
    row_of = {}
    for name, (rows, _) in done.items():
        row_of.update(zip(keys[name], rows))
    scenes = {}
    for sc in design.scenes:
        fields = done[sc.name][1] if sc.name in done else None
        if fields is not None:
            fields.update(estimates=types.MappingProxyType(fields["estimates"]),
                          per_distance=types.MappingProxyType(fields["per_distance"]))
            scenes[sc.name] = SceneAnalysis(**fields)
    return scenes, [row_of[k] for k in present]


def _config_of(st: Store, design: SaitohDesign, config: Optional[AnalysisConfig],
               overrides: dict) -> AnalysisConfig:
    if config is None:
        stored = st.manifest.get("config", {}).get("analysis")
        config = (AnalysisConfig.from_dict(stored) if stored
                  else AnalysisConfig.for_design(design))
    elif not isinstance(config, AnalysisConfig):
        raise TypeError(f"config must be an AnalysisConfig or None, got "
                        f"{type(config).__name__}")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return config.replace(**overrides) if overrides else config


def analyse_store(store: Any, design: Optional[SaitohDesign] = None,
                  config: Optional[AnalysisConfig] = None, *, n_boot: Optional[int] = None,
                  min_edges: Optional[int] = None, workers: int = 1) -> StudyAnalysis:
    """Fit everything Table 2 reports, for every scene of a study store.

    Parameters
    ----------
    store : Store or str or os.PathLike
        A store written by :func:`granstoch.study.run_design`.
    design : SaitohDesign, optional
        Default: the design recorded in the store's manifest.
    config : AnalysisConfig, optional
        Default: the one recorded in the manifest (``config["analysis"]``) if any, else
        :meth:`AnalysisConfig.for_design` of the design.
    n_boot, min_edges : int, optional
        Shortcuts that override the same fields of ``config`` (old keywords).
    workers : int, optional
        Processes (default 1: this one).  With more, the scenes are analysed in
        parallel, each worker opening the store by its path and reading its own scene's
        task files; the result is the same as with one (the same fits on the same data).

    Returns
    -------
    StudyAnalysis
    """
    t0 = time.perf_counter()
    st = store if isinstance(store, Store) else Store(store, mode="r")
    if design is None:
        design = SaitohDesign.from_dict(st.manifest["config"]["design"])
    config = _config_of(st, design, config, {"n_boot": n_boot, "min_edges": min_edges})
    workers = check_int("workers", workers, 1)
    wanted = {t.key: t.kind for t in design.tasks()}
    present = [k for k in st.keys() if k in wanted]
    if workers > 1 and len(design.scenes) > 1 and present:
        scenes, rows = _analyse_parallel(st, design, config, present, workers)
    else:
        records = _read_keys(st, present)
        rows = [_timing_row(t, rec) for t, rec in records]
        preps, comps = _by_scene(records)
        scenes = {sc.name: _analyse_scene(sc, preps[sc.name], comps.get(sc.name, []), config)
                  for sc in design.scenes if sc.name in preps}
    timing, task_wall = _totals(rows)
    completeness = _completeness(wanted, present)
    timing["fit_s"] = time.perf_counter() - t0
    return StudyAnalysis(design=design, config=config, label=design.label,
                         scenes=types.MappingProxyType(scenes), timing=timing,
                         task_wall_s=task_wall, completeness=completeness)
