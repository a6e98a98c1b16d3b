# Two entry points for a new machine: `make demo` and `make test`. Each creates .venv first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out/demo

.PHONY: venv demo test clean

$(BIN)/shapespace: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $@

venv: $(BIN)/shapespace

demo: venv
	$(BIN)/shapespace demo --out $(OUT)

test: venv
	$(BIN)/python -m pytest tests

clean:
	rm -rf $(VENV) out
