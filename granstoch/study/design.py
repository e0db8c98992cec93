"""The design of Saitoh, Magnanimo and Luding's study: scenes, distances from jamming,
compression steps and samples, and the list of tasks that runs it.

:class:`SaitohDesign` describes a sweep in plain data (it round-trips exactly through
:meth:`SaitohDesign.to_dict` / :meth:`SaitohDesign.from_dict` and is stored in the manifest
of every store it runs into).  :meth:`SaitohDesign.paper_protocol` is the protocol of the
paper's Sec. 2 as closely as its text allows; the default design is granstoch's own
(compression paths, FIRE, tight tolerance).  The task functions are in
:mod:`granstoch.study.pipeline`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Dict, List, Optional, Tuple

from ..engine.scene import PRESETS, Scene
from ..workflow.scheduler import SweepReport, run_sweep
from ..workflow.store import Store
from ..workflow.tasks import Task
from .pipeline import pipeline_task

__all__ = ["SaitohDesign", "DELTAS", "DPHIS", "PAPER_Q", "PAPER_AMPLITUDES",
           "PAPER_JAMMING", "FULL_SAMPLES",
           "run_design"]

#: Distances from jamming phi - phi_J of the paper (Fig. 4 caption).
DELTAS = (1.2e-1, 4e-2, 1.2e-2, 4e-3, 1.2e-3, 4e-4)
#: Compression steps dphi of the paper (Fig. 4 caption).
DPHIS = (4e-4, 4e-5, 4e-6)
#: The paper's Table 2: scene -> (q_c, q_v).  For comparison only.
PAPER_Q = {"BL": (1.13, 1.39), "BN": (1.06, 1.21), "PL": (1.37, 1.79), "PN": (1.19, 1.09)}
#: The paper's Eq. 7 amplitudes (Sec. 3.2, poly-dispersed frictional particles).
PAPER_AMPLITUDES = {"PN": {"A_c": 0.39, "B_c": 0.81, "B_v": 1.32, "V_c": 0.30, "V_v": 1.22}}
#: The paper's jamming fit of Fig. 2 (poly-dispersed frictionless): x_bar = A (phi - phi_J)
#: [A in sigma_bar], p / k_n = p_amp (phi - phi_J)^p_exp.
PAPER_JAMMING = {"phi_j": 0.8458, "A": 0.25, "p_amp": 1.25, "p_exp": 1.04}
#: Samples of a full-scale run (the label "FULL" needs at least these and the paper's N).
FULL_SAMPLES = 8

# old names (they meant the paper, not a random seed)
SEED_Q = PAPER_Q
SEED_AMPLITUDES = PAPER_AMPLITUDES
SEED_JAMMING = PAPER_JAMMING

_PATHS = ("compress", "scratch")
_FRICTIONLESS_PREP = ("scratch", "all")


def _is_full_scale(scenes, samples) -> bool:
    """True when every scene is one of the paper's at its N and samples >= FULL_SAMPLES."""
    return samples >= FULL_SAMPLES and all(
        s.name in PRESETS and s.n == PRESETS[s.name]["n"] for s in scenes)


def _default_label(scenes, samples) -> str:
    if _is_full_scale(scenes, samples):
        return "FULL"
    ns = ",".join(str(n) for n in sorted({s.n for s in scenes}))
    return f"REDUCED N={ns} samples={samples}"


def _frictionless_source(scene: Scene, scenes) -> Optional[Scene]:
    """The frictionless scene of ``scenes`` that prepares the same packings as ``scene``.

    Preparation is frictionless (mu = 0) for every scene, so a frictional scene and a
    frictionless one that differ only in mu (and their name) prepare bit-identical
    packings from the same random seed.
    """
    if not scene.frictional:
        return None
    for other in scenes:
        if not other.frictional and scene.replace(mu=0.0, name=other.name) == other:
            return other
    return None


