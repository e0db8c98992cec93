"""The paper pipeline end to end on a tiny scene, and paper/ using public names only."""
import csv
import json
import os
import re
import sys

import types

import numpy as np
import pytest

import granstoch as gs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = os.path.join(ROOT, "paper", "scripts")


def test_paper_uses_public_api_only():
    bad = []
    pat = re.compile(r"granstoch\._|from \._|\bgs\._[a-z]|import _core|\._core")
    for base, _, files in os.walk(os.path.join(ROOT, "paper")):
        if "out" in base.split(os.sep):
            continue
        for f in files:
            if f.endswith((".py", "Makefile", ".md", ".toml")):
                text = open(os.path.join(base, f)).read()
                for k, line in enumerate(text.splitlines(), 1):
                    if pat.search(line):
                        bad.append(f"{f}:{k}: {line.strip()}")
    assert not bad, "private granstoch names in paper/:\n" + "\n".join(bad)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    sys.path.insert(0, SCRIPTS)
    try:
        import run
        import table2
    finally:
        sys.path.remove(SCRIPTS)
    out = tmp_path_factory.mktemp("paper")
    store = str(out / "store")
    run.main(["--mode", "tiny", "--store", store, "--executor", "serial", "-q"])
    an = table2.main(["--store", store, "--out", str(out), "--figures",
                      str(out / "figures")])
    return out, store, an, run.design("tiny")


def test_store_holds_every_task(tiny_run):
    from granstoch.workflow.store import Store

    out, store, an, design = tiny_run
    keys = set(Store(store).keys())
    # 1 scene x 2 samples x 3 deltas prepare tasks + 2 dphis compress tasks each
    assert keys == {t.key for t in design.tasks()} and len(keys) == 2 * 3 * (1 + 2)


def test_table_and_analysis_agree_with_store(tiny_run):
    from granstoch.workflow.store import Store

    out, store, an, design = tiny_run
    md = open(out / "table2.md").read()
    assert "TINY" in md and "q_s^PL" in md and "1.37" in md  # the paper's value beside ours
    assert "Complete: all 18 tasks" in md and "seed" not in md.lower()
    rows = list(csv.DictReader(open(out / "table2.csv")))
    assert "seed" not in rows[0] and "paper" in rows[0]
    got = {(r["scene"], r["quantity"], r["estimator"].split(":")[0]): r for r in rows}
    sa = an["scenes"]["PL"]
    assert float(got[("PL", "q_c", "headline")]["value"]) == pytest.approx(sa.q["q_c"])
    assert float(got[("PL", "q_c", "paper's pool of Xi/gamma")]["value"]) == \
        pytest.approx(sa.q["q_c_paper"])
    assert float(got[("PL", "q_v", "headline")]["paper"]) == 1.79
    assert all(r["label"] == "TINY" for r in rows)
    js = json.load(open(out / "analysis.json"))
    assert js["scenes"]["PL"]["q"]["q_c"] == pytest.approx(sa.q["q_c"])
    assert js["analysis_config"] == an["config"].to_dict()
    assert gs.AnalysisConfig.from_dict(js["analysis_config"]) == an["config"]
    assert js["completeness"]["complete"] is True
    # gamma of every step recomputed independently from the stored packings and phi_J
    st = Store(store)
    jam = {r["sample"]: r["phi_j"] for r in sa.jamming_per_sample}
    n = 0
    for rec in st.records("compress"):
        t = json.loads(rec["_meta"]["task"])
        g = float(t["dphi"]) / (rec["phi"] - jam[t["sample"]])
        match = [s for s in sa.steps if s["sample"] == t["sample"]
                 and s["delta"] == float(t["delta"]) and s["dphi"] == float(t["dphi"])]
        assert len(match) == 1 and match[0]["gamma"] == pytest.approx(g, rel=1e-12)
        n += 1
    assert n == len(sa.steps) == 12
    # phi_J of a path: an independent least-squares line through its (phi, x_m) points
    for s, pj in jam.items():
        pts = [(p["phi"], p["x_m"]) for p in sa.packings
               if p["sample"] == s and p["delta"] <= design.jamming_fit_max_delta]
        assert len(pts) == 2
        a, b = np.polyfit(*zip(*pts), 1)
        assert pj == pytest.approx(-b / a, rel=1e-9)
    # the headline: each sample's median of its per-step q's (refitted here with the model
    # functions), t interval over the samples
    lo_q, hi_q = design.q_gamma_range
    sel = [x for x in sa.steps if lo_q <= x["gamma"] <= hi_q and not x["rearranging"]]
    per_sample = {}
    for x in sel:
        r = gs.scaled_residuals(x.transitions, "c")
        if r.size >= an["config"].min_edges:
            per_sample.setdefault(x["sample"], []).append(gs.fit_q_gaussian(r, n_boot=0).q)
    qs = [np.median(v) for _, v in sorted(per_sample.items())]
    assert [r["q_c"] for r in sa.q_per_sample] == pytest.approx(qs, rel=1e-9)
    assert len(qs) == 2
    lo, hi = sa.q["q_c_ci"]
    assert sa.q["q_c"] == pytest.approx(np.mean(qs), rel=1e-12)
    assert (hi - lo) / 2 == pytest.approx(12.7062 * np.std(qs, ddof=1) / np.sqrt(2), rel=1e-3)
    # affine baseline, x_bar and the rearrangement flag, recomputed from the stored arrays
    preps = {(json.loads(r["_meta"]["task"])["sample"], float(json.loads(r["_meta"]["task"])
              ["delta"])): r["packing"] for r in st.records("prepare")}
    for rec in st.records("compress"):
        t = json.loads(rec["_meta"]["task"])
        s = [x for x in sa.steps if x["sample"] == t["sample"]
             and x["delta"] == float(t["delta"]) and x["dphi"] == float(t["dphi"])][0]
        vv = rec["kind"] == 1
        dist = rec["phi"] - jam[t["sample"]]
        ba = np.mean(rec["lengths"][vv]) * dist / (2 * rec["phi"] * rec["x_bar"])
        assert s["B_a"] == pytest.approx(ba, rel=1e-12)
        shift = np.mean(rec["xi_affine"][vv] - rec["xi"][vv])
        assert shift == pytest.approx(ba * s["gamma"], rel=1e-6)
        # x_bar: mean overlap over all contacts of the packing before the step (brute force)
        p = preps[(t["sample"], float(t["delta"]))]
        d = p.positions[:, None, :] - p.positions[None, :, :]
        d -= p.box * np.round(d / p.box)
        x = (p.radii[:, None] + p.radii[None, :]) - np.hypot(d[..., 0], d[..., 1])
        iu = np.triu_indices(p.n, 1)
        x = x[iu]
        assert rec["x_bar"] == pytest.approx(x[x > 0].mean(), rel=1e-9)
        c = rec["counts"]
        e = c.sum()
        network = (int(np.sum(rec["flipped"])) / e > 1e-3 or (c[2] + c[3]) / e > 1e-2
                   or not s["b_v"] > 0)
        assert s["rearranging"] == bool(s.excluded)
        assert network <= s["rearranging"]  # a rearranged network is always excluded
        if s["rearranging"] and not network:
            assert "event" in s.excluded  # else only for a non-linear response in dphi
        assert s.excluded in md or not s.excluded  # every exclusion listed with its reason
    # the paper's pool uses exactly the kept steps in the q gamma range
    n_c = sum(gs.scaled_residuals(x.transitions, "c").size for x in sel)
    assert sa.q["n_c"] == n_c > 0
    md_b = [ln for ln in md.splitlines() if ln.startswith("| PL |") and ln.count("|") == 12]
    assert f"{sa.scaling['B_a']:.3f}" in md_b[0]  # B_a reported beside B_v
    timing = open(out / "timing.md").read()
    for stage in ("prepare", "compress", "triangulate", "fit"):
        assert stage in timing


