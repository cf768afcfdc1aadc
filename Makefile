# Two commands: `make demo` and `make test`. Everything else here supports them.
SHELL := /bin/bash
VENV ?= .venv
TORCH_VENV ?= .venv-torch
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
TORCH_STAMP := $(TORCH_VENV)/.installed
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test venv torch-env bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@py=$$(scripts/find_python.sh 3.12) || exit 1; \
	  echo "creating $(VENV) with $$py"; \
	  $$py -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test,tensorboard]'
	@touch $@

# PyTorch is a test reference and benchmark peer only. This machine has a CPU wheel for
# Python 3.11, so it lives in its own environment, driven as a subprocess.
torch-env: $(TORCH_STAMP)

$(TORCH_STAMP):
	@py=$$(scripts/find_python.sh 3.11 exact) || { echo "no Python 3.11: torch peer skipped"; exit 0; }; \
	  $$py -m venv $(TORCH_VENV) && \
	  $(TORCH_VENV)/bin/python -m pip install -q torch==2.13.0 numpy && touch $@ \
	  || echo "torch environment could not be built: torch parity tests will be skipped"

test: venv torch-env
	$(PY) -m pytest -n 2 --dist loadfile tests

demo: venv
	$(PY) -m experiments.demo --workdir=runs/demo

bench: venv torch-env
	$(PY) -m benchmarks.render
	$(PY) -m benchmarks.correspondence

clean:
	rm -rf $(VENV) $(TORCH_VENV) runs
