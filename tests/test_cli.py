"""The granstoch command line: help, scene files, and a prepare/compress/analyse chain."""
import json
import os
import subprocess
import sys

import pytest

from granstoch.cli import build_parser, load_scene, main
from granstoch.engine.packing import Packing
from granstoch.engine.scene import Scene

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("prepare", "compress", "analyse", "sweep", "table2", "status", "examples"):
        assert cmd in out


def test_python_dash_m_entry_point():
    env = dict(os.environ, PYTHONPATH=ROOT)
    r = subprocess.run([sys.executable, "-m", "granstoch", "sweep", "--help"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0 and "--store" in r.stdout and "resume" in r.stdout


def test_scene_from_toml_and_preset(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('preset = "PN"\nn = 100\ntol = 1e-9\n')
    args = build_parser().parse_args(["prepare", "--scene", str(f), "--delta", "1e-3",
                                      "-o", "x.h5", "--seed", "5"])
    s = load_scene(args)
    assert s == Scene.preset("PN", n=100, tol=1e-9, seed=5)
    f2 = tmp_path / "custom.toml"
    f2.write_text('[scene]\nname = "mine"\nn = 10\ndiameters = [1.0, 2.0]\n'
                  'fractions = [0.25, 0.75]\nmu = 0.1\n')
    args = build_parser().parse_args(["prepare", "--scene", str(f2), "--x-target", "1e-3",
                                      "-o", "x.h5"])
    s = load_scene(args)
    assert s.name == "mine" and s.counts == (3, 7) and s.mu == 0.1
    bad = tmp_path / "bad.toml"
    bad.write_text('n = 10\nnot_a_field = 3\n')
    args = build_parser().parse_args(["prepare", "--scene", str(bad), "--x-target", "1e-3",
                                      "-o", "x.h5"])
    with pytest.raises(ValueError, match="not_a_field"):
        load_scene(args)


def test_prepare_compress_analyse_chain(tmp_path, capsys):
    a, b = str(tmp_path / "a.h5"), str(tmp_path / "b.h5")
    assert main(["prepare", "--preset", "PL", "--n", "64", "--delta", "4e-3", "-o", a]) == 0
    pa = Packing.load(a)
    assert pa.n == 64 and abs(pa.mean_overlap - 1e-3) < 0.05 * 1e-3
    assert main(["compress", a, "--dphi", "4e-5", "-o", b]) == 0
    pb = Packing.load(b)
    assert abs(pb.phi - pa.phi - 4e-5) < 1e-12
    capsys.readouterr()
    assert main(["analyse", a, b, "--json", "--phi-j", str(pa.phi - 4e-3)]) == 0
    out = json.loads(capsys.readouterr().out)
    # every Delaunay edge of a periodic triangulation: E = 3 N; kinds partition the edges
    assert out["edges"] == 3 * 64 == out["CC"] + out["VV"] + out["CV"] + out["VC"]
    assert out["gamma"] == pytest.approx(4e-5 / 4e-3)
    # without --phi-j gamma is undetermined: valid JSON null, not NaN
    assert main(["analyse", a, b, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["gamma"] is None
    # x_bar is the mean overlap of the contact edges (all contacts are Delaunay edges)
    assert out["x_bar"] == pytest.approx(pa.mean_overlap, rel=1e-12)


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    rc = main(["compress", str(tmp_path / "missing.h5"), "--dphi", "1e-4", "-o", "x.h5"])
    assert rc == 2 and "missing.h5" in capsys.readouterr().err


@pytest.mark.parametrize("argv, match", [
    (["compress", "a.h5", "--dphi", "1e-4", "--steps", "-1", "-o", "b.h5"],
     "--steps: must be an integer >= 1, got -1"),
    (["sweep", "--preset", "PL", "--store", "{tmp}/st", "--workers", "0"],
     "--workers: must be an integer >= 1, got 0"),
    (["sweep", "--preset", "PL", "--store", "{tmp}/st", "--executor", "bogus"],
     "--executor: must be process, serial, dask or tcp://host:port, got 'bogus'"),
])
def test_bad_options_rejected_before_any_work(tmp_path, capsys, argv, match):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "st").exists()   # the store is not created


def test_sweep_and_status_commands(tmp_path, capsys):
    store = str(tmp_path / "st")
    args = ["sweep", "--preset", "PL", "--n", "48", "--samples", "1", "--deltas", "4e-3",
            "1.2e-3", "--dphis", "4e-5", "--store", store, "-q", "--executor", "serial"]
    assert main(args) == 0
    assert main(["status", "--store", store]) == 0
    assert "4/4 tasks" in capsys.readouterr().out
    assert main(args) == 0  # resume: nothing to do
    assert "0 done, 4 resumed" in capsys.readouterr().err
