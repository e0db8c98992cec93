"""
Compress a packing and classify the transitions
===============================================

One quasi-static compression step ``dphi`` (radii scaled, positions affinely moved, then
relaxed), the periodic weighted (radical) Delaunay triangulation of the packing before the
step, and the generalized overlaps ``xi = x / x_bar`` of its edges before and after:
contacts have ``xi > 0``, virtual contacts (gaps between Delaunay neighbours) ``xi < 0``.
Each edge is a CC, VV, CV (contact opens) or VC (gap closes) transition.
"""

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection

import granstoch as gs

packing = gs.prepare(gs.Scene.preset("BL", n=256, seed=3), x_target=2e-3)
after, info = gs.Compressor(dphi=4e-4).compress(packing)
print(f"phi {packing.phi:.5f} -> {after.phi:.5f}, relaxed in {info.steps} steps")

tri = gs.Triangulation(packing)
print(tri)
tr = gs.Transitions.from_compression(packing, after, triangulation=tri)
print("transitions:", tr.counts(), f"(x_bar = {tr.x_bar:.2e})")

# %%
# The triangulation: contact edges dark, virtual edges light.
p0 = tri.positions[tri.edges[:, 0]]
p1 = tri.positions[tri.edges[:, 1]] + tri.edge_shifts * tri.box
fig, ax = plt.subplots(figsize=(5.5, 5.5))
for mask, style in ((~tri.contact_mask, dict(colors="0.75", linewidths=0.5)),
                    (tri.contact_mask, dict(colors="k", linewidths=0.9))):
    ax.add_collection(LineCollection(np.stack([p0[mask], p1[mask]], axis=1), **style))
ax.set_xlim(0, tri.box)
ax.set_ylim(0, tri.box)
ax.set_aspect("equal")
ax.set_title("weighted Delaunay triangulation: contacts (dark), virtual edges (light)")
plt.show()

# %%
# Overlap after the step against before: the four kinds of transition.  The affine
# prediction (positions and radii scaled together) is the dashed line.
fig, ax = plt.subplots(figsize=(5, 4))
for code, name in enumerate(gs.KIND_NAMES):
    m = tr.kind == code
    ax.scatter(tr.xi[m], tr.xi_after[m] - tr.xi[m], s=4, label=f"{name} ({m.sum()})")
order = np.argsort(tr.xi)
ax.plot(tr.xi[order], tr.xi_affine[order] - tr.xi[order], "k--", lw=1, label="affine")
ax.set_xlabel(r"$\xi$")
ax.set_ylabel(r"$\xi' - \xi$")
ax.legend(markerscale=3, fontsize=8)
plt.show()
