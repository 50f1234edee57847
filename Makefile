# robozoo: `make demo` runs the main job, `make test` runs the tests.
# Both build .venv from nothing if it is missing (pins: docs/ARCHITECTURE.md).
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.robozoo-installed
export MUJOCO_GL ?= egl
export HF_HUB_OFFLINE := 1
export PYTHONUNBUFFERED := 1

.PHONY: demo data-demo test venv bench clean-venv

venv: $(STAMP)

# Two pip calls, for time (was nine: 2.5 of make test's 10 minutes went to installing). One
# resolve for everything that takes its dependencies, with torch pinned so pip takes the local
# CPU wheel and never a CUDA build; then robosuite with --no-deps (it pins mink==0.0.5 /
# opencv-python, which it never imports), and robomimic likewise (its reader checks our files
# in the tests; its full deps pull torchvision, which only its models need).
# robosuite-models: the PandaDexRH/LH and GR1 robots of DexMimicGen's tasks (robot files only).
# ray: the MimicGen generator's cluster backend. --no-compile: Python compiles what it
# imports on first use, instead of pip compiling all of torch and ray up front.
$(STAMP): pyproject.toml Makefile
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --no-compile torch==2.13.0 ray==2.53.0 quadprog -e ".[test]"
	$(PIP) install -q --no-compile --no-deps robosuite==1.5.2 robosuite-models==1.0.0 robomimic==0.3.0 six==1.17.0
	$(PY) -c "import torch, torchrl, robosuite, robozoo; assert torch.__version__.startswith('2.13.0'), torch.__version__"
	touch $(STAMP)

# RLPD on the default task (recipes/rlpd.py's defaults); a fresh run folder every time.
demo: $(STAMP)
	$(PY) recipes/rlpd.py --out runs/rlpd-demo-$$(date +%Y%m%d-%H%M%S)

# the data pipeline alone: scripted demos -> HDF5 -> read back -> evaluate (seconds)
data-demo: $(STAMP)
	$(PY) recipes/demo.py

test: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadgroup --durations=12 tests

bench: $(STAMP)
	$(PY) benchmarks/env_step.py

clean-venv:
	rm -rf $(VENV)
