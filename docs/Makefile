# make -C docs html   -- builds docs/_build/html with warnings as errors
# GRANSTOCH_DOCS_OFFLINE=1 skips intersphinx (see conf.py); make clean removes outputs.
SPHINXOPTS    ?= -W --keep-going -q
SPHINXBUILD   ?= python -m sphinx
BUILDDIR      = _build

.PHONY: html clean linkcheck

html:
	MPLBACKEND=Agg PYTHONPATH=$(CURDIR)/..:$$PYTHONPATH $(SPHINXBUILD) -b html . $(BUILDDIR)/html $(SPHINXOPTS)
	@echo "docs built: $(CURDIR)/$(BUILDDIR)/html/index.html"

clean:
	rm -rf $(BUILDDIR) auto_examples generated api.rst sg_execution_times.rst
