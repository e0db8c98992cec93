"""
Fit a transition kernel
=======================

The stochastic model describes one compression step by a kernel ``W(xi'|xi)``: on each
branch (contacts ``c``, ``xi > 0``; virtual contacts ``v``, ``xi <= 0``) the new overlap is
a linear mean line plus a q-Gaussian fluctuation whose width grows in proportion to the
scaled strain increment ``gamma = dphi / (phi - phi_J)`` (self-similarity).

Here the truth is known: transitions are drawn from a
:class:`~granstoch.TransitionKernel` with the paper's values for the PN system at several
``gamma`` with
:func:`~granstoch.synthetic_transitions`, and :func:`~granstoch.fit_kernel` recovers
its parameters (the same call fits measured :class:`~granstoch.Transitions`).
"""

import matplotlib.pyplot as plt
import numpy as np

import granstoch as gs

# the paper's kernel of PN (poly-dispersed, frictional)
truth = gs.TransitionKernel(q_c=1.19, q_v=1.09, V_c=0.30, V_v=1.22, A_c=0.39, B_c=0.81,
                            B_v=1.32)
rng = np.random.default_rng(0)
# source overlaps: contacts xi > 0 with mean 1 (x / x_bar), gaps xi < 0
xi = np.concatenate([rng.gamma(2.0, 0.5, 4000), -rng.exponential(2.0, 2000)])
gammas = [1e-4, 3e-4, 1e-3, 3e-3]
steps = [gs.synthetic_transitions(truth, xi, g, rng) for g in gammas]

kernel, report = gs.fit_kernel(steps)
for name in ("q_c", "q_v", "V_c", "V_v", "A_c", "B_c", "B_v"):
    print(f"{name}: truth {getattr(truth, name):6.3f}   fitted {getattr(kernel, name):6.3f}")

# %%
# The self-similar collapse: ``Xi_c / gamma`` (the deviation from the mean line divided
# by ``gamma``) has the same distribution at every step, the fitted q-Gaussian.
fig, ax = plt.subplots(figsize=(5, 3.8))
for tr, g in zip(steps, gammas):
    r = gs.scaled_residuals(tr, "c")
    ax.hist(r, bins=np.linspace(-3, 3, 61), density=True, histtype="step",
            label=rf"$\gamma = {g:g}$")
u = np.linspace(-3, 3, 400)
ax.plot(u, gs.q_gaussian(kernel.q_c, kernel.V_c).pdf(u), "k--",
        label=rf"fit: $q_c = {kernel.q_c:.2f}$")
ax.set_yscale("log")
ax.set_ylim(1e-3, None)
ax.set_xlabel(r"$\Xi_c / \gamma$")
ax.set_ylabel(r"$\gamma\, W_c$")
ax.legend(fontsize=8)
plt.show()
