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

# Order matters: torch first from the local CPU wheel, and every later line repeats
# torch==2.13.0 so pip never swaps in a CUDA build. robosuite goes in with --no-deps
# (it pins mink==0.0.5 / opencv-python, which it never imports). robomimic too (its reader
# checks our files in the tests; its full deps pull torchvision, which only its models need).
# robosuite-models: the PandaDexRH/LH and GR1 robots of DexMimicGen's tasks (robot files only).
# ray: the MimicGen generator's cluster backend.
$(STAMP): pyproject.toml Makefile
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q torch==2.13.0 torchrl==0.14.1 tensordict==0.14.3
	$(PIP) install -q torch==2.13.0 mujoco==3.8.1 dm-control==1.0.41 mink==1.2.0 \
	    opencv-python-headless "gymnasium[mujoco]==1.4.0" pytest quadprog
	$(PIP) install -q --no-deps robosuite==1.5.2 robosuite-models==1.0.0
	$(PIP) install -q --no-deps robomimic==0.3.0 six==1.17.0
	$(PIP) install -q torch==2.13.0 ray==2.53.0
	$(PIP) install -q torch==2.13.0 mujoco==3.8.1 numba scipy pillow termcolor tqdm
	$(PIP) install -q torch==2.13.0 -e ".[test]"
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
