"""The package's structure: layers import downward only, no private names cross modules,
no import cycles, no import side effects, small modules and functions."""
import ast
import os
import subprocess
import sys

import pytest

import granstoch

PKG = os.path.dirname(granstoch.__file__)

#: Layer rank of each top-level part of the package: a module may import only parts of
#: equal or lower rank (its own layer, or the ones below).
RANK = {"errors": 0, "validation": 0, "fileio": 0, "_core": 1, "engine": 2, "geometry": 3,
        "model": 4, "workflow": 5, "study": 6, "cli": 7, "__main__": 7, "__init__": 8}


def _modules():
    for base, _, files in os.walk(PKG):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(base, f)
                rel = os.path.relpath(path, os.path.dirname(PKG))[:-3].replace(os.sep, ".")
                if rel.endswith(".__init__"):
                    rel = rel[: -len(".__init__")]
                yield rel, path


def _resolve(module, node):
    """Absolute dotted name an ImportFrom refers to, seen from ``module``."""
    if node.level == 0:
        return node.module or ""
    is_pkg = os.path.basename(_path_of(module)) == "__init__.py"
    parts = module.split(".")
    base = parts if is_pkg else parts[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


_PATHS = dict(_modules())


def _path_of(module):
    return _PATHS[module]


def _imports(module):
    """(target module, imported names) of every granstoch import in ``module``."""
    tree = ast.parse(open(_path_of(module)).read())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _resolve(module, node)
            if target.split(".")[0] == "granstoch":
                yield node, target, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "granstoch":
                    yield node, a.name, []


def _part(module):
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_no_private_name_crosses_modules():
    bad = []
    for mod in _PATHS:
        for node, target, names in _imports(mod):
            for n in names:
                if n.startswith("_") and not n.startswith("__"):
                    bad.append(f"{mod}:{node.lineno} imports {n} from {target}")
            if node.__class__ is ast.Import and any(p.startswith("_") and not p.startswith("__")
                                                    for p in target.split(".")[1:]):
                bad.append(f"{mod}:{node.lineno} imports private module {target}")
    assert not bad, "\n".join(bad)


def test_layers_import_downward_only():
    bad = []
    for mod in _PATHS:
        here = RANK[_part(mod)]
        for node, target, _ in _imports(mod):
            there = _part(target) if target != "granstoch" else "__init__"
            if target == "granstoch" and _part(mod) != "__init__":
                # "from granstoch import __version__" style: only the version is allowed
                continue
            if RANK.get(there, 99) > here:
                bad.append(f"{mod}:{node.lineno} ({_part(mod)}) imports {target} ({there})")
    assert not bad, "\n".join(bad)


def test_no_import_inside_functions_to_dodge_cycles():
    """Imports of granstoch modules sit at module level (no lazy imports)."""
    bad = []
    for mod, path in _PATHS.items():
        tree = ast.parse(open(path).read())
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    if isinstance(node, ast.ImportFrom) and (
                            node.level > 0 or (node.module or "").startswith("granstoch")):
                        names = [a.name for a in node.names]
                        if names != ["__version__"]:
                            bad.append(f"{mod}:{node.lineno} imports {names} inside {fn.name}")
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    graph = {m: set() for m in _PATHS}
    for mod in _PATHS:
        for _, target, names in _imports(mod):
            for cand in [target] + [f"{target}.{n}" for n in names]:
                if cand in graph and cand != mod:
                    graph[mod].add(cand)
    # packages re-export their modules: an __init__ importing its children is not a cycle
    for m in graph:
        graph[m] = {t for t in graph[m] if not t.startswith(m + ".")}
    seen, stack, cycles = set(), [], []

    def visit(m):
        if m in stack:
            cycles.append(stack[stack.index(m):] + [m])
            return
        if m in seen:
            return
        seen.add(m)
        stack.append(m)
        for t in sorted(graph[m]):
            visit(t)
        stack.pop()

    for m in sorted(graph):
        visit(m)
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_import_leaves_environment_unchanged():
    code = ("import os, json; before = dict(os.environ); import granstoch; "
            "print(json.dumps(dict(os.environ) == before))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={k: v for k, v in os.environ.items()
                                          if not k.startswith("OMP_")})
    assert out.stdout.strip() == "true"


@pytest.mark.parametrize("limit_module,limit_function", [(600, 80)])
def test_modules_and_functions_are_small(limit_module, limit_function):
    long_mod, long_fn = [], []
    for mod, path in _PATHS.items():
        text = open(path).read()
        n = text.count("\n")
        if n > limit_module:
            long_mod.append(f"{mod}: {n} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > limit_function:
                    long_fn.append(f"{mod}.{node.name}: {length} lines")
    assert not long_mod and not long_fn, "\n".join(long_mod + long_fn)


def test_public_api_is_exported():
    missing = [n for n in granstoch.__all__ if not hasattr(granstoch, n)]
    assert not missing
    assert len(set(granstoch.__all__)) == len(granstoch.__all__)