def test_figures_written_and_consistent(tiny_run):
    out, store, an, design = tiny_run
    meta = json.load(open(out / "figures" / "figures.json"))
    assert meta["label"] == "TINY"
    for name in ("fig1_packing", "fig2_scaling", "fig3c_scatter", "fig4_coefficients",
                 "fig5_pdfs", "fig7_cpd_PL", "fig9_prediction"):
        for f in meta["files"][name]:
            p = out / "figures" / f
            assert p.exists() and p.stat().st_size > 1000, f
    assert meta["shown"]["fig7_cpd_PL"]["q_c"] == pytest.approx(an["scenes"]["PL"].q["q_c"])
    assert (out / "figures" / "prediction.md").exists()
    pred = meta["shown"]["prediction"]
    # kernel fitted on the other sample only: every non-rearranging step of sample 1 in the
    # Eq. 7 gamma range, none of sample 0 (the tested one)
    lo, hi = design.scaling_gamma_range
    sa = an["scenes"]["PL"]
    assert pred["held_out"] == "samples != 0"
    assert pred["train_steps"] == sum(1 for s in sa.steps if s["sample"] == 1
                                      and not s["rearranging"] and lo <= s["gamma"] <= hi)
    assert len(pred["Z_measured"]) == len(pred["Z_MC"]) == 3
    # the path starts from the measured first rung: Z agrees there exactly up to MC copies
    assert pred["Z_MC"][0] == pytest.approx(pred["Z_measured"][0], rel=1e-12)
    text = open(out / "figures" / "prediction.md").read()
    assert "Tested on sample 0" in text and "Z kernel" in text
    assert meta["shown"]["fig2c_g1"]["PL"]["n"] == 6  # 2 samples x 3 packings


