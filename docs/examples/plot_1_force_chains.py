"""
A packing and its force chains
==============================

Prepare a static poly-dispersed frictionless packing (the paper's PL system at small N),
then draw the disks and the contact network with a line width proportional to the
normal force ``f = k_n x`` (overlap x): the force chains.
"""

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.patches import Circle

import granstoch as gs

scene = gs.Scene.preset("PL", n=300, seed=1)
packing = gs.prepare(scene, x_target=3e-3)      # mean overlap 3e-3 sigma_bar
print(packing)
print(f"phi = {packing.phi:.4f}, x_m = {packing.mean_overlap:.2e}, "
      f"p/k_n = {packing.pressure:.2e}, Z = {packing.coordination:.2f}, "
      f"rattlers = {int(packing.rattlers.sum())}")

# %%
# Contacts are ``(i, j, shift)``: the partner ``j`` sits at ``positions[j] + shift * box``
# (periodic images), and ``overlaps`` are in the same order.
i, j, shift = packing.contacts()
x = packing.overlaps
p0 = packing.positions[i]
p1 = packing.positions[j] + shift * packing.box
segments = np.stack([p0, p1], axis=1)

fig, ax = plt.subplots(figsize=(6, 6))
disks = [Circle(c, r) for c, r in zip(packing.positions, packing.radii)]
colors = np.where(packing.rattlers, "0.85", "0.65")
ax.add_collection(PatchCollection(disks, facecolor=colors, edgecolor="0.4", linewidth=0.3))
ax.add_collection(LineCollection(segments, linewidths=3.0 * x / x.max(), colors="C3"))
ax.set_xlim(0, packing.box)
ax.set_ylim(0, packing.box)
ax.set_aspect("equal")
ax.set_xlabel(r"$x / \bar\sigma$")
ax.set_ylabel(r"$y / \bar\sigma$")
ax.set_title(f"PL, N = {packing.n}: force chains (width $\\propto k_n x$); rattlers light")
plt.show()

# %%
# The distribution of contact forces has the familiar exponential tail.
fig, ax = plt.subplots(figsize=(5, 3.5))
ax.hist(x / x.mean(), bins=30, density=True, color="C0")
ax.set_yscale("log")
ax.set_xlabel(r"$f / \langle f \rangle$")
ax.set_ylabel("PDF")
plt.show()
