"""Bit-level fingerprint of the engine and the analysis, for refactors that must not change
results.

    python benchmarks/fingerprint.py            # prints one sha256 per workload

Each line hashes the raw bytes of a workload's outputs (positions, radii, velocities, the
relaxer's step count) so that a change of even one ulp shows up.  Compare the output
before and after a change; identical lines mean identical results.
"""
import hashlib
import os
import sys
import tempfile

import numpy as np

import granstoch as gs


def _h(*arrays) -> str:
    m = hashlib.sha256()
    for a in arrays:
        m.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())
    return m.hexdigest()[:16]


def _state(p):
    parts = [p.positions, p.radii, [p.box]]
    if p.velocities is not None:
        parts.append(p.velocities)
    if p.omegas is not None:
        parts.append(p.omegas)
    return parts


def main() -> int:
    out = {}
    bl = gs.prepare(gs.Scene.preset("BL", n=512, seed=3, tol=1e-10), x_target=1e-3)
    out["prepare BL"] = _h(*_state(bl))
    pn = gs.prepare(gs.Scene.preset("PN", n=300, seed=5), x_target=4e-3)
    out["prepare PN"] = _h(*_state(pn))
    after, info = gs.Compressor(4e-5, tol=1e-10).compress(bl)
    out["compress FIRE"] = _h(*_state(after), [info.relax.steps if hasattr(info, "relax") else 0])
    after2, _ = gs.Compressor(4e-5).compress(pn)
    out["compress DampedMD"] = _h(*_state(after2))
    hot = bl.replace(velocities=np.random.default_rng(1).normal(0, 1e-3, (bl.n, 2)))
    md = gs.run_nve(hot, 2000)
    md_p = md[0] if isinstance(md, tuple) else getattr(md, "packing", md)
    out["run_nve"] = _h(*_state(md_p))
    f, _ = gs.evaluate_forces(pn)
    out["forces PN"] = _h(f)
    tri = gs.Triangulation(bl)
    tr = gs.Transitions.from_compression(bl, after, triangulation=tri, phi_j=0.84)
    out["transitions"] = _h(tr.xi, tr.xi_after, tr.kind)
    # a small sweep through the public pipeline: its Table 2 csv, byte for byte
    with tempfile.TemporaryDirectory() as tmp:
        d = gs.SaitohDesign(scenes=(gs.Scene.preset("PL", n=96, tol=1e-10),), samples=2,
                          label="FP", deltas=(4e-2, 1.2e-2, 4e-3), dphis=(4e-5, 4e-6))
        gs.run_design(d, os.path.join(tmp, "store"), executor="serial", quiet=True)
        an = gs.analyse_store(os.path.join(tmp, "store"), d)
        paths = gs.write_table2(an, tmp)
        csv = open(paths["csv"], "rb").read()
        out["table2.csv"] = hashlib.sha256(csv).hexdigest()[:16]
    for k, v in out.items():
        print(f"{k:20s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
