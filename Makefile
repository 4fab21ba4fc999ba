# alsl — run `make help` for the targets.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
ALSL    := $(BIN)/alsl
STORE   ?= runs
STAMP   := $(VENV)/.installed
NJOBS   ?= $(shell nproc 2>/dev/null || echo 2)
BANK    := $(STORE)/bank/default/bank.h5
SWEEP   ?= $(STORE)/multirun/sweep-methods-$(shell date +%Y-%m-%d_%H-%M-%S)
SMOKE   ?= $(STORE)/smoke
AGAINST ?= HEAD~1
REPEATS ?= 5
LAUNCH  := hydra/launcher=joblib hydra.launcher.n_jobs=$(NJOBS)

.DEFAULT_GOAL := help
.PHONY: help install demo test test-slow sweep sweep-smoke cluster-smoke lint bench clean clean-results wheel

help:  ## list the targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,cluster]'
	touch $(STAMP)

install: $(STAMP)  ## create .venv and install alsl with its dev tools and the cluster launchers

demo: $(STAMP)  ## the whole pipeline on uav3: ten offline tasks, the bank, an online run, the report
	$(ALSL) offline-train -m 'task=glob(task*)' hydra/launcher=joblib hydra.launcher.n_jobs=2 store.root=$(STORE) progress=false
	$(ALSL) build-task-bank store.root=$(STORE)
	$(ALSL) online-run scenario=uav3 method=alsl store.root=$(STORE)
	$(ALSL) report run=$(STORE)/online/uav3-alsl-s0 store.root=$(STORE)
	@echo "report: $(STORE)/reports/uav3-alsl-s0/report.md"

test: $(STAMP)  ## the test suite but the slow tests (one worker per core, a file per worker), then the sweep smoke
	$(BIN)/pytest -n auto --dist loadfile -m "not slow"
	ALSL_KERNEL=generic $(MAKE) --no-print-directory sweep-smoke   # the kernel the suite compiled (and cached)

test-slow: $(STAMP)  ## the slow tests (real sweeps, signals, installs, whole pipelines through the CLI); CI runs them
	$(BIN)/pytest -n auto --dist loadfile -m slow

$(BANK): | $(STAMP)
	$(ALSL) offline-train -m 'task=glob(task*)' $(LAUNCH) store.root=$(STORE) progress=false
	$(ALSL) build-task-bank store.root=$(STORE) progress=false

# A sweep exits 1 when a job failed, diverged or was interrupted: the report is still written (it lists them),
# then the target fails with the sweep's status.
sweep: $(STAMP) $(BANK)  ## every method x 5 seeds on uav3 on all cores, then the aggregated table (fails if a job failed)
	$(ALSL) online-run -m sweep=methods $(LAUNCH) hydra.sweep.dir=$(SWEEP) store.root=$(STORE) progress=false; \
	status=$$?; $(ALSL) report sweep=$(SWEEP) store.root=$(STORE) && exit $$status

sweep-smoke: $(STAMP)  ## 2 methods x 2 seeds, 2 s, on a bank of short tasks (runs/smoke); part of make test
	rm -rf $(SMOKE)
	$(ALSL) offline-train -m 'task=glob(task*)' task.horizon=1.0 task.dt=0.01 offline.samples=4 $(LAUNCH) store.root=$(SMOKE) progress=false > /dev/null
	$(ALSL) build-task-bank bank.frozen_test=false store.root=$(SMOKE) progress=false   # (the frozen-weight test: tests/test_train.py)
	$(ALSL) online-run -m sweep=smoke $(LAUNCH) store.root=$(SMOKE) progress=false > /dev/null; \
	status=$$?; $(ALSL) report sweep=$(SMOKE)/multirun/sweep-smoke store.root=$(SMOKE) && exit $$status

cluster-smoke: $(STAMP)  ## (root) a one-node SLURM here (apt-installed if missing), a 4-job sweep through it, its report; not in make test
	SMOKE=$(STORE)/cluster-smoke ALSL=$(ALSL) NJOBS=$(NJOBS) bash benchmarks/cluster_smoke.sh

bench: $(STAMP)  ## benchmarks: docs/BENCHMARKS.md, then side by side with AGAINST (default HEAD~1; ~15 min)
	$(BIN)/python benchmarks/bench.py
	$(BIN)/python benchmarks/side_by_side.py $(AGAINST) --repeats $(REPEATS)

lint: $(STAMP)  ## ruff
	$(BIN)/ruff check alsl_cli tests benchmarks

clean:  ## remove what builds and the sweep smoke test leave (build/, dist/, runs/smoke); keeps every result and .venv
	rm -rf build dist $(SMOKE) outputs multirun

clean-results:  ## delete runs/ (the bank, every run and report): only with CONFIRM=yes
	@if [ "$(CONFIRM)" != yes ]; then \
	  echo "make clean-results deletes $(STORE)/ ($$(du -sh $(STORE) 2>/dev/null | cut -f1 || echo empty)): the bank, every run and report."; \
	  echo "run 'make clean-results CONFIRM=yes' to do it"; exit 1; fi
	rm -rf $(STORE)

wheel: $(STAMP)  ## build dist/alsl-<version>-py3-none-any.whl (configs inside) from a copy: the checkout stays clean
	rm -rf dist && tmp=$$(mktemp -d) && trap 'rm -rf "$$tmp"' EXIT && \
	git ls-files -z -co --exclude-standard | xargs -0 cp -P --parents -t $$tmp && \
	$(BIN)/pip wheel -q --no-deps --no-build-isolation -w dist $$tmp && ls dist
