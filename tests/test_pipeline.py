"""The paper pipeline end to end on a tiny scene, and paper/ using public names only."""
import csv
import json
import os
import re
import sys

import numpy as np
import pytest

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
        import figures
        import run
        import table2
    finally:
        sys.path.remove(SCRIPTS)
    out = tmp_path_factory.mktemp("paper")
    store = str(out / "store")
    run.main(["--mode", "tiny", "--store", store, "--executor", "serial", "-q"])
    an = table2.main(["--store", store, "--out", str(out)])
    figures.main(["--store", store, "--out", str(out / "figures")], analysis=an)
    return out, store, an, run.design("tiny")


def test_store_holds_every_task(tiny_run):
    from granstoch.store import Store

    out, store, an, design = tiny_run
    keys = set(Store(store).keys())
    # 1 scene x 2 samples x 3 deltas prepare tasks + 2 dphis compress tasks each
    assert keys == {t.key for t in design.tasks()} and len(keys) == 2 * 3 * (1 + 2)


def test_table_and_analysis_agree_with_store(tiny_run):
    from granstoch.store import Store

    out, store, an, design = tiny_run
    md = open(out / "table2.md").read()
    assert "TINY" in md and "q_s^PL" in md and "1.37" in md  # seed value beside ours
    rows = list(csv.DictReader(open(out / "table2.csv")))
    got = {(r["scene"], r["quantity"]): r for r in rows}
    sa = an["scenes"]["PL"]
    assert float(got[("PL", "q_c")]["value"]) == pytest.approx(sa.q["q_c"])
    assert float(got[("PL", "q_v")]["seed"]) == 1.79
    assert all(r["label"] == "TINY" for r in rows)
    js = json.load(open(out / "analysis.json"))
    assert js["scenes"]["PL"]["q"]["q_c"] == pytest.approx(sa.q["q_c"])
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
    # the q CI comes from the per-sample q's (t interval), not from edges
    qs = [r["q_c"] for r in sa.q_per_sample]
    assert len(qs) == 2
    lo, hi = sa.q["q_c_ci"]
    assert lo < np.mean(qs) < hi
    assert (hi - lo) / 2 == pytest.approx(12.7062 * np.std(qs, ddof=1) / np.sqrt(2), rel=1e-3)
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
