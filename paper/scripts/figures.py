"""Figures 1-8 of the paper and the prediction figure, from one sweep store.

    python paper/scripts/figures.py --store paper/out/store --out paper/out/figures

Writes PNG and PDF of every figure, ``prediction.md`` (error against run time of the
stochastic model vs direct simulation) and ``figures.json`` (what each figure shows, so a
test can check figures and table against each other).  Uses the public granstoch API only;
every figure is drawn in the style of ``style.py`` (one colour and marker per scene, the
paper's values as labelled black dashed lines).

The analysis object is read only through the accessors of ``view.py`` (``scenes``,
``steps``, ``kept_steps`` -- the step selection --, ``packings``, ``q_fit``, ``F``, ...), so a
change of its shape is absorbed there.
"""
import argparse
import functools
import json
import os
import sys
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import forked  # noqa: E402
import style  # noqa: E402
from measures import G1_BIN, first_peak_g1, power_fit  # noqa: E402,F401
from view import (F, amplitude_A, gamma_ranges, kept_steps, packings,  # noqa: E402
                  paper_amplitudes, paper_jamming, paper_q, phi_j_per_sample, pick_scene,
                  q_fit, run_label, scaling_amplitude, scenes, steps, store_packing,
                  timing)

import granstoch as gs  # noqa: E402  (public names only; tests/test_pipeline.py checks)

KIND_CC, KIND_VV = 0, 1
SYM = style.SYM
save = style.save
#: the paper's laws of Fig. 2 (poly-dispersed frictionless): x = A d, p/k_n = 1.25 d^1.04,
#: g1 = 0.31 d^-1 (d = phi - phi_J)
PAPER_P_LAW = (1.25, 1.04)
PAPER_G1_LAW = (0.31, -1.0)


# ------------------------------------------------------------------------- Fig. 1
def fig1(an, store, out, label, index):
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle

    sa = pick_scene(an)
    p = store_packing(store, sa.name, 0)
    tri = gs.Triangulation(p)
    fig, axes = plt.subplots(1, 2, figsize=(7.2, 3.7))
    species = np.unique(np.round(2 * p.radii, 6), return_inverse=True)[1]
    colours = np.array(style.sequence_colors(species.max() + 1, "cividis"))
    circles = [Circle(xy, r) for xy, r in zip(p.positions, p.radii)]
    axes[0].add_collection(PatchCollection(circles, facecolor=colours[species],
                                           edgecolor="k", linewidth=0.15))
    axes[1].add_collection(PatchCollection(circles, facecolor="0.92", edgecolor="0.6",
                                           linewidth=0.15))
    a = p.positions[tri.edges[:, 0]]
    b = p.positions[tri.edges[:, 1]] + tri.edge_shifts * p.box
    segs = np.stack([a, b], axis=1)
    c = tri.overlaps > 0
    axes[1].add_collection(LineCollection(segs[~c], colors="#0072B2", linewidths=0.35))
    if c.any():
        w = 0.3 + 2.5 * tri.overlaps[c] / tri.overlaps[c].max()
        axes[1].add_collection(LineCollection(segs[c], colors="#CC2222", linewidths=w))
    for ax, letter in zip(axes, "ab"):
        ax.set_xlim(0, p.box)
        ax.set_ylim(0, p.box)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        style.panel(ax, letter)
    axes[0].set_title(rf"{sa.name}, $N = {p.n}$, "
                      rf"$\bar{{x}} = {style.sci(p.mean_overlap)}\,\bar\sigma$")
    axes[1].set_title("weighted Delaunay: contacts (red, width $\\propto$ force), virtual (blue)")
    save(fig, out, "fig1_packing", label, index)


# ------------------------------------------------------------------------- Fig. 2
def _g1_rows(an, store):
    """{scene: [(phi - phi_J of its path, g1, r1), ...]} over the prepared packings."""
    rows = {}
    for rec in gs.Store(store).records("prepare"):
        t = json.loads(rec["_meta"]["task"])
        sa = scenes(an).get(t["scene"]["name"])
        if sa is None:
            continue
        pj = phi_j_per_sample(sa).get(t["sample"])
        if pj is None:
            continue
        d = float(rec["phi"]) - pj
        if d > 0:
            rows.setdefault(sa.name, []).append((d,) + first_peak_g1(rec["packing"]))
    return rows


