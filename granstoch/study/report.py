"""Report writers of a study analysis: Table 2 as Markdown, CSV and JSON, timing."""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Dict, List

import numpy as np

from ..fileio import atomic_write_text
from .analysis import REARRANGE_CROSS_FRACTION, REARRANGE_FLIP_FRACTION, WIDE_Q_GAMMA_MAX
from .design import SEED_AMPLITUDES, SEED_JAMMING, SEED_Q, SeedDesign


# ------------------------------------------------------------------------ Table 2 output
def _fmt(v, ci=None, digits=3):
    if v is None or not np.isfinite(v):
        return "n/a"
    s = f"{v:.{digits}f}"
    if ci is not None and all(np.isfinite(ci)):
        s += f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
    return s


def table2_checks(analysis: dict) -> List[dict]:
    """The qualitative conclusions of the seed's Table 2, evaluated on the measured q's.

    Each check compares pooled q's; ``significant`` says whether the per-sample confidence
    intervals are disjoint (otherwise the ordering is not resolved by the data).
    """
    sc = analysis["scenes"]
    out = []

    def q(name, b):
        a = sc.get(name)
        if a is None:
            return None, None
        return a.q["q_" + b], a.q["q_%s_ci" % b]

    for text, (n1, b1), op, (n2, b2) in [
            ("friction narrows CC tails: q_c^BN < q_c^BL", ("BN", "c"), "<", ("BL", "c")),
            ("friction narrows VV tails: q_v^BN < q_v^BL", ("BN", "v"), "<", ("BL", "v")),
            ("poly-dispersity widens CC tails: q_c^PL > q_c^BL", ("PL", "c"), ">", ("BL", "c")),
            ("poly-dispersity widens VV tails: q_v^PL > q_v^BL", ("PL", "v"), ">", ("BL", "v")),
            ("friction beats poly-dispersity for VV: q_v^PN < q_v^BL", ("PN", "v"), "<",
             ("BL", "v"))]:
        v1, c1 = q(n1, b1)
        v2, c2 = q(n2, b2)
        if v1 is None or v2 is None or not (np.isfinite(v1) and np.isfinite(v2)):
            out.append({"check": text, "status": "not measured"})
            continue
        holds = v1 < v2 if op == "<" else v1 > v2
        sig = bool(np.all(np.isfinite(c1)) and np.all(np.isfinite(c2))
                   and (c1[1] < c2[0] or c2[1] < c1[0]))
        status = ("holds" if holds else "FAILS") + (" (CIs disjoint)" if sig else
                                                     " (not resolved: CIs overlap)")
        out.append({"check": text, "status": status, "holds": bool(holds),
                    "significant": sig, "values": (v1, v2)})
    return out


