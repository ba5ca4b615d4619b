# One virtual environment, installed from nothing; `make test` and `make demo` are the README's commands.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: setup test demo bench clean lock

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml setup.py constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -c constraints.txt -e '.[test]'
	touch $@

# Re-resolve the dependencies from pyproject.toml's ranges into a fresh lock (then re-measure the figures).
lock:
	rm -rf .lock-venv && $(PYTHON) -m venv .lock-venv && .lock-venv/bin/pip install -q -e '.[test]'
	{ head -2 constraints.txt; .lock-venv/bin/pip freeze --exclude-editable | sed 's/+cpu$$//'; } > constraints.txt.new
	mv constraints.txt.new constraints.txt && rm -rf .lock-venv

# One pytest worker per core (pytest-xdist), at most four: most tests hold one core.
test: setup
	$(BIN)/python -m pytest -n auto --maxprocesses 4 tests

demo: setup
	$(BIN)/python examples/demo.py

bench: setup
	$(BIN)/python benchmarks/bench_training.py
	$(BIN)/python benchmarks/bench_engine.py

clean:
	rm -rf $(VENV) runs/demo