def _fig2_scene(axes, name, sa, g1_rows, shown):
    """One scene's points in the three panels, labelled with its fitted law."""
    d = np.array([F(r, "delta_measured") for r in packings(sa)])
    ok = d > 0
    d = d[ok]
    xm = np.array([F(r, "x_m") for r in packings(sa)])[ok]
    pr = np.array([F(r, "pressure") for r in packings(sa)])[ok]
    rows = np.array(sorted(g1_rows.get(name, [])))
    labels = [name, name, name]
    if d.size >= 2:
        dd = np.geomspace(d.min(), d.max(), 20)
        A = amplitude_A(sa)
        axes[0].loglog(dd, A * dd, **style.fit_kw(name, label="_nolegend_"))
        labels[0] = f"{name}: $A = {A:.3f}$"
        c, e = power_fit(d, pr)
        axes[1].loglog(dd, c * dd ** e, **style.fit_kw(name, label="_nolegend_"))
        labels[1] = rf"{name}: ${c:.2f}\,(\phi-\phi_J)^{{{e:.2f}}}$"
    if rows.shape[0] >= 2:
        c, e = power_fit(rows[:, 0], rows[:, 1])
        dd = np.geomspace(rows[:, 0].min(), rows[:, 0].max(), 20)
        axes[2].loglog(dd, c * dd ** e, **style.fit_kw(name, label="_nolegend_"))
        labels[2] = rf"{name}: $\propto(\phi-\phi_J)^{{{e:.2f}}}$"
        shown.setdefault("fig2c_g1", {})[name] = {
            "exponent": e, "n": int(rows.shape[0]),
            "g1_min": float(rows[:, 1].min()), "g1_max": float(rows[:, 1].max())}
    axes[0].loglog(d, xm, **style.scene_kw(name, label=labels[0]))
    axes[1].loglog(d, pr, **style.scene_kw(name, label=labels[1]))
    if rows.size:
        axes[2].loglog(rows[:, 0], rows[:, 1], **style.scene_kw(name, label=labels[2]))
    return list(d)


def fig2(an, store, out, label, index, shown):
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.4))
    g1_rows = _g1_rows(an, store)
    d_all = []
    for name, sa in scenes(an).items():
        d_all.extend(_fig2_scene(axes, name, sa, g1_rows, shown))
    if d_all:
        dd = np.geomspace(min(d_all), max(d_all), 20)
        A0 = paper_jamming()["A"]
        axes[0].loglog(dd, A0 * dd, label=rf"paper: ${A0}\,(\phi-\phi_J)$", **style.PAPER_LINE)
        c, e = PAPER_P_LAW
        axes[1].loglog(dd, c * dd ** e, label=rf"paper: ${c}\,(\phi-\phi_J)^{{{e}}}$",
                       **style.PAPER_LINE)
        c, e = PAPER_G1_LAW
        axes[2].loglog(dd, c * dd ** e, label=rf"paper: ${c}\,(\phi-\phi_J)^{{-1}}$",
                       **style.PAPER_LINE)
    for ax, ylab, letter in zip(axes, (SYM["x_m"], SYM["p"], SYM["g1"] + f" (bin {G1_BIN:g})"),
                                "abc"):
        ax.set_xlabel(SYM["delta"])
        ax.set_ylabel(ylab)
        style.panel(ax, letter)
        style.legend(ax, loc="lower right" if letter != "c" else "lower left")
    save(fig, out, "fig2_scaling", label, index)


# ------------------------------------------------------------------------- Fig. 3c / 5
def _typical_step(sa):
    """A mid-range step of sample 0 (gamma near the geometric middle of the q range)."""
    cands = kept_steps(sa, sample=0) or steps(sa)
    g = np.array([F(s, "gamma") for s in cands])
    target = np.exp(np.mean(np.log(g)))
    return cands[int(np.argmin(np.abs(np.log(g / target))))]


