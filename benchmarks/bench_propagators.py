"""Error against run time of the PDF propagators (issues 4 and 12).

Scenario: BL-like kernel (amplitudes of Sec. 3.2 of Saitoh, Magnanimo and Luding, q_c = 1.13, q_v = 1.39), an initial PDF
with the gap at xi = 0 (contacts ~ xi e^-xi, virtual contacts ~ e^{1.5 xi}, nothing in
|xi| < 0.2), a compression path of 5 steps of constant gamma = 0.05 (geometric phi - phi_J,
rescaled between steps), xi grid [-4, 12].

Methods (each timed R times, medians quoted):
* CK: Chapman-Kolmogorov steps on M bins with the O(M log M) transfer (push-forward + FFT),
  M up to 102400 (one run for M >= 25600).
* CK-dense: the same steps with the dense M x M matrix (includes building it), M <= 1600.
* CK-sub: n CK sub-steps of gamma/n per step (a *different model*: with width ~ gamma the
  spread of n sub-steps shrinks ~ 1/sqrt(n); shows why the master equation degenerates).
* ME-drv-expm: master equation with the derivative generator (h=None), expm_multiply.
* ME-drv-ivp: same generator, solve_ivp(BDF) at several rtol and sub-step counts.
* ME-h-expm: master equation with generator (M(h)-I)/h, h = gamma (Poissonised CK chain).
* ME-h-poisson: the same model summed as a Poisson series of FFT CK steps (no dense generator).
* MC: Monte-Carlo propagation of N samples drawn uniformly within the initial bins.

Errors: L1 (on the 100-bin grid, incl. out-of-grid mass) and KS against
  - 'same' : the same model's converged reference (CK: M = 204800 FFT; ME-drv: M = 3200 expm;
    ME-h: M = 1600 expm; MC and CK-sub: the CK reference);
  - 'ck'   : the CK reference (model difference for ME variants).
and |Z - Z_ref| with Z = 6 P(xi > 0).

Writes benchmarks/out/propagators_error_vs_runtime.{md,csv,png}.  Run:
    python benchmarks/bench_propagators.py          (a few minutes on 2 cores)
"""
from __future__ import annotations

import csv
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from granstoch.model import (ChapmanKolmogorov, MasterEquation, Propagated,  # noqa: E402
                             TransitionKernel, compare_pdfs, mass_above, monte_carlo_path,
                             propagate_path, uniform_grid)

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "out")
LO, HI = -4.0, 12.0
GAMMA, NSTEP = 0.05, 5
PHI_J = 0.84
PHIS = PHI_J + 0.01 * (1 + GAMMA) ** np.arange(NSTEP + 1)
KERNEL = TransitionKernel(q_c=1.13, q_v=1.39, V_c=0.3, V_v=1.22, A_c=0.39, B_c=0.81, B_v=1.32)
R = 3
M_COARSE = 100
M_REF = 204800
CK_M = (100, 200, 400, 800, 1600, 6400, 25600, 102400)
DENSE_M = (100, 200, 400, 800, 1600)


def grid(M):
    return uniform_grid(LO, HI, M)


def initial(M):
    """Exact bin masses of the gap PDF (integrated analytically per bin)."""
    e = grid(M)
    a, b = np.clip(e[:-1], 0.2, None), np.clip(e[1:], 0.2, None)
    Fpos = lambda x: -(x + 1) * np.exp(-x)                 # int x e^-x
    pos = np.where(b > a, Fpos(b) - Fpos(a), 0.0)
    a2, b2 = np.clip(e[:-1], None, -0.2), np.clip(e[1:], None, -0.2)
    neg = np.where(b2 > a2, (np.exp(1.5 * b2) - np.exp(1.5 * a2)) / 1.5 * 0.5, 0.0)
    p = pos + neg
    return p / p.sum()


def coarse(P, lo, hi):
    r = P.size // M_COARSE
    return Propagated(P.reshape(M_COARSE, r).sum(axis=1), float(lo), float(hi))


