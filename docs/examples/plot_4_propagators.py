"""
Propagate an overlap PDF: Chapman-Kolmogorov, master equation and Monte Carlo
=============================================================================

With a kernel, the PDF of the generalized overlaps can be carried along a compression
path without simulating particles: a Chapman-Kolmogorov (CK) step per compression step
(the paper's Eq. 9), or the master equation (Eq. 10) integrated over the same scaled strain.
After every step ``xi`` is rescaled by the new mean overlap, ``x_bar = A (phi - phi_J)``.
A Monte Carlo propagation of samples with the same kernel is the independent reference.
"""

import matplotlib.pyplot as plt
import numpy as np

import granstoch as gs

# the paper's kernel of PN (poly-dispersed, frictional)
kernel = gs.TransitionKernel(q_c=1.19, q_v=1.09, V_c=0.30, V_v=1.22, A_c=0.39, B_c=0.81,
                            B_v=1.32)
rng = np.random.default_rng(1)
samples = np.concatenate([rng.gamma(2.0, 0.5, 40000), -rng.exponential(2.0, 20000)])
grid = gs.uniform_grid(-12.0, 8.0, 400)                  # bin edges; 0 is an edge
P0, lost_lo, lost_hi = gs.histogram_masses(samples, grid)

phi_j = 0.84
phis = phi_j + np.geomspace(1e-3, 2e-3, 9)               # eight steps of equal gamma
ck = gs.propagate_path(gs.ChapmanKolmogorov(kernel, grid), P0, phis, phi_j)
gamma = (phis[1] - phis[0]) / (phis[0] - phi_j)
# the master equation with the CK chain's generator at reference step h = gamma: steps of
# size gamma arriving as a Poisson process (keeps the fluctuations of one step)
me = gs.propagate_path(gs.MasterEquation(kernel, grid, h=gamma), P0, phis, phi_j)
mc = gs.monte_carlo_path(kernel, samples, phis, phi_j, rng)

for name, pred in (("CK", ck), ("ME", me)):
    cmp = gs.compare_pdfs(pred.P[-1], mc[-1], grid, kind="samples")
    print(f"{name}: KS distance to Monte Carlo {cmp.ks:.4f}, L1 {cmp.l1:.4f}")
print("fraction of contacts along the path (CK):", np.round(ck.Z / 6, 3))

# %%
centres = 0.5 * (grid[1:] + grid[:-1])
fig, ax = plt.subplots(figsize=(5.5, 3.8))
ax.plot(centres, gs.to_density(P0, grid), color="0.6", label=r"start, $\phi - \phi_J = 10^{-3}$")
ax.hist(mc[-1], bins=grid, density=True, histtype="stepfilled", color="C0", alpha=0.3,
        label=r"Monte Carlo, $\phi - \phi_J = 2 \times 10^{-3}$")
ax.plot(centres, gs.to_density(ck.P[-1], grid), "C1", label="Chapman-Kolmogorov")
ax.plot(centres, gs.to_density(me.P[-1], grid), "C2--", label=rf"master equation ($h = {gamma:.2f}$)")
ax.set_xlabel(r"$\xi = x / \bar{x}$")
ax.set_ylabel(r"$P(\xi)$")
ax.set_xlim(-8, 6)
ax.set_yscale("log")
ax.set_ylim(1e-3, 3.0)
ax.legend(fontsize=8)
plt.show()