def fig3(an, out, label, index):
    """xi' - xi and xi_aff - xi against xi for one step: the change is what carries the
    information (xi' against xi lies on the diagonal to the eye)."""
    sa = pick_scene(an)
    if not steps(sa):
        print(f"fig3/fig5: no steps of {sa.name}")
        return
    s = _typical_step(sa)
    xi, xa, xf = F(s, "xi"), F(s, "xi_after"), F(s, "xi_affine")
    col = style.SCENES.get(sa.name, {}).get("color", "k")
    lo_, hi_ = np.quantile(np.concatenate([xi, xa]), [0.005, 0.9995])
    lo_ = max(lo_, -4.0)
    win = (xi >= lo_) & (xi <= hi_)
    fig, ax = plt.subplots(figsize=(4.2, 3.4))
    ax.plot(xi[win], (xf - xi)[win], ".", ms=1.2, color="0.6",
            label=SYM["xi_affine"] + r"$\,-\,\xi$ (affine)")
    ax.plot(xi[win], (xa - xi)[win], ".", ms=1.5, color=col,
            label=SYM["xi_after"] + r"$\,-\,\xi$ (relaxed)")
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlim(lo_, hi_)
    ax.set_xlabel(SYM["xi"])
    ax.set_ylabel(r"change in the step, $\xi' - \xi$")
    ax.set_title(rf"{sa.name}: $\phi-\phi_J = {style.sci(F(s, 'delta_measured'))}$, "
                 rf"$\gamma = {style.sci(F(s, 'gamma'))}$")
    style.legend(ax, loc="upper right", markerscale=5)
    save(fig, out, "fig3c_scatter", label, index)
    _fig5(sa, s, out, label, index)


def _fig5(sa, s, out, label, index):
    """PDFs before, affine and after: (a) all edges on a log axis (the virtual-contact
    tail), (b) the contact peak on a linear axis, where the step moves the PDF."""
    xi, xa, xf = F(s, "xi"), F(s, "xi_after"), F(s, "xi_affine")
    lo_, hi_ = np.quantile(np.concatenate([xi, xa]), [0.005, 0.9995])
    fig, axes = plt.subplots(1, 2, figsize=(7.4, 3.2))
    series = ((xi, r"$P_\phi(\xi)$", "0.3", "-"),
              (xf, r"$P(\xi_{\mathrm{aff}})$", "#0072B2", "--"),
              (xa, r"$P(\xi')$", "#D55E00", "-"))
    for ax, edges, log in ((axes[0], np.linspace(lo_, hi_, 121), True),
                           (axes[1], np.linspace(-1.0, hi_, 61), False)):
        xc = 0.5 * (edges[1:] + edges[:-1])
        for arr, lab, c, ls in series:
            h = np.histogram(arr, edges)[0] / arr.size / np.diff(edges)
            ax.plot(xc, np.where(h > 0, h, np.nan), color=c, ls=ls, label=lab)
        if log:
            ax.set_yscale("log")
    for ax, letter in zip(axes, "ab"):
        ax.axvline(0, color="k", lw=0.5)
        ax.set_xlabel(SYM["xi"])
        ax.set_ylabel("PDF")
        style.panel(ax, letter)
    style.legend(axes[0], loc="upper left", bbox_to_anchor=(0.0, 0.9))
    axes[1].set_title("contact peak (linear axes)")
    fig.suptitle(rf"{sa.name}, $\gamma = {style.sci(F(s, 'gamma'))}$", fontsize=9)
    save(fig, out, "fig5_pdfs", label, index)


# ------------------------------------------------------------------------- Fig. 4
COEFS = (("a_c", "A_c"), ("b_c", "B_c"), ("v_c", "V_c"), ("a_v", "A_v"), ("b_v", "B_v"),
         ("v_v", "V_v"))


