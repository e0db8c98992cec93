"""One record per compression step of a study: its Transitions, its key and its mean lines.

A :class:`StepRecord` is built once per stored step (:func:`step_from_record`) or from a
:class:`~granstoch.geometry.transitions.Transitions` directly (:meth:`StepRecord.build`,
for synthetic data and scripts); step selection, the estimators and the report all read
these records.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, NamedTuple, Optional

import numpy as np

from ..geometry.transitions import Transitions, EdgeKind
from ..model.statistics import MeanLineFit, fit_mean_lines

__all__ = ["StepKey", "StepRecord", "step_from_record", "transitions_from_record"]

_NAN = float("nan")
#: Fields of a Transitions tree (:meth:`Transitions.to_tree`)
_TREE_FIELDS = tuple(f.name for f in dataclasses.fields(Transitions))


class StepKey(NamedTuple):
    """Identity of a compression step: scene name, sample, nominal phi - phi_J, dphi."""

    scene: str
    sample: int
    delta: float
    dphi: float

    @property
    def packing(self) -> tuple:
        """Identity of the packing the step starts from: (scene, sample, delta)."""
        return (self.scene, self.sample, self.delta)

    def __str__(self) -> str:
        return (f"{self.scene} sample {self.sample} phi-phi_J {self.delta:.1e} "
                f"dphi {self.dphi:.0e}")


@dataclasses.dataclass(frozen=True)
class StepRecord:
    """A compression step of a study with everything the analysis derives from it.

    Attributes
    ----------
    key : StepKey
    transitions : Transitions
        The step's edge data, ``phi_j`` and ``gamma`` set from the jamming point of its
        own sample path.
    mean_fit : MeanLineFit
        Mean lines and widths (region "paper"), computed once.
    delta_measured : float
        phi - phi_J measured with the sample path's phi_J.
    gamma_err : float
        One-sigma error of gamma propagated from that phi_J's error.
    B_a : float
        Affine VV offset per gamma, <D>_VV (phi - phi_J) / (2 phi x_bar) (NaN without
        edge lengths).
    affine_shift : float
        Mean of (xi_affine - xi) over VV edges, divided by gamma (equals ``B_a``).
    x_m_before : float
        Mean overlap of the packing before the step (equals x_bar).
    info : Mapping
        Packing summaries (``Z_before``, ``Z_after``, ``p_before``, ``p_after``,
        ``relax_steps``).
    excluded : str
        Why step selection excluded the step ("" when kept).
    """

    key: StepKey
    transitions: Transitions
    mean_fit: MeanLineFit
    delta_measured: float = _NAN
    gamma_err: float = _NAN
    B_a: float = _NAN
    affine_shift: float = _NAN
    x_m_before: float = _NAN
    info: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    excluded: str = ""

    @classmethod
    def build(cls, transitions: Transitions, *, scene: str = "", sample: int = 0,
              delta: float = _NAN, **fields: Any) -> "StepRecord":
        """A record of ``transitions`` (its mean lines fitted here).

        Parameters
        ----------
        transitions : Transitions
            With ``gamma`` set (finite, > 0).
        scene, sample, delta : str, int, float
            The key; ``dphi`` comes from ``transitions.dphi``.
        **fields
            Any other attribute of :class:`StepRecord`.

        Returns
        -------
        StepRecord
        """
        key = StepKey(str(scene), int(sample), float(delta), float(transitions.dphi))
        return cls(key=key, transitions=transitions,
                   mean_fit=fit_mean_lines(transitions), **fields)

    # ------------------------------------------------------------------ views
    @property
    def gamma(self) -> float:
        """dphi / (phi - phi_J) of the step."""
        g = self.transitions.gamma
        return _NAN if g is None else float(g)

    @property
    def kept(self) -> bool:
        """True unless step selection excluded the step."""
        return not self.excluded

    def width_per_gamma(self, branch: str) -> float:
        """v_s / gamma: the standard deviation of Xi_s per gamma (``branch`` 'c' or 'v')."""
        return float(getattr(self.mean_fit, "v_" + branch)) / self.gamma

    def displacement_per_dphi(self) -> float:
        """Largest non-affine particle displacement per dphi [sigma_bar] (NaN if unknown)."""
        d = float(getattr(self.transitions, "max_displacement", _NAN))
        return d / self.key.dphi if self.key.dphi > 0 else _NAN

    def with_exclusion(self, reason: str) -> "StepRecord":
        """The same record marked as excluded with ``reason``."""
        return dataclasses.replace(self, excluded=str(reason))

    def summary(self) -> dict:
        """JSON-able scalars of the step (no arrays)."""
        tr, mf = self.transitions, self.mean_fit
        out = {"sample": self.key.sample, "delta": self.key.delta, "dphi": self.key.dphi,
               "gamma": self.gamma, "gamma_err": self.gamma_err,
               "delta_measured": self.delta_measured, "n_edges": tr.n_edges,
               "counts": tr.counts(), "n_flipped": tr.n_flipped,
               "max_displacement": float(getattr(tr, "max_displacement", _NAN)),
               "B_a": self.B_a, "affine_shift": self.affine_shift,
               "x_bar": float(tr.x_bar), "x_m_before": self.x_m_before,
               "excluded": self.excluded}
        for c in ("a_c", "b_c", "v_c", "a_v", "b_v", "v_v"):
            out[c] = float(getattr(mf, c))
            out[c + "_err"] = float(mf.errors.get(c, _NAN))
        out.update(dict(self.info))
        return out

    # --------------------------------------------------- legacy dict-like access
    def __getitem__(self, name: str) -> Any:
        """Old dict access (``step["gamma"]``, ``step["xi"]``, ``step["rearranging"]``...).

        ``"rearranging"`` is True for every step excluded by step selection;
        ``"counts"`` is the list [CC, VV, CV, VC].
        """
        tr = self.transitions
        if name in ("sample", "delta", "dphi"):
            return getattr(self.key, name)
        if name in ("xi", "xi_after", "xi_affine", "kind", "flipped", "x_bar", "phi",
                    "n_edges", "n_flipped"):
            return getattr(tr, name)
        if name == "counts":
            c = tr.counts()
            return [c[k.name] for k in EdgeKind]
        if name == "rearranging":
            return bool(self.excluded)
        if name == "fit":
            return self.mean_fit
        if name in ("a_c", "b_c", "v_c", "a_v", "b_v", "v_v"):
            return getattr(self.mean_fit, name)
        if name.endswith("_err") and name[:-4] in ("a_c", "b_c", "v_c", "a_v", "b_v", "v_v"):
            return self.mean_fit.errors.get(name[:-4], _NAN)
        if name in self.info:
            return self.info[name]
        if name in ("gamma", "gamma_err", "delta_measured", "B_a", "affine_shift",
                    "x_m_before", "excluded"):
            return getattr(self, name)
        raise KeyError(name)

    def __getattr__(self, name: str) -> Any:
        """Attribute access to the same names (``step.sample``, ``step.xi``, ...)."""
        if name.startswith("__") or name in _FIELDS:
            raise AttributeError(name)
        try:
            return self[name]
        except KeyError:
            raise AttributeError(f"StepRecord has no attribute {name!r}") from None

    def get(self, name: str, default: Any = None) -> Any:
        """Dict-like ``get`` over the names of :meth:`__getitem__`."""
        try:
            return self[name]
        except KeyError:
            return default


_FIELDS = frozenset(f.name for f in dataclasses.fields(StepRecord))


def transitions_from_record(rec: Mapping[str, Any], dphi: float,
                            phi_j: Optional[float] = None) -> Transitions:
    """The Transitions of one stored compression step, with ``phi_j`` (and gamma) set.

    Parameters
    ----------
    rec : mapping
        A store record of a ``compress`` task: ``rec["transitions"]`` or the record itself
        holds the tree of :meth:`Transitions.to_tree` (other keys ignored); records of
        older stores hold only the arrays ``xi``, ``xi_after``, ``kind`` (and
        ``xi_affine``, ``flipped``, ``x_bar``, ``phi``).
    dphi : float
        The step's nominal dphi (the task's).
    phi_j : float, optional
        Jamming point of the step's sample path.

    Returns
    -------
    Transitions
    """
    tree = rec.get("transitions")
    if not isinstance(tree, Mapping) and "edges" in rec:
        # the record holds ``Transitions.to_tree()`` flattened beside the task's own keys
        tree = {k: rec[k] for k in _TREE_FIELDS if k in rec}
    if isinstance(tree, Mapping):
        tr = Transitions.from_tree(dict(tree))
    else:  # records written before Transitions.to_tree existed
        tr = Transitions.from_arrays(
            rec["xi"], rec["xi_after"], rec.get("kind"), xi_affine=rec.get("xi_affine"),
            flipped=rec.get("flipped"), x_bar=float(rec.get("x_bar", 1.0)), dphi=float(dphi),
            phi=float(rec["phi"]), max_displacement=float(rec.get("max_displacement", _NAN)))
    return tr if phi_j is None else tr.with_phi_j(float(phi_j))


def _affine_baseline(rec: Mapping[str, Any], tr: Transitions, dist: float) -> tuple:
    """(B_a, affine_shift): the affine VV offset per gamma, predicted and measured."""
    vv = np.asarray(tr.kind) == EdgeKind.VV
    lengths = rec.get("lengths")
    if lengths is None:
        lengths = getattr(tr, "lengths", None)
    if lengths is not None and vv.any():
        b_a = float(np.mean(np.asarray(lengths)[vv]) * dist / (2 * tr.phi * tr.x_bar))
    else:
        b_a = _NAN
    if vv.any() and tr.xi_affine is not None:
        shift = float(np.mean(np.asarray(tr.xi_affine)[vv] - np.asarray(tr.xi)[vv])) / tr.gamma
    else:
        shift = _NAN
    return b_a, shift


def step_from_record(task: Mapping[str, Any], rec: Mapping[str, Any], phi_j: float,
                     phi_j_err: float) -> Optional[StepRecord]:
    """Build the :class:`StepRecord` of a stored compression step.

    Parameters
    ----------
    task : mapping
        The task's JSON description (``scene``, ``sample``, ``delta``, ``dphi``).
    rec : mapping
        The store record (see :func:`transitions_from_record`).
    phi_j, phi_j_err : float
        Jamming point of the step's sample path and its one-sigma error.

    Returns
    -------
    StepRecord, or None when the packing is not above that jamming point.
    """
    phi = float(rec["phi"])
    dist = phi - float(phi_j)
    if not dist > 0:
        return None
    tr = transitions_from_record(rec, float(task["dphi"]), phi_j)
    b_a, shift = _affine_baseline(rec, tr, dist)
    before, after = rec.get("before", {}), rec.get("after", {})
    info = {"Z_before": before.get("Z", _NAN), "Z_after": after.get("Z", _NAN),
            "p_before": before.get("pressure", _NAN), "p_after": after.get("pressure", _NAN),
            "relax_steps": rec.get("relax", {}).get("steps", -1)}
    gamma = float(tr.gamma)
    return StepRecord.build(
        tr, scene=task["scene"]["name"], sample=int(task["sample"]), delta=float(task["delta"]),
        delta_measured=dist, gamma_err=gamma * float(phi_j_err) / dist, B_a=b_a,
        affine_shift=shift, x_m_before=float(before.get("x_m", _NAN)), info=info)

