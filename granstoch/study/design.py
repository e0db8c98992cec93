"""The design of Saitoh, Magnanimo and Luding's study: scenes, distances from jamming,
compression steps and samples, and the task functions that run it."""

from __future__ import annotations

import dataclasses
import json
import time
from typing import Any, List, Optional, Tuple

import numpy as np

from ..engine.scene import Scene
from ..workflow.scheduler import SweepReport, demo_task, run_sweep
from ..workflow.store import Store
from ..workflow.tasks import Task


# ======================================================================================
# The seed's design (Saitoh, Magnanimo & Luding): packings at phi - phi_J in DELTAS,
# compressed by each dphi in DPHIS, several independent samples per scene.
# ======================================================================================

#: Distances from jamming phi - phi_J of the seed (Fig. 4 caption).
DELTAS = (1.2e-1, 4e-2, 1.2e-2, 4e-3, 1.2e-3, 4e-4)
#: Compression steps of the seed.
DPHIS = (4e-4, 4e-5, 4e-6)
#: Seed's Table 2 and Sec. 3.2 (PN amplitudes) values, for comparison only.
SEED_Q = {"BL": (1.13, 1.39), "BN": (1.06, 1.21), "PL": (1.37, 1.79), "PN": (1.19, 1.09)}
SEED_AMPLITUDES = {"PN": {"A_c": 0.39, "B_c": 0.81, "B_v": 1.32, "V_c": 0.30, "V_v": 1.22}}
SEED_JAMMING = {"phi_j": 0.8458, "A": 0.25}


@dataclasses.dataclass(frozen=True)
class SeedDesign:
    """The seed's sweep: which scenes, distances, steps and samples, and how to fit.

    Parameters
    ----------
    scenes : sequence of Scene
    deltas : sequence of float
        Nominal phi - phi_J of the packings (labels; the measured values come from the fitted
        phi_J).  The packings of one sample form a *compression path*: the smallest delta is
        prepared from scratch with the seed's rescaling protocol at mean overlap
        ``A_guess * delta``; every larger delta is reached by compressing the previous packing
        by the difference of the deltas (``path="compress"``, which reuses the expensive
        near-jamming relaxation and makes all packings of a path share one phi_J).
        ``path="scratch"`` prepares every delta independently (the seed's protocol).
    dphis : sequence of float
        Compression steps applied to every packing.
    samples : int
        Independent samples (random placements) per scene; confidence intervals of all
        fitted quantities come from the spread between samples.
    A_guess : float
        Critical amplitude used only to choose the target overlaps (seed: 0.25).
    jamming_fit_max_delta : float
        Packings with nominal delta at most this enter the x_m = A (phi - phi_J) fit.
    scaling_gamma_range : (float, float)
        gamma range of the Eq. 7 fits (seed: 1e-6 .. 5e-3).
    q_gamma_range : (float, float)
        gamma range of the pooled q-Gaussian fits (default: the seed's collapse range
        1e-6 .. 5e-3).  Rearrangement steps (see :data:`REARRANGE_FLIP_FRACTION`) are
        excluded from every fit and listed separately; per-distance fits over all
        non-rearranging steps with gamma <= :data:`WIDE_Q_GAMMA_MAX` are reported beside.
    prepare_kw, compress_kw : dict
        Extra keyword arguments of ``prepare`` and ``Compressor`` (e.g. ``max_steps``).
    label : str
        Shown in every output ("QUICK" for the reduced run).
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
    label: str = "FULL"

    def __post_init__(self):
        object.__setattr__(self, "scenes", tuple(self.scenes))
        object.__setattr__(self, "deltas", tuple(sorted(float(d) for d in self.deltas)))
        object.__setattr__(self, "dphis", tuple(float(d) for d in self.dphis))
        for name in ("prepare_kw", "compress_kw"):
            v = getattr(self, name)
            object.__setattr__(self, name, tuple(sorted(dict(v).items())))
        if not self.scenes:
            raise ValueError("scenes must hold at least one Scene")
        if any(d <= 0 for d in self.deltas) or any(d <= 0 for d in self.dphis):
            raise ValueError(f"deltas and dphis must be > 0, got {self.deltas}, {self.dphis}")
        if self.path not in ("compress", "scratch"):
            raise ValueError(f"path must be 'compress' or 'scratch', got {self.path!r}")
        if isinstance(self.samples, bool) or int(self.samples) < 1:
            raise ValueError(f"samples must be >= 1, got {self.samples!r}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["scenes"] = [s.to_dict() for s in self.scenes]
        d["prepare_kw"] = dict(self.prepare_kw)
        d["compress_kw"] = dict(self.compress_kw)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SeedDesign":
        d = dict(d)
        d["scenes"] = tuple(Scene.from_dict(s) for s in d["scenes"])
        for k in ("deltas", "dphis", "scaling_gamma_range", "q_gamma_range"):
            if k in d:
                d[k] = tuple(d[k])
        for k in ("prepare_kw", "compress_kw"):
            if k in d:
                d[k] = tuple(sorted(dict(d[k]).items()))
        return cls(**d)

    # ----------------------------------------------------------------------- tasks
    def prepare_tasks(self, scene: Scene, sample: int) -> List[Task]:
        out: List[Task] = []
        prev: Optional[Task] = None
        for d in self.deltas:
            params = {"A_guess": self.A_guess, "path": self.path, **dict(self.prepare_kw),
                      **{"compress_" + k: v for k, v in self.compress_kw}}
            if self.path == "compress" and prev is not None:
                t = Task("prepare", scene, delta=d, sample=sample,
                         params={**params, "from_delta": prev.delta}, requires=(prev.key,))
            else:
                t = Task("prepare", scene, delta=d, sample=sample, params=params)
            out.append(t)
            prev = t
        return out

    def tasks(self) -> List[Task]:
        """Every task of the sweep: prepare paths first, then the compression steps."""
        out: List[Task] = []
        for scene in self.scenes:
            for s in range(self.samples):
                preps = self.prepare_tasks(scene, s)
                out.extend(preps)
                for p in preps:
                    for dphi in self.dphis:
                        out.append(Task("compress", scene, delta=p.delta, dphi=dphi,
                                        sample=s, params=dict(self.compress_kw),
                                        requires=(p.key,)))
        return out


def _packing_summary(p) -> dict:
    return {"phi": float(p.phi), "x_m": float(p.mean_overlap), "pressure": float(p.pressure),
            "Z": float(p.coordination), "n_contacts": int(p.n_contacts)}


def _compressor(dphi, kw):
    from ..engine.compress import Compressor

    return Compressor(dphi, **kw)


def prepare_task(task: Task, inputs: dict) -> dict:
    """Task function of ``kind="prepare"``: one packing of a sample's compression path."""
    from ..engine.prepare import prepare

    p = task.param
    compress_kw = {k[len("compress_"):]: v for k, v in p.items() if k.startswith("compress_")}
    prepare_kw = {k: v for k, v in p.items()
                  if k not in ("A_guess", "path", "from_delta") and not k.startswith("compress_")}
    t0 = time.perf_counter()
    if task.requires:
        parent = inputs[task.requires[0]]["packing"]
        step = task.delta - float(p["from_delta"])
        packing, res = _compressor(step, compress_kw).compress(parent)
        how = f"compressed by {step:.3g} from delta {p['from_delta']:.3g}"
        stage = "compress"
    else:
        scene = task.scene.replace(seed=task.seed)
        packing = prepare(scene, x_target=float(p["A_guess"]) * task.delta, **prepare_kw)
        how = "prepared from scratch"
        stage = "prepare"
        res = None
    wall = time.perf_counter() - t0
    summ = _packing_summary(packing)
    out = {"packing": packing, **summ, "how": how,
           "timing": {stage + "_s": wall},
           "summary": (f"phi={summ['phi']:.6f} x_m={summ['x_m']:.3e} p={summ['pressure']:.3e} "
                       f"Z={summ['Z']:.3f} ({how})")}
    if res is not None:
        out["relax"] = _result_dict(res)
    md = packing.metadata
    out["packing_metadata"] = json.dumps(md, default=str, sort_keys=True)
    return out


