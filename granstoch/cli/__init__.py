"""The ``granstoch`` command line (also ``python -m granstoch``).

Typical session: see ``EPILOG`` (``granstoch --help``).

Scenes come from a preset (``--preset BL|BN|PL|PN`` plus ``--n``, ``--mu``, ``--tol``,
``--seed`` overrides) or a TOML file (``--scene file.toml``)::

    # file.toml: any Scene field; "preset" starts from one of the paper's systems
    preset = "PN"
    n = 500
    tol = 1e-9

A sweep design may also come from TOML (``--design file.toml``; any field of
:class:`granstoch.study.SaitohDesign`)::

    samples = 4
    label = "PILOT"
    deltas = [0.12, 0.04, 0.012, 0.004, 0.0012, 0.0004]
    dphis = [4e-4, 4e-5, 4e-6]
    [[scenes]]
    preset = "BL"
    n = 1024

Errors are one line on stderr, ``granstoch: error: ...``; the exit code is 2 for bad
input (options, files, a store made for another design) and 1 when a computation or a
run fails (no convergence, a locked store, failed tasks); Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys
import time
from typing import Dict, List, Optional, Sequence

import numpy as np

from .. import __version__, fileio
from ..engine.compress import Compressor
from ..engine.packing import Packing
from ..engine.prepare import prepare
from ..errors import FileFormatError, GranstochError, StoreIncompleteError
from ..geometry.transitions import Transitions
from ..model.statistics import fit_mean_lines
from ..study import SaitohDesign, analyse_store, run_design, write_table2
from ..workflow.store import Store
from .inputs import load_design, load_scene

__all__ = ["main", "build_parser", "load_scene", "load_design"]

EPILOG = """\
examples:
  granstoch prepare --preset PN --n 500 --delta 4e-3 -o packing.h5
  granstoch compress packing.h5 --dphi 4e-5 -o compressed.h5
  granstoch analyse packing.h5 compressed.h5 --phi-j 0.8458
  granstoch sweep --preset PN --n 500 --samples 3 --store runs/pn
  granstoch table2 --store runs/pn --out runs/pn/out
Run 'granstoch <command> --help' for the options of one command.
Units: lengths in the mean diameter sigma_bar, stiffness in k_n, time in sqrt(m/k_n).
Results of a sweep are resumable: rerun the same command after any interruption.
Exit codes: 0 ok, 1 a computation or run failed, 2 bad input, 130 interrupted."""

_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


# ---------------------------------------------------------------------------- parser
class _HelpFormatter(argparse.RawDescriptionHelpFormatter,
                     argparse.ArgumentDefaultsHelpFormatter):
    """Keeps the description's layout, shows every non-empty default."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "%(default)" in text or action.default in (None, False, argparse.SUPPRESS) \
                or "default" in text:
            return text
        return text + " (default: %(default)s)"


