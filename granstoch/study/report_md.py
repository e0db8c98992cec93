"""The Markdown sections of Table 2 (used by :mod:`granstoch.study.report`)."""

from __future__ import annotations

import math
from typing import Any, Iterable, List, Optional

import numpy as np

from .design import PAPER_AMPLITUDES, PAPER_JAMMING, PAPER_Q

__all__ = ["table2_markdown", "table2_checks", "completeness_of"]

BRANCH_NAMES = {"c": "CC (contacts)", "v": "VV (virtual contacts)"}


def _fmt(v: Any, ci: Optional[Iterable[float]] = None, digits: int = 3) -> str:
    if v is None or isinstance(v, str) or not np.isfinite(v):
        return "n/a"
    s = f"{v:.{digits}f}"
    if ci is not None:
        ci = tuple(ci)
        if all(np.isfinite(ci)):
            s += f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
    return s


def _p(p: float) -> str:
    return "n/a" if not math.isfinite(p) else (f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}")


def _names(analysis: Any) -> List[str]:
    sc = analysis["scenes"]
    return [s.name for s in analysis["design"].scenes if s.name in sc]


def completeness_of(analysis: Any, completeness: Optional[dict] = None) -> dict:
    """The completeness record to report: ``completeness`` if given, else the analysis'."""
    own = dict(analysis.get("completeness") or {}) if hasattr(analysis, "get") else {}
    if completeness is not None:
        own.update(completeness)
    return own


# ------------------------------------------------------------------------ sections
def _header(analysis: Any, completeness: dict) -> List[str]:
    design, cfg, label = analysis["design"], analysis["config"], analysis["label"]
    lines = [f"# Table 2 ({label} run)", ""]
    if label != "FULL":
        lines += [f"**{label}: not the full scale of Saitoh, Magnanimo and Luding's study "
                  f"(reduced N, samples or a different protocol). Do not quote these "
                  f"numbers as a reproduction.**", ""]
    if completeness.get("complete") is False:
        miss = ", ".join(f"{k} {v}" for k, v in sorted(completeness.get("missing", {}).items()))
        lines += [f"**INCOMPLETE: {completeness.get('present', '?')} of "
                  f"{completeness.get('expected', '?')} tasks of the design are in the store"
                  + (f" (missing: {miss})" if miss else "") + "; the numbers below use "
                  "only what is there.**", ""]
    elif completeness.get("complete"):
        lines += [f"Complete: all {completeness.get('expected', '?')} tasks of the design "
                  f"are in the store.", ""]
    scenes = ", ".join(f"{s.name} (N={s.n}, mu={s.mu}, tol={s.tol:g})" for s in design.scenes)
    lo, hi = cfg.q_gamma_range
    slo, shi = cfg.scaling_gamma_range
    lines += [
        f"Design {label}: scenes {scenes}; {design.samples} independent samples; "
        f"phi - phi_J in {list(design.deltas)}; dphi in {list(design.dphis)}; "
        f"path = {design.path}.",
        f"q on the kept steps with {lo:g} <= gamma <= {hi:g}; Eq. 7 on {slo:g} <= gamma <= "
        f"{shi:g}.  Step selection (every excluded step is listed at the end): flipped > "
        f"{cfg.max_flip_fraction:g} or CV+VC > {cfg.max_cross_fraction:g} of the edges"
        + (", b_v <= 0" if cfg.require_positive_b_v else "") +
        f"; linear response in dphi: largest displacement / dphi > "
        f"{cfg.max_displacement_ratio:g} x, or v_s / gamma > {cfg.max_width_ratio:g} x the "
        f"smallest among the steps of the same packing; v_s / gamma > "
        f"{cfg.max_sample_width_ratio:g} x the median over all samples at the same "
        f"phi - phi_J.  Intervals: {cfg.level:.0%} t "
        f"intervals over independent samples (n/a with one sample).", ""]
    return lines


