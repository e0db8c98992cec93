"""Figures 1-8 of the seed and the prediction figure, from one sweep store.

    python paper/scripts/figures.py --store paper/out/store --out paper/out/figures

Writes PNG and PDF of every figure, ``prediction.md`` (error against run time of the
stochastic model vs direct simulation) and ``figures.json`` (what each figure shows, so a
test can check figures and table against each other).  Uses the public granstoch API only.
"""
import argparse
import json
import os
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import granstoch as gs  # noqa: E402  (public names only; tests/test_pipeline.py checks)

KIND_CC, KIND_VV = 0, 1


def save(fig, out, name, label, index, title=""):
    """Write PNG + PDF; every figure's title carries the run label (e.g. QUICK)."""
    fig.suptitle(f"{title} [{label}]".strip(), fontsize=9)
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
#: bin width of the scaled-distance histogram whose first peak is g1 (the peak height
#: depends on it: contacts sit at r = 1 - x / (R_i + R_j), a sharp peak near jamming)
G1_BIN = 2e-3


def first_peak_g1(p, r_max=1.5, dr=G1_BIN):
    """First peak height g1 of g(r), r = d_ij / (R_i + R_j), of one periodic packing.

    Pair counts in bins of r divided by the ideal-gas expectation
    (2 pi r dr / L^2) sum_{i<j} (R_i + R_j)^2.
    """
    from scipy.spatial import cKDTree

    x, R, L = np.asarray(p.positions), np.asarray(p.radii), float(p.box)
    tree = cKDTree(np.mod(x, L), boxsize=L)
    pairs = tree.query_pairs(r_max * 2 * R.max(), output_type="ndarray")
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    d -= L * np.round(d / L)
    r = np.hypot(d[:, 0], d[:, 1]) / (R[pairs[:, 0]] + R[pairs[:, 1]])
    edges = np.arange(0.8, r_max + dr / 2, dr)
    h, _ = np.histogram(r, edges)
    rc = 0.5 * (edges[1:] + edges[:-1])
    s1, s2, n = R.sum(), (R * R).sum(), R.size
    ideal = 2 * np.pi * rc * dr / L ** 2 * (n * s2 + s1 * s1 - 2 * s2)
    g = h / ideal
    k = int(np.argmax(g))
    return float(g[k]), float(rc[k])


def fig2(an, store, out, label, index, shown):
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    st = gs.Store(store)
    g1_rows = {}
    for rec in st.records("prepare"):
        t = json.loads(rec["_meta"]["task"])
        name = t["scene"]["name"]
        sa = an["scenes"].get(name)
        if sa is None:
            continue
        jam = {r["sample"]: r for r in sa.jamming_per_sample if "phi_j" in r}
        if t["sample"] not in jam:
            continue
        d = float(rec["phi"]) - jam[t["sample"]]["phi_j"]
        if d > 0:
            g1, r1 = first_peak_g1(rec["packing"])
            g1_rows.setdefault(name, []).append((d, g1, r1))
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
        rows = np.array(sorted(g1_rows.get(name, [])))
        if rows.size:
            axes[2].loglog(rows[:, 0], rows[:, 1], "o", label=name)
            if rows.shape[0] >= 2:
                k = np.polyfit(np.log(rows[:, 0]), np.log(rows[:, 1]), 1)
                dd = np.geomspace(rows[:, 0].min(), rows[:, 0].max(), 20)
                axes[2].loglog(dd, np.exp(k[1]) * dd ** k[0], ":", lw=0.8,
                               label=f"{name}: d^{k[0]:.2f}")
                shown.setdefault("fig2c_g1", {})[name] = {
                    "exponent": float(k[0]), "n": int(rows.shape[0]),
                    "g1_min": float(rows[:, 1].min()), "g1_max": float(rows[:, 1].max())}
    axes[0].set_xlabel("phi - phi_J")
    axes[0].set_ylabel("x_m [sigma]")
    axes[1].set_xlabel("phi - phi_J")
    axes[1].set_ylabel("p / k_n")
    axes[2].set_xlabel("phi - phi_J")
    axes[2].set_ylabel(f"g1 (bin dr = {G1_BIN:g})")
    axes[0].set_title("(a) mean overlap (seed: 0.25 (phi-phi_J))", fontsize=9)
    axes[1].set_title("(b) pressure (seed: 1.25 d^1.04)", fontsize=9)
    axes[2].set_title("(c) first peak of g(r), r = d/(R_i+R_j)", fontsize=9)
    for ax in axes:
        ax.legend(fontsize=7)
    save(fig, out, "fig2_scaling", label, index, title="(2) scaling with phi - phi_J")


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
    save(fig, out, "fig4_coefficients", label, index,
         title=f"(4) coefficients vs gamma, {sa.name} (grey: Eq. 7 fit range)")


