"""Cross-check of granstoch's contact forces against LAMMPS (an independent code).

Skipped unless the optional ``lammps`` package (``pip install .[bench]``) is usable.  One
random overlapping bi-dispersed configuration (N = 400, phi = 0.86) with random velocities
and spins; LAMMPS computes the forces with ``run 0``:

* frictionless: ``pair_style harmonic/cut`` (E = K (r_c - r)^2, K = k_n / 2, per-type
  cut-offs R_i + R_j) against granstoch with restitution 1 (pure springs): forces, and
  the energy against 1/2 k_n sum x^2 over granstoch's contact list;
* spring-dashpot: ``gran/hooke`` with mu = 0 against granstoch's damped normal force
  (tests the sign and size of the dashpot, LAMMPS gamma_n = eta_n / m_eff);
* frictional: ``gran/hooke/history`` with fresh contacts (no stored spring, so the
  tangential force is the dashpot -eta_t v_t of the contact-point velocity) against
  granstoch's forces and torques (LAMMPS does not advance the springs during set-up,
  granstoch's evaluate_forces does not either).  mu is large (no contact slides): LAMMPS
  sets the tangential force of a *fresh* contact (zero spring) that exceeds the Coulomb
  limit to zero instead of capping it, a quirk granstoch rightly does not copy.
"""

import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "benchmarks"))
_ls = pytest.importorskip("_lammps_setup")
if not _ls.lammps_available():
    pytest.skip("lammps (optional extra [bench]) is not usable", allow_module_level=True)

from granstoch.engine.packing import Packing  # noqa: E402
from granstoch.engine.forces import evaluate_forces  # noqa: E402
from granstoch.engine.scene import Scene  # noqa: E402

N = 400
PHI = 0.86


@pytest.fixture(scope="module")
def config():
    rng = np.random.default_rng(2024)
    d = np.where(np.arange(N) < N // 2, 1.0, 1.4)
    d = rng.permutation(d / d.mean())
    r = d / 2
    box = math.sqrt(np.pi * np.sum(r ** 2) / PHI)
    pos = rng.uniform(0, box, size=(N, 2))
    v = rng.normal(0, 0.05, size=(N, 2))
    om = rng.normal(0, 0.1, size=N)
    return pos, r, box, v, om


def _lammps_forces(config, model, scene, with_velocities):
    pos, r, box, v, om = config
    kw = dict(model=model, k_n=scene.k_n, k_t=scene.k_t_eff, eta_n=scene.eta_n_eff,
              eta_t=scene.eta_t_eff, mu=scene.mu, dt=scene.dt_eff, integrate=False)
    if with_velocities:
        kw.update(velocities=v, omegas=om if model == "gran" else None)
    with _ls.LammpsRun(pos, r, box, **kw) as lmp:
        lmp.check_masses()
        f, e = lmp.evaluate()
        t = lmp.torques() if model == "gran" else None
    return f, e, t


def test_harmonic_forces_and_energy(config):
    pos, r, box, v, om = config
    scene = Scene(n=N, restitution=1.0)
    p = Packing(pos, r, box, scene=scene)
    f_gs, _ = evaluate_forces(p)
    f_l, e_l, _ = _lammps_forces(config, "harmonic", scene, False)
    scale = np.abs(f_l).max()
    assert scale > 1e-2  # the configuration really has overlaps
    np.testing.assert_allclose(f_gs, f_l, rtol=0, atol=1e-12 * scale)
    e_gs = 0.5 * scene.k_n * float(np.sum(p.overlaps ** 2))
    assert e_gs == pytest.approx(e_l, rel=1e-10)


def test_spring_dashpot_normal_force(config):
    pos, r, box, v, om = config
    scene = Scene(n=N)  # restitution 0.3, mu = 0
    assert scene.eta_n_eff > 0.1
    p = Packing(pos, r, box, scene=scene, velocities=v)
    f_gs, _ = evaluate_forces(p)
    f_l, _, _ = _lammps_forces(config, "gran", scene.replace(mu=0.0), True)
    np.testing.assert_allclose(f_gs, f_l, rtol=0, atol=1e-10 * np.abs(f_l).max())


def test_frictional_forces_and_torques(config):
    pos, r, box, v, om = config
    scene = Scene(n=N, mu=100.0)
    p = Packing(pos, r, box, scene=scene, velocities=v, omegas=om)
    f_gs, t_gs = evaluate_forces(p)
    f_l, _, t_l = _lammps_forces(config, "gran", scene, True)
    scale = np.abs(f_l).max()
    np.testing.assert_allclose(f_gs, f_l, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(t_gs, t_l, rtol=0, atol=1e-10 * scale)
