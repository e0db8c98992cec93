"""Attribution of the differences from Saitoh, Magnanimo and Luding: start from the paper's
protocol and change one factor at a time to granstoch's choice.

    python paper/scripts/attribution.py --scale quick --out paper/out/attribution
    python paper/scripts/attribution.py --scale full --scenes BL,PN --out ...   (hours)

Factors (each row changes exactly one of them; "paper" changes none):

======== =============================== ==============================================
name     the paper (Sec. 2)              granstoch
======== =============================== ==============================================
tol      |a| < 1e-6 k_n sigma_bar / m    1e-10 (the paper's dynamics to 1e-6, then
                                         FIRE / damped MD 0.1 on to 1e-10)
pool     q of Xi/gamma pooled over steps per-step fits: median per sample, mean over
                                         samples (the headline estimate)
path     every phi prepared afresh       one compression path per sample (from-scratch
                                         packing nearest jamming, larger phi by
                                         compression; frictional rungs with friction)
prep     radius-rescaling protocol       FIRE search on phi (prepare(method="fire"))
relax    MD of the contact law, no       FIRE (frictionless), damped MD with background
         background damping              damping 0.1 (frictional)
phi_j    one phi_J per scene (Fig. 2a)   one phi_J per sample path
N        the paper's N                   4 x N
======== =============================== ==============================================

"pool" and "phi_j" are choices of the analysis (same store as "paper"); the others are
separate runs.  Intervals: 95 % t intervals over independent samples.  For each run the
script also reports phi_J, A, p/x_bar (p/k_n from the virial, x_bar in sigma_bar) and the
summed task time (the cost).  Writes ``<out>/attribution.md`` and ``attribution.json``;
stores go to ``<out>/<factor>/store`` (every run resumes).  Uses the public granstoch API.
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np
from scipy import stats

import granstoch as gs  # public names only (tests/test_pipeline.py checks)

#: factor -> (what the paper does, what granstoch does)
FACTORS = {
    "paper": ("the paper's protocol", ""),
    "tol": ("tolerance 1e-6", "1e-10"),
    "pool": ("Xi/gamma pooled over steps", "per-step headline"),
    "path": ("fresh preparation at each phi", "compression path"),
    "prep": ("radius-rescaling preparation", "FIRE search"),
    "relax": ("contact-law MD relaxation", "FIRE / damped MD (0.1)"),
    "phi_j": ("phi_J per scene", "phi_J per sample path"),
    "N": ("the paper's N", "4 x N"),
}
#: factors that need their own run (the others re-analyse the "paper" store)
RUNS = ("paper", "tol", "path", "prep", "relax", "N")
#: the paper's tolerance and granstoch's [k_n sigma_bar / m]
PAPER_TOL, TIGHT_TOL = 1e-6, 1e-10
#: the Eq. 7 amplitudes the paper gives (for PN, Sec. 3.2)
EQ7_PAPER = ("A_c", "B_c", "B_v", "V_c", "V_v")


def _scenes(design, **changes):
    return tuple(s.replace(**changes) for s in design.scenes)


def variant(base, factor):
    """The design of ``factor`` (one change from ``base``, the paper's protocol)."""
    if factor in ("paper", "pool", "phi_j"):
        return base
    if factor == "tol":
        # The paper's dynamics to its own 1e-6, then a fast relaxer on to 1e-10 (FIRE
        # without friction, damped MD 0.1 with it): the contact-law MD alone needs
        # millions of steps per decade there (granstoch.engine.polish), so this row asks
        # what the residual relaxation after the paper's stop changes.
        kw = dict(base.compress_kw)
        if "tol" in kw:
            kw["tol"] = TIGHT_TOL
            kw["handover_tol"] = PAPER_TOL
        prep = dict(base.prepare_kw)
        if prep.get("method") == "rescale":
            prep["rescale_tol"] = PAPER_TOL
        return base.replace(scenes=_scenes(base, tol=TIGHT_TOL), compress_kw=kw,
                            prepare_kw=prep)
    if factor == "path":
        return base.replace(path="compress", frictionless_preparation="scratch")
    if factor == "prep":
        return base.replace(prepare_kw={k: v for k, v in base.prepare_kw if k != "method"})
    if factor == "relax":
        kw = {k: v for k, v in base.compress_kw if k not in ("relaxer", "relaxer_kw")}
        return base.replace(scenes=_scenes(base, relaxer="auto", background_damping=None),
                            compress_kw=kw)
    if factor == "N":
        return base.replace(scenes=tuple(s.replace(n=4 * s.n) for s in base.scenes),
                            label=f"{base.label} 4xN")
    raise ValueError(f"unknown factor {factor!r}")


# ------------------------------------------------------------------------- measuring
def t_summary(values):
    """(mean, (lo, hi), n) of independent-sample values, 95 % t interval."""
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if v.size == 0:
        return float("nan"), (float("nan"), float("nan")), 0
    m = float(v.mean())
    if v.size < 2:
        return m, (float("nan"), float("nan")), 1
    h = float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return m, (m - h, m + h), int(v.size)


def _step_view(s):
    """(sample, phi, dphi, gamma of its path, kept, Transitions) of an analysed step."""
    tr = s.transitions
    return s.key.sample, float(tr.phi), float(s.key.dphi), s.gamma, s.kept, tr


def _steps_with_gamma(sa, phi_j_mode):
    """(sample, Transitions with the chosen phi_J, gamma) of every step the analysis kept.

    The analysis' step selection (flips, CV/VC, b_v, linear response: its
    :class:`granstoch.AnalysisConfig`) decides which steps are kept.
    """
    pj = sa.jamming.get("pooled_phi_j", float("nan"))
    out = []
    for s in sa.steps:
        sample, phi, dphi, g, kept, tr = _step_view(s)
        if not kept:
            continue
        if phi_j_mode == "scene":
            if not phi - pj > 0:
                continue
            tr = tr.with_phi_j(pj)
            g = float(tr.gamma)
        out.append((sample, tr, g))
    return out


def _q_fit(residuals):
    r = np.concatenate([x for x in residuals if x.size]) if residuals else np.empty(0)
    if r.size < 30:
        return float("nan")
    return gs.fit_q_gaussian(r, n_boot=0, rng=0).q


def q_estimates(sa, config, estimator, phi_j_mode):
    """branch -> (value, (lo, hi), n_samples, n_steps) for one scene."""
    lo, hi = config.q_gamma_range
    sel = [(k, tr, g) for k, tr, g in _steps_with_gamma(sa, phi_j_mode)
           if np.isfinite(g) and lo <= g <= hi]
    samples = sorted({k for k, _, _ in sel})
    out = {}
    for b in ("c", "v"):
        res = {id(tr): gs.scaled_residuals(tr, b) for _, tr, _ in sel}
        per = []
        for k in samples:
            mine = [tr for kk, tr, _ in sel if kk == k]
            if estimator == "pooled":
                per.append(_q_fit([res[id(tr)] for tr in mine]))
            else:
                qs = [q for q in (_q_fit([res[id(tr)]]) for tr in mine) if np.isfinite(q)]
                per.append(float(np.median(qs)) if qs else float("nan"))
        m, ci, n = t_summary(per)
        if estimator == "pooled":
            m = _q_fit(list(res.values()))      # the paper's number: every sample pooled
        out[b] = (m, ci, n, len(sel))
    return out


def jamming_and_pressure(sa, config, phi_j_mode):
    """phi_J, A and p/x_bar (packings with nominal delta <= the jamming fit range)."""
    j = sa.jamming
    if phi_j_mode == "scene":
        pj = (j["pooled_phi_j"], (j["pooled_phi_j"] - 1.96 * j["pooled_phi_j_err"],
                                  j["pooled_phi_j"] + 1.96 * j["pooled_phi_j_err"]))
        a = (j["pooled_A"], (float("nan"), float("nan")))
    else:
        pj = (j["phi_j"], tuple(j["phi_j_ci"]))
        a = (j["A"], tuple(j["A_ci"]))
    near = [r for r in sa.packings if r["delta"] <= config.jamming_fit_max_delta * (1 + 1e-9)]
    per = [np.mean([r["pressure"] / r["x_m"] for r in near if r["sample"] == k])
           for k in sorted({r["sample"] for r in near})]
    m, ci, _ = t_summary(per)
    return {"phi_j": pj, "A": a, "p_over_x": (m, ci)}


_ANALYSES = {}


def measure(store, factor):
    """Rows (one per scene) of one factor (one analysis per store, shared by factors)."""
    if store not in _ANALYSES:
        _ANALYSES[store] = gs.analyse_store(store)
    an = _ANALYSES[store]
    estimator = "headline" if factor == "pool" else "pooled"
    phi_j_mode = "path" if factor == "phi_j" else "scene"
    rows = {}
    for name, sa in an.scenes.items():
        steps = [s.info.get("relax_steps", np.nan) for s in sa.steps]
        rows[name] = {"q": q_estimates(sa, an.config, estimator, phi_j_mode),
                      **jamming_and_pressure(sa, an.config, phi_j_mode),
                      "eq7": {k: (sa.scaling[k + "_sample_mean"], tuple(sa.scaling[k + "_ci"]))
                              for k in EQ7_PAPER},
                      "relax_steps": float(np.nanmean(steps)) if steps else float("nan"),
                      "n_excluded": sum(not s.kept for s in sa.steps)}
    return rows, float(sum(an.task_wall_s.values()))


# ------------------------------------------------------------ p / x_bar conventions
def conventions(packing):
    """p/k_n over x_bar/sigma_bar of one static packing under several conventions.

    ``virial``: granstoch's p = sum_c f_c d_c / (2 L^2) (half the trace of the 2D virial
    stress, box area), x_bar = mean overlap of the contacts in units of the mean diameter;
    ``identity``: Z phi <d>_x / (4 pi <R^2>) (the same number from the packing's
    coordination, area fraction and sizes: an exact identity for linear springs, with
    <d>_x the overlap-weighted mean contact distance); ``trace``: p = full trace;
    ``particle_area``: stress per area of the disks; ``x_in_sigma_max``: x_bar in units of
    the largest diameter (Table 1's reference sigma_4); ``ordered_pairs_trace``: the full
    trace summed over ordered pairs (every contact counted from both particles, 4 x
    ``virial``); combinations of these.
    """
    i, j, _ = packing.contacts()
    x = packing.overlaps
    r = packing.radii
    d = r[i] + r[j] - x
    virial = float(np.sum(x * d) / (2 * packing.box ** 2))
    xb = float(np.mean(x))
    s_max = 2 * float(r.max()) / (2 * float(r.mean()))
    ident = (2 * x.size / packing.n) * packing.phi * float(np.sum(x * d) / np.sum(x)) / (
        4 * math.pi * float(np.mean(r ** 2)))
    base = virial / xb
    return {"virial": base, "identity": ident, "trace": 2 * base,
            "particle_area": base / packing.phi, "x_in_sigma_max": base * s_max,
            "trace_x_in_sigma_max": 2 * base * s_max, "ordered_pairs_trace": 4 * base,
            "Z": 2 * x.size / packing.n, "phi": float(packing.phi), "x_bar": xb,
            "p": virial, "sigma_max": s_max}


def conventions_table(store, max_delta=1.3e-2):
    """Markdown table of :func:`conventions` over the frictionless packings of a store.

    The paper's value 5 (phi - phi_J)^0.04 (= 1.25 / 0.25, its Fig. 2 fits) is evaluated
    at each packing's measured phi - phi_J, with the scene's phi_J fitted from the
    packings with nominal phi - phi_J <= ``max_delta``.
    """
    st = gs.Store(store)
    rows, packs = {}, {}
    for rec in st.records("prepare"):
        t = json.loads(rec["_meta"]["task"])
        if float(t["scene"]["mu"]) > 0:
            continue
        key = (t["scene"]["name"], float(t["delta"]))
        rows.setdefault(key, []).append(conventions(rec["packing"]))
        packs.setdefault(t["scene"]["name"], []).append((key[1], rec["phi"], rec["x_m"]))
    phi_j = {}
    for name, ps in packs.items():
        near = [p for p in ps if p[0] <= max_delta * (1 + 1e-9)]
        phi_j[name] = gs.estimate_phi_j(phi=[p[1] for p in near],
                                        x_m=[p[2] for p in near]).phi_j
    keys = ("virial", "identity", "trace", "particle_area", "x_in_sigma_max",
            "trace_x_in_sigma_max", "ordered_pairs_trace")
    lines = ["| scene | nominal phi - phi_J | packings | Z | " + " | ".join(keys)
             + " | the paper: 5 (phi - phi_J)^0.04 |",
             "|---|---|---|---|" + "---|" * (len(keys) + 1)]
    for (name, delta), cs in sorted(rows.items()):
        dist = np.mean([c["phi"] for c in cs]) - phi_j[name]
        paper = 5 * dist ** 0.04 if dist > 0 else float("nan")
        lines.append(f"| {name} | {delta:g} | {len(cs)} | "
                     f"{np.mean([c['Z'] for c in cs]):.2f} | "
                     + " | ".join(f"{np.mean([c[k] for c in cs]):.2f}" for k in keys)
                     + f" | {paper:.2f} |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- output
def _fmt(v, ci=None, dig=3):
    s = f"{v:.{dig}f}" if np.isfinite(v) else "nan"
    if ci is not None and np.all(np.isfinite(ci)):
        s += f" [{ci[0]:.{dig}f}, {ci[1]:.{dig}f}]"
    return s


def table(results, cost, args, base):
    names = [s.name for s in base.scenes]
    lines = [f"# Attribution table ({base.label}; scenes {', '.join(names)})", "",
             f"Command: `python paper/scripts/attribution.py --scale {args.scale} --scenes "
             f"{args.scenes} --out {args.out} --workers {args.workers}`", "",
             "Each row changes one factor of the paper's protocol to granstoch's choice. "
             "q: value [95 % t interval over samples]; for the pooled estimator the value is "
             "the pool of all samples, for the headline the mean of per-sample medians of "
             "per-step fits.  Delta: change against the paper row.  phi_J, A: the scene's "
             "pooled fit (per-path rows: mean over paths [t interval]).  p/x_bar: p/k_n "
             "(virial, half trace) / (x_bar/sigma_bar), packings with nominal "
             "phi - phi_J <= 1.3e-2, per-sample means.  Cost: task wall time summed over "
             "the run's tasks (2 workers share it).", ""]
    for n in names:
        p0 = results["paper"][n]["q"]
        lines += [f"## {n} (paper: q_c = {gs.PAPER_Q[n][0]}, q_v = {gs.PAPER_Q[n][1]})", "",
                  "| factor changed | q_c | Delta q_c | q_v | Delta q_v | steps | phi_J | A | "
                  "p/x_bar | relax steps / step | cost [s] |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for f, (paper, ours) in FACTORS.items():
            r = results.get(f, {}).get(n)
            if r is None:
                continue
            label = paper if f == "paper" else f"{paper} -> {ours}"
            qc, qv = r["q"]["c"], r["q"]["v"]
            dq = [qc[0] - p0["c"][0], qv[0] - p0["v"][0]]
            lines.append(
                f"| {label} | {_fmt(qc[0], qc[1])} | {dq[0]:+.3f} | {_fmt(qv[0], qv[1])} | "
                f"{dq[1]:+.3f} | {qc[3]} | {_fmt(r['phi_j'][0], r['phi_j'][1], 5)} | "
                f"{_fmt(r['A'][0], r['A'][1])} | {_fmt(*r['p_over_x'])} | "
                f"{r['relax_steps']:.0f} | {cost.get(f, float('nan')):.0f} |")
        lines.append("")
        lines += _amplitude_table(results, n)
    return "\n".join(lines) + "\n"


def _amplitude_table(results, name):
    """Rows of the Eq. 7 amplitudes of scene ``name`` per run, against the paper's."""
    paper = gs.PAPER_AMPLITUDES.get(name)
    if paper is None:
        return []
    lines = [f"Eq. 7 amplitudes of {name} (mean over samples of per-sample fits [95 % t "
             "interval]; gamma from each path's own phi_J, as in Table 2; the paper: "
             + ", ".join(f"{k} = {paper[k]}" for k in EQ7_PAPER) + ")", "",
             "| run | " + " | ".join(EQ7_PAPER) + " |",
             "|---|" + "---|" * len(EQ7_PAPER)]
    for f, (what, ours) in FACTORS.items():
        r = results.get(f, {}).get(name)
        if f not in RUNS or r is None or "eq7" not in r:
            continue
        label = what if f == "paper" else f"{what} -> {ours}"
        lines.append(f"| {label} | " + " | ".join(
            _fmt(r["eq7"][k][0], r["eq7"][k][1]) for k in EQ7_PAPER) + " |")
    return lines + [""]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", choices=("quick", "full"), default="quick")
    ap.add_argument("--scenes", default="BL,BN,PL,PN")
    ap.add_argument("--factors", default=",".join(FACTORS))
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-run", action="store_true",
                    help="only analyse the stores already there (failed tasks not retried)")
    args = ap.parse_args(argv)
    base = gs.SaitohDesign.paper_protocol(args.scale, scenes=args.scenes.split(","))
    factors = args.factors.split(",")
    results, cost = {}, {}
    for f in factors:
        store = os.path.join(args.out, (f if f in RUNS else "paper"), "store")
        if store not in _ANALYSES and not args.no_run:
            t0 = time.perf_counter()
            rep = gs.run_design(variant(base, f), store, workers=args.workers, quiet=True)
            print(f"{f}: {len(rep.done)} done, {len(rep.skipped)} resumed, "
                  f"{len(rep.failed)} failed in {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr)
            for k, err in list(rep.failed.items())[:3]:
                print(f"FAILED {k}: {err.strip().splitlines()[-1]}", file=sys.stderr)
        if os.path.exists(store):
            results[f], cost[f] = measure(store, f)
    text = table(results, cost, args, base)
    if "paper" in results:
        text += ("\n## p/x_bar under other conventions (frictionless packings of the "
                 "paper-protocol run)\n\n" + conventions_table(
                     os.path.join(args.out, "paper", "store")))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "attribution.md"), "w") as fh:
        fh.write(text)
    with open(os.path.join(args.out, "attribution.json"), "w") as fh:
        json.dump({"results": results, "cost_s": cost, "design": base.to_dict()}, fh,
                  default=float, indent=1)
    print(text)


if __name__ == "__main__":
    main()