def _headline(analysis: Any) -> List[str]:
    sc, names = analysis["scenes"], _names(analysis)
    lines = ["## q-indices: headline", "",
             "Per-step maximum-likelihood q-Gaussian fits of Xi_s/gamma; each sample's "
             "median over its steps; mean over samples [95 % t interval over samples]; "
             "beside the paper's value.", "",
             "| s | " + " | ".join(f"q_s^{n} (ours) | paper" for n in names) + " |",
             "|---|" + "---|---|" * len(names)]
    for i, b in enumerate(("c", "v")):
        row = [b]
        for n in names:
            h = sc[n].estimates[b].headline
            row.append(_fmt(h.mean, h.ci) + f" (n={h.n})")
            row.append(f"{PAPER_Q[n][i]:.2f}" if n in PAPER_Q else "-")
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", _why_headline(analysis), ""]
    return lines


def _why_headline(analysis: Any) -> str:
    tested = rejected = 0
    for sa in analysis["scenes"].values():
        for e in sa.estimates.values():
            h = e.collapse.holds()
            tested += h is not None
            rejected += h is False
    return ("Why this is the headline: the paper pools Xi_s/gamma over all steps, which "
            "assumes that the scale of Xi_s/gamma is the same at every phi - phi_J (the "
            "collapse of Eq. 7).  A pool of distributions with different scales has fatter "
            "tails than each of them, so its q is biased upwards; the per-step fit measures "
            "the distribution one step actually has, and the spread between independent "
            "samples gives its interval.  Here the collapse test below rejects equal "
            f"scales (p < 0.05) for {rejected} of {tested} tested scene-branches.")


def _estimators(analysis: Any) -> List[str]:
    sc = analysis["scenes"]
    lines = ["## Every estimate of q_s", "",
             "Pools: one fit over all samples; interval from the same pool fitted per "
             "sample.  The shape pool divides each step by its own fitted scale first.", "",
             "| scene | s | headline (per-step) | shape pool | paper's pool of Xi/gamma "
             "(the paper's method) | paper | steps | edges pooled |",
             "|---|---|---|---|---|---|---|---|"]
    for n in _names(analysis):
        for i, b in enumerate(("c", "v")):
            e = sc[n].estimates[b]
            sp, pp = e.shape_pool, e.paper_pool
            lines.append(
                f"| {n} | {b} | {_fmt(e.headline.mean, e.headline.ci)} | "
                f"{_fmt(sp.q if sp else None, e.shape_pool_samples.ci)} | "
                f"{_fmt(pp.q if pp else None, e.paper_pool_samples.ci)} | "
                f"{PAPER_Q[n][i] if n in PAPER_Q else '-'} | {e.n_steps} | {e.n_edges} |")
    return lines + [""]


def _collapse_rows(name: str, b: str, diag: Any) -> List[str]:
    return [f"| {name} | {b} | {r.delta:.1e} | {r.delta_measured:.2e} | "
            f"{', '.join(f'{g:.1e}' for g in r.gammas)} | {r.n_steps} | "
            f"{_fmt(r.V.mean, r.V.ci)} | {_fmt(r.q.mean, r.q.ci)} |" for r in diag.rows]


