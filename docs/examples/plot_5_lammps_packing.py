"""
Read a LAMMPS packing and analyse it
====================================

A configuration made by another code: here a LAMMPS data file (``atom_style sphere``,
lines ``id type diameter density x y z``) of a bi-dispersed 2D system, written out the way
LAMMPS' ``write_data`` does, box centred on the origin.  granstoch reads it, relaxes it to a
static packing, measures it, and writes it for OVITO / HOOMD-blue (GSD) and back for LAMMPS.
"""

import os
import tempfile

import matplotlib.pyplot as plt
import numpy as np

import granstoch as gs

# --- a LAMMPS data file, as another code would have written it
rng = np.random.default_rng(7)
n, phi = 200, 0.86
d = np.where(np.arange(n) % 2 == 0, 1.0, 1.4) / 1.2         # mean diameter 1
L = np.sqrt(np.pi * np.sum((d / 2) ** 2) / phi)
xy = rng.uniform(-L / 2, L / 2, (n, 2))
density = 1.0 / (4.0 / 3.0 * np.pi * (d / 2) ** 3)           # m = 1 under LAMMPS' rule
lines = ["LAMMPS data file via write_data", "", f"{n} atoms", "2 atom types", "",
         f"{-L / 2} {L / 2} xlo xhi", f"{-L / 2} {L / 2} ylo yhi", "-0.5 0.5 zlo zhi", "",
         "Atoms # sphere", ""]
lines += [f"{k + 1} {1 + (d[k] > 1)} {d[k]} {density[k]} {xy[k, 0]} {xy[k, 1]} 0"
          for k in range(n)]
folder = tempfile.mkdtemp()
path = os.path.join(folder, "lammps.data")
with open(path, "w") as fh:
    fh.write("\n".join(lines) + "\n")

# %%
# Read it: positions come back in granstoch's box ``[0, L)``, masses from LAMMPS' own rule.
raw = gs.read_lammps_data(path, scene=gs.Scene(n=n, diameters=(1.0, 1.4)))
print(raw, f"masses {raw.masses.min():.3f}..{raw.masses.max():.3f}")
print(f"as read: max |a| = {raw.max_acceleration:.2e}, p/k_n = {raw.pressure:.3e}")

packing, result = gs.FIRE().relax(raw)
print(f"relaxed ({result.steps} FIRE steps): max |a| = {packing.max_acceleration:.1e}, "
      f"p/k_n = {packing.pressure:.3e}, Z = {packing.coordination:.2f}, "
      f"x_m = {packing.mean_overlap:.2e}")

# %%
# The weighted Delaunay triangulation and its generalized overlaps.
tri = gs.Triangulation(packing)
xi = tri.overlaps / packing.mean_overlap
fig, ax = plt.subplots(figsize=(5, 3.5))
ax.hist(xi, bins=np.linspace(-12, 4, 81), density=True, color="C0")
ax.axvline(0, color="k", lw=0.8)
ax.set_yscale("log")
ax.set_xlabel(r"$\xi = x / \bar{x}$ (Delaunay edges)")
ax.set_ylabel("PDF")
ax.set_title(f"{tri.n_contacts} contacts of {tri.n_edges} Delaunay edges "
             f"({np.mean(xi < -12):.0%} of the edges have xi < -12)")
plt.show()

# %%
# Write it for OVITO or HOOMD-blue (GSD, exact round trip) and back for LAMMPS.
gs.write_gsd(packing, os.path.join(folder, "packing.gsd"))
gs.write_lammps_data(packing, os.path.join(folder, "relaxed.data"), pair_style="harmonic/cut")
back = gs.read_gsd(os.path.join(folder, "packing.gsd"))
print("GSD round trip exact:", np.array_equal(back.positions, packing.positions))
