"""The ``granstoch`` command line (also ``python -m granstoch``).

Typical session::

    granstoch prepare --preset PN --n 500 --delta 4e-3 -o packing.h5
    granstoch compress packing.h5 --dphi 4e-5 -o compressed.h5
    granstoch analyse packing.h5 compressed.h5 --dphi 4e-5
    granstoch sweep --preset PN --n 500 --samples 3 --store runs/pn
    granstoch table2 --store runs/pn --out runs/pn/out

Scenes come from a preset (``--preset BL|BN|PL|PN`` plus ``--n``, ``--mu``, ``--tol``,
``--seed`` overrides) or a TOML file (``--scene file.toml``)::

    # file.toml: any Scene field; "preset" starts from one of the paper's systems
    preset = "PN"
    n = 500
    tol = 1e-9

A sweep design may also come from TOML (``--design file.toml``)::

    samples = 4
    deltas = [0.12, 0.04, 0.012, 0.004, 0.0012, 0.0004]
    dphis = [4e-4, 4e-5, 4e-6]
    [[scenes]]
    preset = "BL"
    n = 1024
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

__all__ = ["main", "build_parser", "load_scene", "load_design"]

EPILOG = """\
examples:
  granstoch prepare --preset PN --n 500 --delta 4e-3 -o packing.h5
  granstoch compress packing.h5 --dphi 4e-5 -o compressed.h5
  granstoch analyse packing.h5 compressed.h5 --dphi 4e-5
  granstoch sweep --preset PN --n 500 --samples 3 --store runs/pn
  granstoch table2 --store runs/pn --out runs/pn/out
