# make -C docs html   -- builds docs/_build/html with warnings as errors
# GRANSTOCH_DOCS_OFFLINE=1 skips intersphinx (see conf.py); make clean removes outputs.
# make screenshot     -- PNGs of the index, an API page and the gallery (headless chromium)
SPHINXOPTS    ?= -W --keep-going -q
SPHINXBUILD   ?= python -m sphinx
BUILDDIR      = _build

.PHONY: html clean screenshot

html:
	MPLBACKEND=Agg PYTHONPATH=$(CURDIR)/..:$$PYTHONPATH $(SPHINXBUILD) -b html . $(BUILDDIR)/html $(SPHINXOPTS)
	@echo "docs built: $(CURDIR)/$(BUILDDIR)/html/index.html"

clean:
	rm -rf $(BUILDDIR) auto_examples generated api.rst sg_execution_times.rst

SHOTS = index generated/granstoch.Packing auto_examples/index
screenshot:
	@command -v chromium >/dev/null || { echo "needs chromium (apt-get install -y chromium)"; exit 1; }
	@for p in $(SHOTS); do \
	  out=$(BUILDDIR)/screenshots/$$(echo $$p | tr / _).png; mkdir -p $(BUILDDIR)/screenshots; \
	  chromium --headless --no-sandbox --disable-gpu --window-size=1280,1000 \
	    --screenshot=$$out file://$(CURDIR)/$(BUILDDIR)/html/$$p.html 2>/dev/null && echo $$out; \
	done
