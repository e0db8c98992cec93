"""Scenes: everything a run needs to know about a system, in one frozen object.

A :class:`Scene` fixes the size distribution, the number of particles, the contact law
(k_n, k_t, eta_n, eta_t, mu), the particle mass, the relaxation tolerance, the time step
and the random seed.  Four presets reproduce the systems of Saitoh, Magnanimo & Luding:

====  ==============  ======  ===========================================  ====
name  dispersity      N       sizes                                        mu
====  ==============  ======  ===========================================  ====
BL    bi-dispersed    8192    50:50, R_L/R_S = 1.4                         0
BN    bi-dispersed    8192    50:50, R_L/R_S = 1.4                         0.5
PL    poly-dispersed  1872    807:434:414:217 at sigma/sigma_4 = .3/.6/.8/1  0
PN    poly-dispersed  1872    as PL                                        0.5
====  ==============  ======  ===========================================  ====

Units: lengths in the mean diameter of the packing (sigma_bar = 1), mass in m (the field
``mass``), stiffness in k_n.  Every threshold is dimensionless in these units, so that
rescaling k_n and m rescales time and forces only: ``tol`` is an acceleration in units of
:attr:`Scene.acceleration_scale` = k_n sigma_bar / m (the relaxers stop when every
|F_i| / m_i < tol k_n / m), ``background_damping`` a rate in units of sqrt(k_n / m), and a
contact carries force for the rigidity test when its overlap exceeds ``tol`` sigma_bar
(elastic force k_n x above tol k_n sigma_bar, i.e. m times the tolerance acceleration).
Defaults of the contact law:

* ``k_t = k_n / 2`` and ``eta_t = eta_n / 4`` (the paper's choice);
* ``eta_n`` from a normal restitution coefficient ``e = 0.3`` for a pair with reduced
  mass m/2: ``eta_n = -2 m_r ln(e) omega_0 / sqrt(pi^2 + ln(e)^2)`` with
  ``omega_0 = sqrt(k_n / m_r)``;
* ``dt = t_c / 50`` with the contact duration ``t_c = pi / sqrt(k_n/m_r - (eta_n/(2 m_r))^2)``.

The stability limit ``dt_max`` follows from Gershgorin's bound on the largest frequency
of a contact network in which a particle has at most ``Z_MAX = 8`` contacts:
``omega_max^2 <= 2 Z_MAX k / m`` with ``k = k_n`` (frictionless) or ``k = 1.5 k_n``
(frictional: the tangential spring acting with rotation has stiffness k_t and inverse
effective mass 6/m, i.e. 3 k_n / m against 2 k_n / m for the normal mode), and the
Verlet limit ``omega dt < 2``.  The dashpots lower that limit: the damping matrix of the
network has the structure of its stiffness matrix (eta instead of k), so the fastest mode
has the damping ratio ``zeta = eta omega_max / (2 k)`` (the larger of eta_n / k_n and, when
frictional, eta_t / k_t is used: conservative), and velocity Verlet with the dashpot
evaluated at the half-step velocity (as the kernel does) is stable for
``omega_max dt < 2 (sqrt(1 + zeta^2) - zeta)`` (exact for a single damped oscillator under
this scheme; Belytschko's bound for explicit central differences).  :meth:`Scene.dt_limit`
gives the limit for any particle mass (the relaxers and :func:`granstoch.relax.run_nve`
use the smallest mass of the packing), :attr:`Scene.dt_max` for ``mass``.  Contacts that
overdamp (``eta_n >= 2 sqrt(k_n m / 2)``, no contact duration) are rejected.

The default time step is ``min(t_c / 50, dt_max / 2)`` (the second term only matters for
nearly critically damped contacts, where t_c grows without bound).
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Optional, Tuple

import numpy as np

from ..errors import UnstableTimeStepError
from ..validation import RandomLike, as_rng
from ..validation import check_positive as _positive

__all__ = ["Scene", "PRESETS"]

#: Largest number of contacts per particle assumed by the stability bound (see module doc).
Z_MAX = 8

_BIDISPERSE = dict(diameters=(1.0, 1.4), fractions=(0.5, 0.5))
_POLY_COUNTS = (807, 434, 414, 217)
_POLYDISPERSE = dict(
    diameters=(0.3, 0.6, 0.8, 1.0),
    fractions=tuple(c / sum(_POLY_COUNTS) for c in _POLY_COUNTS),
)

#: The paper's four systems (see the module docstring).
PRESETS = {
    "BL": dict(name="BL", n=8192, mu=0.0, **_BIDISPERSE),
    "BN": dict(name="BN", n=8192, mu=0.5, **_BIDISPERSE),
    "PL": dict(name="PL", n=1872, mu=0.0, **_POLYDISPERSE),
    "PN": dict(name="PN", n=1872, mu=0.5, **_POLYDISPERSE),
}


@dataclasses.dataclass(frozen=True)
class Scene:
    """Description of a system and of how to run it.

    Parameters
    ----------
    name : str
        Label stored with every result.
    n : int
        Number of particles, >= 2.
    diameters : tuple of float
        Relative diameters of the species (any common scale; rescaled so the mean
        diameter of a packing is 1).
    fractions : tuple of float
        Number fractions of the species, summing to 1.
    mu : float
        Coulomb friction coefficient (0: frictionless, no tangential history).
    k_n : float
        Normal stiffness [force / length].
    k_t : float, optional
        Tangential stiffness; default ``k_n / 2``.
    restitution : float
        Normal restitution coefficient in (0, 1] used when ``eta_n`` is not given.
    eta_n, eta_t : float, optional
        Normal and tangential viscosities; defaults from ``restitution`` and ``eta_n / 4``.
    mass : float
        Mass of every particle.
    tol : float
        Relaxation tolerance on every |acceleration| [k_n sigma_bar / m] (dimensionless:
        the absolute tolerance is ``tol * acceleration_scale``).
    dt : float, optional
        Time step; default ``min(t_c / 50, dt_max / 2)``.  Must not exceed :attr:`dt_max`.
    seed : int
        Seed of the random placement (numpy Generator, PCG64), >= 0.
    rescale_length : float
        The length lambda of the paper's radius-rescaling protocol [sigma_bar].
    background_damping : float, optional
        Viscous damping rate of the damped-MD relaxer [sqrt(k_n / m)]; None -> relaxer
        default.
    relaxer : {"auto", "fire", "damped"}
        "auto" is FIRE for frictionless and damped MD for frictional scenes.
    """

    name: str = "custom"
    n: int = 1024
    diameters: Tuple[float, ...] = (1.0, 1.4)
    fractions: Tuple[float, ...] = (0.5, 0.5)
    mu: float = 0.0
    k_n: float = 1.0
    k_t: Optional[float] = None
    restitution: float = 0.3
    eta_n: Optional[float] = None
    eta_t: Optional[float] = None
    mass: float = 1.0
    tol: float = 1e-6
    dt: Optional[float] = None
    seed: int = 0
    rescale_length: float = 100.0
    background_damping: Optional[float] = None
    relaxer: str = "auto"

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen)
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {self.name!r}")
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)):
            raise TypeError(f"n must be an int, got {self.n!r}")
        if self.n < 2:
            raise ValueError(f"n must be >= 2, got {self.n}")
        set_("n", int(self.n))
        d = tuple(float(x) for x in np.atleast_1d(self.diameters))
        f = tuple(float(x) for x in np.atleast_1d(self.fractions))
        if len(d) == 0 or len(d) != len(f):
            raise ValueError(
                f"diameters and fractions must have the same non-zero length, got "
                f"{len(d)} and {len(f)}")
        for x in d:
            if not (math.isfinite(x) and x > 0):
                raise ValueError(f"diameters must be finite and > 0, got {d}")
        for x in f:
            if not (math.isfinite(x) and x >= 0):
                raise ValueError(f"fractions must be finite and >= 0, got {f}")
        if abs(sum(f) - 1.0) > 1e-9:
            raise ValueError(f"fractions must sum to 1, got {f} (sum {sum(f)!r})")
        set_("diameters", d)
        set_("fractions", f)
        set_("mu", _positive("mu", self.mu, allow_zero=True))
        set_("k_n", _positive("k_n", self.k_n))
        set_("mass", _positive("mass", self.mass))
        set_("tol", _positive("tol", self.tol))
        set_("rescale_length", _positive("rescale_length", self.rescale_length))
        e = _positive("restitution", self.restitution)
        if e > 1:
            raise ValueError(f"restitution must be in (0, 1], got {self.restitution!r}")
        set_("restitution", e)
        for key in ("k_t", "eta_n", "eta_t", "background_damping"):
            v = getattr(self, key)
            if v is not None:
                set_(key, _positive(key, v, allow_zero=key != "k_t"))
        if self.relaxer not in ("auto", "fire", "damped"):
            raise ValueError(
                f"relaxer must be 'auto', 'fire' or 'damped', got {self.relaxer!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise TypeError(f"seed must be an int, got {self.seed!r}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        set_("seed", int(self.seed))
        # an overdamped contact has no contact duration (t_c) and no default time step
        mr = self.reduced_mass
        eta_c = 2.0 * math.sqrt(self.k_n * mr)
        if self.eta_n_eff >= eta_c:
            raise ValueError(
                f"eta_n must be < 2 sqrt(k_n m / 2) = {eta_c:.6g} (critical damping of a "
                f"pair; larger values overdamp the contact), got {self.eta_n_eff!r}")
        if self.dt is not None:
            dt = _positive("dt", self.dt)
            if dt > self.dt_max:
                raise UnstableTimeStepError(
                    f"dt = {dt!r} exceeds the stability limit dt_max = {self.dt_max:.6g} "
                    f"(k_n = {self.k_n}, m = {self.mass}, frictional = {self.frictional})")
            set_("dt", dt)

    # ------------------------------------------------------------------ presets
    @classmethod
    def preset(cls, name: str, n: Optional[int] = None, **overrides) -> "Scene":
        """One of the paper's systems ``"BL"``, ``"BN"``, ``"PL"``, ``"PN"``.

        ``n`` changes the number of particles keeping the number fractions; other keyword
        arguments override any field (``Scene.preset("PN", n=500, seed=3)``).
        """
        key = str(name).upper()
        if key not in PRESETS:
            raise ValueError(
                f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
        kw = dict(PRESETS[key])
        if n is not None:
            kw["n"] = n
        kw.update(overrides)
        return cls(**kw)

    def replace(self, **changes) -> "Scene":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------ derived values
    @property
    def frictional(self) -> bool:
        """True when mu > 0: the scene needs tangential history and rotations."""
        return self.mu > 0

    @property
    def counts(self) -> Tuple[int, ...]:
        """Number of particles of each species (largest-remainder rounding, sum n)."""
        raw = np.asarray(self.fractions) * self.n
        base = np.floor(raw).astype(int)
        rest = self.n - base.sum()
        order = np.argsort(-(raw - base), kind="stable")
        base[order[:rest]] += 1
        return tuple(int(c) for c in base)

    @property
    def k_t_eff(self) -> float:
        return self.k_n / 2 if self.k_t is None else self.k_t

    @property
    def acceleration_scale(self) -> float:
        """The unit of every acceleration tolerance, k_n sigma_bar / m (sigma_bar = 1)."""
        return self.k_n / self.mass

    @property
    def rate_scale(self) -> float:
        """The unit of rates and velocities, sqrt(k_n / m) [1 / time] (sigma_bar = 1)."""
        return math.sqrt(self.k_n / self.mass)

    @property
    def time_scale(self) -> float:
        """The unit of time, sqrt(m / k_n)."""
        return math.sqrt(self.mass / self.k_n)

    def reduced(self) -> "Scene":
        """The same system in its own units: k_n = 1 and mass = 1.

        Stiffnesses are divided by k_n, viscosities by sqrt(k_n m), the time step by
        sqrt(m / k_n); everything dimensionless (restitution, mu, tol, background
        damping, lengths) is kept.  The engine integrates this scene, so that rescaling
        k_n and m changes time, velocities and forces only, bit for bit.
        """
        if self.k_n == 1.0 and self.mass == 1.0:
            return self
        kn, m = self.k_n, self.mass
        visc = math.sqrt(kn * m)
        red = self.replace(
            k_n=1.0, mass=1.0, k_t=None if self.k_t is None else self.k_t / kn,
            eta_n=None if self.eta_n is None else self.eta_n / visc,
            eta_t=None if self.eta_t is None else self.eta_t / visc, dt=None)
        if self.dt is None:
            return red
        # a dt at the limit may land one ulp above it after the division
        return red.replace(dt=min(self.dt / self.time_scale, red.dt_max))

    @property
    def reduced_mass(self) -> float:
        return self.mass / 2

    @property
    def eta_n_eff(self) -> float:
        if self.eta_n is not None:
            return self.eta_n
        le = math.log(self.restitution)
        mr = self.reduced_mass
        return -2.0 * mr * le * math.sqrt(self.k_n / mr) / math.sqrt(math.pi ** 2 + le ** 2)

    @property
    def eta_t_eff(self) -> float:
        return self.eta_n_eff / 4 if self.eta_t is None else self.eta_t

    @property
    def t_contact(self) -> float:
        """Duration of a binary collision of the linear spring-dashpot, t_c."""
        mr = self.reduced_mass
        w2 = self.k_n / mr - (self.eta_n_eff / (2 * mr)) ** 2
        if w2 <= 0:
            raise ValueError(
                f"eta_n = {self.eta_n_eff!r} overdamps the contact (k_n = {self.k_n})")
        return math.pi / math.sqrt(w2)

    def dt_limit(self, mass: Optional[float] = None, damped: bool = True) -> float:
        """Stability limit of the time step for particles of mass ``mass``.

        Parameters
        ----------
        mass : float, optional
            The smallest particle mass (default ``self.mass``).
        damped : bool
            Include the contact dashpots (False: the conservative springs alone, as
            FIRE integrates them).

        Returns
        -------
        float
            ``2 (sqrt(1 + zeta^2) - zeta) / omega_max`` [time] (see the module docstring).
        """
        m = self.mass if mass is None else _positive("mass", mass)
        fr = self.frictional
        k = self.k_n * (1.5 if fr else 1.0)
        if fr:
            # the tangential mode (stiffness k_t, inverse effective mass 6/m) if stiffer
            k = max(k, 3.0 * self.k_t_eff)
        omega = math.sqrt(2 * Z_MAX * k / m)
        zeta = 0.0
        if damped:
            ratio = self.eta_n_eff / self.k_n
            if fr:
                ratio = max(ratio, self.eta_t_eff / self.k_t_eff)
            zeta = 0.5 * ratio * omega
        return 2.0 * (math.sqrt(1.0 + zeta * zeta) - zeta) / omega

    @property
    def dt_max(self) -> float:
        """Stability limit of the time step for ``mass`` (see the module docstring)."""
        return self.dt_limit()

    @property
    def dt_eff(self) -> float:
        """The time step a run uses: ``dt`` or ``min(t_c / 50, dt_max / 2)``."""
        if self.dt is not None:
            return self.dt
        return min(self.t_contact / 50.0, 0.5 * self.dt_max)

    @property
    def relaxer_eff(self) -> str:
        if self.relaxer != "auto":
            return self.relaxer
        return "damped" if self.frictional else "fire"

    # ------------------------------------------------------------------ sampling
    def sample_radii(self, rng: RandomLike = None) -> np.ndarray:
        """Radii of the ``n`` particles, shape (n,), mean diameter exactly 1 [sigma_bar].

        Species are assigned to ids in a random order drawn from ``rng`` (None, an int
        seed or a numpy Generator).
        """
        rng = as_rng(rng)
        species = np.repeat(np.arange(len(self.diameters)), self.counts)
        rng.shuffle(species)
        d = np.asarray(self.diameters)[species]
        return 0.5 * d / d.mean()

    # ------------------------------------------------------------- serialising
    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["diameters"] = list(self.diameters)
        d["fractions"] = list(self.fractions)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Scene":
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - fields
        if unknown:
            raise ValueError(f"unknown Scene fields {sorted(unknown)}")
        d = dict(d)
        for key in ("diameters", "fractions"):
            if key in d:
                d[key] = tuple(d[key])
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "Scene":
        return cls.from_dict(json.loads(text))
