# Reproduce Table 2 and Figs. 1-8 of Saitoh, Magnanimo & Luding with granstoch.
#
#   make -C paper quick     reduced N and samples, labelled QUICK (measured 80-140 s on 2
#                           cores, depending on the load)
#   make -C paper table2    the paper's scale: BL, BN (N = 8192), PL, PN (N = 1872),
#                           8 samples, 6 x 3 (phi - phi_J, dphi).  Run time on 2 cores:
#                           21 min measured with the round-3 engine (40 min with the
#                           first, 2026-12-13); estimated beforehand 0.8 h
#                           (+-50 %) from one measured FULL-N sample path per scene (`make estimate`, README.md); BN at
#                           N = 8192 is 2/3 of it.  BN / PN now take the from-scratch
#                           packings of BL / PL (identical): -9 % CPU per sample path;
#                           FRICTIONLESS_PREP=all shares the whole paths (-26 %, changes
#                           BN's and PN's packings: the paper's choice)
#   make -C paper tolerance q_s, V_s, B_s and run time at tol 1e-6 vs 1e-10 (QUICK)
#   make -C paper estimate  time one FULL-N sample path per scene, extrapolate
#   make -C paper figures   figures of the full run from the same store
#   make -C paper table2-original        the paper's own protocol (Sec. 2: every phi
#                           prepared by radius rescaling, contact-law MD relaxation to
#                           |a| < 1e-6, pooled q's) at the paper's scale (2550 CPU s,
#                           about 21 min on 2 cores, 2026-12-15)
#   make -C paper table2-original-quick  the same at N = 512 / 468, 4 samples (minutes)
#   make -C paper attribution-quick      one factor at a time from the paper's protocol to
#                           granstoch's (QUICK scale; paper/README.md "Attribution")
#   make -C paper attribution            the same at full scale for BL and PN (every row:
#                           11400 CPU s, about 1.6 h on 2 cores, 2026-12-15)
#
# Every target resumes: rerun it after an interruption and finished tasks are skipped.
PYTHON ?= python
WORKERS ?= 2
OUT ?= out
SCENES ?= BL,BN,PL,PN
# one BLAS thread per process: the fits are many tiny L-BFGS problems, which threaded
# OpenBLAS slows down by ~1.5x on a loaded 2-core machine
RUN = PYTHONPATH=$(CURDIR)/..:$$PYTHONPATH OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(PYTHON)

.PHONY: quick table2 figures tiny tolerance estimate clean-quick table2-original \
	table2-original-quick attribution attribution-quick

quick:
	@start=$$(date +%s); \
	$(RUN) scripts/run.py --mode quick --scenes $(SCENES) --store $(OUT)/quick/store --workers $(WORKERS) -q && \
	$(RUN) scripts/table2.py --store $(OUT)/quick/store --out $(OUT)/quick --figures $(OUT)/quick/figures --workers $(WORKERS) && \
	echo "QUICK run finished in $$(( $$(date +%s) - start )) s; outputs in paper/$(OUT)/quick"

# FRICTIONLESS_PREP=all: BN / PN take every packing of BL / PL (frictionless-prepared, as
# the paper prepares all packings) instead of compressing their own paths with friction
FRICTIONLESS_PREP ?=
FP_ARG = $(if $(FRICTIONLESS_PREP),--frictionless-preparation $(FRICTIONLESS_PREP),)

table2:
	$(RUN) scripts/run.py --mode full --scenes $(SCENES) --store $(OUT)/store --workers $(WORKERS) $(FP_ARG)
	$(RUN) scripts/table2.py --store $(OUT)/store --out $(OUT) --workers $(WORKERS)

table2-original:
	$(RUN) scripts/run.py --mode paper --scenes $(SCENES) --store $(OUT)/original/store --workers $(WORKERS)
	$(RUN) scripts/table2.py --store $(OUT)/original/store --out $(OUT)/original --workers $(WORKERS)

table2-original-quick:
	@start=$$(date +%s); \
	$(RUN) scripts/run.py --mode paper-quick --scenes $(SCENES) --store $(OUT)/original-quick/store --workers $(WORKERS) -q && \
	$(RUN) scripts/table2.py --store $(OUT)/original-quick/store --out $(OUT)/original-quick --workers $(WORKERS) && \
	echo "paper's protocol (QUICK) finished in $$(( $$(date +%s) - start )) s; outputs in paper/$(OUT)/original-quick"

attribution-quick:
	$(RUN) scripts/attribution.py --scale quick --scenes $(SCENES) --out $(OUT)/attribution-quick --workers $(WORKERS)

ATTRIBUTION_SCENES ?= BL,PN
attribution:
	$(RUN) scripts/attribution.py --scale full --scenes $(ATTRIBUTION_SCENES) --out $(OUT)/attribution --workers $(WORKERS)

figures:
	$(RUN) scripts/figures.py --store $(OUT)/store --out $(OUT)/figures --workers $(WORKERS)

tiny:
	$(RUN) scripts/run.py --mode tiny --store $(OUT)/tiny/store --workers $(WORKERS) -q
	$(RUN) scripts/table2.py --store $(OUT)/tiny/store --out $(OUT)/tiny --figures $(OUT)/tiny/figures --workers $(WORKERS)

# q_s, V_s, B_s and run time at relaxation tolerances 1e-6 (the paper's) and 1e-10 (ours),
# QUICK scale; the 1e-10 sweep is the quick store (shared with `make quick`)
tolerance:
	$(RUN) scripts/tolerance.py --mode quick --scenes $(SCENES) --out $(OUT)/quick --workers $(WORKERS) --tols 1e-6,1e-10

# time one complete FULL-N sample path per scene and extrapolate (-> out/full_estimate.md)
estimate:
	$(RUN) scripts/estimate_full.py --out $(OUT) --scenes $(SCENES) --workers $(WORKERS)

clean-quick:
	rm -rf $(OUT)/quick
