# Reproduce the seed's Table 2 and Figs. 1-8 (Saitoh, Magnanimo & Luding) with granstoch.
#
#   make -C paper quick     reduced N and samples, labelled QUICK (< 10 min on 2 cores)
#   make -C paper table2    the seed's scale: BL, BN (N = 8192), PL, PN (N = 1872),
#                           8 samples, 6 x 3 (phi - phi_J, dphi).  Expected run time on
#                           2 cores: several hours (see README.md; dominated by the
#                           frictional damped-MD relaxations at N = 8192)
#   make -C paper figures   figures of the full run from the same store
#
# Every target resumes: rerun it after an interruption and finished tasks are skipped.
PYTHON ?= python
WORKERS ?= 2
OUT ?= out
SCENES ?= BL,BN,PL,PN
RUN = PYTHONPATH=$(CURDIR)/..:$$PYTHONPATH $(PYTHON)

.PHONY: quick table2 figures tiny clean-quick

quick:
	@start=$$(date +%s); \
	$(RUN) scripts/run.py --mode quick --scenes $(SCENES) --store $(OUT)/quick/store --workers $(WORKERS) -q && \
	$(RUN) scripts/table2.py --store $(OUT)/quick/store --out $(OUT)/quick && \
	$(RUN) scripts/figures.py --store $(OUT)/quick/store --out $(OUT)/quick/figures && \
	echo "QUICK run finished in $$(( $$(date +%s) - start )) s; outputs in paper/$(OUT)/quick"

table2:
	$(RUN) scripts/run.py --mode full --scenes $(SCENES) --store $(OUT)/store --workers $(WORKERS)
	$(RUN) scripts/table2.py --store $(OUT)/store --out $(OUT)

figures:
	$(RUN) scripts/figures.py --store $(OUT)/store --out $(OUT)/figures

tiny:
	$(RUN) scripts/run.py --mode tiny --store $(OUT)/tiny/store --workers $(WORKERS) -q
	$(RUN) scripts/table2.py --store $(OUT)/tiny/store --out $(OUT)/tiny
	$(RUN) scripts/figures.py --store $(OUT)/tiny/store --out $(OUT)/tiny/figures

clean-quick:
	rm -rf $(OUT)/quick
