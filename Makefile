# aircap: two commands.
#   make run   -> virtual environment + pinned dependencies + `dvc repro` on raw/ (and the simulator)
#   make test  -> the same set-up, then the test suite
SHELL := /bin/bash
PY ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test setup sysdeps bench clean-outputs

setup: $(STAMP)

sysdeps:
	@bash scripts/ensure-system-deps.sh

$(STAMP): pyproject.toml constraints.txt scripts/ensure-system-deps.sh
	@bash scripts/ensure-system-deps.sh
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade "pip==26.3"
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[test]"
	@touch $(STAMP)

run: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m pipeline.memtune $(BIN)/dvc repro
	@echo "Outputs: processed/ (tables), reports/ (report.html, report.pdf) -- see README"

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q

bench: $(STAMP)
	$(BIN)/python -m bench

clean-outputs:
	rm -rf processed/* reports/*
	touch processed/.gitkeep reports/.gitkeep