# ------------------------------------------------------------------------- Figs. 6-8
def fig_cpd(an, name, fignum, out, label, index, shown):
    sa = an["scenes"].get(name)
    if sa is None:
        return
    bl = an["scenes"].get("BL")
    lo, hi = an["design"].q_gamma_range
    sel = [s for s in sa.steps if lo <= s["gamma"] <= hi and not s["rearranging"]]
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
    lo_, hi_ = an["design"].q_gamma_range
    save(fig, out, f"fig{fignum}_cpd_{name}", label, index,
         title=f"({fignum}) collapsed CPDs, {name}, {lo_:g} <= gamma <= {hi_:g}, "
               f"rearrangement steps excluded")
    shown[f"fig{fignum}_cpd_{name}"] = info


# ------------------------------------------------------------------------- prediction
#: CK / ME sub-steps per rung of the compression path (each rung of the seed's design is a
#: factor ~3 in phi - phi_J, i.e. gamma ~ 2: far outside the kernel's small-gamma regime,
#: so the path is propagated in small steps of gamma ~ factor**(1/PATH_SUBSTEPS) - 1)
PATH_SUBSTEPS = 40


def _tuple(s):
    return (s["xi"], s["xi_after"], s["kind"], s["gamma"])


def fig_prediction(an, store, out, label, index, shown):
    """CK and ME predictions vs direct simulation, kernel fitted on *other* samples.

    Test data: the steps and the compression path of sample 0.  Kernel: ``fit_kernel`` on
    the non-rearranging steps of every other sample in the Eq. 7 gamma range (with one
    sample only: on the other distances of that sample), so no tested step, and no step of
    the same packings, enters the fit.
    """
    sa = pick_scene(an)
    design = an["design"]
    lo, hi = design.scaling_gamma_range
    test_sample = 0
    train = [s for s in sa.steps if s["sample"] != test_sample and not s["rearranging"]
             and lo <= s["gamma"] <= hi]
    tests = [s for s in sa.steps if s["sample"] == test_sample and not s["rearranging"]
             and s["gamma"] <= 0.1]
    how = "samples != 0"
    if len({s["sample"] for s in sa.steps}) < 2:  # one sample: hold out by distance
        held = sorted({s["delta"] for s in tests})[1::2]
        train = [s for s in sa.steps if s["delta"] not in held and not s["rearranging"]
                 and lo <= s["gamma"] <= hi]
        tests = [s for s in tests if s["delta"] in held]
        how = "the other distances of sample 0"
    if len(train) < 2 or not tests:
        print(f"prediction: not enough steps ({len(train)} train, {len(tests)} test)")
        return
    t0 = time.perf_counter()
    kernel, _rep = gs.fit_kernel([_tuple(s) for s in train], gamma_range=(lo, hi))
    t_fit = time.perf_counter() - t0
    xpos = np.concatenate([s["xi"][s["xi"] > 0] for s in tests])
    lim = max(2.0 * float(np.quantile(xpos, 0.999)), 3.0)
    grid = gs.uniform_grid(-lim, lim, 200)
    show = sorted(tests, key=lambda s: s["gamma"])
    show = [show[k] for k in np.unique(np.linspace(0, len(show) - 1, 6).astype(int))]
    fig, axes = plt.subplots(1, 4, figsize=(17, 4))
    rows = []

    def on_grid(s):
        # propagate and compare the same edges: those whose xi lies on the grid (far
        # virtual contacts, xi << 0, are off the grid before and after the step)
        on = (s["xi"] >= grid[0]) & (s["xi"] < grid[-1])
        return s["xi"][on], s["xi_after"][on]

    for s in show:
        xi, xa = on_grid(s)
        P0, _, _ = gs.histogram_masses(xi, grid)
        P0 = P0 / P0.sum()
        preds = {}
        t = time.perf_counter()
        preds["CK"] = gs.ChapmanKolmogorov(kernel, grid).step(P0, s["gamma"])
        tck = time.perf_counter() - t
        t = time.perf_counter()
        try:
            preds["ME"] = gs.MasterEquation(kernel, grid).integrate(P0, s["gamma"])
        except Exception as exc:  # noqa: BLE001 -- reported, not hidden
            preds["ME"] = None
            print(f"ME failed for gamma={s['gamma']:.2e}: {exc}")
        tme = time.perf_counter() - t
        preds["affine"] = gs.ChapmanKolmogorov(gs.TransitionKernel.affine(s["B_a"]),
                                               grid).step(P0, s["gamma"])
        # "unchanged" baseline: P(xi') = P(xi).  At small gamma every sensible model is
        # close to it, so the one-step KS/L1 only discriminate where they beat this row
        preds["unchanged"] = P0
        row = {"gamma": s["gamma"], "delta": s["delta_measured"], "dphi": s["dphi"],
               "ck_s": tck, "me_s": tme, "in_fit_range": bool(lo <= s["gamma"] <= hi),
               "sim_s": s.get("wall_s", float("nan"))}
        for k, pr in preds.items():
            if pr is None:
                row[k + "_l1"] = row[k + "_ks"] = float("nan")
                continue
            c = gs.compare_pdfs(pr, xa, grid, kind="samples")
            row[k + "_l1"], row[k + "_ks"] = c.l1, c.ks
        rows.append(row)
    g = np.array([r["gamma"] for r in rows])
    for k, m in (("CK", "o-"), ("ME", "s--"), ("affine", "^:"), ("unchanged", "x:")):
        axes[0].loglog(g, [r[k + "_ks"] for r in rows], m, label=k)
    axes[0].axvspan(lo, hi, color="0.9", zorder=-1)
    axes[0].set_xlabel("gamma")
    axes[0].set_ylabel("KS distance to measured P(xi')")
    axes[0].set_title(f"one step (kernel from {how})", fontsize=9)
    axes[0].legend(fontsize=7)
    s = show[len(show) // 2]
    xi, xa = on_grid(s)
    P0, _, _ = gs.histogram_masses(xi, grid)
    P0 = P0 / P0.sum()
    pr = gs.ChapmanKolmogorov(kernel, grid).step(P0, s["gamma"])
    xc = 0.5 * (grid[1:] + grid[:-1])
    h = np.diff(grid)
    Pm, _, _ = gs.histogram_masses(xa, grid)
    axes[1].semilogy(xc, Pm / Pm.sum() / h, ".", ms=3, label="measured P(xi')")
    axes[1].semilogy(xc, pr.P / h, "-", label="CK prediction")
    axes[1].semilogy(xc, P0 / h, ":", label="P(xi) before")
    pos = Pm[Pm > 0] / Pm.sum() / h[0]
    if pos.size:  # show the measured range, not the prediction's 1e-16 tails
        axes[1].set_ylim(0.3 * pos.min(), 3 * pos.max())
    axes[1].set_xlabel("xi")
    axes[1].set_title(f"one step of sample 0, gamma={s['gamma']:.2e}", fontsize=9)
    axes[1].legend(fontsize=7)
    # ---- Z and p along the compression path of the test sample.  Grid-free Monte Carlo
    # with the same kernel (gs.monte_carlo_path): near jamming most virtual gaps are
    # hundreds of x_bar wide, far off any grid that resolves the contacts, and they close
    # in units of the growing x_bar along the path, so a grid propagation would lose them.
    path_info = {}
    jam = {r["sample"]: r for r in sa.jamming_per_sample if "phi_j" in r}.get(test_sample)
    rungs = {}
    for st in sa.steps:
        if st["sample"] == test_sample:
            rungs.setdefault(st["delta"], st)
    deltas = sorted(rungs)
    if jam is not None and len(deltas) >= 2:
        packs = {r["delta"]: r for r in sa.packings if r["sample"] == test_sample}
        phis = np.array([rungs[d]["phi"] for d in deltas])
        pj = jam["phi_j"]
        # fine path: PATH_SUBSTEPS geometric sub-steps in phi - phi_J per rung
        fine = [phis[0]]
        for a_, b_ in zip(phis[:-1], phis[1:]):
            fine.extend(pj + np.geomspace(a_ - pj, b_ - pj, PATH_SUBSTEPS + 1)[1:])
        fine = np.array(fine)
        at = np.searchsorted(fine, phis - 1e-15)
        first = rungs[deltas[0]]
        st_ = gs.Store(store)
        rec = [r for r in st_.records("prepare")
               if json.loads(r["_meta"]["task"])["scene"]["name"] == sa.name
               and json.loads(r["_meta"]["task"])["sample"] == test_sample][0]
        pk = rec["packing"]
        tri = gs.Triangulation(pk)
        d_mean = float(np.mean(tri.lengths[tri.contact_mask]))
        z_meas = np.array([6 * np.mean(rungs[d]["xi"] > 0) for d in deltas])
        p_meas = np.array([packs[d]["pressure"] for d in deltas])
        x = phis - pj
        # x_bar along the path in the units of the rescaled kernel: x_bar0 (phi-phi_J)/(...)
        xbar = first["x_bar"] * x / x[0]
        n_e = first["xi"].size

        def p_of(samples, k):  # p = sum_c x D / (2 L^2), linear springs, k_n = 1
            return n_e * d_mean * xbar[k] * np.mean(np.maximum(samples, 0)) / (2 * pk.box ** 2)

        reps = 5  # copies of the measured edges (MC noise / sqrt(5))
        t = time.perf_counter()
        mc = gs.monte_carlo_path(kernel, np.tile(first["xi"], reps), fine, pj,
                                 np.random.default_rng(0))
        mc_s = time.perf_counter() - t
        z_mc = np.array([6 * np.mean(mc[i] > 0) for i in at])
        p_mc = np.array([p_of(mc[i], k) for k, i in enumerate(at)])
        # the representation itself at the first rung (no propagation): how well
        # n_e d_mean x_bar E[xi+] / (2 L^2) reproduces the virial pressure
        path_info = {"phi_minus_phi_j": x.tolist(), "Z_measured": z_meas.tolist(),
                     "p_measured": p_meas.tolist(), "substeps": PATH_SUBSTEPS,
                     "Z_MC": z_mc.tolist(), "p_MC": p_mc.tolist(), "MC_s": mc_s,
                     "p_representation_first_rung": float(p_of(first["xi"], 0))}
        axes[2].semilogx(x, z_meas, "ko", label="simulation (edges with xi > 0)")
        axes[2].semilogx(x, z_mc, "-", label="kernel (MC) from the first rung")
        axes[3].loglog(x, p_meas, "ko", label="simulation")
        axes[3].loglog(x, p_mc, "-", label="kernel (MC)")
        axes[2].set_xlabel("phi - phi_J")
        axes[2].set_ylabel("Z (contact edges)")
        axes[3].set_xlabel("phi - phi_J")
        axes[3].set_ylabel("p / k_n")
        for ax in axes[2:]:
            ax.legend(fontsize=7)
    axes[2].set_title(f"Z along the sample-{test_sample} path", fontsize=9)
    axes[3].set_title("pressure along the path", fontsize=9)
    save(fig, out, "fig9_prediction", label, index,
         title=f"stochastic-model predictions vs direct simulation, {sa.name}")
    comp_s = an["timing"].get("compress_s", 0.0) + an["timing"].get("triangulate_s", 0.0)
    n_steps = sum(len(x.steps) for x in an["scenes"].values())
    lines = [f"# Predictions vs direct simulation ({label})", "",
             f"Scene {sa.name}.  Kernel fitted (granstoch.fit_kernel, {lo:g} <= gamma <= "
             f"{hi:g}, rearrangement steps excluded) on {len(train)} steps of {how} in "
             f"{t_fit:.2f} s: q_c={kernel.q_c:.3f} q_v={kernel.q_v:.3f} A_c={kernel.A_c:.3g} "
             f"B_c={kernel.B_c:.3g} B_v={kernel.B_v:.3g}.  Tested on sample {test_sample}: "
             f"none of its steps enter the fit.  Direct simulation: "
             f"{comp_s / max(n_steps, 1):.2f} s per step on average (compress + "
             f"triangulate).  Affine = the deterministic shift B_a gamma of that step.", "",
             "Measured and predicted PDFs use the same edges (those with xi on the grid "
             f"[{grid[0]:.1f}, {grid[-1]:.1f}]).", "",
             "| gamma | in fit range | phi-phi_J | dphi | KS CK | KS ME | KS affine | "
             "KS unchanged | L1 CK | L1 ME | L1 affine | L1 unchanged | CK s | ME s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['gamma']:.2e} | {'yes' if r['in_fit_range'] else 'no'} | "
                     f"{r['delta']:.2e} | {r['dphi']:.0e} | "
                     f"{r['CK_ks']:.3f} | {r['ME_ks']:.3f} | {r['affine_ks']:.3f} | "
                     f"{r['unchanged_ks']:.3f} | "
                     f"{r['CK_l1']:.3f} | {r['ME_l1']:.3f} | {r['affine_l1']:.3f} | "
                     f"{r['unchanged_l1']:.3f} | "
                     f"{r['ck_s']:.3f} | {r['me_s']:.3f} |")
    if path_info:
        lines += ["", f"Along the sample-{test_sample} path: the kernel applied by grid-free "
                  f"Monte Carlo (gs.monte_carlo_path, 5 copies of every edge) in "
                  f"{PATH_SUBSTEPS} sub-steps per rung, from the measured xi of the first "
                  f"rung only (no later rung enters).  p from the edges: n_E d_mean x_bar "
                  f"E[xi+] / (2 L^2); at the first rung (no propagation) this gives "
                  f"{path_info['p_representation_first_rung']:.3e} vs the virial "
                  f"{path_info['p_measured'][0]:.3e}.", "",
                  "| phi - phi_J | Z sim | Z kernel | p sim | p kernel |",
                  "|---|---|---|---|---|"]
        for k in range(len(deltas)):
            lines.append(
                f"| {path_info['phi_minus_phi_j'][k]:.2e} | {path_info['Z_measured'][k]:.3f}"
                f" | {path_info['Z_MC'][k]:.3f} | {path_info['p_measured'][k]:.3e}"
                f" | {path_info['p_MC'][k]:.3e} |")
        lines += ["", f"Run time of the path prediction: {path_info['MC_s']:.2f} s; direct "
                  f"simulation of the same path: see timing.md (prepare-by-compression "
                  f"tasks)."]
    with open(os.path.join(out, "prediction.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    shown["prediction"] = {"rows": rows, "train_steps": len(train), "held_out": how,
                           **path_info}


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
    fig2(an, args.store, args.out, label, index, shown)
    fig3(an, args.out, label, index)
    fig4(an, args.out, label, index)
    for num, name in ((6, "BN"), (7, "PL"), (8, "PN"), (0, "BL")):
        fig_cpd(an, name, num if num else "6-8ref", args.out, label, index, shown)
    fig_prediction(an, args.store, args.out, label, index, shown)
    meta = {"label": label, "files": index, "shown": shown,
            "q": {n: {"q_c": a.q["q_c"], "q_v": a.q["q_v"]} for n, a in an["scenes"].items()},
            "wall_s": time.perf_counter() - t0}
    with open(os.path.join(args.out, "figures.json"), "w") as fh:
        json.dump(meta, fh, indent=1, default=float)
    print(f"figures ({label}) written to {args.out} in {meta['wall_s']:.1f} s: "
          f"{', '.join(sorted(index))}")


if __name__ == "__main__":
    main()
