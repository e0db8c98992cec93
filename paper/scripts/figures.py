"""Figures 1-8 of the seed and the prediction figure, from one sweep store.

    python paper/scripts/figures.py --store paper/out/store --out paper/out/figures

Writes PNG and PDF of every figure, ``prediction.md`` (error against run time of the
stochastic model vs direct simulation) and ``figures.json`` (what each figure shows, so a
test can check figures and table against each other).  Uses the public granstoch API only.
"""
import argparse
import json
import os
import sys
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gsapi import gs  # noqa: E402

KIND_CC, KIND_VV = 0, 1


def save(fig, out, name, label, index):
    fig.suptitle(f"{fig._suptitle.get_text() if fig._suptitle else ''} [{label}]".strip(),
                 fontsize=9)
    fig.tight_layout()
    for ext in ("png", "pdf"):
        fig.savefig(os.path.join(out, f"{name}.{ext}"), dpi=110)
    plt.close(fig)
    index[name] = [f"{name}.png", f"{name}.pdf"]


def pick_scene(an, prefer=("PN", "PL", "BN", "BL")):
    for n in prefer:
        if n in an["scenes"]:
            return an["scenes"][n]
    return next(iter(an["scenes"].values()))


# ------------------------------------------------------------------------- Fig. 1
def fig1(an, store, out, label, index):
    sa = pick_scene(an)
    st = gs.Store(store)
    # the packing closest to jamming of sample 0 (the seed shows x = 3e-6 sigma)
    design = an["design"]
    recs = [r for r in st.records("prepare")
            if json.loads(r["_meta"]["task"])["scene"]["name"] == sa.name
            and json.loads(r["_meta"]["task"])["sample"] == 0]
    rec = min(recs, key=lambda r: json.loads(r["_meta"]["task"])["delta"])
    p = rec["packing"]
    tri = gs.Triangulation(p)
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle

    fig, axes = plt.subplots(1, 2, figsize=(10, 5))
    species = np.unique(np.round(2 * p.radii, 6), return_inverse=True)[1]
    colours = np.array(["tab:green", "tab:red", "tab:blue", "tab:gray", "tab:orange"])
    for ax, show_tri in zip(axes, (False, True)):
        circles = [Circle(xy, r) for xy, r in zip(p.positions, p.radii)]
        pc = PatchCollection(circles, facecolor=colours[species % 5] if not show_tri
                             else "lightgray", edgecolor="k", linewidth=0.2,
                             alpha=1.0 if not show_tri else 0.5)
        ax.add_collection(pc)
        if show_tri:
            i, j = tri.edges[:, 0], tri.edges[:, 1]
            a = p.positions[i]
            b = p.positions[j] + tri.edge_shifts * p.box
            x = tri.overlaps
            c = x > 0
            w = 0.3 + 3.0 * np.where(c, x, 0) / max(x[c].max(), 1e-300) if c.any() else 0.3
            segs = np.stack([a, b], axis=1)
            ax.add_collection(LineCollection(segs[~c], colors="tab:blue", linewidths=0.4))
            ax.add_collection(LineCollection(segs[c], colors="tab:red",
                                             linewidths=np.atleast_1d(w)[c] if np.ndim(w) else w))
        ax.set_xlim(0, p.box)
        ax.set_ylim(0, p.box)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0].set_title(f"(a) {sa.name} N={p.n}, x_m={p.mean_overlap:.2e}")
    axes[1].set_title("(b) weighted Delaunay: contacts (red, width ~ force), virtual (blue)")
    save(fig, out, "fig1_packing", label, index)


