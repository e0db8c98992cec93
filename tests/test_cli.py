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


# ------------------------------------------------------------- errors a user can make
def _err(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("granstoch: error: "), err
    return err[0]


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    a, b = str(d / "a.h5"), str(d / "b.h5")
    assert main(["prepare", "--preset", "PN", "--n", "48", "--delta", "4e-3", "-o", a]) == 0
    assert main(["compress", a, "--dphi", "4e-5", "-o", b]) == 0
    return d, a, b


def test_granstoch_errors_are_one_line(pair, capsys):
    d, a, b = pair
    capsys.readouterr()
    # NotJammedError (a RuntimeError): decompressed below jamming
    assert main(["compress", a, "--dphi=-0.05", "-o", str(d / "x.h5")]) == 1
    assert "below jamming" in _err(capsys)
    # a task file is not a packing: FileFormatError
    (d / "junk.h5").write_bytes(b"not hdf5 at all")
    assert main(["analyse", str(d / "junk.h5"), b]) == 2
    assert "junk.h5" in _err(capsys)


def test_contradicting_inputs_name_both_values(pair, tmp_path, capsys):
    d, a, b = pair
    capsys.readouterr()
    assert main(["analyse", a, b, "--dphi", "0.5", "--phi-j", "0.8"]) == 2
    line = _err(capsys)
    assert "--dphi 0.5" in line and "dphi = 4e-05" in line
    assert main(["analyse", a, a]) == 2
    assert "same file" in _err(capsys)
    import shutil

    shutil.copy(a, tmp_path / "copy.h5")
    assert main(["analyse", a, str(tmp_path / "copy.h5")]) == 2
    assert "identical packings" in _err(capsys)
    other = str(tmp_path / "other.h5")
    assert main(["prepare", "--preset", "PN", "--n", "56", "--delta", "4e-3", "-o", other]) == 0
    capsys.readouterr()
    assert main(["analyse", a, other]) == 2
    line = _err(capsys)
    assert "N=48" in line and "N=56" in line and "not the same particles" in line
    assert main(["analyse", a, b, "--phi-j", "0.9"]) == 2
    assert "--phi-j 0.9" in _err(capsys)


def test_analyse_without_phi_j_gives_a_hint(pair, capsys):
    d, a, b = pair
    capsys.readouterr()
    assert main(["analyse", a, b]) == 0
    out = capsys.readouterr().out
    gamma = next(ln for ln in out.splitlines() if ln.strip().startswith("gamma"))
    assert "nan" not in gamma and "--phi-j" in gamma


def test_output_folder_and_negative_numbers(pair, capsys):
    d, a, b = pair
    capsys.readouterr()
    assert main(["compress", a, "--dphi", "4e-5", "-o", "/nonexistent/dir/x.h5"]) == 2
    line = _err(capsys)
    assert "/nonexistent/dir/x.h5" in line and ".tmp" not in line
    # "--delta -1e-3" is read as a number (no '=' needed) and refused as one
    with pytest.raises(SystemExit):
        main(["prepare", "--preset", "PN", "--delta", "-1e-3", "-o", "x.h5"])
    assert "--delta: must be a finite number > 0, got '-1e-3'" in capsys.readouterr().err
    # negative numbers work where they are allowed
    assert main(["compress", b, "--dphi", "-4e-5", "-o", str(d / "back.h5")]) == 0
    assert Packing.load(str(d / "back.h5")).phi == pytest.approx(Packing.load(a).phi,
                                                                   abs=1e-12)


@pytest.mark.parametrize("text, match", [
    ('samples = 1\n[[scene]]\npreset = "PN"\n', "unknown design field 'scene' (did you "
                                                "mean 'scenes'?)"),
    ('deltas = "0.004"\n[[scenes]]\npreset = "PN"\n', "deltas must be a number or a list "
                                                      "of numbers, got '0.004'"),
    ('samples = = 3\n', "TOML syntax error"),
    ('samples = 2\n', "no [[scenes]] table"),
])
def test_design_file_errors_name_the_file_and_field(tmp_path, capsys, text, match):
    f = tmp_path / "design.toml"
    f.write_text(text)
    assert main(["sweep", "--design", str(f), "--store", str(tmp_path / "st")]) == 2
    line = _err(capsys)
    assert match in line and str(f) in line
    assert not (tmp_path / "st").exists()


def test_design_and_preset_together_is_an_error(tmp_path, capsys):
    f = tmp_path / "design.toml"
    f.write_text('[[scenes]]\npreset = "PL"\nn = 48\n')
    assert main(["sweep", "--design", str(f), "--preset", "PN",
                 "--store", str(tmp_path / "st")]) == 2
    line = _err(capsys)
    assert "--design" in line and "--preset PN" in line


def test_truncated_manifest_names_the_file(tmp_path, capsys):
    store = tmp_path / "st"
    (store / "tasks").mkdir(parents=True)
    (store / "store.json").write_text('{"format": "granstoch.st')
    assert main(["status", "--store", str(store)]) == 2
    assert "store.json" in _err(capsys)


def test_help_shows_defaults_and_units(capsys):
    for cmd, wanted in [("prepare", ["(default: 0.25)", "[sigma_bar]", "phi - phi_J [1]"]),
                        ("compress", ["(default: 1)", "increment [1]"]),
                        ("sweep", ["(default: process)", "(default 4)", "--extend",
                                   "[k_n sigma_bar / m]"]),
                        ("table2", ["--allow-incomplete", "STORE/out"])]:
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        for w in wanted:
            assert w in out, (cmd, w)


def test_cli_sweep_label_never_claims_full_scale(tmp_path, capsys):
    from granstoch.workflow.store import Store

    store = tmp_path / "st"
    assert main(["sweep", "--preset", "PL", "--n", "48", "--samples", "1", "--deltas",
                 "4e-3", "--dphis", "4e-5", "--store", str(store), "-q",
                 "--executor", "serial"]) == 0
    label = Store(store).manifest["config"]["design"]["label"]
    assert label and "FULL" not in label   # CUSTOM, or derived: "REDUCED N=48 ..."
