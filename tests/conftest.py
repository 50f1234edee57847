"""Test-wide settings: offscreen rendering, no hub downloads, one compute thread per worker."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("CI", "1")  # no progress bars in test output

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one pytest-xdist worker per core. Torch's default of one OpenMP thread
    # per core would put 2 x 2 spinning threads on 2 cores: in-process tests ran 3-8x slower
    # than alone (the DDPG bandit test: 6 s alone, 48 s under -n 2). One thread each, and
    # the same for the recipe subprocesses they start (they inherit the environment).
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    import torch

    torch.set_num_threads(1)
