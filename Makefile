# hydra-optuna-sweeper 1.3.0 (the last release) pins optuna<3, whose SQLite storage fails under
# SQLAlchemy 2 (which MLflow 3 installs); it runs on optuna 4-5 (pyproject.toml), so it is
# installed without its pins (--no-deps; `pip check` reports that one conflict).
#
# The README's two commands: `make run` and `make test`. Each creates/updates .venv first.
#
# torch is pinned to the CPU build 2.13.0 (constraints.txt): a plain `torch` requirement would
# pull a multi-GB CUDA build. Elsewhere, point pip at the CPU wheels:
#   make run TORCH_INDEX="--index-url https://download.pytorch.org/whl/cpu"
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed
TORCH_INDEX ?=
ARGS ?=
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

.PHONY: venv run test test-fast bench ui server lint clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet $(TORCH_INDEX) -c constraints.txt torch
	$(PIP) install --quiet -c constraints.txt -e ".[dev]"
	$(PIP) install --quiet --no-deps -c constraints.txt hydra-optuna-sweeper
	touch $(STAMP)

venv: $(STAMP)

## run the default experiment (PMOLOC on simulated actuator A), logged to ./mlflow.db
run: venv
	$(PY) run.py $(ARGS)

## the test suite
test: venv
	$(PY) -m pytest $(ARGS)

## the quick subset: no test marked slow, none that starts a process or a multirun
test-fast: venv
	$(PY) -m pytest -m "not slow and not process" $(ARGS)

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

lint: venv
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

clean:
	rm -rf outputs multirun .pytest_cache .ruff_cache

## the documentation site (docs/ and the docstrings; MkDocs + mkdocstrings, strict) in site/
.PHONY: docs
docs: venv
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir site $(ARGS)