def fig4(an, out, label, index):
    sa = pick_scene(an)
    if not steps(sa):
        print(f"fig4: no steps of {sa.name}")
        return
    (lo, hi), _ = gamma_ranges(an)
    paper = paper_amplitudes(sa.name)
    fig, axes = plt.subplots(2, 3, figsize=(9, 5.4))
    dphis = sorted({F(s, "dphi") for s in steps(sa)}, reverse=True)
    col = style.SCENES.get(sa.name, {}).get("color", "k")
    g_all = np.array([F(s, "gamma") for s in steps(sa)])
    gg = np.geomspace(g_all.min(), g_all.max(), 20) if g_all.size else np.array([1e-5, 1])
    for ax, (c, amp) in zip(axes.ravel(), COEFS):
        for d, m, fill in zip(dphis, "osD^v", (col, "white", "0.8", col, col)):
            sel = [s for s in steps(sa) if F(s, "dphi") == d]
            g = np.array([F(s, "gamma") for s in sel])
            y = np.array([F(s, c) for s in sel])
            e = np.array([F(s, c + "_err") for s in sel])
            ok = np.ones(len(g), bool) if c == "a_v" else y > 0
            ax.errorbar(g[ok], y[ok], yerr=e[ok], fmt=m, color=col, mfc=fill, mec=col,
                        ms=3.5, elinewidth=0.6, label=rf"{SYM['dphi']} $= {style.sci(d, 0)}$")
        K = scaling_amplitude(sa, amp)
        if np.isfinite(K):
            ax.plot(gg, K * gg, color=col, lw=1.0, label=f"ours: {SYM[amp]} $= {K:.3g}$")
        if amp in paper:
            ax.plot(gg, paper[amp] * gg, label=f"paper: {SYM[amp]} $= {paper[amp]:g}$",
                    **style.PAPER_LINE)
        ax.axvspan(lo, hi, color="0.93", zorder=-1)
        ax.set_xscale("log")
        if c != "a_v":
            ax.set_yscale("log")
        ax.set_xlabel(SYM["gamma"])
        ax.set_ylabel(SYM[c])
        style.legend(ax, loc="upper left", fontsize=6)
    fig.suptitle(f"{sa.name}: mean-line coefficients and widths against $\\gamma$ "
                 f"(grey: range of the Eq. 7 fit)", fontsize=9)
    save(fig, out, "fig4_coefficients", label, index)


