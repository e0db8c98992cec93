"""Analysis of a study store: phi_J, gamma, mean lines, Eq. 7 scaling, q-Gaussians."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from typing import Dict, Optional

import numpy as np

from ..workflow.store import Store
from .design import SeedDesign


# ======================================================================================
# Analysis of a seed-design store: phi_J, gamma, mean lines, Eq. 7, q-Gaussians, Table 2
# ======================================================================================
def _t_ci(values, level=0.95):
    """Mean and two-sided t confidence interval of independent-sample values."""
    from scipy import stats

    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if v.size == 0:
        return float("nan"), (float("nan"), float("nan")), 0
    m = float(v.mean())
    if v.size < 2:
        return m, (float("nan"), float("nan")), 1
    h = float(stats.t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return m, (m - h, m + h), int(v.size)


def _task_of(record) -> dict:
    return json.loads(record["_meta"]["task"])


@dataclasses.dataclass
class SceneAnalysis:
    """Everything measured for one scene (see :func:`analyse_store`).

    ``steps`` holds one dict per compression step with its arrays (``xi``, ``xi_after``,
    ``xi_affine``, ``kind``), ``gamma`` (from the phi_J of its own sample path), the
    mean-line fit and flags; the other attributes are JSON-able summaries.
    """

    name: str
    scene: dict
    jamming: dict
    jamming_per_sample: list
    packings: list
    steps: list
    scaling: dict
    scaling_per_sample: list
    q: dict
    q_per_sample: list
    q_per_delta: list
    rearranging: list
    checks: dict = dataclasses.field(default_factory=dict)

    def summary(self) -> dict:
        d = dataclasses.asdict(self)
        d["steps"] = [{k: v for k, v in s.items() if not isinstance(v, np.ndarray)}
                      for s in self.steps]
        return d


#: Upper gamma of the "wide" q fits (per distance, and pooled over all non-rearranging
#: steps) reported beside the pooled fit in the seed's collapse range.
WIDE_Q_GAMMA_MAX = 0.1
#: A step is a *rearrangement step* when more than these fractions of its edges flip or
#: change kind (CV/VC), or when its VV mean line moves against the affine direction
#: (b_v <= 0): the network is then not responding linearly (cpd-sensitivity note, point 4).
REARRANGE_FLIP_FRACTION = 1e-3
REARRANGE_CROSS_FRACTION = 1e-2


def _is_rearranging(step) -> bool:
    e = max(step["n_edges"], 1)
    c = step["counts"]
    return bool(step["n_flipped"] / e > REARRANGE_FLIP_FRACTION
                or (c[2] + c[3]) / e > REARRANGE_CROSS_FRACTION
                or not step["b_v"] > 0)


def _residuals(step, branch):
    from ..model.statistics import scaled_residuals

    return scaled_residuals((step["xi"], step["xi_after"], step["kind"], step["gamma"]),
                            branch)


def analyse_store(store, design: Optional[SeedDesign] = None, *, n_boot: int = 0,
                  min_edges: int = 30) -> dict:
    """Fit everything the seed reports, for every scene of a seed-design store.

    Definitions (what the numbers mean):

    * phi_J and A: least-squares fit of x_m = A (phi - phi_J) over the packings of one
      sample path with nominal delta <= ``design.jamming_fit_max_delta``; the scene's
      value is the mean over samples, its interval the t interval of the sample spread.
    * gamma = dphi / (phi - phi_J) with the phi_J of the step's own sample path;
      ``gamma_err`` propagates that path's phi_J error.
    * mean lines, v_s: :func:`granstoch.statistics.fit_mean_lines` (seed regions: CC by the
      signs of xi and xi', v_s = xi-averaged residual standard deviation).
    * Eq. 7 amplitudes: :func:`granstoch.statistics.fit_scaling` over steps in
      ``design.scaling_gamma_range``, all samples pooled; intervals from the spread of the
      per-sample fits (t interval), never from bootstrap over edges.
    * q_s: ML q-Gaussian of Xi_s/gamma pooled over the steps in ``design.q_gamma_range``
      (each step about its own mean line), all samples pooled; interval from the spread of
      per-sample fits.  Per-delta fits (all non-rearranging steps with gamma <=
      WIDE_Q_GAMMA_MAX) are reported beside (pooling mixes widths).
    * Rearrangement steps (flipped or CV/VC fractions above REARRANGE_*_FRACTION, or
      b_v <= 0) are excluded from all fits and listed separately.
    * B_a = <D>_VV (phi - phi_J) / (2 phi x_bar): the affine VV offset per gamma.

    Returns
    -------
    dict with keys ``design`` (SeedDesign), ``label``, ``scenes`` (name -> SceneAnalysis),
    ``timing`` (stage -> seconds) and ``fit_s``.
    """
    from ..engine.jamming import estimate_phi_j
    from ..model.statistics import fit_mean_lines, fit_q_gaussian, fit_scaling

    t_fit0 = time.perf_counter()
    st = store if isinstance(store, Store) else Store(store, mode="r")
    if design is None:
        design = SeedDesign.from_dict(st.manifest["config"]["design"])
    timing = {"prepare_s": 0.0, "compress_s": 0.0, "triangulate_s": 0.0}
    task_wall = {}
    preps: Dict[str, list] = {}
    comps: Dict[str, list] = {}
    wanted = {t.key for t in design.tasks()}
    for key in st.keys():
        if key not in wanted:
            continue
        rec = st.read(key)
        t = _task_of(rec)
        name = t["scene"]["name"]
        for k, v in rec.get("timing", {}).items():
            timing[k] = timing.get(k, 0.0) + float(v)
        task_wall[t["kind"]] = task_wall.get(t["kind"], 0.0) + float(rec["_meta"]["wall_s"])
        (preps if t["kind"] == "prepare" else comps).setdefault(name, []).append((t, rec))
    scenes = {}
    lo_s, hi_s = design.scaling_gamma_range
    lo_q, hi_q = design.q_gamma_range
    for scene in design.scenes:
        name = scene.name
        if name not in preps:
            continue
        # ---- jamming point per sample path
        jam_s, packs = {}, []
        for t, rec in preps[name]:
            packs.append({"sample": t["sample"], "delta": float(t["delta"]),
                          "phi": rec["phi"], "x_m": rec["x_m"], "pressure": rec["pressure"],
                          "Z": rec["Z"]})
        packs.sort(key=lambda r: (r["sample"], r["delta"]))
        jam_rows = []
        for s in sorted({r["sample"] for r in packs}):
            rows = [r for r in packs if r["sample"] == s
                    and r["delta"] <= design.jamming_fit_max_delta * (1 + 1e-9)]
            try:
                jf = estimate_phi_j(phi=[r["phi"] for r in rows], x_m=[r["x_m"] for r in rows])
                jam_s[s] = jf
                jam_rows.append({"sample": s, "phi_j": jf.phi_j, "phi_j_err": jf.phi_j_err,
                                 "A": jf.A, "A_err": jf.A_err, "n_points": jf.n_points})
            except ValueError as exc:
                jam_rows.append({"sample": s, "error": str(exc)})
        pj = _t_ci([r.get("phi_j", np.nan) for r in jam_rows])
        aa = _t_ci([r.get("A", np.nan) for r in jam_rows])
        pooled_jf = None
        try:
            rows = [r for r in packs if r["delta"] <= design.jamming_fit_max_delta * (1 + 1e-9)]
            pooled_jf = estimate_phi_j(phi=[r["phi"] for r in rows], x_m=[r["x_m"] for r in rows])
        except ValueError:
            pass
        jamming = {"phi_j": pj[0], "phi_j_ci": pj[1], "A": aa[0], "A_ci": aa[1],
                   "n_samples": pj[2],
                   "phi_j_sd": float(np.nanstd([r.get("phi_j", np.nan) for r in jam_rows],
                                               ddof=1)) if pj[2] > 1 else float("nan"),
                   "pooled_phi_j": pooled_jf.phi_j if pooled_jf else float("nan"),
                   "pooled_phi_j_err": pooled_jf.phi_j_err if pooled_jf else float("nan"),
                   "pooled_A": pooled_jf.A if pooled_jf else float("nan")}
        for r in packs:
            jf = jam_s.get(r["sample"])
            r["delta_measured"] = r["phi"] - jf.phi_j if jf else float("nan")
        # ---- steps
        steps = []
        for t, rec in comps.get(name, []):
            jf = jam_s.get(t["sample"])
            if jf is None:
                continue
            dist = rec["phi"] - jf.phi_j
            if not dist > 0:
                continue
            dphi = float(t["dphi"])
            gamma = dphi / dist
            step = {"sample": t["sample"], "delta": float(t["delta"]), "delta_measured": dist,
                    "dphi": dphi, "gamma": gamma, "gamma_err": gamma * jf.phi_j_err / dist,
                    "xi": rec["xi"], "xi_after": rec["xi_after"], "xi_affine": rec["xi_affine"],
                    "kind": rec["kind"], "x_bar": rec["x_bar"], "phi": rec["phi"],
                    "n_edges": int(rec["kind"].size),
                    "counts": [int(c) for c in rec["counts"]],
                    "n_flipped": int(np.sum(rec["flipped"])),
                    "Z_before": rec["before"]["Z"], "Z_after": rec["after"]["Z"],
                    "p_before": rec["before"]["pressure"], "p_after": rec["after"]["pressure"],
                    "relax_steps": rec.get("relax", {}).get("steps", -1)}
            vv = step["kind"] == 1
            # affine baseline (Eqs. 4-5): xi_affine - xi = D dphi / (2 phi x_bar), so over VV
            # edges B_a gamma = <D>_VV dphi / (2 phi x_bar), i.e. B_a = <D>_VV (phi - phi_J)
            # / (2 phi x_bar); "affine_shift" is the same mean measured from the stored arrays
            if "lengths" in rec and vv.any():
                step["B_a"] = float(np.mean(rec["lengths"][vv]) * dist
                                    / (2 * rec["phi"] * rec["x_bar"]))
            else:
                step["B_a"] = float("nan")
            step["affine_shift"] = (float(np.mean(step["xi_affine"][vv] - step["xi"][vv]))
                                    / gamma if vv.any() else float("nan"))
            # x_bar must be the mean overlap of the contacts before the step
            step["x_m_before"] = float(rec["before"]["x_m"])
            mf = fit_mean_lines((step["xi"], step["xi_after"], step["kind"], gamma))
            step["fit"] = mf
            for c in ("a_c", "b_c", "v_c", "a_v", "b_v", "v_v"):
                step[c] = getattr(mf, c)
                step[c + "_err"] = mf.errors.get(c, float("nan"))
            step["rearranging"] = _is_rearranging(step)
            steps.append(step)
        steps.sort(key=lambda s: (s["sample"], s["delta"], -s["dphi"]))
        # ---- Eq. 7 scaling: pooled and per sample
        names = ("A_c", "B_c", "B_v", "V_c", "V_v", "A_v")

        def scale(sel):
            sel = [s for s in sel if lo_s <= s["gamma"] <= hi_s and np.isfinite(s["v_c"])
                   and not s["rearranging"]]
            if not sel:
                return None
            return fit_scaling([s["fit"] for s in sel], [s["gamma"] for s in sel],
                               gamma_range=(lo_s, hi_s))

        pooled = scale(steps)
        per_s = []
        for s in sorted({x["sample"] for x in steps}):
            f = scale([x for x in steps if x["sample"] == s])
            if f is not None:
                per_s.append({"sample": s, **{n: getattr(f, n) for n in names},
                              "n_steps": f.n_steps})
        scaling = {"n_steps": pooled.n_steps if pooled else 0}
        # affine baseline B_a over the same steps (per-sample means -> t interval)
        in_s = [x for x in steps if lo_s <= x["gamma"] <= hi_s and not x["rearranging"]]
        ba = [x["B_a"] for x in in_s]
        ba_s = [np.nanmean([x["B_a"] for x in in_s if x["sample"] == k])
                for k in sorted({x["sample"] for x in in_s})]
        scaling["B_a"] = float(np.nanmean(ba)) if ba else float("nan")
        scaling["B_a_sample_mean"], scaling["B_a_ci"], _ = _t_ci(ba_s)
        shifts = np.array([(x["affine_shift"] - x["B_a"]) / x["B_a"] for x in steps
                           if np.isfinite(x["B_a"])])
        xb = np.array([(x["x_bar"] - x["x_m_before"]) / x["x_m_before"] for x in steps])
        ge = np.array([x["gamma_err"] / x["gamma"] for x in steps])
        checks = {"affine_shift_rel_err_max": float(np.max(np.abs(shifts))) if shifts.size
                  else float("nan"),
                  "x_bar_vs_x_m_before_rel_err_max": float(np.max(np.abs(xb))) if xb.size
                  else float("nan"),
                  "gamma_rel_err_from_phi_j_max": float(np.max(ge)) if ge.size else float("nan"),
                  "gamma_rel_err_from_phi_j_median": float(np.median(ge)) if ge.size
                  else float("nan"),
                  "n_rearranging": int(sum(x["rearranging"] for x in steps)),
                  "n_steps": len(steps)}
        for n in names:
            m, ci, k = _t_ci([r[n] for r in per_s])
            scaling[n] = getattr(pooled, n) if pooled else float("nan")
            scaling[n + "_err"] = pooled.errors[n] if pooled else float("nan")
            scaling[n + "_exponent"] = pooled.exponents[n] if pooled else float("nan")
            scaling[n + "_sample_mean"], scaling[n + "_ci"] = m, ci
        # ---- q-Gaussians
        in_q = [s for s in steps if lo_q <= s["gamma"] <= hi_q and not s["rearranging"]]
        # wider selection (every non-rearranging step up to gamma = WIDE_Q_GAMMA_MAX) for the
        # per-distance fits and the "pooled over everything" comparison
        in_w = [s for s in steps if s["gamma"] <= WIDE_Q_GAMMA_MAX and not s["rearranging"]]

        def qfit(sel, branch):
            r = [_residuals(s, branch) for s in sel]
            r = np.concatenate([x for x in r if x.size]) if r else np.empty(0)
            if r.size < min_edges:
                return None
            return fit_q_gaussian(r, n_boot=n_boot, rng=0)

        q = {}
        q_per_sample = []
        samples = sorted({s["sample"] for s in in_q})
        for s in samples:
            row = {"sample": s}
            for b in ("c", "v"):
                f = qfit([x for x in in_q if x["sample"] == s], b)
                row["q_" + b] = f.q if f else float("nan")
                row["V_" + b] = f.V if f else float("nan")
            q_per_sample.append(row)
        for b in ("c", "v"):
            f = qfit(in_q, b)
            m, ci, k = _t_ci([r["q_" + b] for r in q_per_sample])
            q["q_" + b] = f.q if f else float("nan")
            q["V_" + b] = f.V if f else float("nan")
            q["n_" + b] = f.n if f else 0
            q["delta_aic_" + b] = f.delta_aic if f else float("nan")
            q["ks_" + b] = f.ks if f else float("nan")
            q["q_%s_sample_mean" % b], q["q_%s_ci" % b] = m, ci
            q["n_samples"] = k
            q["fit_" + b] = f
        for b in ("c", "v"):
            f = qfit(in_w, b)
            q["q_%s_wide" % b] = f.q if f else float("nan")
            q["n_%s_wide" % b] = f.n if f else 0
        q_delta = []
        for d in sorted({s["delta"] for s in in_w}):
            sel_d = [x for x in in_w if x["delta"] == d]
            row = {"delta": d, "delta_measured": float(np.mean([x["delta_measured"]
                                                                for x in sel_d])),
                   "gammas": sorted({float(f"{x['gamma']:.2e}") for x in sel_d})}
            for b in ("c", "v"):
                f = qfit(sel_d, b)
                row["q_" + b] = f.q if f else float("nan")
                row["V_" + b] = f.V if f else float("nan")
                row["n_" + b] = f.n if f else 0
            q_delta.append(row)
        rearr = [{k: s[k] for k in ("sample", "delta", "dphi", "gamma", "counts", "n_flipped",
                                     "b_v", "v_v")} for s in steps if s["rearranging"]]
        scenes[name] = SceneAnalysis(
            name=name, scene=scene.to_dict(), jamming=jamming, jamming_per_sample=jam_rows,
            packings=packs, steps=steps, scaling=scaling, scaling_per_sample=per_s, q=q,
            q_per_sample=q_per_sample, q_per_delta=q_delta, rearranging=rearr, checks=checks)
    fit_s = time.perf_counter() - t_fit0
    timing["fit_s"] = fit_s
    return {"design": design, "label": design.label, "scenes": scenes, "timing": timing,
            "task_wall_s": task_wall}


