"""The study's design: data form, labels, task graph, shared frictionless packings."""

import json

import numpy as np
import pytest

import granstoch as gs
from granstoch.study import SaitohDesign, SeedDesign, pipeline_task
from granstoch.study.pipeline import result_fields


def _design(**kw):
    sc = tuple(gs.Scene.preset(n, n=64, tol=1e-10) for n in ("BL", "BN"))
    base = dict(scenes=sc, samples=2, deltas=(1.2e-2, 4e-2), dphis=(4e-5,))
    base.update(kw)
    return SaitohDesign(**base)


def test_alias_and_paper_names():
    assert SeedDesign is SaitohDesign
    assert gs.PAPER_Q["PN"] == (1.19, 1.09) and gs.SEED_Q is gs.PAPER_Q
    assert gs.PAPER_JAMMING["phi_j"] == 0.8458


def test_to_dict_from_dict_exact():
    d = _design(compress_kw={"relaxer": "damped", "relaxer_kw": {"background_damping": 0.0}},
                prepare_kw={"method": "rescale"}, path="scratch")
    d2 = SaitohDesign.from_dict(json.loads(json.dumps(d.to_dict())))
    assert d2 == d
    assert d2.to_dict() == d.to_dict()
    assert [t.key for t in d2.tasks()] == [t.key for t in d.tasks()]
    p = SaitohDesign.paper_protocol("quick")
    assert SaitohDesign.from_dict(json.loads(json.dumps(p.to_dict()))) == p


def test_label_never_claims_full_scale():
    d = _design()
    assert "FULL" not in d.label and "64" in d.label
    with pytest.raises(ValueError, match="FULL"):
        _design(label="FULL")
    full = SaitohDesign(scenes=(gs.Scene.preset("PL"),), samples=8)
    assert full.label == "FULL"
    assert full.replace(samples=2).label != "FULL"
    assert SaitohDesign.paper_protocol("quick").label != "FULL"


def test_bad_arguments_named():
    with pytest.raises(ValueError, match="path"):
        _design(path="nowhere")
    with pytest.raises(ValueError, match="samples"):
        _design(samples=0)
    with pytest.raises(ValueError, match="frictionless_preparation"):
        _design(frictionless_preparation="some")
    with pytest.raises(ValueError, match="scale"):
        SaitohDesign.paper_protocol("huge")


def _prep(tasks, name):
    return [t for t in tasks if t.kind == "prepare" and t.scene.name == name]


def test_task_graph_sharing():
    # granstoch's design: only the from-scratch packing of a BN path is shared
    t = _design().tasks()
    bl, bn = _prep(t, "BL"), _prep(t, "BN")
    shared = [x for x in bn if x.param.get("source") == "frictionless"]
    assert len(shared) == 2 and all(x.delta == 1.2e-2 for x in shared)
    keys_bl = {x.key for x in bl}
    assert all(x.requires[0] in keys_bl for x in shared)
    # keys are distinct and every requirement is in the sweep
    keys = [x.key for x in t]
    assert len(set(keys)) == len(keys)
    assert all(r in set(keys) for x in t for r in x.requires)
    # the paper's choice: every frictional packing frictionless-prepared
    t_all = _design(frictionless_preparation="all").tasks()
    assert all(x.param.get("source") == "frictionless" for x in _prep(t_all, "BN"))
    # no sharing asked, or no twin in the design
    assert not any(x.param.get("source") for x in _design(share_frictionless=False).tasks())
    only_bn = _design(scenes=(gs.Scene.preset("BN", n=64, tol=1e-10),)).tasks()
    assert not any(x.requires for x in _prep(only_bn, "BN") if x.delta == 1.2e-2)
    # a twin must differ in mu and name only
    other = (gs.Scene.preset("BL", n=64, tol=1e-10), gs.Scene.preset("BN", n=64, tol=1e-9))
    assert not any(x.param.get("source") for x in _design(scenes=other).tasks())


def test_shared_packing_is_bit_identical_to_prepare():
    d = _design(samples=1)
    t = d.tasks()
    bl = [x for x in _prep(t, "BL") if not x.requires][0]
    bn = [x for x in _prep(t, "BN") if x.param.get("source")][0]
    res_bl = pipeline_task(bl, {})
    res_bn = pipeline_task(bn, {bl.key: res_bl})["packing"]
    own = gs.prepare(bn.scene.replace(seed=bn.seed), x_target=d.A_guess * bn.delta)
    assert res_bn.scene == own.scene and res_bn.scene.mu == 0.5
    for a, b in ((res_bn.positions, own.positions), (res_bn.radii, own.radii),
                 (res_bn.omegas, own.omegas), (res_bn.velocities, own.velocities)):
        assert np.array_equal(a, b)
    assert res_bn.box == own.box
    assert res_bn.history[0].shape == own.history[0].shape == (0, 2)


def test_compress_task_records_result_fields():
    d = _design(samples=1, scenes=(gs.Scene.preset("PL", n=64, tol=1e-10),))
    t = d.tasks()
    prep = pipeline_task(t[0], {})
    step = [x for x in t if x.kind == "compress" and x.requires == (t[0].key,)][0]
    out = pipeline_task(step, {t[0].key: prep})
    for k in ("xi", "xi_after", "xi_affine", "kind", "flipped", "x_bar", "counts", "before",
              "after", "relax", "lengths"):
        assert k in out
    assert out["relax"]["converged"] is True and out["relax"]["steps"] > 0
    assert int(out["counts"].sum()) == out["kind"].size


def test_make_compressor_names_the_relaxer():
    from granstoch.study.pipeline import make_compressor

    c = make_compressor(4e-5, {"relaxer": "damped", "relaxer_kw": {"background_damping": 0.0},
                               "tol": 1e-6})
    assert isinstance(c.relaxer, gs.DampedMD) and c.relaxer.background_damping == 0.0
    with pytest.raises(ValueError, match="relaxer"):
        make_compressor(4e-5, {"relaxer": "newton"})


def test_result_fields_of_plain_objects():
    class R:
        converged = True
        steps = np.int64(3)
        relaxer = "fire"
        params = {"dt": 0.1}

    f = result_fields(R())
    assert f["steps"] == 3 and isinstance(f["steps"], int) and f["converged"] is True
    assert json.loads(f["relaxer_params"]) == {"dt": 0.1}
