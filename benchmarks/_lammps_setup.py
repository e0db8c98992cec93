"""LAMMPS set-up for the side-by-side benchmarks (and the optional cross-check test).

Everything here is plain numpy + the ``lammps`` PyPI package (optional extra ``[bench]``);
nothing in granstoch imports it.  One LAMMPS instance is built per workload from arrays
(positions, radii, box, velocities), so the two codes always start from the same state.

LAMMPS pitfalls handled here (measured; benchmarks/README.md has the figures):

* the PyPI wheel links ``libmpi.so.12`` from the ``mpich`` wheel (``pip install
  lammps[mpi]``), which is not on the loader path: :func:`import_lammps` preloads it;
* ``atom_style sphere`` gives mass = density 4/3 pi r^3 even in 2D: every ``rmass`` is set
  to 1 explicitly (``scatter_atoms``) and checked (:func:`check_masses`);
* ``pair_style harmonic/cut`` is E = K (r_c - r)^2, so K = k_n / 2, with one pair_coeff per
  pair of types and r_c = R_i + R_j (types = distinct radii);
* the gran styles multiply gamma_n, gamma_t by the effective mass m_i m_j / (m_i + m_j)
  (= 1/2 here): gamma_lammps = eta / m_eff;
* ``fix nve/sphere disc`` (I = m r^2 / 2) plus ``fix enforce2d``;
* FIRE: ``min_style fire`` with ``integrator eulerimplicit`` (FIRE 2.0) and
  ``min_modify norm max`` so ``ftol`` is on the largest per-atom |F|, not the 2-norm of the
  global 2N vector.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import math
import os
import time

import numpy as np

__all__ = ["import_lammps", "LammpsRun", "lammps_available", "fire_defaults", "bidisperse"]

_LAMMPS = None
_LAMMPS_ERR = None

#: FIRE 2.0 parameters (LAMMPS' defaults, Guenole et al. 2020), stated explicitly so the
#: protocol is recorded.  ``tmax`` is dt_max / dt.
fire_defaults = dict(integrator="eulerimplicit", tmax=10.0, tmin=0.02, delaystep=20,
                     dtgrow=1.1, dtshrink=0.5, alpha0=0.25, alphashrink=0.99,
                     vdfmax=2000, halfstepback="yes", initialdelay="yes", dmax=0.1)


def import_lammps():
    """The ``lammps`` module, with the mpich wheel's libmpi preloaded; raises ImportError."""
    global _LAMMPS, _LAMMPS_ERR
    if _LAMMPS is not None:
        return _LAMMPS
    if _LAMMPS_ERR is not None:
        raise ImportError(_LAMMPS_ERR)
    try:
        import lammps  # noqa: F401  (fails only at instance creation if libmpi is missing)
        try:
            dist = importlib.metadata.distribution("mpich")
            for f in dist.files or ():
                if str(f).endswith("libmpi.so.12"):
                    ctypes.CDLL(str(dist.locate_file(f).resolve()), mode=ctypes.RTLD_GLOBAL)
                    break
        except importlib.metadata.PackageNotFoundError:
            pass
        lmp = lammps.lammps(cmdargs=["-nocite", "-log", "none", "-screen", "none"])
        missing = {"GRANULAR", "EXTRA-PAIR"} - set(lmp.installed_packages)
        lmp.close()
        if missing:
            raise ImportError(f"LAMMPS lacks packages {sorted(missing)}")
    except (ImportError, OSError) as exc:
        _LAMMPS_ERR = f"lammps not usable: {exc}"
        raise ImportError(_LAMMPS_ERR) from None
    _LAMMPS = lammps
    return lammps


def lammps_available() -> bool:
    try:
        import_lammps()
        return True
    except ImportError:
        return False


def _types_of(radii):
    """Map radii to LAMMPS types (1-based) by distinct value (relative tolerance 1e-12)."""
    r = np.asarray(radii, dtype=float)
    uniq = np.unique(np.round(r / r.max(), 12))
    if len(uniq) > 16:
        raise ValueError(f"harmonic/cut needs one type per radius: {len(uniq)} radii is too many")
    types = np.searchsorted(uniq, np.round(r / r.max(), 12)) + 1
    rad_of_type = np.array([float(r[types == t][0]) for t in range(1, len(uniq) + 1)])
    return types.astype(np.int64), rad_of_type


