"""Accessors of the study analysis used by figures.py: the only code of the figures that
knows the shape of the object ``granstoch.analyse_store`` returns (and of its step,
packing and jamming records, dicts or objects alike), plus the paper's values.

If the analysis changes shape, adapt these functions; the figures follow.
"""
import json

import numpy as np

import granstoch as gs

def F(rec, key, *default):
    """Field ``key`` of a step / packing / jamming record (a dict or an object)."""
    if isinstance(rec, dict):
        return rec.get(key, *default) if default else rec[key]
    return getattr(rec, key, *default)


def scenes(an):
    """{scene name: scene analysis}."""
    return an["scenes"]


def run_label(an):
    return an["label"]


def gamma_ranges(an):
    """(Eq. 7 scaling range, q-fit range) of gamma."""
    d = an["design"]
    return tuple(d.scaling_gamma_range), tuple(d.q_gamma_range)


def timing(an):
    return an.get("timing", {})


def steps(sa):
    return list(sa.steps)


def kept_steps(sa, gamma_range=None, sample=None, exclude_sample=None):
    """The steps every fit and prediction uses: the analysis' step selection (kept =
    not a rearrangement), optionally restricted to a gamma range and a sample."""
    out = []
    for s in sa.steps:
        kept = F(s, "kept", None)
        if kept is None:
            kept = not F(s, "rearranging")
        if not kept:
            continue
        g = F(s, "gamma")
        if gamma_range is not None and not (gamma_range[0] <= g <= gamma_range[1]):
            continue
        if sample is not None and F(s, "sample") != sample:
            continue
        if exclude_sample is not None and F(s, "sample") == exclude_sample:
            continue
        out.append(s)
    return out


def packings(sa):
    return list(sa.packings)


def phi_j_per_sample(sa):
    """{sample: phi_J of that sample's path}."""
    return {F(r, "sample"): F(r, "phi_j") for r in sa.jamming_per_sample
            if F(r, "phi_j", None) is not None}


def amplitude_A(sa):
    return float(sa.jamming["A"])


def q_fit(sa, branch):
    """(q, V) of the pooled fit of branch "c" or "v"."""
    return float(sa.q["q_" + branch]), float(sa.q["V_" + branch])


def scaling_amplitude(sa, name):
    return float(sa.scaling.get(name, np.nan))


def paper_q(name):
    """The paper's (q_c, q_v) of a scene, or None."""
    table = gs.PAPER_Q
    return table.get(name)


def paper_amplitudes(name):
    table = gs.PAPER_AMPLITUDES
    return table.get(name, {})


def paper_jamming():
    return gs.PAPER_JAMMING


def pick_scene(an, prefer=("PN", "PL", "BN", "BL")):
    for n in prefer:
        if n in scenes(an):
            return scenes(an)[n]
    return next(iter(scenes(an).values()))


def store_packing(store, scene_name, sample, nearest=True):
    """The prepared packing of ``sample`` nearest jamming (smallest nominal delta)."""
    recs = [r for r in gs.Store(store).records("prepare")
            if json.loads(r["_meta"]["task"])["scene"]["name"] == scene_name
            and json.loads(r["_meta"]["task"])["sample"] == sample]
    return min(recs, key=lambda r: json.loads(r["_meta"]["task"])["delta"])["packing"]