def test_figures_drawn_in_parallel_are_the_same(tiny_run, tmp_path):
    """figures.py --workers 2 (forked workers, one figure each): the same PNG bytes and
    the same figures.json entries, in the same order, as the one-process run."""
    out, store, an, design = tiny_run
    sys.path.insert(0, SCRIPTS)
    try:
        import figures
    finally:
        sys.path.remove(SCRIPTS)
    figures.main(["--store", store, "--out", str(tmp_path), "--workers", "2"], analysis=an)
    one = json.load(open(out / "figures" / "figures.json"))
    two = json.load(open(tmp_path / "figures.json"))
    assert list(two["files"]) == list(one["files"]) and two["label"] == one["label"]

    def no_times(d):      # wall-clock entries (names ending in _s) differ run to run
        if isinstance(d, dict):
            return {k: no_times(v) for k, v in d.items() if not k.endswith("_s")}
        return [no_times(v) for v in d] if isinstance(d, list) else d
    assert json.dumps(no_times(two["shown"])) == json.dumps(no_times(one["shown"]))
    for name, files in one["files"].items():
        png = [f for f in files if f.endswith(".png")][0]
        assert (tmp_path / png).read_bytes() == (out / "figures" / png).read_bytes(), name


def test_g1_of_a_square_lattice():
    """g1 of a square lattice: 2N pairs at r = a / (2R), ideal count by hand."""
    sys.path.insert(0, SCRIPTS)
    try:
        import figures
    finally:
        sys.path.remove(SCRIPTS)
    n, R = 10, 0.5
    a = 2 * R * 0.995
    g = np.arange(n) * a
    pos = np.array([(x, y) for x in g for y in g]) + 0.1
    p = types.SimpleNamespace(positions=pos, radii=np.full(n * n, R), box=n * a)
    g1, r1 = figures.first_peak_g1(p, dr=figures.G1_BIN)
    N, L, dr = n * n, n * a, figures.G1_BIN
    assert abs(r1 - 0.995) <= dr
    ideal = 2 * np.pi * r1 * dr / L ** 2 * (4 * R * R * N * (N - 1) / 2)
    assert g1 == pytest.approx(2 * N / ideal, rel=1e-9)


def test_tolerance_table(tiny_run):
    """tolerance.py reuses the 1e-10 store, adds a 1e-6 sweep and tabulates both."""
    out, store, an, design = tiny_run
    sys.path.insert(0, SCRIPTS)
    try:
        import tolerance
    finally:
        sys.path.remove(SCRIPTS)
    res = tolerance.main(["--mode", "tiny", "--out", str(out), "--tols", "1e-6,1e-10",
                          "--executor", "serial"])
    assert res[1e-10]["PL"]["q_c"] == pytest.approx(an["scenes"]["PL"].q["q_c"])
    # a looser stop needs fewer relaxation steps (FIRE iterations are monotone in tol)
    assert res[1e-6]["PL"]["relax_steps"] < res[1e-10]["PL"]["relax_steps"]
    md = open(out / "tolerance.md").read()
    assert "TINY" in md and "| PL | 1e-06 |" in md and "| PL | 1e-10 |" in md


def test_config_and_completeness_reach_the_table(tiny_run, tmp_path):
    """An explicit AnalysisConfig is used and recorded; an incomplete run says so."""
    out, store, an, design = tiny_run
    strict = gs.AnalysisConfig.for_design(design, max_sample_width_ratio=1.0)
    an2 = gs.analyse_store(store, config=strict)
    sa, sa2 = an["scenes"]["PL"], an2["scenes"]["PL"]
    assert an2["config"] is strict and len(sa2.selection.excluded) > len(sa.selection.excluded)
    assert {k for k, _ in sa.selection.excluded} <= {k for k, _ in sa2.selection.excluded}
    files = gs.write_table2(an2, tmp_path, completeness={"complete": False, "expected": 18,
                                                         "present": 12,
                                                         "missing": {"compress": 6}})
    md = open(files.md).read()
    assert "INCOMPLETE: 12 of 18 tasks" in md and "compress 6" in md
    assert "outlier among samples" in md
    js = json.load(open(files["json"]))
    assert js["analysis_config"]["max_sample_width_ratio"] == 1.0
    assert js["completeness"]["complete"] is False


def test_parallel_analysis_equals_serial(tmp_path):
    """analyse_store(workers=2): every scene in its own process, the same numbers."""
    sys.path.insert(0, SCRIPTS)
    try:
        import run
    finally:
        sys.path.remove(SCRIPTS)
    store = str(tmp_path / "store")
    run.main(["--mode", "tiny", "--scenes", "PL,BL", "--store", store, "--executor",
              "serial", "-q"])
    an = gs.analyse_store(store)
    an2 = gs.analyse_store(store, workers=2)
    assert list(an2["scenes"]) == list(an["scenes"]) == ["PL", "BL"]
    a = gs.write_table2(an, tmp_path / "serial")
    b = gs.write_table2(an2, tmp_path / "parallel")
    assert open(a["csv"]).read() == open(b["csv"]).read()
    ja, jb = json.load(open(a["json"])), json.load(open(b["json"]))
    for j in (ja, jb):
        j["timing"].pop("fit_s")
    assert json.dumps(ja) == json.dumps(jb)
    # the records came back through pickling: still read-only, as in one process
    for name in ("PL", "BL"):
        tr = an2["scenes"][name].steps[0].transitions
        assert not tr.xi.flags.writeable and not tr.kind.flags.writeable
    with pytest.raises(ValueError, match="workers"):
        gs.analyse_store(store, workers=0)