class LammpsRun:
    """One LAMMPS instance holding a 2D periodic disk configuration.

    Parameters
    ----------
    positions : (N, 2) float
    radii : (N,) float
    box : float
        Side L of the periodic square box.
    model : {"harmonic", "gran", "hooke"}
        ``harmonic/cut`` (frictionless, conservative), ``gran/hooke/history`` or
        ``gran/hooke`` (no shear history: the peer of a frictionless spring-dashpot).
    k_n, k_t, eta_n, eta_t, mu : float
        Contact law in granstoch's convention (eta = force per relative velocity).
    dt : float
        Time step (also FIRE's initial step).
    velocities : (N, 2) float, optional
    omegas : (N,) float, optional
        Angular velocities (gran only).
    skin : float
        Neighbour skin (LAMMPS rebuilds when some atom moved more than skin / 2).
    threads : int
        1: plain styles.  > 1: the OPENMP package (``package omp``, ``suffix omp``).
    integrate : bool
        Add the time integrator fixes (nve or nve/sphere disc, enforce2d); FIRE runs
        without them (``minimize`` needs no time integrator).
    """

    def __init__(self, positions, radii, box, *, model="harmonic", k_n=1.0, k_t=0.5,
                 eta_n=0.0, eta_t=0.0, mu=0.0, dt=0.05, velocities=None, omegas=None,
                 skin=0.3, threads=1, integrate=True, background_damping=0.0):
        lammps = import_lammps()
        pos = np.ascontiguousarray(positions, dtype=float)
        rad = np.ascontiguousarray(radii, dtype=float)
        n = rad.shape[0]
        self.n, self.box, self.model = n, float(box), model
        self.types, self.rad_of_type = _types_of(rad)
        args = ["-nocite", "-log", "none", "-screen", "none"]
        if threads > 1:
            args += ["-pk", "omp", str(threads), "-sf", "omp"]
        os.environ["OMP_NUM_THREADS"] = str(threads)
        self.lmp = lmp = lammps.lammps(cmdargs=args)
        L = self.box
        nt = len(self.rad_of_type)
        for c in ["units lj", "dimension 2", "boundary p p p", "atom_style sphere",
                  "atom_modify map array",
                  f"region box block 0 {L!r} 0 {L!r} -0.5 0.5",
                  f"create_box {nt} box", f"timestep {dt!r}",
                  f"neighbor {skin!r} bin", "neigh_modify delay 0 every 1 check yes",
                  "thermo 0", "thermo_modify norm no lost error"]:
            lmp.command(c)
        x = np.zeros((n, 3))
        x[:, :2] = pos
        v = np.zeros((n, 3))
        if velocities is not None:
            v[:, :2] = velocities
        ids = list(range(1, n + 1))
        lmp.create_atoms(n, ids, self.types.tolist(), x.ravel().tolist(), v.ravel().tolist())
        if lmp.get_natoms() != n:
            raise RuntimeError(f"LAMMPS created {lmp.get_natoms()} of {n} atoms")
        self._scatter("radius", rad)
        self._scatter("rmass", np.ones(n))
        if omegas is not None:
            om = np.zeros((n, 3))
            om[:, 2] = omegas
            self._scatter("omega", om, 3)
        if model == "harmonic":
            lmp.command("pair_style harmonic/cut")
            for a in range(nt):
                for b in range(a, nt):
                    rc = self.rad_of_type[a] + self.rad_of_type[b]
                    lmp.command(f"pair_coeff {a + 1} {b + 1} {0.5 * k_n!r} {float(rc)!r}")
            if integrate:
                lmp.command("fix integ all nve")
        elif model in ("gran", "hooke"):
            # gran styles multiply gamma by m_eff = m_i m_j/(m_i+m_j) = 1/2 (all masses 1)
            meff = 0.5
            lmp.command("comm_modify vel yes")
            style = "gran/hooke/history" if model == "gran" else "gran/hooke"
            lmp.command(f"pair_style {style} {k_n!r} {k_t!r} {eta_n / meff!r} "
                        f"{eta_t / meff!r} {mu!r} 1")
            lmp.command("pair_coeff * *")
            if integrate:
                lmp.command("fix integ all nve/sphere disc")
        else:
            raise ValueError(f"model must be 'harmonic', 'gran' or 'hooke', got {model!r}")
        if background_damping:
            # granstoch damps dv/dt and domega/dt at the same rate gamma: F = -gamma m v
            # (m = 1) and T = -gamma I omega with I = R^2 / 2 per type (viscous/sphere)
            g = float(background_damping)
            lmp.command(f"fix visc all viscous {g!r}")
            if model != "harmonic":
                sc = " ".join(f"scale {t + 1} {float(0.5 * self.rad_of_type[t] ** 2)!r}"
                              for t in range(nt))
                lmp.command(f"fix vsph all viscous/sphere {g!r} {sc}")
        lmp.command("fix e2d all enforce2d")
        self.check_masses()

    # ------------------------------------------------------------------ helpers
    def _scatter(self, name, arr, count=1):
        arr = np.ascontiguousarray(arr, dtype=float).ravel()
        c = (ctypes.c_double * arr.size)(*arr)
        self.lmp.scatter_atoms(name, 1, count, c)

    def gather(self, name, count):
        """Per-atom property ordered by atom id: (N,) or (N, count) float."""
        raw = self.lmp.gather_atoms(name, 1, count)
        a = np.ctypeslib.as_array(raw).reshape(self.n, count) if count > 1 else \
            np.ctypeslib.as_array(raw).copy()
        return a.copy()

    def check_masses(self):
        m = self.gather("rmass", 1)
        if not np.allclose(m, 1.0, rtol=0, atol=1e-14):
            raise RuntimeError(f"LAMMPS masses are not 1: min {m.min()}, max {m.max()}")
        return m

    def positions(self):
        """(N, 2) positions wrapped into [0, L), by atom id."""
        x = self.gather("x", 3)[:, :2]
        return np.mod(x, self.box)

    def forces(self):
        """(N, 2) forces by atom id (after the last run/minimize or :meth:`evaluate`)."""
        return self.gather("f", 3)[:, :2]

    def torques(self):
        return self.gather("torque", 3)[:, 2]

    def evaluate(self):
        """Compute forces and energy at the current positions (``run 0``)."""
        self.lmp.command("run 0 post no")
        return self.forces(), float(self.lmp.get_thermo("pe"))  # thermo_modify norm no: total

    def step(self):
        return int(self.lmp.get_thermo("step"))

    # --------------------------------------------------------------- workloads
    def run_md(self, n_steps, warmup=100):
        """Timed ``run n_steps``; returns wall time [s] and ns per particle-step."""
        if warmup:
            self.lmp.command(f"run {warmup} post no")
        c0 = time.thread_time()
        t0 = time.perf_counter()
        self.lmp.command(f"run {n_steps} post no")
        wall = time.perf_counter() - t0
        return dict(wall=wall, cpu=time.thread_time() - c0, steps=n_steps,
                    ns_per_particle_step=wall / (n_steps * self.n) * 1e9)

    def fire(self, ftol=1e-6, maxiter=10_000_000, **params):
        """FIRE 2.0 to max per-atom |F| < ftol; wall time, iterations, final max |F|."""
        p = dict(fire_defaults)
        p.update(params)
        self.lmp.command("min_style fire")
        self.lmp.command("min_modify norm max " + " ".join(f"{k} {v}" for k, v in p.items()))
        s0 = self.step()
        t0 = time.perf_counter()
        self.lmp.command(f"minimize 0.0 {ftol!r} {maxiter} {2 * maxiter}")
        wall = time.perf_counter() - t0
        it = self.step() - s0
        f = self.forces()
        fmax = float(np.sqrt((f ** 2).sum(axis=1)).max())
        return dict(wall=wall, iterations=it, max_force=fmax, converged=fmax < ftol,
                    params=p)

    def damped_relax(self, tol=1e-6, vtol=None, max_steps=2_000_000, check_every=10):
        """Damped MD (contact damping + the fixes already set) until every |F| < tol,
        every R |torque| / I = 2 |torque| / R < tol and (if vtol) every |v| < vtol and
        R |omega| < vtol (granstoch's DampedMD criterion with m = 1), checked every
        ``check_every`` steps with ``fix halt``.  Note: LAMMPS' f includes the viscous
        force of ``fix viscous``.  Returns wall time and steps."""
        lmp = self.lmp
        # disk: angular acceleration * R = torque R / (m R^2 / 2) = 2 torque / R (m = 1)
        lmp.command("variable fn atom sqrt(fx*fx+fy*fy)")
        lmp.command("compute rot all property/atom tqz omegaz")
        lmp.command("variable tn atom abs(2.0*c_rot[1]/radius)")
        reduced, conds = "v_fn v_tn", [f"c_fmx[1]<{tol!r}", f"c_fmx[2]<{tol!r}"]
        if vtol is not None:
            lmp.command("variable vn atom sqrt(vx*vx+vy*vy)")
            lmp.command("variable wn atom abs(radius*c_rot[2])")
            reduced += " v_vn v_wn"
            conds += [f"c_fmx[3]<{vtol!r}", f"c_fmx[4]<{vtol!r}"]
        lmp.command(f"compute fmx all reduce max {reduced}")
        lmp.command(f"variable crit equal \"{'&&'.join(conds)}\"")
        lmp.command(f"fix halt all halt {check_every} v_crit == 1 error continue")
        s0 = self.step()
        t0 = time.perf_counter()
        lmp.command(f"run {max_steps} post no")
        wall = time.perf_counter() - t0
        steps = self.step() - s0
        f = self.forces()
        fmax = float(np.sqrt((f ** 2).sum(axis=1)).max())
        return dict(wall=wall, steps=steps, max_force=fmax, converged=steps < max_steps)

    def close(self):
        if self.lmp is not None:
            self.lmp.close()
            self.lmp = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def bidisperse(n=8192, phi=0.852, seed=0):
    """Random (overlapping) bi-dispersed 1:1.4 50:50 configuration, mean diameter 1."""
    rng = np.random.default_rng(seed)
    ds = 2.0 / 2.4
    d = np.where(np.arange(n) % 2 == 0, ds, 1.4 * ds)
    d = rng.permutation(d)
    r = d / 2
    box = math.sqrt(np.pi * np.sum(r ** 2) / phi)
    pos = rng.uniform(0, box, size=(n, 2))
    return pos, r, box
