"""Task functions of the study of Saitoh, Magnanimo and Luding: prepare one packing,
compress it by one step dphi and record the step's edge data.

A sweep of :class:`granstoch.study.SaitohDesign` runs :func:`pipeline_task` on every task.
Three kinds of ``"prepare"`` task exist (see ``SaitohDesign.tasks``):

* from scratch (no requirement): :func:`granstoch.prepare` at mean overlap
  ``A_guess * delta``;
* by compression (``params["from_delta"]``): the previous packing of the sample's
  compression path compressed by the difference of the nominal distances;
* shared (``params["source"] == "frictionless"``): a frictional scene's packing taken from
  the frictionless scene that prepares the identical packing (same sizes, random seed
  and preparation; preparation is frictionless in the paper and in granstoch), with
  friction switched on: zero spins, no tangential springs.  The arrays are bit for bit
  those :func:`granstoch.prepare` would return for the frictional scene.

Task results hold only numpy arrays, Python scalars, strings, dicts and packings (what the
store writes).
"""

from __future__ import annotations

import json
import time

import numpy as np

from ..engine.compress import Compressor
from ..engine.prepare import prepare
from ..engine.relax import DampedMD, FIRE
from ..engine.polish import Polished
from ..geometry.transitions import Transitions
from ..workflow.scheduler import demo_task
from ..workflow.tasks import Task

__all__ = ["prepare_task", "compress_task", "pipeline_task", "packing_summary",
           "result_fields", "make_compressor", "frictional_copy"]

#: Keys of a prepare task's ``params`` that are not arguments of :func:`prepare`.
_DESIGN_KEYS = ("A_guess", "path", "from_delta", "source")
#: Fields of CompressionResult / RelaxResult that a task result records (when present).
_RESULT_FIELDS = ("converged", "steps", "force_evals", "wall_time", "max_acceleration",
                  "max_velocity", "relaxer", "status", "jammed", "phi_before", "phi_after",
                  "dphi")


def packing_summary(p) -> dict:
    """phi, x_m, pressure, Z and the number of contacts of a packing (JSON-able)."""
    return {"phi": float(p.phi), "x_m": float(p.mean_overlap), "pressure": float(p.pressure),
            "Z": float(p.coordination), "n_contacts": int(p.n_contacts)}


def result_fields(res) -> dict:
    """The scalar fields of a CompressionResult or RelaxResult, as a flat dict.

    A CompressionResult's own fields come first; the fields of its relaxation
    (``.relax`` or ``.relax_result``) fill in what it lacks, and its relaxer parameters
    are kept as ``relaxer_params`` (a JSON string).
    """
    out = {}
    for name in _RESULT_FIELDS:
        v = getattr(res, name, None)
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, (bool, int, float, str)):
            out[name] = v
    inner = getattr(res, "relax", None)
    if inner is None or isinstance(inner, (bool, int, float, str)):
        inner = getattr(res, "relax_result", None)
    if inner is not None and inner is not res:
        for k, v in result_fields(inner).items():
            out.setdefault(k, v)
    params = getattr(res, "params", None)
    if isinstance(params, dict) and "relaxer_params" not in out:
        out["relaxer_params"] = json.dumps(params, default=str, sort_keys=True)
    return out


def make_compressor(dphi: float, kw: dict) -> Compressor:
    """A :class:`Compressor` from JSON-able keyword arguments.

    ``kw`` holds Compressor arguments (``tol``, ``max_steps``, ...) and optionally
    ``relaxer`` ("fire" or "damped") with ``relaxer_kw`` (a dict of its arguments), so a
    design can name its relaxation dynamics in plain data.  ``handover_tol`` wraps that
    relaxer in :class:`~granstoch.Polished`: it relaxes to ``handover_tol`` and a fast
    relaxer (FIRE, or damped MD with friction) takes the packing on to ``tol``.
    """
    kw = dict(kw)
    name = kw.pop("relaxer", None)
    rkw = dict(kw.pop("relaxer_kw", None) or {})
    handover = kw.pop("handover_tol", None)
    if name is None:
        relaxer = None
    elif name == "fire":
        relaxer = FIRE(**rkw)
    elif name == "damped":
        relaxer = DampedMD(**rkw)
    else:
        raise ValueError(f"relaxer must be 'fire' or 'damped', got {name!r}")
    if handover is not None:
        if relaxer is None:
            raise ValueError(f"handover_tol = {handover!r} needs a named first relaxer "
                             f"(relaxer='fire' or 'damped')")
        relaxer = Polished(relaxer, handover_tol=handover)
    return Compressor(dphi, relaxer=relaxer, **kw)


def frictional_copy(packing, scene):
    """``packing`` (frictionless, static) as a packing of the frictional ``scene``.

    What :func:`granstoch.prepare` does to the frictionless packing it prepares for a
    frictional scene: the same arrays, zero spins and no tangential springs.
    """
    md = packing.metadata
    md["shared_from_scene"] = packing.scene.name
    md["prepared_frictionless"] = True
    return packing.replace(scene=scene, omegas=np.zeros(packing.n),
                           history=(np.zeros((0, 2), np.int64), np.zeros((0, 2))),
                           metadata=md)


