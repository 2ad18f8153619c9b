# enrs: build the replication book and run the tests from a fresh clone.
#   make book   - create .venv if missing, install (pinned), execute notebooks, build the HTML book
#   make test   - create .venv if missing, install (pinned), run the whole test suite
#   make sweep  - run the papermill sweeps described in sweeps/*.yaml (enrs sweep FILE...)
#   make clean  - remove the executed notebooks and the book build (keeps .venv)
# Incremental: a notebook is re-executed only when it, enrs/, data/, configs/ or its own entry of
# book/params.yaml changed; Jupyter Book then rebuilds only the pages that changed. The sweep
# summary and the "Beyond the thesis" chapter show sweeps of sweeps/*.yaml: `make book` runs
# those first (as `make sweep` does: finished points are kept, so an interrupted or repeated run
# resumes).

SHELL := bash
# One BLAS thread per process (notebook kernels, sweep points, tests): the book runs two notebooks
# at a time, each with worker processes, and the models' matrices are small. The 41- vs 93-state
# covariance of 05b took 0.39 s on one thread against 1.8 s on OpenBLAS's threads at load 2.5.
export OPENBLAS_NUM_THREADS ?= 1
# The same for the other BLAS and OpenMP runtimes: what Dask's workers set for their processes
# anyway, so that a sweep point's kernel under Dask has the environment of the kernel server below.
export OMP_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1
.SHELLFLAGS := -euo pipefail -c
.DELETE_ON_ERROR:
.SUFFIXES:

PYTHON     ?= python3
VENV       ?= .venv
BIN        := $(VENV)/bin
STAMP      := $(VENV)/.enrs-installed
PYTEST_ARGS ?= -n 2 --dist loadgroup