def timed(fn, repeats=R):
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, float(np.median(ts))


def final_of(pred):
    return pred.P[-1], pred.lost_low[-1], pred.lost_high[-1], pred.Z[-1]


def run_ck(M, sub=1, method="auto"):
    ck = ChapmanKolmogorov(KERNEL, grid(M), method=method)
    if sub == 1:
        return final_of(propagate_path(ck, initial(M), PHIS, PHI_J))
    P, lo, hi = initial(M), 0.0, 0.0
    for _ in range(NSTEP):
        for _ in range(sub):
            o = ck.step(P, GAMMA / sub)
            P, lo, hi = o.P, lo + o.lost_low, hi + o.lost_high
        o = ck.rescale(P, 1 / (1 + GAMMA))
        P, lo, hi = o.P, lo + o.lost_low, hi + o.lost_high
    e = grid(M)
    return P, lo, hi, 6 * (mass_above(P, e) + hi)


def run_me(M, h=None, me_method="expm", **kw):
    me = MasterEquation(KERNEL, grid(M), h=h, method=me_method)
    return final_of(propagate_path(me, initial(M), PHIS, PHI_J, **kw))


def run_mc(N, seed):
    rng = np.random.default_rng(seed)
    e = grid(1600)
    P0 = initial(1600)
    idx = rng.choice(P0.size, size=N, p=P0)
    x = e[idx] + rng.random(N) * np.diff(e)[idx]
    return monte_carlo_path(KERNEL, x, PHIS, PHI_J, rng)[-1]


