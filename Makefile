# Two commands a user needs: `make demo` (sim demo end to end) and `make test`.
PY ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= runs/demo

.PHONY: install demo test clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip wheel

install: $(BIN)/python
	# torch first, pinned, so nothing can resolve a CUDA build instead of the local CPU wheel
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e ".[test]"

demo: install
	$(BIN)/python -m robot.demo --out $(OUT)

test: install
	$(BIN)/python -m pytest -q tests