def _float(name: str, positive: bool = False):
    def convert(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(v) or (positive and v <= 0):
            raise argparse.ArgumentTypeError(
                f"must be a finite number{' > 0' if positive else ''}, got {text!r}")
        return v
    convert.__name__ = name
    return convert


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {v}")
    return v


def _executor(text: str) -> str:
    if text in ("process", "serial", "dask") or text.startswith("tcp://"):
        return text
    raise argparse.ArgumentTypeError(
        f"must be process, serial, dask or tcp://host:port, got {text!r}")


def _scene_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scene (a preset with overrides, or a TOML file)")
    g.add_argument("--preset", help="BL, BN, PL or PN (sweep: a comma list, e.g. BL,PN)")
    g.add_argument("--scene", metavar="FILE.toml", help="scene file (any Scene field; "
                   "'preset = \"PN\"' starts from a preset)")
    g.add_argument("--n", type=_positive_int, help="number of particles (keeps the size "
                   "fractions; default: the preset's)")
    g.add_argument("--mu", type=_float("mu"), help="Coulomb friction coefficient [1] "
                   "(default: the preset's)")
    g.add_argument("--tol", type=_float("tol", positive=True), help="relaxation tolerance"
                   " on |acceleration| [k_n sigma_bar / m] (default: the preset's)")
    g.add_argument("--seed", type=int, help="random seed of the placement (default: the "
                   "preset's)")


def _exec_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("execution")
    g.add_argument("--executor", default="process", type=_executor,
                   help="process, serial, dask, or a dask scheduler address "
                        "tcp://host:port")
    g.add_argument("--workers", type=_positive_int,
                   help="worker processes (default: the CPU count)")
    g.add_argument("-q", "--quiet", action="store_true",
                   help="no progress and no per-task lines")


def _add_prepare(sub) -> None:
    p = sub.add_parser("prepare", help="make a static packing at a target mean overlap",
                       formatter_class=_HelpFormatter,
                       description="Random placement, then the paper's radius-rescaling "
                                   "protocol until every acceleration is below the "
                                   "scene's tol.")
    _scene_args(p)
    t = p.add_mutually_exclusive_group(required=True)
    t.add_argument("--x-target", type=_float("x_target", True),
                   help="target mean overlap [sigma_bar]")
    t.add_argument("--delta", type=_float("delta", True),
                   help="target phi - phi_J [1] (uses x = A delta)")
    p.add_argument("--A", type=_float("A", True), default=0.25,
                   help="critical amplitude of x_m = A (phi - phi_J), for --delta [1] "
                        "(the paper's)")
    p.add_argument("-o", "--output", required=True, help="output HDF5 file")


def _add_compress_analyse(sub) -> None:
    p = sub.add_parser("compress", help="compress a packing by dphi and relax it",
                       formatter_class=_HelpFormatter,
                       description="Radii R' = R sqrt(1 + dphi/phi), positions fixed, "
                                   "then relaxation to the packing's tolerance.")
    p.add_argument("input", help="packing HDF5 file (from 'prepare')")
    p.add_argument("--dphi", type=_float("dphi"), required=True,
                   help="area-fraction increment [1] (negative: decompress)")
    p.add_argument("--steps", type=_positive_int, default=1,
                   help="repeat the step this many times (>= 1)")
    p.add_argument("-o", "--output", required=True, help="output HDF5 file")
    p = sub.add_parser("analyse", aliases=["analyze"], formatter_class=_HelpFormatter,
                       help="transitions and mean-line fit of one compression step",
                       description="Triangulate both packings, classify every Delaunay "
                                   "edge (CC, VV, CV, VC) and fit the paper's mean lines.")
    p.add_argument("before", help="packing before the step")
    p.add_argument("after", help="packing after the step (the same particles, compressed)")
    p.add_argument("--dphi", type=_float("dphi"),
                   help="the step [1] (default: measured from the two phis; a value "
                        "that contradicts them is an error)")
    p.add_argument("--phi-j", type=_float("phi_j", True),
                   help="jamming area fraction phi_J [1], for gamma = dphi / (phi - "
                        "phi_J) (default: none, gamma undetermined)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")


def _add_sweep_table(sub) -> None:
    p = sub.add_parser("sweep", help="run (or resume) the paper's sweep into a store",
                       formatter_class=_HelpFormatter,
                       description="Prepare packings at each phi - phi_J, compress each by "
                                   "each dphi, store every result.  Rerunning the same "
                                   "command resumes: intact finished tasks are skipped, "
                                   "damaged ones are reported and recomputed.")
    _scene_args(p)
    p.add_argument("--design", metavar="FILE.toml",
                   help="sweep design file (instead of --preset/--scene)")
    p.add_argument("--samples", type=_positive_int,
                   help="independent samples per scene (default 4)")
    p.add_argument("--deltas", type=_float("delta", True), nargs="+",
                   help="phi - phi_J values [1] (default: the paper's six, 4e-4 .. 0.12)")
    p.add_argument("--dphis", type=_float("dphi", True), nargs="+",
                   help="compression steps [1] (default: 4e-4 4e-5 4e-6)")
    p.add_argument("--label", help="label shown in the outputs, e.g. QUICK (default: the "
                   "design file's, else one derived from the design's scale: FULL only at "
                   "the paper's N and samples)")
    p.add_argument("--store", required=True, help="store directory (created or resumed)")
    p.add_argument("--extend", action="store_true",
                   help="allow a design that differs from the store's (adds its tasks; "
                        "table2 then uses this design)")
    _exec_args(p)
    p = sub.add_parser("table2", help="fit a store and write Table 2 (md, csv, json)",
                       formatter_class=_HelpFormatter,
                       description="phi_J, gamma, Eq. 7 amplitudes and q-indices per "
                                   "scene, beside the paper's values, with the "
                                   "qualitative checks.  Refuses a store that does not "
                                   "hold every task of its design intact.")
    p.add_argument("--store", required=True, help="store directory of a sweep")
    p.add_argument("--out", default=None, help="output directory (default: STORE/out)")
    p.add_argument("--allow-incomplete", action="store_true",
                   help="tabulate an incomplete store anyway, labelled INCOMPLETE with "
                        "the task counts")
    p.add_argument("--workers", type=_positive_int, default=1,
                   help="processes for the fits, one scene each (default 1)")
    p = sub.add_parser("status", formatter_class=_HelpFormatter,
                       help="how many tasks of a store are complete and intact")
    p.add_argument("--store", required=True, help="store directory of a sweep")


def build_parser() -> argparse.ArgumentParser:
    """The ``granstoch`` argument parser (every sub-command).

    Returns
    -------
    argparse.ArgumentParser
    """
    ap = argparse.ArgumentParser(
        prog="granstoch", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Soft-disk packings and the stochastic description of how their "
                    "force-chain networks restructure under isotropic compression "
                    "(Saitoh, Magnanimo & Luding).",
        epilog=EPILOG)
    ap.add_argument("--version", action="version", version=f"granstoch {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    _add_prepare(sub)
    _add_compress_analyse(sub)
    _add_sweep_table(sub)
    return ap


# ---------------------------------------------------------------------------- commands
def _check_output(path: str) -> None:
    """Fail before any work when an output file cannot be written."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"cannot write {path!r}: no such directory {folder!r}")
    if os.path.isdir(path):
        raise IsADirectoryError(f"cannot write {path!r}: it is a directory")


def _cmd_prepare(args: argparse.Namespace) -> int:
    _check_output(args.output)
    scene = load_scene(args)
    x = args.x_target if args.x_target is not None else args.A * args.delta
    t0 = time.perf_counter()
    p = prepare(scene, x_target=x)
    p.save(args.output)
    print(f"{args.output}: N={p.n} phi={p.phi:.6f} x_m={p.mean_overlap:.4e} "
          f"p={p.pressure:.4e} Z={p.coordination:.3f} ({time.perf_counter() - t0:.1f} s)")
    return 0


def _cmd_compress(args: argparse.Namespace) -> int:
    _check_output(args.output)
    p = Packing.load(args.input)
    t0 = time.perf_counter()
    comp = Compressor(args.dphi)
    for _ in range(args.steps):
        p, _res = comp.compress(p)
    p.save(args.output)
    print(f"{args.output}: phi={p.phi:.6f} x_m={p.mean_overlap:.4e} p={p.pressure:.4e} "
          f"Z={p.coordination:.3f} ({time.perf_counter() - t0:.1f} s)")
    return 0


def _same_particles(pa: str, a: Packing, pb: str, b: Packing) -> None:
    """Raise ValueError unless ``b`` is ``a``'s particles after a rescaling of radii."""
    if os.path.exists(pa) and os.path.exists(pb) and os.path.samefile(pa, pb):
        raise ValueError(f"before and after are the same file ({pa!r} and {pb!r})")
    if a.n != b.n:
        raise ValueError(f"{pa!r} (N={a.n}) and {pb!r} (N={b.n}) are not the same particles")
    if a.box != b.box:
        raise ValueError(f"{pa!r} (box {a.box!r}) and {pb!r} (box {b.box!r}) are not the "
                         f"same system")
    ratio = np.asarray(b.radii) / np.asarray(a.radii)
    if not np.allclose(ratio, ratio[0], rtol=1e-9, atol=0):
        raise ValueError(f"{pa!r} and {pb!r} are not the same particles (N={a.n} both, "
                         f"but radii ratios {ratio.min():.6g} .. {ratio.max():.6g}: not "
                         f"one compression)")
    if np.array_equal(a.radii, b.radii) and np.array_equal(a.positions, b.positions):
        raise ValueError(f"{pa!r} and {pb!r} hold identical packings (phi {a.phi:.6f} "
                         f"both): no compression between them")
    d = np.asarray(b.positions) - np.asarray(a.positions)
    d -= a.box * np.round(d / a.box)
    moved = float(np.median(np.hypot(d[:, 0], d[:, 1]))) / (2 * float(np.mean(a.radii)))
    if moved > 0.25:
        raise ValueError(f"{pa!r} and {pb!r} are not the same particles (N={a.n} both, but "
                         f"the median particle moved {moved:.3g} mean diameters)")
    if b.phi == a.phi:
        raise ValueError(f"{pa!r} and {pb!r} have the same phi {a.phi:.8f}: not a "
                         f"compression step")


def _step(args: argparse.Namespace, a: Packing, b: Packing) -> float:
    measured = b.phi - a.phi
    if args.dphi is not None and abs(args.dphi - measured) > 1e-3 * abs(measured) + 1e-12:
        raise ValueError(f"--dphi {args.dphi:g} contradicts the two packings: phi "
                         f"{a.phi:.8f} -> {b.phi:.8f} is dphi = {measured:.6g} (leave "
                         f"--dphi out to use it)")
    if args.phi_j is not None and not args.phi_j < a.phi:
        raise ValueError(f"--phi-j {args.phi_j:g} must be below the packing's phi "
                         f"{a.phi:.6f}")
    return args.dphi if args.dphi is not None else measured


def _cmd_analyse(args: argparse.Namespace) -> int:
    a, b = Packing.load(args.before), Packing.load(args.after)
    _same_particles(args.before, a, args.after, b)
    dphi = _step(args, a, b)
    tr = Transitions.from_compression(a, b, dphi=dphi, phi_j=args.phi_j)
    gamma = dphi / (a.phi - args.phi_j) if args.phi_j is not None else float("nan")
    counts = np.bincount(np.asarray(tr.kind), minlength=4)
    f = fit_mean_lines(tr)
    out = {"phi": a.phi, "dphi": dphi, "gamma": gamma, "x_bar": float(tr.x_bar),
           "edges": int(len(tr.xi)), **dict(zip(("CC", "VV", "CV", "VC"), map(int, counts))),
           **{c: getattr(f, c) for c in ("a_c", "b_c", "v_c", "a_v", "b_v", "v_v")}}
    hint = ("gamma = dphi / (phi - phi_J) needs the jamming point: give --phi-j "
            "(e.g. from 'granstoch table2' of a sweep)")
    if args.json:
        # JSON has no NaN: an undetermined value (gamma without --phi-j) is null
        print(json.dumps({k: (None if isinstance(v, float) and v != v else v)
                          for k, v in out.items()}, indent=1))
        if args.phi_j is None:
            print(f"granstoch: note: {hint}", file=sys.stderr)
        return 0
    for k, v in out.items():
        if k == "gamma" and args.phi_j is None:
            print(f"{k:>6} = undetermined ({hint})")
        else:
            print(f"{k:>6} = {v:.6g}" if isinstance(v, float) else f"{k:>6} = {v}")
    return 0


def _write_failures(store: str, failed: Dict[str, str]) -> Optional[str]:
    if not failed:
        return None
    path = os.path.join(store, "failures.txt")
    text = "".join(f"=== {k}\n{err.rstrip()}\n\n" for k, err in failed.items())
    fileio.atomic_write_text(path, text)
    return path


def _cmd_sweep(args: argparse.Namespace) -> int:
    design = load_design(args)
    with Store(args.store, mode="w", config={"design": design.to_dict()}) as st:
        if st.bind("design", design.to_dict(), extend=args.extend):
            print(f"granstoch: note: store {args.store!r} extended to this design",
                  file=sys.stderr)
        rep = run_design(design, st, executor=args.executor, workers=args.workers,
                         quiet=args.quiet)
        log = _write_failures(args.store, dict(rep.failed))
    for k, why in rep.damaged.items():
        print(f"granstoch: recomputed damaged task {k}: {why}", file=sys.stderr)
    print(f"{len(rep.done)} done, {len(rep.skipped)} resumed, {len(rep.failed)} failed, "
          f"{len(rep.blocked)} blocked in {rep.wall_s:.1f} s -> {args.store}",
          file=sys.stderr)
    for k, err in rep.failed.items():
        print(f"FAILED {k}: {err.strip().splitlines()[-1]}", file=sys.stderr)
    if log:
        print(f"full tracebacks: {log}", file=sys.stderr)
    return 0 if rep.ok else 1


def _stored_design(st: Store) -> Optional[SaitohDesign]:
    d = st.manifest["config"].get("design")
    if not d:
        return None
    try:
        return SaitohDesign.from_dict(d)
    except (TypeError, ValueError, KeyError) as exc:
        raise FileFormatError(f"{st.path!r}: the design in store.json is not readable by "
                              f"this granstoch: {exc}") from None


def _cmd_table2(args: argparse.Namespace) -> int:
    st = Store(args.store)
    design = _stored_design(st)
    if design is None:
        raise FileFormatError(f"store {args.store!r} holds no design (not made by "
                              f"'granstoch sweep' or run_design)")
    print("[table2] verifying the store's task files", file=sys.stderr)
    inv = st.inventory(t.key for t in design.tasks())
    if not inv.ok:
        if not args.allow_incomplete:
            raise StoreIncompleteError(
                f"store {args.store!r} is incomplete: {inv.describe()} of its design "
                f"({design.label}); rerun the sweep command to finish it (damaged tasks "
                f"are recomputed), or pass --allow-incomplete for a table labelled "
                f"INCOMPLETE")
        design = dataclasses.replace(
            design, label=f"{design.label} INCOMPLETE ({len(inv.complete)} of "
                          f"{inv.expected} tasks)")
        print(f"granstoch: warning: {inv.describe()}; the table is labelled INCOMPLETE",
              file=sys.stderr)
    print(f"[table2] analysing {len(inv.complete)} tasks", file=sys.stderr)
    an = analyse_store(st, design, workers=args.workers)
    out = args.out or os.path.join(args.store, "out")
    os.makedirs(out, exist_ok=True)
    paths = write_table2(an, out)
    with open(paths["md"]) as fh:
        print(fh.read())
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    st = Store(args.store)
    design = _stored_design(st)
    keys = [t.key for t in design.tasks()] if design is not None else st.keys()
    inv = st.inventory(keys)
    what = f"of the design ({design.label})" if design is not None else "stored"
    print(f"{args.store}: {inv.describe()} {what}; {len(st.keys())} intact results stored")
    for key, why in inv.damaged.items():
        print(f"  damaged: {key}: {why}")
    if inv.damaged:
        print("  (rerun the sweep command: damaged tasks are moved aside and recomputed)")
    return 0


_COMMANDS = {"prepare": _cmd_prepare, "compress": _cmd_compress, "analyse": _cmd_analyse,
             "analyze": _cmd_analyse, "sweep": _cmd_sweep, "table2": _cmd_table2,
             "status": _cmd_status}


def _join_negative_numbers(argv: Sequence[str]) -> List[str]:
    """``--delta -1e-3`` -> ``--delta=-1e-3`` (argparse takes ``-1e-3`` for an option)."""
    out: List[str] = []
    for tok in argv:
        if out and _NUMBER.match(tok) and out[-1].startswith("--") and "=" not in out[-1]:
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def _one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines() or [type(exc).__name__]
    return lines[0] + (" ..." if len(lines) > 1 else "")


def _exit_code(exc: BaseException) -> int:
    if isinstance(exc, (ValueError, TypeError, FileFormatError, FileNotFoundError,
                        IsADirectoryError, NotADirectoryError, FileExistsError,
                        PermissionError)):
        return 2
    return 1


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``granstoch`` console script.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code: 0 ok, 1 a computation or run failed, 2 bad input, 130 Ctrl-C.
    """
    ap = build_parser()
    args = ap.parse_args(_join_negative_numbers(sys.argv[1:] if argv is None else argv))
    if args.command is None:
        ap.print_help()
        return 0
    try:
        return int(_COMMANDS[args.command](args) or 0)
    except BrokenPipeError:  # e.g. '| head': the reader left; not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        print("granstoch: interrupted" + (" (finished tasks are stored; rerun the same "
                                          "command to resume)" if args.command == "sweep"
                                          else ""), file=sys.stderr)
        return 130
    except (GranstochError, OSError, ValueError, TypeError, KeyError) as exc:
        print(f"granstoch: error: {_one_line(exc)}", file=sys.stderr)
        return _exit_code(exc)