def main():
    t_start = time.perf_counter()
    os.makedirs(OUT, exist_ok=True)
    gc = grid(M_COARSE)
    print("references ...", flush=True)
    t0 = time.perf_counter()
    ref_ck = run_ck(M_REF)
    print(f"  CK M={M_REF}: {time.perf_counter() - t0:.1f} s", flush=True)
    ref_drv = run_me(3200)
    ref_h = run_me(1600, h=GAMMA)
    refs = {"ck": ref_ck, "drv": ref_drv, "h": ref_h}
    ref_c = {k: coarse(v[0], v[1], v[2]) for k, v in refs.items()}
    rows = []

    def add(method, model, res, t, M="", sub="", rtol="", N="", samples=None):
        row = dict(method=method, M=M, substeps=sub, rtol=rtol, n_samples=N, time_s=t)
        for tag, key in (("same", model), ("ck", "ck")):
            ref = ref_c[key]
            if samples is not None:
                # KS against the fine reference (a coarse piecewise-uniform cdf would add its own
                # within-bin error); L1 on the coarse grid
                fr = refs[key]
                fine = Propagated(fr[0], fr[1], fr[2])
                ks = compare_pdfs(fine, samples, grid(fr[0].size), kind="samples").ks
                l1 = compare_pdfs(ref, samples, gc, kind="samples").l1
                c = type(compare_pdfs(ref, ref.P, gc))(l1=l1, ks=ks, n_measured=samples.size)
                Z = 6 * np.mean(samples > 0)
            else:
                P, lo, hi, Z = res
                c = compare_pdfs(coarse(P, lo, hi), coarse(P, lo, hi).P, gc)  # placeholder
                pc = coarse(P, lo, hi)
                l1 = float(np.abs(pc.P - ref.P).sum() + abs(pc.lost_low - ref.lost_low)
                           + abs(pc.lost_high - ref.lost_high))
                Fa = pc.lost_low + np.concatenate([[0.0], np.cumsum(pc.P)])
                Fb = ref.lost_low + np.concatenate([[0.0], np.cumsum(ref.P)])
                c = type(c)(l1=l1, ks=float(np.max(np.abs(Fa - Fb))), n_measured=0)
            row[f"l1_{tag}"] = c.l1
            row[f"ks_{tag}"] = c.ks
            row[f"dZ_{tag}"] = abs(Z - refs[key][3])
        rows.append(row)
        print(f"  {method:12s} M={M!s:5s} sub={sub!s:3s} rtol={rtol!s:6s} N={N!s:8s} t={t:8.4f}s "
              f"L1={row['l1_same']:.2e} KS={row['ks_same']:.2e} L1(ck)={row['l1_ck']:.2e}", flush=True)

    print("CK ...", flush=True)
    for M in CK_M:
        res, t = timed(lambda: run_ck(M), repeats=R if M < 25600 else 1)
        add("CK", "ck", res, t, M=M, sub=1)
    for M in DENSE_M:
        res, t = timed(lambda: run_ck(M, method="dense"))
        add("CK-dense", "ck", res, t, M=M, sub=1)
    for sub in (2, 4, 8):
        res, t = timed(lambda: run_ck(400, sub))
        add("CK-sub", "ck", res, t, M=400, sub=sub)
    print("ME ...", flush=True)
    for M in (100, 200, 400, 800, 1600):
        res, t = timed(lambda: run_me(M))
        add("ME-drv-expm", "drv", res, t, M=M, sub=1)
    expm400 = run_me(400)

    def integ_err(res):
        # integrator error alone: L1 against expm_multiply on the same M = 400 grid
        return float(np.abs(res[0] - expm400[0]).sum() + abs(res[1] - expm400[1]) + abs(res[2] - expm400[2]))

    for rtol in (1e-3, 1e-5, 1e-7, 1e-9):
        res, t = timed(lambda: run_me(400, method="ivp", rtol=rtol, atol=rtol * 1e-3))
        add("ME-drv-ivp", "drv", res, t, M=400, sub=1, rtol=rtol)
        rows[-1]["l1_integrator"] = integ_err(res)
    for sub in (4, 16):
        res, t = timed(lambda: run_me(400, method="ivp", rtol=1e-3, atol=1e-6, n_steps=sub))
        add("ME-drv-ivp", "drv", res, t, M=400, sub=sub, rtol=1e-3)
        rows[-1]["l1_integrator"] = integ_err(res)
    for M in (100, 200, 400, 800):
        res, t = timed(lambda: run_me(M, h=GAMMA))
        add("ME-h-expm", "h", res, t, M=M, sub=1)
    for M in (800, 6400):
        res, t = timed(lambda: run_me(M, h=GAMMA, me_method="poisson"), repeats=1)
        add("ME-h-poisson", "h", res, t, M=M, sub=1)
    print("MC ...", flush=True)
    for N in (1_000, 10_000, 100_000, 1_000_000):
        ts, outs = [], []
        for seed in range(R if N < 1_000_000 else 1):     # one seed at 1e6 keeps the run short
            t0 = time.perf_counter()
            s = run_mc(N, seed)
            ts.append(time.perf_counter() - t0)
            outs.append(s)
        # medians over seeds of time and of each error
        sub_rows = []
        for s in outs:
            add("MC", "ck", None, 0.0, N=N, samples=s)
            sub_rows.append(rows.pop())
        med = {k: float(np.median([r[k] for r in sub_rows])) for k in sub_rows[0]
               if k.startswith(("l1", "ks", "dZ"))}
        rows.append(dict(method="MC", M="", substeps="", rtol="", n_samples=N,
                         time_s=float(np.median(ts)), **med))
        r = rows[-1]
        print(f"  MC N={N}: t={r['time_s']:.3f}s KS={r['ks_same']:.2e} L1={r['l1_same']:.2e}", flush=True)

    keys = ["method", "M", "substeps", "rtol", "n_samples", "time_s", "l1_same", "ks_same", "dZ_same",
            "l1_ck", "ks_ck", "dZ_ck", "l1_integrator"]
    with open(os.path.join(OUT, "propagators_error_vs_runtime.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    # cheapest configuration per method reaching a target error (KS vs the CK reference for
    # CK and MC; vs its own reference for the ME variants)
    lines = ["# Propagators: error against run time", "",
             f"Kernel {KERNEL!r}; {NSTEP} steps of gamma = {GAMMA} (rescaled between steps); grid "
             f"[{LO}, {HI}]; initial PDF with a gap |xi| < 0.2.  Times are medians of {R} runs "
             "(MC: medians over seeds of time and errors) on this machine; errors of the final PDF, on "
             f"a {M_COARSE}-bin grid.  'same' = against the method's own converged reference "
             f"(CK/CK-dense/MC/CK-sub: CK M={M_REF}; ME-drv: ME-drv M=3200; ME-h: ME-h M=1600), 'ck' = against "
             "the CK reference (for ME variants this is the model difference, not a numerical error).", "",
             "| method | M | substeps | rtol | N samples | time [s] | L1 same | KS same | dZ same | L1 vs CK | KS vs CK | L1 integrator |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['method']} | {r['M']} | {r['substeps']} | {r['rtol']} | {r['n_samples']} | "
                     f"{r['time_s']:.4f} | {r['l1_same']:.2e} | {r['ks_same']:.2e} | {r['dZ_same']:.1e} | "
                     f"{r['l1_ck']:.2e} | {r['ks_ck']:.2e} | "
                     + (f"{r['l1_integrator']:.1e} |" if "l1_integrator" in r else " |"))
    lines += ["", "## Cheapest configuration reaching a target KS distance (own reference)", "",
              "| target KS | " + " | ".join(m for m in ("CK", "CK-dense", "ME-drv-expm", "ME-drv-ivp", "ME-h-expm", "ME-h-poisson", "MC")) + " |",
              "|---|---|---|---|---|---|---|---|"]
    for tgt in (1e-2, 1e-3, 1e-4, 1e-5):
        cells = []
        for m in ("CK", "CK-dense", "ME-drv-expm", "ME-drv-ivp", "ME-h-expm", "ME-h-poisson", "MC"):
            ok = [r for r in rows if r["method"] == m and r["ks_same"] <= tgt]
            if ok:
                b = min(ok, key=lambda r: r["time_s"])
                tag = f"M={b['M']}" if m != "MC" else f"N={b['n_samples']}"
                if m == "ME-drv-ivp":
                    tag += f", rtol={b['rtol']}"
                cells.append(f"{b['time_s']:.3g} s ({tag})")
            else:
                cells.append("not reached")
        lines.append(f"| {tgt:g} | " + " | ".join(cells) + " |")
    lines += ["", "L1 integrator (ME-drv-ivp rows): L1 against expm_multiply on the same grid, i.e. the "
              "integrator's own error; the 'same' columns are dominated by the grid.  MC at N = 1e6: one seed.", "",
              "CK-sub rows: splitting a step into n sub-steps of gamma/n is a different model whose "
              "spread shrinks (width ~ gamma); their 'L1 vs CK' is the size of that effect, and ME-drv "
              "is its n -> infinity limit (pure drift plus grid-scale diffusion).", "",
              f"Total benchmark wall time: {time.perf_counter() - t_start:.1f} s."]
    with open(os.path.join(OUT, "propagators_error_vs_runtime.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
        for m, mk in (("CK", "o-"), ("CK-dense", "o--"), ("ME-drv-expm", "s-"), ("ME-drv-ivp", "^"), ("ME-h-expm", "d-"), ("ME-h-poisson", "d--"),
                      ("MC", "x-"), ("CK-sub", "v")):
            rr = [r for r in rows if r["method"] == m]
            for a, key in zip(ax, ("ks_same", "ks_ck")):
                a.loglog([r["time_s"] for r in rr], [max(r[key], 1e-16) for r in rr], mk, label=m)
        ax[0].set_title("KS vs own converged reference")
        ax[1].set_title("KS vs CK reference (incl. model difference)")
        for a in ax:
            a.set_xlabel("run time [s] (median)")
            a.set_ylabel("KS distance of final PDF")
            a.grid(True, which="both", alpha=0.3)
        ax[0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(os.path.join(OUT, "propagators_error_vs_runtime.png"), dpi=120)
    except Exception as exc:  # the table is the deliverable; a missing backend must not lose it
        print(f"plot failed: {exc}")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
