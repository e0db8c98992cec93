"""Input files of the command line: scenes and sweep designs from options or TOML.

Every problem is a :class:`ValueError` naming the file and the field.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
from typing import Any, Dict

from ..engine.scene import Scene
from ..study import DELTAS, DPHIS, SaitohDesign

__all__ = ["load_scene", "load_design", "DEFAULT_LABEL"]

#: Label of a CLI sweep that gives none when the design cannot derive one from its scale:
#: never a label that claims the paper's full scale.
DEFAULT_LABEL = "CUSTOM"


def _toml(path: str) -> Dict[str, Any]:
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - python < 3.11
        import tomli as tomllib
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: TOML syntax error: {exc}") from None


def _scene_from_mapping(d: Dict[str, Any], where: str) -> Scene:
    if not isinstance(d, dict):
        raise ValueError(f"{where}: a scene must be a table of Scene fields, got {d!r}")
    d = dict(d)
    preset = d.pop("preset", None)
    try:
        if preset is not None:
            return Scene.preset(preset, **d)
        return Scene.from_dict(d)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def load_scene(args: argparse.Namespace) -> Scene:
    """Scene from ``--scene`` (TOML) or ``--preset`` plus the ``--n/--mu/--tol/--seed``
    overrides.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options.

    Returns
    -------
    Scene

    Raises
    ------
    ValueError
        Neither (or both) of ``--preset`` and ``--scene`` given, or a bad scene file.
    """
    if getattr(args, "scene", None) and getattr(args, "preset", None):
        raise ValueError(f"--preset {args.preset} and --scene {args.scene} both given: "
                         f"give one")
    if getattr(args, "scene", None):
        d = _toml(args.scene)
        scene = _scene_from_mapping(d.get("scene", d), args.scene)
    elif getattr(args, "preset", None):
        scene = Scene.preset(args.preset)
    else:
        raise ValueError("give --preset NAME or --scene FILE.toml")
    over = {k: getattr(args, k) for k in ("n", "mu", "tol", "seed")
            if getattr(args, k, None) is not None}
    return scene.replace(**over) if over else scene


def _numbers(value: Any, name: str, where: str) -> tuple:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list) or not value or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise ValueError(f"{where}: {name} must be a number or a list of numbers, got "
                         f"{value!r}")
    return tuple(float(v) for v in value)


def _design_file(path: str) -> Dict[str, Any]:
    """Keyword arguments of SaitohDesign from a TOML file (validated, file named)."""
    d = _toml(path)
    fields = {f.name for f in dataclasses.fields(SaitohDesign)}
    for key in d:
        if key not in fields:
            close = difflib.get_close_matches(key, sorted(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"{path}: unknown design field {key!r}{hint}; known: "
                             f"{', '.join(sorted(fields))}")
    kw = dict(d)
    if "scenes" in kw:
        scenes = kw["scenes"]
        if not isinstance(scenes, list) or not scenes:
            raise ValueError(f"{path}: scenes must be [[scenes]] tables, got {scenes!r}")
        kw["scenes"] = tuple(_scene_from_mapping(s, path) for s in scenes)
    for key in ("deltas", "dphis", "scaling_gamma_range", "q_gamma_range"):
        if key in kw:
            kw[key] = _numbers(kw[key], key, path)
    for key in ("prepare_kw", "compress_kw"):
        if key in kw:
            if not isinstance(kw[key], dict):
                raise ValueError(f"{path}: {key} must be a table, got {kw[key]!r}")
            kw[key] = tuple(sorted(kw[key].items()))
    return kw


def _scenes_from_args(args: argparse.Namespace) -> tuple:
    if not args.preset or "," not in args.preset:
        return (load_scene(args),)
    out = []
    for name in args.preset.split(","):
        out.append(load_scene(argparse.Namespace(**{**vars(args), "preset": name.strip()})))
    return tuple(out)


def load_design(args: argparse.Namespace) -> SaitohDesign:
    """The sweep design of ``granstoch sweep``: ``--design`` TOML or scene options, with
    ``--samples/--deltas/--dphis/--label`` overrides.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options.

    Returns
    -------
    SaitohDesign
        Labelled ``--label``, the file's ``label``, or by the design's scale (``"FULL"``
        only at the paper's N and samples; ``"CUSTOM"`` where the design cannot tell).

    Raises
    ------
    ValueError
        Contradicting options (``--design`` with ``--preset``/``--scene``) or a bad file.
    """
    kw: Dict[str, Any] = {}
    if getattr(args, "design", None):
        given = [f"--{k} {getattr(args, k)}" for k in ("preset", "scene")
                 if getattr(args, k, None)]
        if given:
            raise ValueError(f"--design {args.design} and {' and '.join(given)} both give "
                             f"the scenes: give one")
        kw.update(_design_file(args.design))
        if "scenes" not in kw:
            raise ValueError(f"{args.design}: no [[scenes]] table")
    else:
        kw["scenes"] = _scenes_from_args(args)
    for name in ("samples", "label"):
        if getattr(args, name, None) is not None:
            kw[name] = getattr(args, name)
    if getattr(args, "deltas", None):
        kw["deltas"] = tuple(args.deltas)
    if getattr(args, "dphis", None):
        kw["dphis"] = tuple(args.dphis)
    kw.setdefault("deltas", DELTAS)
    kw.setdefault("dphis", DPHIS)
    if "label" not in kw and _default_label_claims_full():
        kw["label"] = DEFAULT_LABEL
    return SaitohDesign(**kw)


def _default_label_claims_full() -> bool:
    """Whether SaitohDesign's default label is a constant "FULL" (older study layers)
    rather than one derived from the design's scale."""
    field = {f.name: f for f in dataclasses.fields(SaitohDesign)}.get("label")
    return field is not None and field.default == "FULL"