@dataclasses.dataclass(frozen=True)
class SaitohDesign:
    """A sweep of the study: which scenes, distances, steps and samples, and how to fit.

    Parameters
    ----------
    scenes : sequence of Scene
    deltas : sequence of float
        Nominal phi - phi_J of the packings (labels; the measured values come from the fitted
        phi_J).  ``path="compress"``: the packings of one sample form a *compression path*:
        the smallest delta is prepared from scratch at mean overlap ``A_guess * delta``,
        every larger delta is reached by compressing the previous packing by the
        difference of the deltas (reuses the expensive near-jamming relaxation; all
        packings of a path share one phi_J).  ``path="scratch"``: every delta is prepared
        from scratch (the paper's protocol).
    dphis : sequence of float
        Compression steps applied to every packing.
    samples : int
        Independent samples (random placements) per scene; confidence intervals of all
        fitted quantities come from the spread between samples.
    A_guess : float
        Critical amplitude used only to choose the target overlaps (the paper: 0.25).
    path : {"compress", "scratch"}
    jamming_fit_max_delta : float
        Packings with nominal delta at most this enter the x_m = A (phi - phi_J) fit.
    scaling_gamma_range : (float, float)
        gamma range of the Eq. 7 fits (the paper: 1e-6 .. 5e-3).
    q_gamma_range : (float, float)
        gamma range of the pooled q-Gaussian fits (default the paper's 1e-6 .. 5e-3).
    prepare_kw, compress_kw : dict
        Extra keyword arguments of ``prepare`` and of the compressor (JSON-able; see
        :func:`granstoch.study.pipeline.make_compressor` for naming the relaxer).
    label : str, optional
        Shown in every output.  Default: "FULL" only for the paper's N of every scene and
        at least :data:`FULL_SAMPLES` samples, otherwise "REDUCED N=... samples=...".
        An explicit "FULL" at a smaller scale raises ValueError.
    share_frictionless : bool
        A frictional scene whose frictionless twin (same fields but mu and name) is in
        ``scenes`` takes the twin's from-scratch packings instead of preparing them again
        (bit-identical: preparation is frictionless).
    frictionless_preparation : {"scratch", "all"}
        Which packings of a frictional scene are frictionless-prepared.  "scratch" (default,
        granstoch's design): the from-scratch packing of each path; larger deltas are
        reached by frictional compression.  "all" (the paper prepares every packing with
        mu = 0): with ``path="compress"`` the frictional scene uses its twin's whole
        compression path with friction switched on.  Irrelevant for ``path="scratch"``.
    """

    scenes: Tuple[Scene, ...]
    deltas: Tuple[float, ...] = DELTAS
    dphis: Tuple[float, ...] = DPHIS
    samples: int = 4
    A_guess: float = 0.25
    path: str = "compress"
    jamming_fit_max_delta: float = 1.3e-2
    scaling_gamma_range: Tuple[float, float] = (1e-6, 5e-3)
    q_gamma_range: Tuple[float, float] = (1e-6, 5e-3)
    prepare_kw: Tuple[Tuple[str, Any], ...] = ()
    compress_kw: Tuple[Tuple[str, Any], ...] = ()
    label: Optional[str] = None
    share_frictionless: bool = True
    frictionless_preparation: str = "scratch"

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen)
        set_("scenes", tuple(self.scenes))
        if not self.scenes or not all(isinstance(s, Scene) for s in self.scenes):
            raise ValueError(f"scenes must be a non-empty sequence of Scene, got {self.scenes!r}")
        names = [s.name for s in self.scenes]
        if len(set(names)) != len(names):
            raise ValueError(f"scenes must have distinct names, got {names}")
        set_("deltas", tuple(sorted(float(d) for d in self.deltas)))
        set_("dphis", tuple(float(d) for d in self.dphis))
        if any(not d > 0 for d in self.deltas + self.dphis) or not self.deltas:
            raise ValueError(f"deltas and dphis must be > 0, got {self.deltas}, {self.dphis}")
        for name in ("scaling_gamma_range", "q_gamma_range"):
            set_(name, tuple(float(x) for x in getattr(self, name)))
        for name in ("prepare_kw", "compress_kw"):
            set_(name, tuple(sorted(dict(getattr(self, name)).items())))
        if self.path not in _PATHS:
            raise ValueError(f"path must be one of {_PATHS}, got {self.path!r}")
        if self.frictionless_preparation not in _FRICTIONLESS_PREP:
            raise ValueError(f"frictionless_preparation must be one of {_FRICTIONLESS_PREP}, "
                             f"got {self.frictionless_preparation!r}")
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) \
                or self.samples < 1:
            raise ValueError(f"samples must be an int >= 1, got {self.samples!r}")
        set_("share_frictionless", bool(self.share_frictionless))
        self._check_label()

    def _check_label(self):
        if self.label is None:
            object.__setattr__(self, "label", _default_label(self.scenes, self.samples))
        elif not isinstance(self.label, str) or not self.label:
            raise ValueError(f"label must be a non-empty str, got {self.label!r}")
        elif self.label.upper() == "FULL" and not _is_full_scale(self.scenes, self.samples):
            raise ValueError(
                f"label 'FULL' claims the paper's scale (its N and >= {FULL_SAMPLES} samples); "
                f"this design has N = {[s.n for s in self.scenes]} and samples = "
                f"{self.samples}: give another label or leave it out")

    # ------------------------------------------------------------------ data form
    def to_dict(self) -> dict:
        """Plain JSON-able form; ``SaitohDesign.from_dict(d.to_dict()) == d``."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["scenes"] = [s.to_dict() for s in self.scenes]
        for k in ("deltas", "dphis", "scaling_gamma_range", "q_gamma_range"):
            d[k] = list(d[k])
        d["prepare_kw"] = dict(self.prepare_kw)
        d["compress_kw"] = dict(self.compress_kw)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SaitohDesign":
        """Inverse of :meth:`to_dict` (also reads the dicts of older stores)."""
        d = dict(d)
        d["scenes"] = tuple(Scene.from_dict(s) for s in d["scenes"])
        for k in ("deltas", "dphis", "scaling_gamma_range", "q_gamma_range"):
            if k in d:
                d[k] = tuple(d[k])
        if "share_frictionless" not in d:
            d["share_frictionless"] = False       # stores written before sharing existed
        return cls(**d)

    def replace(self, **changes) -> "SaitohDesign":
        """A copy with some fields changed (validated again; the label is re-derived
        unless given)."""
        if "label" not in changes and self.label == _default_label(self.scenes, self.samples):
            changes["label"] = None
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ protocols
    @classmethod
    def paper_protocol(cls, scale: str = "full", scenes=("BL", "BN", "PL", "PN"),
                       **overrides) -> "SaitohDesign":
        """The protocol of the paper's Sec. 2, as closely as its text allows.

        * every phi prepared from scratch (``path="scratch"``) by the radius-rescaling
          protocol (``prepare(method="rescale")``: random placement without contact,
          radii rescaled by 1 + (x_bar - x_m) / lambda with lambda = 100 sigma_bar, damped
          MD of the contact law, frictionless); frictional scenes share the frictionless
          packings (the paper prepares them with mu = 0);
        * relaxation after each step by MD of the contact law (spring-dashpot, no
          background damping: :class:`DampedMD` with ``background_damping=0``) until every
          |acceleration| < 1e-6 k_n sigma_bar / m (absolute: ``compress_kw["tol"]``, so
          the compressor's relative criterion does not apply and a step whose imbalance
          is within a factor 10 of it is warned about); the velocity condition of
          DampedMD is relaxed to |v| < 1e3 tol t_c so that the paper's acceleration test
          decides (a strict |v| test never ends with free rattlers and no background
          damping);
        * phi_J and A from the x_m = A (phi - phi_J) fit (Fig. 2(a)) and q's pooled over
          gamma are choices of the analysis (see the study's analysis configuration).

        Parameters
        ----------
        scale : {"full", "quick"}
            "full": the paper's N (8192 bi-dispersed, 1872 poly-dispersed) and 8 samples;
            "quick": N = 512 / 468 and 4 samples (minutes on 2 cores).
        scenes : sequence of str
            Preset names.
        **overrides
            Any other field of the design.

        Returns
        -------
        SaitohDesign
        """
        sizes = {"full": (None, None, FULL_SAMPLES), "quick": (512, 468, 4)}
        if scale not in sizes:
            raise ValueError(f"scale must be 'full' or 'quick', got {scale!r}")
        n_bi, n_poly, samples = sizes[scale]
        sc = tuple(Scene.preset(n, n=n_bi if n.upper().startswith("B") else n_poly,
                                tol=1e-6, relaxer="damped", background_damping=0.0)
                   for n in scenes)
        kw: Dict[str, Any] = dict(
            scenes=sc, samples=samples, path="scratch",
            prepare_kw={"method": "rescale"},
            compress_kw={"relaxer": "damped",
                         "relaxer_kw": {"background_damping": 0.0,
                                        "velocity_tol_factor": 1e3},
                         "tol": 1e-6, "max_steps": 5_000_000},
            frictionless_preparation="all")
        if scale != "full":
            kw["label"] = "PAPER-PROTOCOL-QUICK"
        else:
            kw["label"] = "FULL"
        kw.update(overrides)
        return cls(**kw)

    # ---------------------------------------------------------------------- tasks
    def _prepare_params(self) -> dict:
        return {"A_guess": self.A_guess, "path": self.path, **dict(self.prepare_kw),
                **{"compress_" + k: v for k, v in self.compress_kw}}

    def _shared_task(self, scene, sample, delta, source: Optional[Task]) -> Optional[Task]:
        """The task taking a twin's packing, or None when this packing is made here."""
        if source is None:
            return None
        return Task("prepare", scene, delta=delta, sample=sample,
                    params={**self._prepare_params(), "source": "frictionless"},
                    requires=(source.key,))

    def prepare_tasks(self, scene: Scene, sample: int,
                      twin: Optional[List[Task]] = None) -> List[Task]:
        """The prepare tasks of one sample of ``scene`` (ascending delta).

        ``twin`` is the list of prepare tasks of the frictionless twin's same sample
        (shared where the packings are identical), or None.
        """
        out: List[Task] = []
        prev: Optional[Task] = None
        share_all = self.path == "scratch" or self.frictionless_preparation == "all"
        for i, d in enumerate(self.deltas):
            src = twin[i] if twin is not None and (share_all or prev is None) else None
            t = self._shared_task(scene, sample, d, src)
            if t is None and self.path == "compress" and prev is not None:
                t = Task("prepare", scene, delta=d, sample=sample,
                         params={**self._prepare_params(), "from_delta": prev.delta},
                         requires=(prev.key,))
            elif t is None:
                t = Task("prepare", scene, delta=d, sample=sample,
                         params=self._prepare_params())
            out.append(t)
            prev = t
        return out

    def compress_tasks(self, prepared: List[Task]) -> List[Task]:
        """One compression task per packing and dphi."""
        return [Task("compress", p.scene, delta=p.delta, dphi=dphi, sample=p.sample,
                     params=dict(self.compress_kw), requires=(p.key,))
                for p in prepared for dphi in self.dphis]

    def tasks(self) -> List[Task]:
        """Every task of the sweep: per scene and sample the prepare tasks, then the steps.

        Scenes run in the design's order, except that a frictional scene's frictionless
        twin is moved just before it (it shares the twin's packings).
        """
        order: List[Scene] = []
        for scene in self.scenes:
            twin = _frictionless_source(scene, self.scenes) if self.share_frictionless else None
            order.extend(s for s in (twin, scene) if s is not None and s not in order)
        preps: Dict[Tuple[str, int], List[Task]] = {}
        out: List[Task] = []
        for scene in order:
            src = _frictionless_source(scene, self.scenes) if self.share_frictionless else None
            for s in range(self.samples):
                twin = preps.get((src.name, s)) if src is not None else None
                p = self.prepare_tasks(scene, s, twin)
                preps[(scene.name, s)] = p
                out.extend(p)
                out.extend(self.compress_tasks(p))
        return out


#: Old name of :class:`SaitohDesign` ("seed" meant the paper).
SeedDesign = SaitohDesign


def run_design(design: SaitohDesign, store, **kw) -> SweepReport:
    """Run (or resume) every task of ``design`` into ``store`` (see :func:`run_sweep`).

    Parameters
    ----------
    design : SaitohDesign
    store : Store or path
        A path is opened as the owner with the design in its manifest.
    **kw
        Passed to :func:`granstoch.workflow.run_sweep` (executor, workers, quiet, ...).

    Returns
    -------
    SweepReport
    """
    own = not isinstance(store, Store)
    st = Store(store, mode="w", config={"design": design.to_dict()}) if own else store
    try:
        return run_sweep(design.tasks(), pipeline_task, st, **kw)
    finally:
        if own:
            st.close()