# ------------------------------------------------------------------------- Figs. 6-8
def _cpd_panel(axes, sa, bl, b, sel, shown_info):
    groups = {}
    for s in sel:
        r = gs.scaled_residuals((F(s, "xi"), F(s, "xi_after"), F(s, "kind"), F(s, "gamma")), b)
        groups.setdefault(f"{F(s, 'gamma'):.1e}", []).append(r)
    if not groups:
        return
    pooled = np.concatenate([np.concatenate(v) for v in groups.values()])
    lim = float(np.quantile(np.abs(pooled), 0.995)) if pooled.size else 1.0
    edges = np.linspace(-lim, lim, 61)
    xc = 0.5 * (edges[1:] + edges[:-1])
    keys = sorted(groups, key=float)
    keys = [k for k in keys[:: max(1, len(keys) // 8)] if sum(map(len, groups[k])) >= 20]
    for k, colour in zip(keys, style.sequence_colors(len(keys))):
        h = np.histogram(np.concatenate(groups[k]), edges, density=True)[0]
        for ax in axes:
            ax.plot(xc, np.where(h > 0, h, np.nan), "o", ms=2.2, color=colour, mew=0,
                    label=rf"$\gamma = {style.sci(float(k))}$")
    q, V = q_fit(sa, b)
    xx = np.linspace(-lim, lim, 400)
    pq = paper_q(sa.name)
    for ax in axes:
        if np.isfinite(q):
            ax.plot(xx, gs.q_gaussian(q, V).pdf(xx), color="k", lw=1.2,
                    label=f"ours: $q_{b} = {q:.2f}$")
            if pq is not None:
                qp = pq[0 if b == "c" else 1]
                ax.plot(xx, gs.q_gaussian(qp, V).pdf(xx), label=f"paper: $q_{b} = {qp:.2f}$",
                        **style.PAPER_LINE)
        if bl is not None and bl is not sa and np.isfinite(q_fit(bl, b)[0]):
            qb = q_fit(bl, b)[0]
            ax.plot(xx, gs.q_gaussian(qb, V).pdf(xx), label=f"BL (ours): $q_{b} = {qb:.2f}$",
                    **style.REFERENCE_LINE)
        ax.set_xlabel(SYM["Xi_" + b])
        ax.set_ylabel(SYM["W_" + b])
    axes[1].set_yscale("log")
    if np.isfinite(q):
        axes[1].set_ylim(3e-3 * float(np.max(gs.q_gaussian(q, V).pdf(xx))), None)
    style.legend(axes[0], loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=6)
    shown_info["q_" + b] = q


def fig_cpd(an, name, fignum, out, label, index, shown):
    sa = scenes(an).get(name)
    if sa is None:
        return
    _, (lo, hi) = gamma_ranges(an)
    sel = kept_steps(sa, gamma_range=(lo, hi))
    fig, axes = plt.subplots(2, 2, figsize=(9.4, 6))
    info = {}
    for col, b in enumerate(("c", "v")):
        _cpd_panel((axes[0, col], axes[1, col]), sa, scenes(an).get("BL"), b, sel, info)
    for ax, letter in zip(axes.ravel(), "abcd"):
        style.panel(ax, letter)
    fig.suptitle(rf"collapsed CPDs, {name}, ${style.sci(lo, 0)} \leq \gamma \leq "
                 rf"{style.sci(hi, 0)}$ (rearrangement steps excluded; the paper's $q$ and "
                 "BL's drawn with our $V$)", fontsize=9)
    save(fig, out, f"fig{fignum}_cpd_{name}", label, index)
    shown[f"fig{fignum}_cpd_{name}"] = info


# ------------------------------------------------------------------------- prediction
#: CK / ME sub-steps per rung of the compression path (each rung of the paper's design is
#: a factor ~3 in phi - phi_J, i.e. gamma ~ 2: far outside the kernel's small-gamma regime,
#: so the path is propagated in small steps of gamma ~ factor**(1/PATH_SUBSTEPS) - 1)
PATH_SUBSTEPS = 40
TEST_SAMPLE = 0
MODELS = (("CK", "o-", "#D55E00"), ("ME", "s--", "#0072B2"), ("affine", "^:", "0.45"),
          ("unchanged", "x:", "0.7"))


def _tuple(s):
    return (F(s, "xi"), F(s, "xi_after"), F(s, "kind"), F(s, "gamma"))


def _train_test(sa, lo, hi):
    """Kernel-fit steps and tested steps: every other sample vs sample 0 (with one sample
    only: held out by distance).  Both through the analysis' step selection."""
    train = kept_steps(sa, gamma_range=(lo, hi), exclude_sample=TEST_SAMPLE)
    tests = kept_steps(sa, gamma_range=(0.0, 0.1), sample=TEST_SAMPLE)
    how = "samples != 0"
    if len({F(s, "sample") for s in steps(sa)}) < 2:
        held = sorted({F(s, "delta") for s in tests})[1::2]
        train = [s for s in kept_steps(sa, gamma_range=(lo, hi)) if F(s, "delta") not in held]
        tests = [s for s in tests if F(s, "delta") in held]
        how = "the other distances of sample 0"
    return train, tests, how


def _on_grid(s, grid):
    # propagate and compare the same edges: those whose xi lies on the grid (far virtual
    # contacts, xi << 0, are off the grid before and after the step)
    xi, xa = F(s, "xi"), F(s, "xi_after")
    on = (xi >= grid[0]) & (xi < grid[-1])
    return xi[on], xa[on]


def _one_step_rows(kernel, show, grid, lo, hi):
    rows = []
    for s in show:
        xi, xa = _on_grid(s, grid)
        P0 = gs.histogram_masses(xi, grid)[0]
        P0 = P0 / P0.sum()
        g = F(s, "gamma")
        t = time.perf_counter()
        preds = {"CK": gs.ChapmanKolmogorov(kernel, grid).step(P0, g)}
        tck = time.perf_counter() - t
        t = time.perf_counter()
        try:
            preds["ME"] = gs.MasterEquation(kernel, grid).integrate(P0, g)
        except Exception as exc:  # noqa: BLE001 -- reported, not hidden
            preds["ME"] = None
            print(f"ME failed for gamma={g:.2e}: {exc}")
        tme = time.perf_counter() - t
        preds["affine"] = gs.ChapmanKolmogorov(gs.TransitionKernel.affine(F(s, "B_a")),
                                               grid).step(P0, g)
        # "unchanged" baseline: P(xi') = P(xi).  At small gamma every sensible model is
        # close to it, so the one-step KS/L1 only discriminate where they beat this row
        preds["unchanged"] = P0
        row = {"gamma": g, "delta": F(s, "delta_measured"), "dphi": F(s, "dphi"),
               "ck_s": tck, "me_s": tme, "in_fit_range": bool(lo <= g <= hi),
               "sim_s": F(s, "wall_s", float("nan"))}
        for k, pr in preds.items():
            if pr is None:
                row[k + "_l1"] = row[k + "_ks"] = float("nan")
                continue
            c = gs.compare_pdfs(pr, xa, grid, kind="samples")
            row[k + "_l1"], row[k + "_ks"] = c.l1, c.ks
        rows.append(row)
    return rows


def _path_prediction(sa, store, kernel):
    """Z and p along the test sample's path: grid-free Monte Carlo with the kernel from
    the measured first rung only (near jamming most virtual gaps are hundreds of x_bar
    wide, far off any grid that resolves the contacts)."""
    pj = phi_j_per_sample(sa).get(TEST_SAMPLE)
    rungs = {}
    for st in steps(sa):
        if F(st, "sample") == TEST_SAMPLE:
            rungs.setdefault(F(st, "delta"), st)
    deltas = sorted(rungs)
    if pj is None or len(deltas) < 2:
        return {}
    packs = {F(r, "delta"): r for r in packings(sa) if F(r, "sample") == TEST_SAMPLE}
    phis = np.array([F(rungs[d], "phi") for d in deltas])
    fine = [phis[0]]
    for a_, b_ in zip(phis[:-1], phis[1:]):
        fine.extend(pj + np.geomspace(a_ - pj, b_ - pj, PATH_SUBSTEPS + 1)[1:])
    fine = np.array(fine)
    at = np.searchsorted(fine, phis - 1e-15)
    first = rungs[deltas[0]]
    pk = store_packing(store, sa.name, TEST_SAMPLE)
    tri = gs.Triangulation(pk)
    d_mean = float(np.mean(tri.lengths[tri.contact_mask]))
    x = phis - pj
    xbar = F(first, "x_bar") * x / x[0]
    n_e = F(first, "xi").size

    def p_of(samples, k):  # p = sum_c x D / (2 L^2), linear springs, k_n = 1
        return n_e * d_mean * xbar[k] * np.mean(np.maximum(samples, 0)) / (2 * pk.box ** 2)

    t = time.perf_counter()
    mc = gs.monte_carlo_path(kernel, np.tile(F(first, "xi"), 5), fine, pj,
                             np.random.default_rng(0))     # 5 copies: MC noise / sqrt(5)
    mc_s = time.perf_counter() - t
    return {"phi_minus_phi_j": x.tolist(),
            "Z_measured": [6 * float(np.mean(F(rungs[d], "xi") > 0)) for d in deltas],
            "p_measured": [float(F(packs[d], "pressure")) for d in deltas],
            "substeps": PATH_SUBSTEPS, "Z_MC": [6 * float(np.mean(mc[i] > 0)) for i in at],
            "p_MC": [float(p_of(mc[i], k)) for k, i in enumerate(at)], "MC_s": mc_s,
            "p_representation_first_rung": float(p_of(F(first, "xi"), 0))}


def _prediction_axes(axes, rows, s, kernel, grid, how, path, lo, hi):
    g = np.array([r["gamma"] for r in rows])
    for k, m, c in MODELS:
        axes[0].loglog(g, [r[k + "_ks"] for r in rows], m, color=c, label=k)
    axes[0].axvspan(lo, hi, color="0.93", zorder=-1)
    axes[0].set_xlabel(SYM["gamma"])
    axes[0].set_ylabel(r"KS distance to the measured $P(\xi')$")
    axes[0].set_title(f"one step (kernel from {how})")
    xi, xa = _on_grid(s, grid)
    P0 = gs.histogram_masses(xi, grid)[0]
    P0 = P0 / P0.sum()
    pr = gs.ChapmanKolmogorov(kernel, grid).step(P0, F(s, "gamma"))
    xc, h = 0.5 * (grid[1:] + grid[:-1]), np.diff(grid)
    Pm = gs.histogram_masses(xa, grid)[0]
    axes[1].semilogy(xc, Pm / Pm.sum() / h, "o", ms=2, color="k", label=r"measured $P(\xi')$")
    axes[1].semilogy(xc, pr.P / h, "-", color="#D55E00", label="CK prediction")
    axes[1].semilogy(xc, P0 / h, ":", color="0.45", label=r"$P(\xi)$ before")
    pos = Pm[Pm > 0] / Pm.sum() / h[0]
    if pos.size:  # show the measured range, not the prediction's 1e-16 tails
        axes[1].set_ylim(0.3 * pos.min(), 3 * pos.max())
    axes[1].set_xlabel(SYM["xi"])
    axes[1].set_title(rf"one step of sample 0, $\gamma = {style.sci(F(s, 'gamma'))}$")
    if path:
        x = path["phi_minus_phi_j"]
        axes[2].semilogx(x, path["Z_measured"], "ko", label=r"simulation (edges with $\xi > 0$)")
        axes[2].semilogx(x, path["Z_MC"], "-", color="#D55E00", label="kernel (MC), first rung")
        axes[3].loglog(x, path["p_measured"], "ko", label="simulation")
        axes[3].loglog(x, path["p_MC"], "-", color="#D55E00", label="kernel (MC)")
    for ax, ylab in zip(axes[2:], (r"$Z$ (contact edges)", SYM["p"])):
        ax.set_xlabel(SYM["delta"])
        ax.set_ylabel(ylab)
    axes[2].set_title(f"$Z$ along the sample-{TEST_SAMPLE} path")
    axes[3].set_title("pressure along the path")
    for ax, letter, loc in zip(axes, "abcd", ("center left", "upper right", "upper center",
                                              "lower right")):
        style.panel(ax, letter)
        style.legend(ax, loc=loc)


def fig_prediction(an, store, out, label, index, shown):
    """CK and ME predictions vs direct simulation, kernel fitted on *other* samples.

    Test data: the steps and the compression path of sample 0.  Kernel: ``fit_kernel`` on
    the kept steps of every other sample in the Eq. 7 gamma range (with one sample only:
    on the other distances of that sample), so no tested step, and no step of the same
    packings, enters the fit.
    """
    sa = pick_scene(an)
    (lo, hi), _ = gamma_ranges(an)
    train, tests, how = _train_test(sa, lo, hi)
    if len(train) < 2 or not tests:
        print(f"prediction: not enough steps ({len(train)} train, {len(tests)} test)")
        return
    t0 = time.perf_counter()
    kernel, _rep = gs.fit_kernel([_tuple(s) for s in train], gamma_range=(lo, hi))
    t_fit = time.perf_counter() - t0
    xpos = np.concatenate([F(s, "xi")[F(s, "xi") > 0] for s in tests])
    grid = gs.uniform_grid(-max(2.0 * float(np.quantile(xpos, 0.999)), 3.0),
                           max(2.0 * float(np.quantile(xpos, 0.999)), 3.0), 200)
    show = sorted(tests, key=lambda s: F(s, "gamma"))
    show = [show[k] for k in np.unique(np.linspace(0, len(show) - 1, 6).astype(int))]
    rows = _one_step_rows(kernel, show, grid, lo, hi)
    path = _path_prediction(sa, store, kernel)
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.3))
    _prediction_axes(axes, rows, show[len(show) // 2], kernel, grid, how, path, lo, hi)
    fig.suptitle(f"stochastic-model predictions vs direct simulation, {sa.name}", fontsize=9)
    save(fig, out, "fig9_prediction", label, index)
    _write_prediction_md(an, sa, out, label, kernel, t_fit, train, how, grid, rows, path)
    shown["prediction"] = {"rows": rows, "train_steps": len(train), "held_out": how, **path}


def _write_prediction_md(an, sa, out, label, kernel, t_fit, train, how, grid, rows, path):
    (lo, hi), _ = gamma_ranges(an)
    comp_s = timing(an).get("compress_s", 0.0) + timing(an).get("triangulate_s", 0.0)
    n_steps = sum(len(steps(x)) for x in scenes(an).values())
    lines = [f"# Predictions vs direct simulation ({label})", "",
             f"Scene {sa.name}.  Kernel fitted (granstoch.fit_kernel, {lo:g} <= gamma <= "
             f"{hi:g}, rearrangement steps excluded) on {len(train)} steps of {how} in "
             f"{t_fit:.2f} s: q_c={kernel.q_c:.3f} q_v={kernel.q_v:.3f} A_c={kernel.A_c:.3g} "
             f"B_c={kernel.B_c:.3g} B_v={kernel.B_v:.3g}.  Tested on sample {TEST_SAMPLE}: "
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
                     + " | ".join(f"{r[k + '_ks']:.3f}" for k, _, _ in MODELS) + " | "
                     + " | ".join(f"{r[k + '_l1']:.3f}" for k, _, _ in MODELS)
                     + f" | {r['ck_s']:.3f} | {r['me_s']:.3f} |")
    if path:
        lines += ["", f"Along the sample-{TEST_SAMPLE} path: the kernel applied by grid-free "
                  f"Monte Carlo (gs.monte_carlo_path, 5 copies of every edge) in "
                  f"{PATH_SUBSTEPS} sub-steps per rung, from the measured xi of the first "
                  f"rung only (no later rung enters).  p from the edges: n_E d_mean x_bar "
                  f"E[xi+] / (2 L^2); at the first rung (no propagation) this gives "
                  f"{path['p_representation_first_rung']:.3e} vs the virial "
                  f"{path['p_measured'][0]:.3e}.", "",
                  "| phi - phi_J | Z sim | Z kernel | p sim | p kernel |",
                  "|---|---|---|---|---|"]
        for k in range(len(path["Z_MC"])):
            lines.append(f"| {path['phi_minus_phi_j'][k]:.2e} | {path['Z_measured'][k]:.3f}"
                         f" | {path['Z_MC'][k]:.3f} | {path['p_measured'][k]:.3e}"
                         f" | {path['p_MC'][k]:.3e} |")
        lines += ["", f"Run time of the path prediction: {path['MC_s']:.2f} s; direct "
                  f"simulation of the same path: see timing.md (prepare-by-compression "
                  f"tasks)."]
    with open(os.path.join(out, "prediction.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")


def _job(fn, an, *args):
    """One figure: fn(an, *args, index[, shown]); returns its (index, shown) entries."""
    index, shown = {}, {}
    fn(an, *args, index, *(() if fn in (fig1, fig3, fig4) else (shown,)))
    return index, shown


def main(argv=None, analysis=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", required=True, help="sweep store (directory)")
    ap.add_argument("--out", required=True, help="output folder of the figures")
    ap.add_argument("--workers", type=forked.positive_int, default=1,
                    help="processes fitting the scenes and drawing the figures (default 1)")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    style.use()
    t0 = time.perf_counter()
    an = analysis if analysis is not None else gs.analyse_store(args.store,
                                                                workers=args.workers)
    label = run_label(an)
    st, out = args.store, args.out
    specs = ([(fig1, (st, out, label)), (fig2, (st, out, label)), (fig3, (out, label)),
              (fig4, (out, label))]
             + [(fig_cpd, (name, num or "6-8ref", out, label))
                for num, name in ((6, "BN"), (7, "PL"), (8, "PN"), (0, "BL"))]
             + [(fig_prediction, (st, out, label))])
    jobs = [functools.partial(_job, fn, an, *a) for fn, a in specs]
    # in parallel the slowest first: fig4, the prediction, the CPDs, then the rest
    parts = forked.run_jobs(jobs, args.workers, first=(3, 8, 7, 4, 5, 6, 1, 0, 2))
    index, shown = {}, {}
    for ix, sh in parts:
        index.update(ix)
        shown.update(sh)
    meta = {"label": label, "files": index, "shown": shown,
            "q": {n: dict(zip(("q_c", "q_v"), (q_fit(a, "c")[0], q_fit(a, "v")[0])))
                  for n, a in scenes(an).items()},
            "wall_s": time.perf_counter() - t0}
    with open(os.path.join(args.out, "figures.json"), "w") as fh:
        json.dump(meta, fh, indent=1, default=float)
    print(f"figures ({label}) written to {args.out} in {meta['wall_s']:.1f} s: "
          f"{', '.join(sorted(index))}")


if __name__ == "__main__":
    main()