def _result_dict(res) -> dict:
    out = {}
    for name in ("converged", "steps", "force_evals", "wall_time", "max_acceleration",
                 "max_velocity", "relaxer"):
        if hasattr(res, name):
            v = getattr(res, name)
            if isinstance(v, (bool, int, float, str, np.generic)):
                out[name] = v.item() if isinstance(v, np.generic) else v
    relax = getattr(res, "relax", None)
    if relax is not None and not out:
        return _result_dict(relax)
    return out


def compress_task(task: Task, inputs: dict) -> dict:
    """Task function of ``kind="compress"``: one step dphi and its overlap transitions."""
    from ..geometry.transitions import Transitions

    before = inputs[task.requires[0]]["packing"]
    t0 = time.perf_counter()
    after, res = _compressor(task.dphi, task.param).compress(before)
    t1 = time.perf_counter()
    tr = Transitions.from_compression(before, after, dphi=task.dphi)
    t2 = time.perf_counter()
    kind = np.asarray(tr.kind, dtype=np.int8)
    counts = np.bincount(kind, minlength=4)
    flipped = np.asarray(getattr(tr, "flipped", np.zeros(kind.size, bool)), dtype=bool)
    out = {"xi": np.asarray(tr.xi, float), "xi_affine": np.asarray(tr.xi_affine, float),
           "xi_after": np.asarray(tr.xi_after, float), "kind": kind, "flipped": flipped,
           "x_bar": float(tr.x_bar), "phi": float(before.phi), "phi_after": float(after.phi),
           "before": _packing_summary(before), "after": _packing_summary(after),
           "relax": _result_dict(res),
           "timing": {"compress_s": t1 - t0, "triangulate_s": t2 - t1},
           "counts": counts.astype(np.int64)}
    lengths = getattr(tr, "lengths", None)
    if lengths is not None:
        out["lengths"] = np.asarray(lengths, float)
    out["summary"] = (f"E={kind.size} CC/VV/CV/VC={'/'.join(str(int(c)) for c in counts)} "
                      f"flipped={int(flipped.sum())} steps={out['relax'].get('steps', '?')}")
    return out


def pipeline_task(task: Task, inputs: dict) -> dict:
    """Dispatch on ``task.kind`` (the function a seed-design sweep runs)."""
    if task.kind == "prepare":
        return prepare_task(task, inputs)
    if task.kind == "compress":
        return compress_task(task, inputs)
    if task.kind == "demo":
        return demo_task(task, inputs)
    raise ValueError(f"unknown task kind {task.kind!r}")


def run_design(design: SeedDesign, store, **kw) -> SweepReport:
    """Run (or resume) every task of ``design`` into ``store`` (see :func:`run_sweep`)."""
    own = not isinstance(store, Store)
    st = Store(store, mode="w", config={"design": design.to_dict()}) if own else store
    try:
        return run_sweep(design.tasks(), pipeline_task, st, **kw)
    finally:
        if own:
            st.close()


