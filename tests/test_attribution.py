"""paper/scripts/attribution.py: each factor changes one thing, and the tolerance row runs
the paper's protocol to 1e-6 and a fast relaxer on to 1e-10, end to end on a tiny scene."""
import importlib.util
import json
import os

import pytest

import granstoch as gs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def attribution():
    spec = importlib.util.spec_from_file_location(
        "attribution", os.path.join(ROOT, "paper", "scripts", "attribution.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _differences(a, b):
    da, db = a.to_dict(), b.to_dict()
    return {k for k in da if da[k] != db[k]}


def test_each_factor_changes_one_thing(attribution):
    base = gs.SaitohDesign.paper_protocol("quick")
    for f in ("paper", "pool", "phi_j"):
        assert attribution.variant(base, f) is base
    tol = attribution.variant(base, "tol")
    assert _differences(base, tol) == {"scenes", "compress_kw", "prepare_kw"}
    assert all(s.tol == 1e-10 for s in tol.scenes)
    assert dict(tol.compress_kw)["tol"] == 1e-10
    assert dict(tol.compress_kw)["handover_tol"] == 1e-6       # the paper's stop
    assert dict(tol.prepare_kw) == {"method": "rescale", "rescale_tol": 1e-6}
    # everything else of the protocol (its dynamics) is kept
    assert dict(tol.compress_kw)["relaxer_kw"] == dict(base.compress_kw)["relaxer_kw"]
    assert _differences(base, attribution.variant(base, "prep")) == {"prepare_kw"}
    assert _differences(base, attribution.variant(base, "path")) == {
        "path", "frictionless_preparation"}
    with pytest.raises(ValueError, match="unknown factor 'speed'"):
        attribution.variant(base, "speed")


def test_tolerance_row_end_to_end(attribution, tmp_path):
    base = gs.SaitohDesign.paper_protocol("quick", scenes=("PN",))
    base = base.replace(scenes=tuple(s.replace(n=80) for s in base.scenes), samples=1,
                        deltas=(4e-2,), dphis=(4e-5,), label="TINY")
    design = attribution.variant(base, "tol")
    rep = gs.run_design(design, str(tmp_path / "store"), workers=1, quiet=True)
    assert not rep.failed
    st = gs.Store(str(tmp_path / "store"))
    prep = [st.read(k) for k in st.keys() if k.startswith("prepare")]
    comp = [st.read(k) for k in st.keys() if k.startswith("compress")]
    assert len(prep) == 1 and len(comp) == 1
    pk = prep[0]["packing"]
    md = pk.metadata
    # the paper's rescaling run stopped at 1e-6, FIRE polished on to 1e-10
    assert md["rescale_tol"] == 1e-6 and md["polish_steps"] > 0
    assert pk.max_acceleration < 1e-10
    # the step: contact-law MD to 1e-6, then damped MD with background damping (friction)
    params = json.loads(comp[0]["relax"]["relaxer_params"])
    assert params["first"] == "damped" and params["first_params"]["background_damping"] == 0
    assert params["then"] == "damped" and params["then_params"]["background_damping"] == 0.1
    assert params["handover_tol"] == 1e-6 and params["then_steps"] > 0
    relax = comp[0]["relax"]
    assert relax["relaxer"] == "damped+polish" and relax["converged"]
    assert relax["max_acceleration"] < 1e-10
    assert relax["steps"] == params["first_steps"] + params["then_steps"]
