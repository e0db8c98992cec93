"""Write docs/api.rst from ``granstoch.__all__``, grouped by layer (run by conf.py).

Classes, functions and exceptions get an autosummary stub page each; module-level
constants (presets, edge-kind codes, the paper's values) are listed with their values.
"""

import inspect

LAYERS = [
    ("engine", "Engine: scenes, packings, relaxation, preparation, compression, files",
     "granstoch.engine"),
    ("geometry", "Geometry: the weighted triangulation and transitions", "granstoch.geometry"),
    ("model", "Stochastic model: fits, kernels, propagators", "granstoch.model"),
    ("workflow", "Workflow: tasks, sweeps and stores", "granstoch.workflow"),
    ("study", "The paper's study: design, analysis, Table 2", "granstoch.study"),
    ("errors", "Exceptions", "granstoch.errors"),
]


def _layer(obj, name, package):
    for key, _, mod in LAYERS:
        sub = getattr(package, key, None)
        if sub is not None and name in getattr(sub, "__all__", ()):
            return key
    mod = getattr(obj, "__module__", "") or ""
    for key, _, prefix in LAYERS:
        if mod.startswith(prefix):
            return key
    return "other"


def write_api_page(path, package):
    groups = {key: ([], []) for key, _, _ in LAYERS}
    groups["other"] = ([], [])
    for name in package.__all__:
        if name.startswith("__"):
            continue
        obj = getattr(package, name)
        documented = inspect.isclass(obj) or inspect.isfunction(obj) or callable(obj)
        groups[_layer(obj, name, package)][0 if documented else 1].append(name)
    out = ["API reference", "=============", "",
           "Every public name of ``granstoch`` (``granstoch.__all__``), by layer.  Layers",
           "import downward only: engine < geometry < model < workflow < study.", "",
           ".. currentmodule:: granstoch", ""]
    titles = {key: title for key, title, _ in LAYERS}
    titles["other"] = "Other"
    for key in [k for k, _, _ in LAYERS] + ["other"]:
        callables, constants = groups[key]
        if not callables and not constants:
            continue
        out += [titles[key], "-" * len(titles[key]), ""]
        if callables:
            out += [".. autosummary::", "   :toctree: generated", "   :nosignatures:", ""]
            out += [f"   {name}" for name in callables] + [""]
        for name in constants:
            value = repr(getattr(package, name))
            if len(value) > 300:
                value = value[:300] + " ..."
            out += [f".. py:data:: {name}", "", "   ::", "", f"      {value}", ""]
    text = "\n".join(out) + "\n"
    try:
        with open(path) as fh:
            if fh.read() == text:
                return
    except OSError:
        pass
    with open(path, "w") as fh:
        fh.write(text)
