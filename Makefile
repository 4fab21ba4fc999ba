# alsl — run `make help` for the targets.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
ALSL    := $(BIN)/alsl
STORE   ?= runs
STAMP   := $(VENV)/.installed

.DEFAULT_GOAL := help
.PHONY: help install demo test lint bench clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-8s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)  ## create .venv and install alsl with its dev tools

demo: $(STAMP)  ## the whole pipeline on uav3: ten offline tasks, the bank, an online run, the report
	$(ALSL) offline-train -m 'task=glob(task*)' hydra/launcher=joblib hydra.launcher.n_jobs=2 store.root=$(STORE) progress=false
	$(ALSL) build-task-bank store.root=$(STORE)
	$(ALSL) online-run scenario=uav3 method=alsl store.root=$(STORE)
	$(ALSL) report run=$(STORE)/online/uav3-alsl-s0 store.root=$(STORE)
	@echo "report: $(STORE)/reports/uav3-alsl-s0/report.md"

test: $(STAMP)  ## the test suite (includes a smoke run of all four stages)
	$(BIN)/pytest

bench: $(STAMP)  ## benchmarks: writes runs/bench/bench.json and docs/BENCHMARKS.md (several minutes)
	$(BIN)/python benchmarks/bench.py

lint: $(STAMP)  ## ruff
	$(BIN)/ruff check alsl_cli tests benchmarks

clean:  ## remove runs/ and Hydra's folders (keeps .venv)
	rm -rf $(STORE) outputs multirun