BOOK       := book
EXEC_DIR   := $(BOOK)/executed
PARAMS     := $(BOOK)/params.yaml
PARAMS_DIR := $(BOOK)/_build/params
NOTEBOOKS  := $(sort $(wildcard notebooks/*.ipynb))
EXECUTED   := $(patsubst notebooks/%.ipynb,$(EXEC_DIR)/%.ipynb,$(NOTEBOOKS))
NB_PARAMS  := $(patsubst notebooks/%.ipynb,$(PARAMS_DIR)/%.yaml,$(NOTEBOOKS))
# Everything an executed notebook's results can depend on, so they are never stale; data/results
# and data/sweeps are outputs (result caches, sweep points), not inputs.
MODEL_INPUTS := $(shell find enrs data configs \( -path data/results -o -path data/sweeps \) -prune -o \
                  -type f \( -name '*.py' -o -name '*.yaml' -o -name '*.yml' -o -name '*.csv' \
                  -o -name '*.json' -o -name '*.txt' \) -print 2>/dev/null | sort)

.PHONY: all book notebooks params test sweep clean distclean lock FORCE
# The per-notebook parameter files carry the "changed?" information between runs: keep them.
.SECONDARY: $(NB_PARAMS)
all: book

# ---- environment ---------------------------------------------------------------------------
$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || \
	  { echo "error: enrs needs Python >= 3.11; '$(PYTHON)' is $$($(PYTHON) -V 2>&1)" >&2; exit 1; }
	$(PYTHON) -m venv --without-pip $(VENV)

# uv (pinned in constraints.txt, from PyPI) installs the same pinned set as pip, faster: on a fresh
# clone of 2 cores this whole step takes about 14 s against pip's 57 s (50 CPU-s, one core).
# The bytecode is written at install, so that a process under PYTHONDONTWRITEBYTECODE=1 does not
# recompile its imports (5-8 CPU-s) at every start; not of all 9,300 installed modules (uv's
# --compile-bytecode: 24 CPU-s, 12 s on both cores), but of the 3,300 that the project's stacks
# import, listed in scripts/bytecode_modules.txt by `make lock` (scripts/compile_bytecode.py
# compiles them without importing them: 9 CPU-s, 4.8 s, against 17 CPU-s and 10.7 s to import the
# stacks, which it does when the list is missing or stale). Should that fail, the whole venv is
# compiled. Where uv cannot be installed or fails, pip does the same install, and compiles it all,
# as it does by default (the message says so).
# INSTALLER=pip uses pip alone.
INSTALLER ?= uv
UV_INSTALL := $(BIN)/uv pip install --quiet --python $(BIN)/python -c constraints.txt
PIP_INSTALL := $(BIN)/python -m pip install --quiet -c constraints.txt
COMPILE_BYTECODE := $(BIN)/python scripts/compile_bytecode.py || $(BIN)/python -m compileall -q -j 0 $(VENV)/lib
# The venv is made without pip (ensurepip's install of pip costs 4 s on one core): uv is installed
# into it by the interpreter's own pip (pip >= 22.3's --python; 3.3 s against 6.3 s for ensurepip
# and the venv's pip, 2026-12-25), and uv then installs pip there with the rest. Where the
# interpreter has no such pip (Debian's python3 without python3-pip), or for the pip path, the
# venv gets its pip from ensurepip first, as a plain `python -m venv` gives it.
UV_BOOTSTRAP := $(PYTHON) -m pip --python $(BIN)/python install --quiet -c constraints.txt uv
VENV_PIP := { $(BIN)/python -m pip --version >/dev/null 2>&1 || $(BIN)/python -m ensurepip --upgrade --default-pip >/dev/null; }
$(STAMP): pyproject.toml constraints.txt | $(BIN)/python
	@if [ "$(INSTALLER)" != uv ] || ! { set -x; \
	      { { $(PYTHON) -m pip --python $(BIN)/python --version >/dev/null 2>&1 && $(UV_BOOTSTRAP); } \
	        || { $(VENV_PIP) && $(PIP_INSTALL) uv; }; } \
	      && $(UV_INSTALL) pip setuptools wheel && $(UV_INSTALL) --no-build-isolation -e '.[test,book]'; }; then \
	  { [ "$(INSTALLER)" != uv ] || echo "uv could not install the environment: pip installs it" >&2; }; \
	  set -x; $(VENV_PIP) && $(PIP_INSTALL) pip setuptools wheel && $(PIP_INSTALL) --no-build-isolation -e '.[test,book]'; \
	else \
	  set -x; $(COMPILE_BYTECODE); \
	fi
	touch $@

# ---- notebooks -----------------------------------------------------------------------------
# One parameters file per notebook, rewritten only when its entry changes (see the script), all
# of them by one process: 0.4 CPU-s, against 7.5 CPU-s for a process per file (0.4 s each of the
# 18 with an entry, which import the package to check the parameters' names), 2026-12-25.
params: FORCE | $(STAMP)
	@$(BIN)/python scripts/nb_params.py --dir $(PARAMS_DIR) $(PARAMS) $(patsubst notebooks/%.ipynb,%,$(NOTEBOOKS))
$(NB_PARAMS): params ;

# The kernel's chatter is dropped from papermill's standard error, as enrs.study.sweep drops it
# from a point's: ipykernel's warning at every start that it listens on TCP (papermill's
# default), and the error it logs when jupyter_client's shutdown sends it SIGINT. The rest passes.
KERNEL_CHATTER := -e 'Kernel is running over TCP without encryption' -e 'KeyboardInterrupt caught in kernel'
$(EXEC_DIR)/%.ipynb: notebooks/%.ipynb $(PARAMS_DIR)/%.yaml $(MODEL_INPUTS) $(STAMP)
	@mkdir -p $(EXEC_DIR) $(BOOK)/_build/tmp
	@echo "papermill $< -> $@ (parameters: $(PARAMS_DIR)/$*.yaml)"
	@$(BIN)/papermill --log-level WARNING --no-progress-bar -k python3 --cwd notebooks \
	  -f $(PARAMS_DIR)/$*.yaml $< $(BOOK)/_build/tmp/$*.ipynb \
	  2> >(grep -v $(KERNEL_CHATTER) >&2 || true)
	@mv $(BOOK)/_build/tmp/$*.ipynb $@

# The sweeps a page reads are run (resumed) before it is executed: r_tuning and runs_convergence
# feed the sweep summary, range_r_tuning the "Beyond the thesis" chapter (07). One stamp per sweep
# file, so each page waits only for its own. Each point's folder is keyed by the experiment
# notebook and the model version (enrs.study.sweep), so a code change re-runs the points it
# affects and nothing else. sweeps/sensitivities.yaml is not among them: no page reads it (05b
# computes the same covariance analyses in process, through the same store); `make sweep` runs it.
SWEEPS := $(wildcard sweeps/*.yaml)
SWEEP_STAMPS := $(BOOK)/_build/sweeps
$(SWEEP_STAMPS)/%.stamp: sweeps/%.yaml notebooks/experiment.ipynb $(MODEL_INPUTS) $(STAMP)
	@mkdir -p $(@D)
	$(BIN)/enrs sweep $<
	touch $@

$(EXEC_DIR)/sweep_summary.ipynb: $(SWEEP_STAMPS)/r_tuning.stamp $(SWEEP_STAMPS)/runs_convergence.stamp
$(EXEC_DIR)/07_beyond.ipynb: $(SWEEP_STAMPS)/range_r_tuning.stamp

# Readers of stored results wait for the notebook that computes them, so that under `make -j2`
# they load its files instead of computing the same Monte Carlo and covariance runs a second time
# (order-only: a reader is not re-executed because its writer was).
PROGRAM_READERS := $(filter $(EXEC_DIR)/appendix_%.ipynb,$(EXECUTED)) \
                   $(EXEC_DIR)/05c_error_budget.ipynb $(EXEC_DIR)/06_conclusions.ipynb
$(filter-out $(EXEC_DIR)/appendix_a_states.ipynb $(EXEC_DIR)/appendix_b_dynamics.ipynb \
   $(EXEC_DIR)/appendix_c_ins_comparison.ipynb,$(PROGRAM_READERS)): | $(EXEC_DIR)/05_results.ipynb
$(EXEC_DIR)/06_conclusions.ipynb: | $(EXEC_DIR)/08_anomaly.ipynb

# make -j starts the notebooks in the order they are listed, and one held back behind a running
# notebook only after all the others: the longest go first, so that the short ones fill the end
# instead of one long notebook running alone. 05b, which reads the baseline analyses 08 stores,
# is listed after 08 and not held back behind it (it would then start last, after every appendix):
# it starts as 08 ends; were both started together, each would compute those six analyses once
# (the same files, written atomically).
LONG_FIRST := 08_anomaly 05_results 07_beyond 05b_sensitivities appendix_c_ins_comparison
ORDERED := $(foreach n,$(LONG_FIRST),$(filter $(EXEC_DIR)/$(n).ipynb,$(EXECUTED)))
notebooks: $(ORDERED) $(filter-out $(ORDERED),$(EXECUTED))

# ---- book ------------------------------------------------------------------------------------
# The notebooks and the sweeps' points run in kernels forked from one pre-imported kernel server
# (scripts/kernel_zygote.py run: the imports of ipykernel, pandas, xarray, numba's compiled
# kernels and the package, about 3 CPU-s, are made once, not per kernel; the same outputs). It
# imports the code as the build starts and lives only as long as the build's sub-make; its log,
# one line per kernel (fork, or exec where an environment differed), is book/_build/kernels.log.
# KERNEL_SERVER=0 starts every kernel fresh.
KERNEL_SERVER ?= 1
KERNEL_LOG := $(BOOK)/_build/kernels.log
WITH_KERNELS := $(if $(filter 1,$(KERNEL_SERVER)),$(BIN)/python scripts/kernel_zygote.py run --log $(KERNEL_LOG) --,)

# Always run: make decides in the sub-make which notebooks are out of date, Jupyter Book
# (Sphinx) which pages changed, and each rebuilds only those.
book: | $(STAMP)
	@mkdir -p $(BOOK)/_build && rm -f $(KERNEL_LOG)
	+$(WITH_KERNELS) $(MAKE) --no-print-directory notebooks
	$(BIN)/jupyter-book build $(BOOK)
	@echo "The book: $(BOOK)/_build/html/index.html"

# ---- tests, sweeps -------------------------------------------------------------------------
# The browser test needs Debian's chromium: installed here when missing (root or passwordless
# sudo), else a one-line error with the command to run, before the suite starts.
test: $(STAMP)
	@bash scripts/ensure_chromium.sh
	$(BIN)/python -m pytest $(PYTEST_ARGS)

sweep: $(STAMP)
	@test -n "$(SWEEPS)" || { echo "error: no sweep files sweeps/*.yaml" >&2; exit 1; }
	$(WITH_KERNELS) $(BIN)/enrs sweep $(SWEEPS)

# ---- housekeeping ----------------------------------------------------------------------------
clean:
	rm -rf $(BOOK)/_build $(EXEC_DIR)

distclean: clean
	rm -rf $(VENV)

# Re-resolve the pinned environment from pyproject's ranges into constraints.txt and environment.yml,
# and list the module files the project imports from it (scripts/bytecode_modules.txt).
lock:
	rm -rf build/lock-venv
	$(PYTHON) -m venv build/lock-venv
	build/lock-venv/bin/python -m pip install --quiet --upgrade pip setuptools wheel
	build/lock-venv/bin/python -m pip install --quiet --no-build-isolation uv -e '.[test,book]'
	{ echo "# Exact versions of the tested environment (Python 3.11, Linux x86_64). Generated by 'make lock'"; \
	  echo "# (pip freeze --all of a fresh venv with .[test,book] installed); install with -c constraints.txt."; \
	  build/lock-venv/bin/python -m pip freeze --all --exclude-editable | grep -v '^enrs'; } > constraints.txt
	build/lock-venv/bin/python scripts/compile_bytecode.py --record
	rm -rf build/lock-venv
	$(PYTHON) scripts/sync_environment.py