def _split_params(p: dict):
    compress_kw = {k[len("compress_"):]: v for k, v in p.items() if k.startswith("compress_")}
    prepare_kw = {k: v for k, v in p.items()
                  if k not in _DESIGN_KEYS and not k.startswith("compress_")}
    return prepare_kw, compress_kw


def _make_packing(task: Task, inputs: dict):
    """(packing, how, stage, CompressionResult or None) of a prepare task."""
    p = task.param
    prepare_kw, compress_kw = _split_params(p)
    scene = task.scene.replace(seed=task.seed)
    if p.get("source") == "frictionless":
        parent = inputs[task.requires[0]]["packing"]
        return (frictional_copy(parent, scene), f"shared with {parent.scene.name}",
                "share", None)
    if task.requires:
        parent = inputs[task.requires[0]]["packing"]
        step = task.delta - float(p["from_delta"])
        res = make_compressor(step, compress_kw).compress(parent)
        packing = res[0]
        return (packing, f"compressed by {step:.3g} from delta {p['from_delta']:.3g}",
                "compress", res[1])
    packing = prepare(scene, x_target=float(p["A_guess"]) * task.delta, **prepare_kw)
    return packing, "prepared from scratch", "prepare", None


def prepare_task(task: Task, inputs: dict) -> dict:
    """Task function of ``kind="prepare"``: one packing of a sample (see module doc)."""
    t0 = time.perf_counter()
    packing, how, stage, res = _make_packing(task, inputs)
    wall = time.perf_counter() - t0
    summ = packing_summary(packing)
    out = {"packing": packing, **summ, "how": how, "timing": {stage + "_s": wall},
           "summary": (f"phi={summ['phi']:.6f} x_m={summ['x_m']:.3e} p={summ['pressure']:.3e} "
                       f"Z={summ['Z']:.3f} ({how})")}
    if res is not None:
        out["relax"] = result_fields(res)
    out["packing_metadata"] = json.dumps(packing.metadata, default=str, sort_keys=True)
    return out


def _transitions_tree(tr) -> dict:
    """The step's edge data: ``tr.to_tree()`` where available, else the same arrays."""
    to_tree = getattr(tr, "to_tree", None)
    if to_tree is not None:
        return dict(to_tree())
    kind = np.asarray(tr.kind, dtype=np.int8)
    flipped = np.asarray(getattr(tr, "flipped", np.zeros(kind.size, bool)), dtype=bool)
    out = {"xi": np.asarray(tr.xi, float), "xi_affine": np.asarray(tr.xi_affine, float),
           "xi_after": np.asarray(tr.xi_after, float), "kind": kind, "flipped": flipped,
           "x_bar": float(tr.x_bar)}
    lengths = getattr(tr, "lengths", None)
    if lengths is not None:
        out["lengths"] = np.asarray(lengths, float)
    return out


def compress_task(task: Task, inputs: dict) -> dict:
    """Task function of ``kind="compress"``: one step dphi and its overlap transitions.

    The result holds the step's :class:`Transitions` as a tree (xi, xi_affine, xi_after,
    kind, flipped, x_bar, lengths), the packing summaries before and after, the scalar
    fields of the CompressionResult / RelaxResult (``relax``), timings and counts.
    """
    before = inputs[task.requires[0]]["packing"]
    t0 = time.perf_counter()
    after, res = make_compressor(task.dphi, task.param).compress(before)
    t1 = time.perf_counter()
    tr = Transitions.from_compression(before, after, dphi=task.dphi)
    t2 = time.perf_counter()
    out = _transitions_tree(tr)
    kind = np.asarray(out["kind"], dtype=np.int8)
    counts = np.bincount(kind, minlength=4).astype(np.int64)
    n_flip = int(np.sum(out.get("flipped", 0)))
    relax = result_fields(res)
    out.update({"phi": float(before.phi), "phi_after": float(after.phi),
                "before": packing_summary(before), "after": packing_summary(after),
                "relax": relax, "timing": {"compress_s": t1 - t0, "triangulate_s": t2 - t1},
                "counts": counts})
    out["summary"] = (f"E={kind.size} CC/VV/CV/VC={'/'.join(str(int(c)) for c in counts)} "
                      f"flipped={n_flip} steps={relax.get('steps', '?')}")
    return out


def pipeline_task(task: Task, inputs: dict) -> dict:
    """Dispatch on ``task.kind`` (the function a design's sweep runs)."""
    if task.kind == "prepare":
        return prepare_task(task, inputs)
    if task.kind == "compress":
        return compress_task(task, inputs)
    if task.kind == "demo":
        return demo_task(task, inputs)
    raise ValueError(f"unknown task kind {task.kind!r}")
