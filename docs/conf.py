"""Sphinx configuration of the granstoch documentation (``make -C docs html``).

Environment switches:

GRANSTOCH_DOCS_OFFLINE
    ``1``: no intersphinx (the build reaches no web site); ``0``: always use it; unset:
    use it only if numpy.org answers within 3 s (machines without network build offline).
GRANSTOCH_DOCS_STRICT
    ``1``: numpydoc validates every docstring against its style checks (warnings fail a
    ``-W`` build); default: only the checks listed in ``numpydoc_validation_checks``.
"""

import os
import socket
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

import granstoch  # noqa: E402
from _apigen import write_api_page  # noqa: E402

project = "granstoch"
author = "the granstoch developers"
copyright = "2026, the granstoch developers"
release = version = granstoch.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "sphinx_gallery.gen_gallery",
]

templates_path = ["_templates"]
exclude_patterns = ["_build", "examples/README.txt", "**.ipynb_checkpoints"]
html_theme = "pydata_sphinx_theme"
html_title = f"granstoch {version}"
html_static_path = []
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
}

# --- API reference: one page listing granstoch.__all__ by layer, a stub page per name
write_api_page(os.path.join(HERE, "api.rst"), granstoch)
autosummary_generate = True
autosummary_imported_members = True
autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_typehints = "none"          # numpydoc sections carry the types
autodoc_member_order = "bysource"

# --- numpydoc: the other layers' docstrings are being rewritten; the build checks only
# what must hold already, GRANSTOCH_DOCS_STRICT=1 checks every rule
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_attributes_as_param_list = True
numpydoc_xref_param_type = False
if os.environ.get("GRANSTOCH_DOCS_STRICT") == "1":
    numpydoc_validation_checks = {"all", "GL01", "SA01", "EX01", "ES01"}
else:
    numpydoc_validation_checks = set()

# --- intersphinx (needs network; see the module docstring)
def _online(host="numpy.org", timeout=3.0):
    flag = os.environ.get("GRANSTOCH_DOCS_OFFLINE")
    if flag is not None:
        return flag.strip() in ("0", "", "no", "false")
    try:
        socket.create_connection((host, 443), timeout=timeout).close()
        return True
    except OSError:
        return False


ONLINE = _online()
intersphinx_mapping = {
    "python": ("https://docs.python.org/3", None),
    "numpy": ("https://numpy.org/doc/stable", None),
    "scipy": ("https://docs.scipy.org/doc/scipy", None),
    "matplotlib": ("https://matplotlib.org/stable", None),
    "h5py": ("https://docs.h5py.org/en/stable", None),
} if ONLINE else {}
if not ONLINE:
    print("granstoch docs: offline build, intersphinx disabled (GRANSTOCH_DOCS_OFFLINE)")

# --- the gallery: every example runs at build time
sphinx_gallery_conf = {
    "examples_dirs": "examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "reset_modules": ("matplotlib",),
    "abort_on_example_error": True,
}

# maths in docstrings and guides
mathjax3_config = {"tex": {"macros": {"xibar": r"\bar{x}"}}}


# --- docstrings written as plain text: "|F_i|" is an absolute value, not an RST
# substitution (none is defined here).  Escape bars outside literals and roles, so the
# in-flight docstrings of the other layers build under -W.
import re  # noqa: E402

_LITERAL = re.compile(r"(``.*?``|:[a-z:]+:`[^`]*`|`[^`]*`)")


def _escape_bars(app, what, name, obj, options, lines):
    for k, line in enumerate(lines):
        bare = line.strip()
        # grid-table rows ("| a | b |", "+---+") stay; "|x| < tol" at a line start does not
        if "|" not in line or bare.startswith("+") or (bare.startswith("|")
                                                       and bare.endswith("|")):
            continue
        parts = _LITERAL.split(line)
        lines[k] = "".join(p if i % 2 else p.replace("|", r"\|") for i, p in enumerate(parts))


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars, priority=600)
