# The environment is locked: requirements.lock pins every package (`make lock` re-resolves it
# from pyproject.toml and constraints.txt with uv); `make venv` installs exactly those pins
# (--no-deps: nothing beyond the lock), then the project itself.
#
# hydra-optuna-sweeper 1.3.0 (the last release) pins optuna<3, whose SQLite storage fails under
# SQLAlchemy 2 (which MLflow 3 installs); it runs on optuna 4-5 (pyproject.toml), so it stays
# out of the resolution and is installed without its pins (`pip check` reports that conflict).
#
# The README's two commands: `make run` and `make test`. Each creates/updates .venv first.
#
# torch is locked to the CPU build 2.13.0+cpu (a plain `torch` would pull a multi-GB CUDA build).
# pip finds it in its configured wheelhouse, or point it at PyTorch's CPU wheels:
#   make venv TORCH_INDEX="--extra-index-url https://download.pytorch.org/whl/cpu"
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed
LOCK := requirements.lock
TORCH_INDEX ?=
# where `make lock` finds the CPU torch wheel: pip's wheelhouse ($PIP_FIND_LINKS or pip's
# config), else PyTorch's page of CPU wheels
TORCH_FIND ?= --find-links $(or $(PIP_FIND_LINKS),$(shell $(PIP) config get global.find-links \
	2>/dev/null),https://download.pytorch.org/whl/cpu/torch/)
LOCK_ARGS := pyproject.toml --extra dev -c constraints.txt --python-version 3.11 \
	--python-platform x86_64-manylinux_2_28 --custom-compile-command "make lock" --quiet
ARGS ?=
# `make test`'s workers: one per core of a small machine (2); each is a Python process of its
# own, with its own imports and session fixtures, so more pay only on a machine with more cores
TEST_JOBS ?= 2
XDIST := -n $(TEST_JOBS) --dist loadgroup
# `make server`: a shared MLflow tracking server (README, "A shared tracking server")
HOST ?= 127.0.0.1
PORT ?= 5000
BACKEND ?= sqlite:///$(CURDIR)/mlflow-server.db
ARTIFACTS ?= $(CURDIR)/mlartifacts-server
# Sized for a small machine (2 cores): one web worker serves one user's browser; MLflow 3's
# job runner (huey consumers, for its GenAI scorers and prompt optimisation, which nothing here
# uses) would start one process per job type and keep cores busy: it is switched off.
WORKERS ?= 1
# `make ui`: the store to browse (run.py's closing hint names another with STORE=...)
STORE ?= sqlite:///$(CURDIR)/mlflow.db
MLFLOW_ENV := env MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false

.PHONY: venv lock lock-check run test test-fast bench ui server lint clean

$(STAMP): pyproject.toml constraints.txt $(LOCK)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet --no-deps $(TORCH_INDEX) -c $(LOCK) torch || { echo "make venv: \
	torch $$(grep '^torch==' $(LOCK)) not found; pass TORCH_INDEX (see the Makefile's top)"; exit 1; }
	$(PIP) install --quiet --no-deps -r $(LOCK)
	$(PIP) install --quiet --no-deps --no-build-isolation -e .
	$(PIP) install --quiet --no-deps -c constraints.txt hydra-optuna-sweeper
	touch $(STAMP)

venv: $(STAMP)

## re-resolve requirements.lock from pyproject.toml and constraints.txt (needs the index)
lock: venv
	$(VENV)/bin/uv pip compile $(LOCK_ARGS) $(TORCH_FIND) -o $(LOCK)

## the lock is what pyproject.toml and constraints.txt resolve to: re-resolved with the lock's
## pins preferred (so a newer release elsewhere does not fail it), it must come out unchanged
lock-check: venv
	cp $(LOCK) $(VENV)/lock-check.txt
	$(VENV)/bin/uv pip compile $(LOCK_ARGS) $(TORCH_FIND) -o $(VENV)/lock-check.txt
	diff $(LOCK) $(VENV)/lock-check.txt && echo "$(LOCK): what pyproject.toml resolves to"

## run the default experiment (PMOLOC on simulated actuator A), logged to ./mlflow.db
run: venv
	$(PY) run.py $(ARGS)

## the test suite, on TEST_JOBS pytest-xdist workers (a test file's tests on one worker;
## TEST_JOBS=0: all in one process, as a plain `pytest`)
test: venv
	$(PY) -m pytest $(XDIST) $(ARGS)

## the quick subset: no test marked slow, none that starts a process or a multirun
test-fast: venv
	$(PY) -m pytest $(XDIST) -m "not slow and not process" $(ARGS)

## compute-time benchmarks (median of repeats), printed as a table and written to JSON
bench: venv
	$(PY) scripts/bench.py $(ARGS)

## the MLflow UI on the embedded store (or STORE=<uri>): http://$(HOST):$(PORT)
ui: venv
	$(MLFLOW_ENV) $(VENV)/bin/mlflow ui --host $(HOST) --port $(PORT) --workers $(WORKERS) \
		--backend-store-uri $(STORE) $(ARGS)

## a shared MLflow tracking server, http://$(HOST):$(PORT): runs and metrics in $(BACKEND)
## (a SQLAlchemy URI: SQLite file or postgresql://...), artifacts proxied by the server into
## $(ARTIFACTS); jobs log to it with MLFLOW_TRACKING_URI=http://$(HOST):$(PORT)
server: venv
	$(MLFLOW_ENV) $(VENV)/bin/mlflow server --host $(HOST) --port $(PORT) --workers $(WORKERS) \
		--backend-store-uri $(BACKEND) \
		--serve-artifacts --artifacts-destination $(ARTIFACTS) $(ARGS)

## ruff (lint, format) and the import contracts of pyproject.toml's [tool.importlinter]
lint: venv
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check . && \
	$(VENV)/bin/lint-imports --no-logo --cache-dir .cache/import-linter

clean:
	rm -rf outputs multirun .pytest_cache .ruff_cache

## the documentation site (docs/ and the docstrings; MkDocs + mkdocstrings, strict) in site/
.PHONY: docs
docs: venv
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir site $(ARGS)
