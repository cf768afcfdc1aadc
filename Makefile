# Two commands: `make demo` and `make test`. Everything else here supports them.
SHELL := /bin/bash
VENV ?= .venv
TORCH_VENV ?= .venv-torch
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
TORCH_STAMP := $(TORCH_VENV)/.installed
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test venv torch-env bench clean pretrained

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@py=$$(scripts/find_python.sh 3.12) || exit 1; \
	  echo "creating $(VENV) with $$py"; \
	  $$py -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test,tensorboard]'
	@touch $@

# PyTorch is a test reference and benchmark peer only. This machine has a CPU wheel for
# Python 3.11, so it lives in its own environment, driven as a subprocess. Without it the torch
# parity tests skip (listed by -rs), except under CI=true or REQUIRE_TORCH=1, where a torch
# environment that cannot be built fails this target (and tests/conftest.py fails the pytest session).
TORCH_REQUIRED := $(if $(filter 1 true yes on TRUE True,$(CI) $(REQUIRE_TORCH)),1,)

torch-env: $(TORCH_STAMP)

$(TORCH_STAMP):
	@fail() { echo "torch-env: $$1" >&2; \
	  if [ -n "$(TORCH_REQUIRED)" ]; then \
	    echo "torch-env: required here (CI=$(CI), REQUIRE_TORCH=$(REQUIRE_TORCH)): failing" >&2; \
	    exit 1; fi; \
	  echo "torch-env: the torch parity tests and benchmark peers will be SKIPPED" >&2; exit 0; }; \
	py=$$(scripts/find_python.sh 3.11 exact) \
	  || fail "no Python 3.11 found on PATH or in pyenv (install one, e.g. 'pyenv install 3.11')"; \
	echo "creating $(TORCH_VENV) with $$py"; \
	$$py -m venv $(TORCH_VENV) || fail "'$$py -m venv $(TORCH_VENV)' failed (python3.11-venv missing?)"; \
	$(TORCH_VENV)/bin/python -m pip install -q torch==2.13.0 numpy \
	  || fail "pip could not install torch==2.13.0 into $(TORCH_VENV) (no network, or no CPU wheel for this platform)"; \
	$(TORCH_VENV)/bin/python -c "import numpy, torch" \
	  || fail "$(TORCH_VENV) was built but 'import numpy, torch' fails"; \
	touch $@

# Under CI=true the HTML report must be browser-tested (tests/test_html_report.py): get Debian's chromium if missing.
test: venv torch-env
	@if [ -n "$(filter 1 true yes on TRUE True,$(CI))" ] && ! command -v chromium >/dev/null; then apt-get update -qq && apt-get install -y -qq chromium; fi
	$(PY) -m pytest -n 2 --dist loadfile -rfEs --durations=25 tests

demo: venv
	$(PY) -m experiments.demo --workdir=runs/demo

# One shipped model from a seed: train mvkp_jax/configs/pretrained.py, then export the bundle
# into the package (replacing only a bundle the exporter wrote): make pretrained CATEGORY=sofa SEED=0
CATEGORY ?= chair
SEED ?= 0
pretrained: venv
	$(PY) -m experiments.train --config=experiments/configs/pretrained.py \
	  --config.category=$(CATEGORY) --config.seed=$(SEED) --workdir=runs/pretrained/$(CATEGORY)
	$(PY) -m mvkp_jax.pretrained export --workdir=runs/pretrained/$(CATEGORY) \
	  --name=$(CATEGORY) --out=mvkp_jax/assets/pretrained/$(CATEGORY) --overwrite

bench: venv torch-env
	$(PY) -m benchmarks.render
	$(PY) -m benchmarks.correspondence

clean:
	rm -rf $(VENV) $(TORCH_VENV) runs