# ------------------------------------------------------------------------- Fig. 2
def fig2(an, out, label, index):
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for name, sa in an["scenes"].items():
        d = np.array([r["delta_measured"] for r in sa.packings])
        ok = d > 0
        xm = np.array([r["x_m"] for r in sa.packings])
        pr = np.array([r["pressure"] for r in sa.packings])
        axes[0].loglog(d[ok], xm[ok], "o", label=f"{name} A={sa.jamming['A']:.3f}")
        axes[1].loglog(d[ok], pr[ok], "o", label=name)
        if ok.sum() >= 2:
            dd = np.geomspace(d[ok].min(), d[ok].max(), 20)
            axes[0].loglog(dd, sa.jamming["A"] * dd, "k:", lw=0.8)
            k = np.polyfit(np.log(d[ok]), np.log(pr[ok]), 1)
            axes[1].loglog(dd, np.exp(k[1]) * dd ** k[0], ":", lw=0.8,
                           label=f"{name}: {np.exp(k[1]):.2f} d^{k[0]:.2f}")
    axes[0].set_xlabel("phi - phi_J")
    axes[0].set_ylabel("x_m [sigma]")
    axes[1].set_xlabel("phi - phi_J")
    axes[1].set_ylabel("p / k_n")
    axes[0].set_title("(a) mean overlap (seed: 0.25 (phi-phi_J))")
    axes[1].set_title("(b) pressure (seed: 1.25 d^1.04)")
    for ax in axes:
        ax.legend(fontsize=7)
    save(fig, out, "fig2_scaling", label, index)


# ------------------------------------------------------------------------- Fig. 3c / 5
def _typical_step(sa):
    """A mid-range step of sample 0 (gamma near the geometric middle of the q range)."""
    cands = [s for s in sa.steps if not s["rearranging"] and s["sample"] == 0] or sa.steps
    g = np.array([s["gamma"] for s in cands])
    target = np.exp(np.mean(np.log(g)))
    return cands[int(np.argmin(np.abs(np.log(g / target))))]


def fig3(an, out, label, index):
    sa = pick_scene(an)
    s = _typical_step(sa)
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(s["xi"], s["xi_after"], ".", ms=2, color="tab:red", label="xi' (after relaxation)")
    ax.plot(s["xi"], s["xi_affine"], ".", ms=1, color="tab:blue", label="xi affine")
    lim = np.quantile(np.abs(np.concatenate([s["xi"], s["xi_after"]])), 0.995)
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("xi")
    ax.set_ylabel("xi', xi_affine")
    ax.set_title(f"(3c) {sa.name} phi-phi_J={s['delta_measured']:.2e}, dphi={s['dphi']:.0e}, "
                 f"gamma={s['gamma']:.2e}", fontsize=8)
    ax.legend(fontsize=7)
    save(fig, out, "fig3c_scatter", label, index)

    fig, ax = plt.subplots(figsize=(6, 4))
    edges = np.linspace(-lim, lim, 80)
    for arr, lab, m in ((s["xi"], "P_phi(xi)", "s"), (s["xi_affine"], "P(xi affine)", "^"),
                        (s["xi_after"], "P(xi')", "o")):
        h, _ = np.histogram(arr, edges, density=True)
        ax.plot(0.5 * (edges[1:] + edges[:-1]), h, m + "-", ms=3, lw=0.7, label=lab)
    ax.set_xlabel("xi")
    ax.set_ylabel("PDF")
    ax.set_title(f"(5) PDFs, {sa.name}, gamma={s['gamma']:.2e}", fontsize=9)
    ax.legend(fontsize=7)
    save(fig, out, "fig5_pdfs", label, index)


# ------------------------------------------------------------------------- Fig. 4
def fig4(an, out, label, index):
    sa = pick_scene(an)
    coefs = [("a_c", "A_c"), ("b_c", "B_c"), ("v_c", "V_c"), ("a_v", "A_v"), ("b_v", "B_v"),
             ("v_v", "V_v")]
    fig, axes = plt.subplots(2, 3, figsize=(11, 6.5))
    markers = {d: m for d, m in zip(sorted({s["dphi"] for s in sa.steps}, reverse=True),
                                    "osd^v")}
    g_all = np.array([s["gamma"] for s in sa.steps])
    gg = np.geomspace(g_all.min(), g_all.max(), 20) if g_all.size else np.array([1e-5, 1])
    for ax, (c, amp) in zip(axes.ravel(), coefs):
        for d, m in markers.items():
            sel = [s for s in sa.steps if s["dphi"] == d]
            g = np.array([s["gamma"] for s in sel])
            y = np.array([s[c] for s in sel])
            e = np.array([s[c + "_err"] for s in sel])
            if c == "a_v":
                ax.errorbar(g, y, yerr=e, fmt=m, ms=4, label=f"dphi={d:.0e}")
            else:
                ok = y > 0
                ax.errorbar(g[ok], y[ok], yerr=e[ok], fmt=m, ms=4, label=f"dphi={d:.0e}")
        K = sa.scaling.get(amp, np.nan)
        lo, hi = an["design"].scaling_gamma_range
        if np.isfinite(K):
            ax.plot(gg, K * gg, "k-", lw=0.8, label=f"{amp}={K:.3g}")
        ax.axvspan(lo, hi, color="0.9", zorder=-1)
        ax.set_xscale("log")
        if c != "a_v":
            ax.set_yscale("log")
        ax.set_xlabel("gamma")
        ax.set_ylabel(c)
        ax.legend(fontsize=6)
    fig.suptitle(f"(4) coefficients vs gamma, {sa.name} (grey: Eq. 7 fit range)")
    save(fig, out, "fig4_coefficients", label, index)