def _collapse(analysis: Any) -> List[str]:
    sc, cfg = analysis["scenes"], analysis["config"]
    head = ("| scene | s | phi - phi_J nominal | measured | gammas | steps | scale V_s of "
            "Xi_s/gamma | q_s |", "|---|---|---|---|---|---|---|---|")
    lines = ["## Collapse diagnostic: per-step scales against phi - phi_J", "",
             f"Over the kept steps with {cfg.q_gamma_range[0]:g} <= gamma <= "
             f"{cfg.q_gamma_range[1]:g} (the steps the pools mix).  V_s and q_s: each "
             "sample's median over its steps at that distance; over samples V_s is a "
             "geometric mean [95 % t interval of ln V_s], q_s a mean [95 % t interval].  "
             "Eq. 7 assumes V_s is the same at every distance.", "", *head]
    tests = []
    for n in _names(analysis):
        for b in ("c", "v"):
            d = sc[n].estimates[b].collapse
            lines += _collapse_rows(n, b, d)
            verdict = {True: "equal scales not rejected", False: "equal scales REJECTED",
                       None: "not tested"}[d.holds()]
            tests.append(f"- {n} {BRANCH_NAMES[b]}: {d.test}, {len(d.rows)} distances, "
                         f"p = {_p(d.p_value)} (one-way ANOVA of ln V_s: "
                         f"p = {_p(d.anova_log_p)}); largest / smallest scale "
                         f"{_fmt(d.ratio, digits=2)}: {verdict}")
    lines += ["", *tests, "", f"### Per distance, every kept step with gamma <= "
              f"{cfg.wide_gamma_max:g}", "", *head]
    for n in _names(analysis):
        for b in ("c", "v"):
            lines += _collapse_rows(n, b, sc[n].per_distance[b])
    return lines + [""]


