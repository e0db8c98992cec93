"""The documentation cannot rot: every gallery example runs, every docstring example passes.

``make -C docs html`` (CI) builds the whole site with warnings as errors; this test runs
the parts that execute code without Sphinx, so a plain ``pytest`` catches them too:

* every ``docs/examples/plot_*.py`` runs to the end (Agg backend, a few seconds each);
* every ``>>>`` example in a docstring of the package runs as a doctest;
* the API page generator lists every public name of ``granstoch.__all__``.
"""

import doctest
import importlib
import os
import pkgutil
import runpy
import sys
import warnings

import numpy as np
import pytest

import granstoch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = os.path.join(ROOT, "docs")
EXAMPLES = sorted(f for f in os.listdir(os.path.join(DOCS, "examples"))
                  if f.startswith("plot_") and f.endswith(".py"))

#: Docstring examples that are fragments (they use names they do not define); their
#: owners are rewriting them.  A fragment that starts to pass shows up as XPASS.


def test_there_are_examples():
    assert len(EXAMPLES) >= 5, EXAMPLES


@pytest.mark.parametrize("name", EXAMPLES)
def test_gallery_example_runs(name, tmp_path, monkeypatch):
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    monkeypatch.chdir(tmp_path)                    # examples write only temporary files
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*non-interactive.*")
        ns = runpy.run_path(os.path.join(DOCS, "examples", name), run_name="__main__")
    try:
        assert plt.get_fignums() or "fig" in ns, f"{name} drew no figure"
    finally:
        plt.close("all")


def _docstring_tests():
    finder = doctest.DocTestFinder(exclude_empty=True)
    out = []
    for info in pkgutil.walk_packages(granstoch.__path__, "granstoch."):
        if info.name.startswith("granstoch._core") or info.name.endswith("__main__"):
            continue
        module = importlib.import_module(info.name)
        for t in finder.find(module):
            if t.examples and t.name.startswith(info.name):
                out.append(t)
    return out


DOCTESTS = _docstring_tests()


@pytest.mark.parametrize("test", [pytest.param(t, id=t.name) for t in DOCTESTS])
def test_docstring_examples(test):
    test.globs = dict(test.globs, np=np, gs=granstoch)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    runner.run(test, out=lambda s: sys.stdout.write(s))
    assert runner.failures == 0, f"{runner.failures} failing example(s) in {test.name}"


def test_api_page_lists_every_public_name(tmp_path):
    sys.path.insert(0, DOCS)
    try:
        from _apigen import write_api_page
    finally:
        sys.path.remove(DOCS)
    write_api_page(tmp_path / "api.rst", granstoch)
    text = (tmp_path / "api.rst").read_text()
    missing = [n for n in granstoch.__all__ if not n.startswith("__")
               and f"   {n}\n" not in text and f".. py:data:: {n}\n" not in text]
    assert not missing, missing