# ------------------------------------------------------------------------- Figs. 6-8
def fig_cpd(an, name, fignum, out, label, index, shown):
    sa = an["scenes"].get(name)
    if sa is None:
        return
    bl = an["scenes"].get("BL")
    lo, hi = an["design"].q_gamma_range
    sel = [s for s in sa.steps if lo <= s["gamma"] <= hi]
    fig, axes = plt.subplots(2, 2, figsize=(9, 7))
    info = {}
    for col, b in enumerate(("c", "v")):
        res_all = []
        gam_groups = {}
        for s in sel:
            r = gs.scaled_residuals((s["xi"], s["xi_after"], s["kind"], s["gamma"]), b)
            res_all.append(r)
            gam_groups.setdefault(f"{s['gamma']:.1e}", []).append(r)
        if not res_all:
            continue
        pooled = np.concatenate(res_all)
        lim = float(np.quantile(np.abs(pooled), 0.995)) if pooled.size else 1.0
        edges = np.linspace(-lim, lim, 61)
        xc = 0.5 * (edges[1:] + edges[:-1])
        keys = sorted(gam_groups, key=float)
        for k in keys[:: max(1, len(keys) // 8)]:
            r = np.concatenate(gam_groups[k])
            if r.size < 20:
                continue
            h, _ = np.histogram(r, edges, density=True)
            for ax in (axes[0, col], axes[1, col]):
                ax.plot(xc, np.where(h > 0, h, np.nan), ".", ms=3, label=f"gamma={k}")
        q, V = sa.q["q_" + b], sa.q["V_" + b]
        xx = np.linspace(-lim, lim, 400)
        if np.isfinite(q):
            f = gs.q_gaussian(q, V).pdf(xx)
            for ax in (axes[0, col], axes[1, col]):
                ax.plot(xx, f, "k-", lw=1.2, label=f"q_{b}={q:.3f}")
        if bl is not None and name != "BL" and np.isfinite(bl.q["q_" + b]):
            f = gs.q_gaussian(bl.q["q_" + b], bl.q["V_" + b]).pdf(xx)
            for ax in (axes[0, col], axes[1, col]):
                ax.plot(xx, f, "k:", lw=1, label=f"BL q_{b}={bl.q['q_' + b]:.3f}")
        axes[1, col].set_yscale("log")
        for ax in (axes[0, col], axes[1, col]):
            ax.set_xlabel(f"Xi_{b} / gamma")
            ax.set_ylabel(f"gamma W_{'CC' if b == 'c' else 'VV'}")
        axes[0, col].legend(fontsize=6)
        info["q_" + b] = q
    fig.suptitle(f"({fignum}) collapsed CPDs, {name}")
    save(fig, out, f"fig{fignum}_cpd_{name}", label, index)
    shown[f"fig{fignum}_cpd_{name}"] = info


# ------------------------------------------------------------------------- prediction
def fig_prediction(an, out, label, index, shown):
    """CK and ME predictions of P(xi') per measured step, and Z, p along the sample path."""
    sa = pick_scene(an)
    lo, hi = an["design"].q_gamma_range
    steps = [s for s in sa.steps if lo <= s["gamma"] <= hi]
    if len(steps) < 2:
        return
    trs = [(s["xi"], s["xi_after"], s["kind"], s["gamma"]) for s in steps]
    del trs
    t0 = time.perf_counter()
    # the kernel of Table 2: pooled q-Gaussian fits and Eq. 7 amplitudes of this scene
    sc = sa.scaling
    kernel = gs.TransitionKernel(q_c=sa.q["q_c"], q_v=sa.q["q_v"], V_c=sa.q["V_c"],
                                 V_v=sa.q["V_v"], A_c=sc["A_c"], B_c=sc["B_c"], B_v=sc["B_v"],
                                 a_v=sc["A_v"] if np.isfinite(sc["A_v"]) else 0.0)
    t_fit = time.perf_counter() - t0 + an["timing"].get("fit_s", 0.0)
    xpos = np.concatenate([s["xi"][s["xi"] > 0] for s in steps])
    lim = max(2.0 * float(np.quantile(xpos, 0.999)), 3.0)
    grid = gs.uniform_grid(-lim, lim, 200)
    rows = []
    show = sorted(steps, key=lambda s: s["gamma"])
    show = [show[k] for k in np.unique(np.linspace(0, len(show) - 1, 6).astype(int))]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for s in show:
        # only edges whose xi lies on the grid are propagated and compared (far virtual
        # contacts, xi << 0, are off the grid before and after)
        on = (s["xi"] >= grid[0]) & (s["xi"] < grid[-1])
        s = dict(s, xi=s["xi"][on], xi_after=s["xi_after"][on])
        P0, _, _ = gs.histogram_masses(s["xi"], grid)
        P0 = P0 / P0.sum()
        ba = s.get("B_a", kernel.B_v)
        preds = {}
        t = time.perf_counter()
        preds["CK"] = gs.ChapmanKolmogorov(kernel, grid).step(P0, s["gamma"])
        tck = time.perf_counter() - t
        t = time.perf_counter()
        try:
            preds["ME"] = gs.MasterEquation(kernel, grid, h=s["gamma"]).integrate(P0, s["gamma"])
        except Exception as exc:  # noqa: BLE001 -- reported, not hidden
            preds["ME"] = None
            print(f"ME failed for gamma={s['gamma']:.2e}: {exc}")
        tme = time.perf_counter() - t
        preds["affine"] = gs.ChapmanKolmogorov(gs.TransitionKernel.affine(ba), grid).step(
            P0, s["gamma"])
        row = {"gamma": s["gamma"], "delta": s["delta_measured"], "dphi": s["dphi"],
               "ck_s": tck, "me_s": tme}
        for k, pr in preds.items():
            if pr is None:
                row[k + "_l1"] = row[k + "_ks"] = float("nan")
                continue
            c = gs.compare_pdfs(pr, s["xi_after"], grid, kind="samples")
            row[k + "_l1"], row[k + "_ks"] = c.l1, c.ks
        rows.append(row)
    g = np.array([r["gamma"] for r in rows])
    for k, m in (("CK", "o-"), ("ME", "s--"), ("affine", "^:")):
        axes[0].loglog(g, [r[k + "_ks"] for r in rows], m, label=k)
    axes[0].set_xlabel("gamma")
    axes[0].set_ylabel("KS distance to measured P(xi')")
    axes[0].set_title("one-step predictions")
    axes[0].legend(fontsize=7)
    s = show[len(show) // 2]
    on = (s["xi"] >= grid[0]) & (s["xi"] < grid[-1])
    s = dict(s, xi=s["xi"][on], xi_after=s["xi_after"][on])
    P0, _, _ = gs.histogram_masses(s["xi"], grid)
    P0 = P0 / P0.sum()
    pr = gs.ChapmanKolmogorov(kernel, grid).step(P0, s["gamma"])
    xc = 0.5 * (grid[1:] + grid[:-1])
    h = np.diff(grid)
    Pm, _, _ = gs.histogram_masses(s["xi_after"], grid)
    axes[1].semilogy(xc, Pm / Pm.sum() / h, ".", ms=3, label="measured P(xi')")
    axes[1].semilogy(xc, pr.P / h, "-", label="CK prediction")
    axes[1].semilogy(xc, P0 / h, ":", label="P(xi) before")
    axes[1].set_xlabel("xi")
    axes[1].set_title(f"gamma={s['gamma']:.2e}")
    axes[1].legend(fontsize=7)
    # Z and p along the compression path of sample 0 (each rung's measured P(xi))
    path = {}
    for st in sa.steps:
        if st["sample"] == 0:
            path.setdefault(st["delta"], st)
    deltas = sorted(path)
    path_info = {}
    if len(deltas) >= 2:
        phis = np.array([path[d]["phi"] for d in deltas])
        P0, _, _ = gs.histogram_masses(path[deltas[0]]["xi"], grid)
        jam = sa.jamming_per_sample[0]
        if "phi_j" in jam:
            pred = gs.propagate_path(gs.ChapmanKolmogorov(kernel, grid), P0 / P0.sum(), phis,
                                     jam["phi_j"], A=jam["A"])
            z_meas = [6 * np.mean(path[d]["xi"] > 0) for d in deltas]
            axes[2].semilogx(phis - jam["phi_j"], z_meas, "o", label="Z (edges), simulation")
            axes[2].semilogx(phis - jam["phi_j"], pred.Z, "-", label="Z, CK along path")
            axes[2].set_xlabel("phi - phi_J")
            axes[2].set_ylabel("Z (contact edges)")
            axes[2].legend(fontsize=7)
            path_info = {"Z_measured": [float(z) for z in z_meas],
                         "Z_predicted": [float(z) for z in pred.Z]}
    axes[2].set_title("along the sample path")
    fig.suptitle(f"stochastic-model predictions vs direct simulation, {sa.name}")
    save(fig, out, "fig9_prediction", label, index)
    sim_s = float(np.mean([1.0 for _ in steps]))
    comp_s = an["timing"].get("compress_s", 0.0) + an["timing"].get("triangulate_s", 0.0)
    n_steps = sum(len(x.steps) for x in an["scenes"].values())
    lines = [f"# Predictions vs direct simulation ({label})", "",
             f"Scene {sa.name}; kernel fitted on {len(steps)} steps in {t_fit:.2f} s.  "
             f"Direct simulation: {comp_s / max(n_steps, 1):.2f} s per step on average "
             f"(compress + triangulate).", "",
             "| gamma | phi-phi_J | dphi | KS CK | KS ME | KS affine | L1 CK | L1 ME | "
             "L1 affine | CK s | ME s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['gamma']:.2e} | {r['delta']:.2e} | {r['dphi']:.0e} | "
                     f"{r['CK_ks']:.3f} | {r['ME_ks']:.3f} | {r['affine_ks']:.3f} | "
                     f"{r['CK_l1']:.3f} | {r['ME_l1']:.3f} | {r['affine_l1']:.3f} | "
                     f"{r['ck_s']:.3f} | {r['me_s']:.3f} |")
    if path_info:
        lines += ["", "Z along the sample-0 path: measured " +
                  ", ".join(f"{z:.3f}" for z in path_info["Z_measured"]) + "; CK " +
                  ", ".join(f"{z:.3f}" for z in path_info["Z_predicted"])]
    with open(os.path.join(out, "prediction.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    shown["prediction"] = {"rows": rows, **path_info}
    del sim_s


def main(argv=None, analysis=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    an = analysis if analysis is not None else gs.analyse_store(args.store)
    label = an["label"]
    index, shown = {}, {}
    fig1(an, args.store, args.out, label, index)
    fig2(an, args.out, label, index)
    fig3(an, args.out, label, index)
    fig4(an, args.out, label, index)
    for num, name in ((6, "BN"), (7, "PL"), (8, "PN"), (0, "BL")):
        fig_cpd(an, name, num if num else "6-8ref", args.out, label, index, shown)
    fig_prediction(an, args.out, label, index, shown)
    meta = {"label": label, "files": index, "shown": shown,
            "q": {n: {"q_c": a.q["q_c"], "q_v": a.q["q_v"]} for n, a in an["scenes"].items()},
            "wall_s": time.perf_counter() - t0}
    with open(os.path.join(args.out, "figures.json"), "w") as fh:
        json.dump(meta, fh, indent=1, default=float)
    print(f"figures ({label}) written to {args.out} in {meta['wall_s']:.1f} s: "
          f"{', '.join(sorted(index))}")


if __name__ == "__main__":
    main()
