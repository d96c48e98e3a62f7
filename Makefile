# depthkit: `make demo` and `make test` set everything up from nothing, then run.
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
# The CPU build of torch. Override for a GPU machine, e.g. `make test TORCH_SPEC=torch`.
TORCH_SPEC ?= torch==2.13.0
DEMO_DIR ?= demo-out

.PHONY: setup demo test lint bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	bash .ci/system-deps.sh
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[dev,view]"
	touch $@

demo: setup
	$(VENV)/bin/depthkit demo $(DEMO_DIR)

test: setup
	$(PY) -m pytest -q -p no:cacheprovider

lint: setup
	$(VENV)/bin/ruff check depthkit cli tests bench examples experiments
	$(VENV)/bin/mypy depthkit cli

bench: setup
	$(PY) bench/store.py

clean:
	rm -rf $(VENV) $(DEMO_DIR) .pytest_cache