Run 'granstoch <command> --help' for the options of one command.
Results of a sweep are resumable: rerun the same command after an interruption."""


def _toml(path):
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - python < 3.11
        import tomli as tomllib
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def _scene_from_mapping(d: dict):
    from .engine.scene import Scene

    d = dict(d)
    preset = d.pop("preset", None)
    if preset is not None:
        return Scene.preset(preset, **d)
    return Scene.from_dict(d)


def load_scene(args):
    """Scene from ``--scene`` (TOML) or ``--preset`` plus overrides."""
    if getattr(args, "scene", None):
        d = _toml(args.scene)
        scene = _scene_from_mapping(d.get("scene", d))
    elif getattr(args, "preset", None):
        from .engine.scene import Scene

        scene = Scene.preset(args.preset)
    else:
        raise SystemExit("error: give --preset NAME or --scene FILE.toml")
    over = {k: getattr(args, k) for k in ("n", "mu", "tol", "seed")
            if getattr(args, k, None) is not None}
    return scene.replace(**over) if over else scene


def load_design(args):
    from .study import DELTAS, DPHIS, SeedDesign

    kw = {}
    if getattr(args, "design", None):
        d = _toml(args.design)
        scenes = tuple(_scene_from_mapping(s) for s in d.pop("scenes", []))
        kw.update(d)
        if scenes:
            kw["scenes"] = scenes
    if "scenes" not in kw:
        if args.preset and "," in args.preset:

            names = args.preset.split(",")
            scenes = []
            for n in names:
                args.preset = n
                scenes.append(load_scene(args))
            kw["scenes"] = tuple(scenes)
        else:
            kw["scenes"] = (load_scene(args),)
    for name in ("samples", "label"):
        if getattr(args, name, None) is not None:
            kw[name] = getattr(args, name)
    if getattr(args, "deltas", None):
        kw["deltas"] = tuple(args.deltas)
    if getattr(args, "dphis", None):
        kw["dphis"] = tuple(args.dphis)
    kw.setdefault("deltas", DELTAS)
    kw.setdefault("dphis", DPHIS)
    for k in ("deltas", "dphis", "scaling_gamma_range", "q_gamma_range"):
        if k in kw:
            kw[k] = tuple(kw[k])
    return SeedDesign(**kw)


def _scene_args(p):
    g = p.add_argument_group("scene (a preset with overrides, or a TOML file)")
    g.add_argument("--preset", help="one of BL, BN, PL, PN (sweep: a comma list, e.g. BL,PN)")
    g.add_argument("--scene", metavar="FILE.toml", help="scene file (any Scene field; "
                   "'preset = \"PN\"' starts from a preset)")
    g.add_argument("--n", type=int, help="number of particles (keeps the size fractions)")
    g.add_argument("--mu", type=float, help="friction coefficient")
    g.add_argument("--tol", type=float, help="relaxation tolerance on |acceleration|")
    g.add_argument("--seed", type=int, help="random seed of the placement")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="granstoch", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Soft-disk packings and the stochastic description of how their "
                    "force-chain networks restructure under isotropic compression "
                    "(Saitoh, Magnanimo & Luding).",
        epilog=EPILOG)
    from . import __version__

    ap.add_argument("--version", action="version", version=f"granstoch {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("prepare", help="make a static packing at a target mean overlap",
                       description="Random placement, then the seed's radius-rescaling "
                                   "protocol until every acceleration is below the "
                                   "scene's tol.")
    _scene_args(p)
    t = p.add_mutually_exclusive_group(required=True)
    t.add_argument("--x-target", type=float, help="target mean overlap [mean diameter]")
    t.add_argument("--delta", type=float, help="target phi - phi_J (uses x = A delta)")
    p.add_argument("--A", type=float, default=0.25,
                   help="critical amplitude for --delta (default 0.25, the seed's)")
    p.add_argument("-o", "--output", required=True, help="output HDF5 file")

    p = sub.add_parser("compress", help="compress a packing by dphi and relax it",
                       description="Radii R' = R sqrt(1 + dphi/phi), positions fixed, then "
                                   "relaxation to the packing's tolerance.")
    p.add_argument("input", help="packing HDF5 file (from 'prepare')")
    p.add_argument("--dphi", type=float, required=True, help="area-fraction increment")
    p.add_argument("--steps", type=_positive_int, default=1,
                   help="repeat the step this many times (>= 1)")
    p.add_argument("-o", "--output", required=True, help="output HDF5 file")

    p = sub.add_parser("analyse", aliases=["analyze"],
                       help="transitions and mean-line fit of one compression step",
                       description="Triangulate both packings, classify every Delaunay edge "
                                   "(CC, VV, CV, VC) and fit the seed's mean lines.")
    p.add_argument("before", help="packing before the step")
    p.add_argument("after", help="packing after the step")
    p.add_argument("--dphi", type=float, help="the step (default: from the two phis)")
    p.add_argument("--phi-j", type=float, help="jamming point, for gamma")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")

    p = sub.add_parser("sweep", help="run (or resume) the seed's sweep into a store",
                       description="Prepare packings at each phi - phi_J, compress each by "
                                   "each dphi, store every result.  Rerunning the same "
                                   "command resumes: finished tasks are skipped.")
    _scene_args(p)
    p.add_argument("--design", metavar="FILE.toml", help="sweep design file")
    p.add_argument("--samples", type=int, help="independent samples per scene (default 4)")
    p.add_argument("--deltas", type=float, nargs="+", help="phi - phi_J values")
    p.add_argument("--dphis", type=float, nargs="+", help="compression steps")
    p.add_argument("--label", help="label shown in the outputs (e.g. QUICK)")
    p.add_argument("--store", required=True, help="store directory (created/resumed)")
    _exec_args(p)

    p = sub.add_parser("table2", help="fit a store and write Table 2 (md, csv, json)",
                       description="phi_J, gamma, Eq. 7 amplitudes and q-indices per scene, "
                                   "beside the seed's values, with the qualitative checks.")
    p.add_argument("--store", required=True, help="store directory of a sweep")
    p.add_argument("--out", default=None, help="output directory (default STORE/out)")

    p = sub.add_parser("status", help="how many tasks of a store are complete")
    p.add_argument("--store", required=True)
    return ap


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {v}")
    return v


def _executor(text):
    if text in ("process", "serial", "dask") or text.startswith("tcp://"):
        return text
    raise argparse.ArgumentTypeError(
        f"must be process, serial, dask or tcp://host:port, got {text!r}")


def _exec_args(p):
    g = p.add_argument_group("execution")
    g.add_argument("--executor", default="process", type=_executor,
                   help="process (default), serial, dask, or a dask scheduler address "
                        "tcp://host:port")
    g.add_argument("--workers", type=_positive_int,
                   help="worker processes (default: CPU count)")
    g.add_argument("-q", "--quiet", action="store_true", help="no progress bar or lines")


# ---------------------------------------------------------------------------- commands
def _cmd_prepare(args):
    from .engine.prepare import prepare

    scene = load_scene(args)
    x = args.x_target if args.x_target is not None else args.A * args.delta
    t0 = time.perf_counter()
    p = prepare(scene, x_target=x)
    p.save(args.output)
    print(f"{args.output}: N={p.n} phi={p.phi:.6f} x_m={p.mean_overlap:.4e} "
          f"p={p.pressure:.4e} Z={p.coordination:.3f} ({time.perf_counter() - t0:.1f} s)")


def _cmd_compress(args):
    from .engine.compress import Compressor
    from .engine.packing import Packing

    p = Packing.load(args.input)
    t0 = time.perf_counter()
    comp = Compressor(args.dphi)
    for _ in range(args.steps):
        p, res = comp.compress(p)
    p.save(args.output)
    print(f"{args.output}: phi={p.phi:.6f} x_m={p.mean_overlap:.4e} p={p.pressure:.4e} "
          f"Z={p.coordination:.3f} ({time.perf_counter() - t0:.1f} s)")


def _cmd_analyse(args):
    import numpy as np

    from .engine.packing import Packing
    from .model.statistics import fit_mean_lines
    from .geometry.transitions import Transitions

    a, b = Packing.load(args.before), Packing.load(args.after)
    dphi = args.dphi if args.dphi is not None else b.phi - a.phi
    tr = Transitions.from_compression(a, b, dphi=dphi, phi_j=args.phi_j)
    gamma = dphi / (a.phi - args.phi_j) if args.phi_j is not None else float("nan")
    counts = np.bincount(np.asarray(tr.kind), minlength=4)
    f = fit_mean_lines((tr.xi, tr.xi_after, tr.kind, gamma))
    out = {"phi": a.phi, "dphi": dphi, "gamma": gamma, "x_bar": float(tr.x_bar),
           "edges": int(len(tr.xi)),
           "CC": int(counts[0]), "VV": int(counts[1]), "CV": int(counts[2]),
           "VC": int(counts[3]),
           **{c: getattr(f, c) for c in ("a_c", "b_c", "v_c", "a_v", "b_v", "v_v")}}
    if args.json:
        # JSON has no NaN: an undetermined value (gamma without --phi-j) is null
        print(json.dumps({k: (None if isinstance(v, float) and v != v else v)
                          for k, v in out.items()}, indent=1))
    else:
        for k, v in out.items():
            print(f"{k:>6} = {v:.6g}" if isinstance(v, float) else f"{k:>6} = {v}")


def _cmd_sweep(args):
    from .workflow.store import Store
    from .study import run_design

    design = load_design(args)
    with Store(args.store, mode="w", config={"design": design.to_dict()}) as st:
        stored = st.manifest["config"].get("design")
        if stored and stored != json.loads(json.dumps(design.to_dict(), default=str)):
            # a different design in the same store: keys keep results apart, but the
            # store's design (used by 'table2') is updated to the latest command
            st.update_config(design=design.to_dict())
        rep = run_design(design, st, executor=args.executor, workers=args.workers,
                         quiet=args.quiet)
    msg = (f"{len(rep.done)} done, {len(rep.skipped)} resumed, {len(rep.failed)} failed, "
           f"{len(rep.blocked)} blocked in {rep.wall_s:.1f} s -> {args.store}")
    print(msg, file=sys.stderr)
    for k, err in rep.failed.items():
        print(f"FAILED {k}:\n{err}", file=sys.stderr)
    return 0 if rep.ok else 1


def _cmd_table2(args):
    from .study import analyse_store, write_table2

    an = analyse_store(args.store)
    out = args.out or os.path.join(args.store, "out")
    paths = write_table2(an, out)
    with open(paths["md"]) as fh:
        print(fh.read())
    return 0


def _cmd_status(args):
    from .workflow.store import Store
    from .study import SeedDesign

    st = Store(args.store)
    keys = set(st.keys())
    d = st.manifest["config"].get("design")
    if d:
        tasks = SeedDesign.from_dict(d).tasks()
        done = sum(t.key in keys for t in tasks)
        print(f"{args.store}: {done}/{len(tasks)} tasks of the design complete "
              f"({len(keys)} results stored)")
    else:
        print(f"{args.store}: {len(keys)} results stored")
    return 0


def main(argv=None) -> int:
    """Entry point of the ``granstoch`` console script."""
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.command is None:
        ap.print_help()
        return 0
    fn = {"prepare": _cmd_prepare, "compress": _cmd_compress, "analyse": _cmd_analyse,
          "analyze": _cmd_analyse, "sweep": _cmd_sweep, "table2": _cmd_table2,
          "status": _cmd_status}[args.command]
    try:
        rc = fn(args)
    except (ValueError, TypeError, OSError) as exc:
        print(f"granstoch {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return int(rc or 0)