def _scaling(analysis: Any) -> List[str]:
    sc = analysis["scenes"]
    lines = ["## Scaling amplitudes (Eq. 7) and jamming", "",
             "| scene | A_c | B_c | B_v | B_a (affine) | V_c | V_v | A_v | steps | phi_J | A |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in _names(analysis):
        a = sc[n]
        s = a.scaling
        row = [n] + [_fmt(s[k], s[k + "_ci"]) for k in ("A_c", "B_c", "B_v", "B_a", "V_c",
                                                       "V_v", "A_v")]
        row += [str(s["n_steps"]), _fmt(a.jamming["phi_j"], a.jamming["phi_j_ci"], 5),
                _fmt(a.jamming["A"], a.jamming["A_ci"])]
        lines.append("| " + " | ".join(row) + " |")
        p = PAPER_AMPLITUDES.get(n)
        if p:
            lines.append(f"| {n} (paper) | " + " | ".join(
                f"{p[k]:.2f}" for k in ("A_c", "B_c", "B_v")) + " | - | " + " | ".join(
                f"{p[k]:.2f}" for k in ("V_c", "V_v"))
                + f" | ~0 | | {PAPER_JAMMING['phi_j']} (PL) | {PAPER_JAMMING['A']} (PL) |")
    lines += ["", "V_s here is the amplitude of the standard deviation v_s (Eq. 7), not the "
              "q-Gaussian scale.  B_a = <D>_VV (phi - phi_J) / (2 phi x_bar) is the affine VV "
              "offset per gamma (Eqs. 4-5): B_v < B_a means the relaxation pulls virtual "
              "contacts back against the affine push.", ""]
    return lines


def _consistency(analysis: Any) -> List[str]:
    lines = ["## Consistency checks of the measurement", "",
             "| scene | max rel. (mean VV shift of xi_affine - xi)/gamma vs B_a | max rel. "
             "x_bar vs x_m(before) | gamma rel. error from phi_J (median / max) | excluded "
             "steps |", "|---|---|---|---|---|"]
    for n in _names(analysis):
        c = analysis["scenes"][n].checks
        lines.append(f"| {n} | {c['affine_shift_rel_err_max']:.1e} | "
                     f"{c['x_bar_vs_x_m_before_rel_err_max']:.1e} | "
                     f"{c['gamma_rel_err_from_phi_j_median']:.2g} / "
                     f"{c['gamma_rel_err_from_phi_j_max']:.2g} | "
                     f"{c['n_excluded']} of {c['n_steps']} |")
    return lines + [""]


def table2_checks(analysis: Any) -> List[dict]:
    """The qualitative conclusions of the paper's Table 2, evaluated on our headline q's.

    Returns
    -------
    list of dict
        Per conclusion: ``check`` (text), ``status``; when measured also ``holds``,
        ``significant`` (95 % intervals disjoint) and ``values``.
    """
    sc = analysis["scenes"]
    out = []
    for text, (n1, b1), op, (n2, b2) in [
            ("friction narrows CC tails: q_c^BN < q_c^BL", ("BN", "c"), "<", ("BL", "c")),
            ("friction narrows VV tails: q_v^BN < q_v^BL", ("BN", "v"), "<", ("BL", "v")),
            ("poly-dispersity widens CC tails: q_c^PL > q_c^BL", ("PL", "c"), ">", ("BL", "c")),
            ("poly-dispersity widens VV tails: q_v^PL > q_v^BL", ("PL", "v"), ">", ("BL", "v")),
            ("friction beats poly-dispersity for VV: q_v^PN < q_v^BL", ("PN", "v"), "<",
             ("BL", "v"))]:
        h1 = sc[n1].estimates[b1].headline if n1 in sc else None
        h2 = sc[n2].estimates[b2].headline if n2 in sc else None
        if h1 is None or h2 is None or not (np.isfinite(h1.mean) and np.isfinite(h2.mean)):
            out.append({"check": text, "status": "not measured"})
            continue
        holds = h1.mean < h2.mean if op == "<" else h1.mean > h2.mean
        sig = bool(np.all(np.isfinite(h1.ci)) and np.all(np.isfinite(h2.ci))
                   and (h1.ci[1] < h2.ci[0] or h2.ci[1] < h1.ci[0]))
        status = ("holds" if holds else "FAILS") + (" (CIs disjoint)" if sig else
                                                     " (not resolved: CIs overlap)")
        out.append({"check": text, "status": status, "holds": bool(holds),
                    "significant": sig, "values": (h1.mean, h2.mean)})
    return out


def _conclusions(analysis: Any) -> List[str]:
    lines = ["## The paper's qualitative conclusions, on the headline q's", ""]
    lines += [f"- {c['check']}: **{c['status']}**" for c in table2_checks(analysis)]
    lines += ["", "## The paper's values outside our 95 % intervals", ""]
    for n in _names(analysis):
        if n not in PAPER_Q:
            continue
        for i, b in enumerate(("c", "v")):
            e, pv = analysis["scenes"][n].estimates[b], PAPER_Q[n][i]
            for what, summ in (("headline", e.headline),
                               ("paper's-pool (our data pooled as the paper does)",
                                e.paper_pool_samples)):
                ci = summ.ci
                if np.all(np.isfinite(ci)) and not ci[0] <= pv <= ci[1]:
                    lines.append(f"- {n} q_{b}: paper {pv:.2f} outside the {what} interval "
                                 f"[{ci[0]:.3f}, {ci[1]:.3f}]")
    return lines + [""]


def _excluded(analysis: Any) -> List[str]:
    lines = ["## Excluded steps (not in any fit), with the reason", "",
             "| scene | sample | phi - phi_J | dphi | gamma | CC/VV/CV/VC | flipped | "
             "largest displacement | b_v | reason |", "|---|---|---|---|---|---|---|---|---|---|"]
    for n in _names(analysis):
        for r in analysis["scenes"][n].rearranging:
            c = r["counts"]
            lines.append(f"| {n} | {r['sample']} | {r['delta']:.1e} | {r['dphi']:.0e} | "
                         f"{r['gamma']:.3g} | {c['CC']}/{c['VV']}/{c['CV']}/{c['VC']} | "
                         f"{r['n_flipped']} | {r['max_displacement']:.2e} | {r['b_v']:.3g} | "
                         f"{r['reason']} |")
    return lines + [""]


def table2_markdown(analysis: Any, completeness: Optional[dict] = None) -> str:
    """Table 2 as one Markdown document.

    Parameters
    ----------
    analysis : StudyAnalysis
    completeness : dict, optional
        Overrides the analysis' completeness record (``complete``, ``expected``,
        ``present``, ``missing``).

    Returns
    -------
    str
    """
    lines = _header(analysis, completeness_of(analysis, completeness))
    for section in (_headline, _estimators, _collapse, _scaling, _consistency, _conclusions,
                    _excluded):
        lines += section(analysis)
    return "\n".join(lines).rstrip() + "\n"