def write_table2(analysis: dict, outdir, *, stem: str = "table2") -> Dict[str, str]:
    """Write ``<stem>.md``, ``<stem>.csv``, ``analysis.json`` and ``timing.md`` to outdir.

    Returns the paths written (name -> path).  Every file states the run's label (e.g.
    QUICK), the design (N, samples, deltas, dphis) and the seed's values beside ours.
    """
    import csv

    os.makedirs(outdir, exist_ok=True)
    design: SeedDesign = analysis["design"]
    label = analysis["label"]
    sc = analysis["scenes"]
    names = [s.name for s in design.scenes if s.name in sc]
    lines = [f"# Table 2 ({label} run)", ""]
    if label != "FULL":
        lines += [f"**{label}: reduced N and samples; not the seed's scale. Do not quote "
                  f"these numbers as a reproduction.**", ""]
    lines += [
        f"Design: scenes {', '.join(f'{s.name} (N={s.n}, mu={s.mu}, tol={s.tol:g})' for s in design.scenes)}; "
        f"{design.samples} independent samples; phi - phi_J in {list(design.deltas)}; "
        f"dphi in {list(design.dphis)}; path = {design.path}.",
        f"q fitted on steps with {design.q_gamma_range[0]:g} <= gamma <= "
        f"{design.q_gamma_range[1]:g}; Eq. 7 on {design.scaling_gamma_range[0]:g} <= gamma <= "
        f"{design.scaling_gamma_range[1]:g}.  Intervals: 95 % t intervals over independent "
        f"samples (n/a with one sample).", "",
        "## q-indices (ours: pooled fit; mean of per-sample fits [95 % t CI over "
        "samples]; vs seed)", "",
        "| s | " + " | ".join(f"q_s^{n} (ours)" + " | seed" for n in names) + " |",
        "|---|" + "---|---|" * len(names)]
    for b in ("c", "v"):
        row = [b]
        for n in names:
            a = sc[n]
            row.append(_fmt(a.q["q_" + b]) + "; " + _fmt(a.q["q_%s_sample_mean" % b],
                                                         a.q["q_%s_ci" % b]))
            seed = SEED_Q.get(n)
            row.append(f"{seed[0 if b == 'c' else 1]:.2f}" if seed else "-")
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "q pooled over every non-rearranging step with gamma <= "
              f"{WIDE_Q_GAMMA_MAX:g} (all distances mixed; cf. notes point 2):", ""]
    for n in names:
        a = sc[n]
        lines.append(f"- {n}: q_c {_fmt(a.q['q_c_wide'])}, q_v {_fmt(a.q['q_v_wide'])} "
                     f"(edges {a.q['n_c_wide']}/{a.q['n_v_wide']}); seed-range fit used "
                     f"{a.q['n_c']}/{a.q['n_v']} edges")
    lines += ["", "## Scaling amplitudes (Eq. 7) and jamming", "",
              "| scene | A_c | B_c | B_v | B_a (affine) | V_c | V_v | A_v | steps | phi_J | A |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in names:
        a = sc[n]
        s = a.scaling
        row = [n] + [_fmt(s[k], s[k + "_ci"]) for k in ("A_c", "B_c", "B_v", "B_a", "V_c",
                                                       "V_v", "A_v")]
        row += [str(s["n_steps"]), _fmt(a.jamming["phi_j"], a.jamming["phi_j_ci"], 5),
                _fmt(a.jamming["A"], a.jamming["A_ci"])]
        lines.append("| " + " | ".join(row) + " |")
        seed = SEED_AMPLITUDES.get(n)
        if seed:
            lines.append("| " + n + " (seed) | " + " | ".join(
                f"{seed[k]:.2f}" for k in ("A_c", "B_c", "B_v")) + " | - | " + " | ".join(
                f"{seed[k]:.2f}" for k in ("V_c", "V_v"))
                + f" | ~0 | | {SEED_JAMMING['phi_j']} (PL) | {SEED_JAMMING['A']} (PL) |")
    lines += ["", "V_s here is the amplitude of the standard deviation v_s (Eq. 7), not "
              "the q-Gaussian scale.  B_a = <D>_VV (phi - phi_J) / (2 phi x_bar) is the "
              "affine VV offset per gamma (Eqs. 4-5): B_v < B_a means the relaxation "
              "pulls virtual contacts back against the affine push.", "",
              "## Consistency checks of the measurement", "",
              "| scene | max rel. (mean VV shift of xi_affine - xi)/gamma vs B_a | max rel. "
              "x_bar vs x_m(before) | gamma rel. error from phi_J (median / max) | "
              "rearrangement steps |", "|---|---|---|---|---|"]
    for n in names:
        c = sc[n].checks
        if c:
            lines.append(f"| {n} | {c['affine_shift_rel_err_max']:.1e} | "
                         f"{c['x_bar_vs_x_m_before_rel_err_max']:.1e} | "
                         f"{c['gamma_rel_err_from_phi_j_median']:.2g} / "
                         f"{c['gamma_rel_err_from_phi_j_max']:.2g} | "
                         f"{c['n_rearranging']} of {c['n_steps']} |")
    lines += ["", f"## q per distance from jamming (non-rearranging steps with gamma <= "
              f"{WIDE_Q_GAMMA_MAX:g}; samples and dphi pooled; no interval: one fit each)",
              "",
              "| scene | phi - phi_J nominal | measured | gammas | q_c | q_v | edges c/v |",
              "|---|---|---|---|---|---|---|"]
    for n in names:
        for r in sc[n].q_per_delta:
            lines.append(f"| {n} | {r['delta']:.1e} | {r['delta_measured']:.2e} | "
                         f"{', '.join(f'{g:.1e}' for g in r['gammas'])} | "
                         f"{_fmt(r['q_c'])} | {_fmt(r['q_v'])} | "
                         f"{r['n_c']}/{r['n_v']} |")
    lines += ["", "## Checks (seed's qualitative conclusions)", ""]
    for c in table2_checks(analysis):
        lines.append(f"- {c['check']}: **{c['status']}**")
    lines += ["", "## Seed values outside our 95 % interval", ""]
    for n in names:
        seed = SEED_Q.get(n)
        for i, b in enumerate(("c", "v")):
            ci = sc[n].q["q_%s_ci" % b]
            if seed and np.all(np.isfinite(ci)) and not ci[0] <= seed[i] <= ci[1]:
                lines.append(f"- {n} q_{b}: seed {seed[i]:.2f} outside "
                             f"[{ci[0]:.3f}, {ci[1]:.3f}]")
    lines += ["", f"## Rearrangement steps (flipped > {REARRANGE_FLIP_FRACTION:g} or CV+VC > "
              f"{REARRANGE_CROSS_FRACTION:g} of the edges, or b_v <= 0; excluded from all "
              f"fits)", "",
              "| scene | sample | phi - phi_J | dphi | gamma | CC/VV/CV/VC | flipped | b_v | v_v |",
              "|---|---|---|---|---|---|---|---|---|"]
    for n in names:
        for r in sc[n].rearranging:
            lines.append(f"| {n} | {r['sample']} | {r['delta']:.1e} | {r['dphi']:.0e} | "
                         f"{r['gamma']:.3g} | {'/'.join(map(str, r['counts']))} | "
                         f"{r['n_flipped']} | {r['b_v']:.3g} | {r['v_v']:.3g} |")
    md = os.path.join(outdir, stem + ".md")
    atomic_write_text(md, "\n".join(lines) + "\n")
    # csv: one row per scene and quantity
    rows = [["label", "scene", "quantity", "value", "ci_low", "ci_high", "seed"]]
    for n in names:
        a = sc[n]
        for i, b in enumerate(("c", "v")):
            ci = a.q["q_%s_ci" % b]
            seed = SEED_Q.get(n)
            rows.append([label, n, "q_" + b, a.q["q_" + b], ci[0], ci[1],
                         seed[i] if seed else ""])
        for k in ("A_c", "B_c", "B_v", "B_a", "V_c", "V_v", "A_v"):
            ci = a.scaling[k + "_ci"]
            seed = SEED_AMPLITUDES.get(n, {}).get(k, "")
            rows.append([label, n, k, a.scaling[k], ci[0], ci[1], seed])
        for k in ("phi_j", "A"):
            ci = a.jamming[k + "_ci"]
            rows.append([label, n, k, a.jamming[k], ci[0], ci[1], ""])
    csvp = os.path.join(outdir, stem + ".csv")
    import io

    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    atomic_write_text(csvp, buf.getvalue())
    # JSON summary and timing
    summary = {"label": label, "design": design.to_dict(),
               "scenes": {n: sc[n].summary() for n in names},
               "checks": table2_checks(analysis), "timing": analysis["timing"],
               "task_wall_s": analysis["task_wall_s"]}
    js = os.path.join(outdir, "analysis.json")
    atomic_write_text(js, json.dumps(summary, indent=1, default=_json_default))
    tm = os.path.join(outdir, "timing.md")
    t = analysis["timing"]
    tl = [f"# Run time per stage ({label} run)", "", "| stage | seconds (summed over tasks) |",
          "|---|---|"]
    for k in ("prepare_s", "compress_s", "triangulate_s", "fit_s"):
        tl.append(f"| {k[:-2]} | {t.get(k, 0.0):.1f} |")
    tl.append(f"| total of stages | {sum(t.values()):.1f} |")
    tl += ["", "Task wall time by kind (includes serialisation):", ""]
    for k, v in analysis["task_wall_s"].items():
        tl.append(f"- {k}: {v:.1f} s")
    atomic_write_text(tm, "\n".join(tl) + "\n")
    return {"md": md, "csv": csvp, "json": js, "timing": tm}


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if dataclasses.is_dataclass(o):
        return {k: v for k, v in dataclasses.asdict(o).items()
                if not isinstance(v, np.ndarray)}
    return str(o)
